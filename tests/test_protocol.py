"""dscvf_gcs.protocol, what the rig and the GCS share: the ready line both ways, and the import boundaries (the rig
imports nothing of the GCS side, the kinematic simulator no mission loader until it loads a mission)."""
import json
import subprocess
import sys
from pathlib import Path

from dscvf_gcs.protocol import DEFAULT_BASE_PORT, PORT_STRIDE, READY_MARK, parse_ready_line, ready_line

ROOT = Path(__file__).resolve().parents[1]


def test_the_ready_line_reads_back_as_it_was_written():
    tcp = [f"127.0.0.1:{DEFAULT_BASE_PORT + PORT_STRIDE * i}" for i in range(3)]
    line = ready_line([1, 2, 3], None, tcp, 10.0)
    assert line == ("dscvf-sitl: 3 aircraft ready; sysids: 1,2,3; GCS: none; "
                    "tcp: 127.0.0.1:5760,127.0.0.1:5770,127.0.0.1:5780; speedup: 10")
    assert parse_ready_line(line + "\n") == {"count": 3, "sysids": [1, 2, 3], "gcs": None, "tcp": tcp, "speedup": "10"}
    single = ready_line([7, 9], "udpin:0.0.0.0:14550", None, 0.0)
    assert READY_MARK in single and single.endswith("tcp: none; speedup: max")
    assert parse_ready_line(single) == {"count": 2, "sysids": [7, 9], "gcs": "udpin:0.0.0.0:14550", "tcp": [],
                                        "speedup": "max"}
    assert parse_ready_line("dscvf-sitl: warning: sysid 1: could not handle X") is None
    assert parse_ready_line("") is None


def imported_after(statement: str, prefixes=("dscvf_gcs", "sim")) -> list[str]:
    """The project's modules a fresh interpreter holds after `statement`."""
    code = (f"import sys; {statement}; import json; "
            f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {list(prefixes)!r})))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_protocol_imports_neither_side():
    assert imported_after("import dscvf_gcs.protocol") == ["dscvf_gcs", "dscvf_gcs.protocol"]


def test_the_rig_imports_nothing_of_the_gcs_side():
    gcs_side = ("dscvf_gcs.link", "dscvf_gcs.station", "dscvf_gcs.supervisor",
                "dscvf_gcs.embedded_sitl", "dscvf_gcs.cli")
    loaded = "import sim.rig.fleet, sim.rig.vehicle; sim.rig.fleet.fleet_from_mission('missions/loiter.yaml')"
    for statement in ("import sim.rig.fleet", loaded):
        mods = imported_after(statement)
        assert not [m for m in mods if m.startswith(gcs_side)], statement
        assert not [m for m in mods if m.startswith(("sim.kinematic", "sim.bench"))], statement


def test_the_kinematic_simulator_loads_the_mission_package_only_when_it_loads_a_mission():
    mods = imported_after("import sim.kinematic")
    assert "sim.kinematic.simulator" in mods and not [m for m in mods if m.startswith("dscvf_gcs.mission")]
    assert not [m for m in mods if m.startswith(("sim.rig", "sim.bench", "dscvf_gcs.link"))]
