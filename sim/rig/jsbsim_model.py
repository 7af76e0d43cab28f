"""One JSBSim flight-dynamics instance of a project aircraft, quiet, with cached property nodes.

The project's `aircraft/` directory is the JSBSim aircraft path; each model lives in
`aircraft/<model>/<model>.xml` with its engine and propeller in `aircraft/<model>/Engines/`
(JSBSim searches there first). See SITL_JSBSIM.md for the units and the facts used here.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

os.environ.setdefault("JSBSIM_DEBUG", "0")  # must be set before the first executive is created
import jsbsim  # noqa: E402

FT_PER_M = 1.0 / 0.3048
M_PER_FT = 0.3048
STEP_RATE_HZ = 120.0
AIRCRAFT_DIR = Path(__file__).resolve().parents[2] / "aircraft"

_quiet_logger_installed = False


def _install_quiet_logger() -> None:
    """Drop JSBSim's console chatter below ERROR (loading messages, warnings)."""
    global _quiet_logger_installed
    if _quiet_logger_installed:
        return
    try:
        jsbsim.set_logger(jsbsim.DefaultLogger(jsbsim.LogLevel.ERROR))
    except (AttributeError, TypeError):
        pass  # older wheels: JSBSIM_DEBUG=0 is all there is
    _quiet_logger_installed = True


class JSBSimModel:
    """A loaded JSBSim aircraft stepped at a fixed rate; `node(name)` gives a cached property node."""

    def __init__(self, model: str, aircraft_root: str | os.PathLike | None = None,
                 rate_hz: float = STEP_RATE_HZ) -> None:
        root = Path(aircraft_root) if aircraft_root is not None else AIRCRAFT_DIR
        model_file = root / model / f"{model}.xml"
        if not model_file.is_file():
            raise FileNotFoundError(
                f"jsbsim_model '{model}': no file {model_file}; set the profile's jsbsim_model to a directory "
                f"name under {root} that holds <name>/<name>.xml")
        _install_quiet_logger()
        self.model = model
        self.rate_hz = float(rate_hz)
        self.dt_s = 1.0 / self.rate_hz
        fdm = jsbsim.FGFDMExec(None)  # default root: JSBSim's own engine/systems paths stay valid
        fdm.set_debug_level(0)
        fdm.set_aircraft_path(str(root))
        fdm.set_engine_path(str(root / model / "Engines"))
        fdm.set_systems_path(str(root / model))
        fdm.disable_output()
        if not fdm.load_model(model):
            raise RuntimeError(f"JSBSim could not load aircraft model '{model}' from {model_file}")
        fdm.set_dt(self.dt_s)
        self.fdm = fdm
        self._pm = fdm.get_property_manager()
        self._nodes: dict[str, object] = {}

    def node(self, name: str):
        """Cached property node (about 10 % faster than fdm[name]); raises KeyError for unknown names."""
        n = self._nodes.get(name)
        if n is None:
            n = self._pm.get_node(name, False)
            if n is None:
                raise KeyError(f"JSBSim property '{name}' does not exist in model '{self.model}'")
            self._nodes[name] = n
        return n

    def __getitem__(self, name: str) -> float:
        return self.fdm[name]

    def __setitem__(self, name: str, value: float) -> None:
        self.fdm[name] = value

    def init_airborne(self, lat_deg: float, lon_deg: float, alt_amsl_m: float, airspeed_mps: float,
                      heading_deg: float, terrain_amsl_m: float, alpha_rad: float = 0.0,
                      wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Initial conditions in wings-level flight at `airspeed_mps` (true) along `heading_deg` in the given
        air-mass velocity (JSBSim's trim fails on electric models: SITL_JSBSIM.md).

        The ground velocity is set directly (air velocity + wind): JSBSim's ic/vw-* wind inputs interact with
        ic/vt-fps in order-dependent ways. run_ic clears the atmosphere's wind, so the caller writes the wind
        (sim.rig.wind.Wind.apply) after this call."""
        fdm = self.fdm
        psi = math.radians(heading_deg)
        wn, we, wd = wind_ned_mps
        fdm["ic/lat-geod-deg"] = lat_deg
        fdm["ic/long-gc-deg"] = lon_deg
        fdm["ic/h-sl-ft"] = alt_amsl_m * FT_PER_M
        fdm["ic/terrain-elevation-ft"] = terrain_amsl_m * FT_PER_M
        fdm["ic/psi-true-deg"] = heading_deg
        fdm["ic/theta-rad"] = alpha_rad            # level flight: pitch = alpha
        fdm["ic/phi-rad"] = 0.0
        fdm["ic/vn-fps"] = (airspeed_mps * math.cos(psi) + wn) * FT_PER_M
        fdm["ic/ve-fps"] = (airspeed_mps * math.sin(psi) + we) * FT_PER_M
        fdm["ic/vd-fps"] = wd * FT_PER_M
        if not fdm.run_ic():
            raise RuntimeError(f"JSBSim rejected the initial conditions of '{self.model}'")
        fdm["propulsion/set-running"] = -1

    def run(self) -> bool:
        return self.fdm.run()

    @property
    def sim_time_s(self) -> float:
        return self.fdm.get_sim_time()
