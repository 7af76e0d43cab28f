"""A decision step on which no vehicle time passed (a starved loop's catch-up on the median aircraft's old sample,
decide.py): w stays where it is, and the commands are those of a step over the last interval, not a feed-forward
of ẇ at the step's start."""
import copy

import numpy as np

from dscvf_gcs import field as fld
from dscvf_gcs.mission import load_plan
from dscvf_gcs.station.decide import Decider, FleetPicture
from dscvf_gcs.station.setup import setup_from_plan
from fakes import LOITER_MISSION


def _picture(d, dt_s):
    path = d.paths[0]
    w = np.array([2.0, 1.7, 3.2, 4.8])      # aircraft 0 two slots' worth ahead: k_c·c beyond the singular −26
    pos = np.array([path.f(np.array(x)) for x in w]) * 1.08          # 20 m outside the circle
    tangent = path.df(w)
    course = np.arctan2(tangent[:, 1], tangent[:, 0]) + 0.2
    return FleetPicture(pos_m=pos, course_rad=course, ground_speed_mps=np.full(4, 22.0),
                        airspeed_mps=np.full(4, 22.0), turn_rate_rps=np.zeros(4), known=np.ones(4, bool),
                        stale=np.zeros(4, bool), controlled=np.ones(4, bool), age_s=np.zeros(4),
                        wind_speed_mps=np.full(4, 3.0), roll_limit_deg=np.full(4, 40.0), dt_s=dt_s)


def test_a_step_with_no_vehicle_time_moves_no_w_and_commands_as_over_the_last_interval():
    d = Decider.from_setup(setup_from_plan(load_plan(LOITER_MISSION)))

    memory = fld.FieldMemory.initial(np.array([2.02, 1.65, 3.25, 4.75]))
    joined = np.ones(4, bool)
    for _ in range(31):                      # the joins' consensus weights grown to 1 (JOIN_RAMP_S)
        d.decide(_picture(d, 0.1), memory, joined)
    first = d.decide(_picture(d, 0.1), memory, joined)
    again = copy.deepcopy(d)
    timed = again.decide(_picture(d, 0.1), first.memory, joined)            # the next step, 0.1 s on
    zero = d.decide(_picture(d, 0.0), first.memory, joined)                 # the same step, no time passed
    np.testing.assert_array_equal(zero.w, first.w)                         # w did not move
    # the field saw the last interval: the turn commands are the timed step's
    np.testing.assert_allclose(zero.commands.turn_rate_cmd_rps, timed.commands.turn_rate_cmd_rps, atol=1e-9)
