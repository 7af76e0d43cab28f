"""The ground station: one concern per module (ARCHITECTURE.md "Rooms").

- laws.py: pure setpoint laws (heading, bank, speed law, dead-reckoning, engage-gate geometry, margins)
- timing.py: vehicle clocks, the GCS heartbeat period, late and missed steps
- setup.py: the station's view of a resolved mission (ControlSetup)
- decide.py: the decision of one step, pure (Decider: picture in, commands out; also flown by sim/kinematic/gcs.py)
- loop.py: GroundStation, the control loop (sense → decide → command → record)
- engage.py, blind.py, speed.py: engagement and hand-back, blind steering of silent aircraft, the speed law
- report.py: summary.json; flight.py: one flight start to end (run_mission)

Nothing is imported eagerly: `from dscvf_gcs.station import run_mission` loads what it names.
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "GroundStation": "loop", "ControlSetup": "setup", "AircraftSetup": "setup", "setup_from_plan": "setup",
    "FlightOptions": "flight", "SetupError": "flight", "run_mission": "flight", "build_summary": "report",
}


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"dscvf_gcs.station.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'dscvf_gcs.station' has no attribute {name!r}")


__all__ = sorted(_EXPORTS)
