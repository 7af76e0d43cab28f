"""sim.bench.loiterers records the JSBSim rig's own tracks over MAVLink (real rig, real sockets) in the mission's ENU
frame, with the ground velocity each GLOBAL_POSITION_INT carries."""
from pathlib import Path

import numpy as np
import pytest

from sim.bench.loiterers import record_tracks

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]


def test_recorded_tracks_are_the_mission_fleet_in_enu_with_consistent_velocities():
    from dscvf_gcs.mission import load_plan
    plan = load_plan(ROOT / "missions" / "loiter.yaml")
    tracks = record_tracks(ROOT / "missions" / "loiter.yaml", record_s=20.0)
    assert sorted(tracks) == sorted(plan.sysids)
    for i, sysid in enumerate(plan.sysids):
        t, pos, vel = tracks[sysid][:, 0], tracks[sysid][:, 1:3], tracks[sysid][:, 3:5]
        assert t[-1] >= 20.0 and np.all(np.diff(t) > 0)
        # where the mission starts it (the rig spawns every aircraft at its start; ~1 s of flight at most before
        # the first sample reaches us)
        assert np.hypot(*(pos[0] - plan.start_pos_m[i])) < plan.ground_speed_max_mps[i] * 1.0
        # velocity (east, north) agrees with the positions' differences: the chord of a turn at ū differs from the
        # mean tangent velocity by at most v·ū·dt/2, plus the message's 1 cm/s and 1e-7 deg quantisation
        dt = np.diff(t)
        chord = np.diff(pos, axis=0) / dt[:, None]
        mean_v = 0.5 * (vel[1:] + vel[:-1])
        v, u_bar = plan.ground_speed_max_mps[i], plan.turn_limit_rps[i]
        bound = v * u_bar * dt / 2 + 0.02 + 2 * 0.012 / dt
        assert np.all(np.hypot(*(chord - mean_v).T) <= bound), np.max(np.hypot(*(chord - mean_v).T) - bound)
