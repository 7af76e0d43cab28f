"""Slots by physical order at engagement (station/slots.py, decide.py initial_w): pure functions and the Decider on
the loiter mission's circle."""
import math

import numpy as np

from dscvf_gcs.mission import load_plan
from dscvf_gcs.station.decide import Decider
from dscvf_gcs.station.setup import setup_from_plan
from dscvf_gcs.station.slots import assign_slots, wrap_w
from tests.gcs_process import MISSION

TWO_PI = 2 * math.pi
QUARTERS = np.array([0.0, 0.5, 1.0, 1.5]) * math.pi


def test_aircraft_at_their_slots_keep_them():
    order, ref = assign_slots(QUARTERS + 0.1, QUARTERS, TWO_PI, None)
    assert list(order) == [0, 1, 2, 3] and ref == 0.1


def test_two_aircraft_at_each_others_slot_swap_them():
    w_near = QUARTERS[[1, 0, 2, 3]]
    # every rotation of the set fits as well: of those, the share keeping most aircraft in their slots
    order, ref = assign_slots(w_near, QUARTERS, TWO_PI, None, current=[0, 1, 2, 3])
    assert list(order) == [1, 0, 2, 3] and abs(ref) < 1e-12


def test_with_a_formation_flying_the_new_aircraft_takes_the_free_slot_nearest_its_place():
    # the formation's reference is 1.4 rad on: an aircraft at w 3.0 sits 0.03 rad behind slot pi/2's place
    order, _ = assign_slots([3.0], QUARTERS[1:], TWO_PI, 1.4)
    assert QUARTERS[1:][order[0]] == QUARTERS[1]
    order, _ = assign_slots([3.0, 4.4], QUARTERS[1:], TWO_PI, 1.4)
    assert list(QUARTERS[1:][order]) == [QUARTERS[1], QUARTERS[2]]


def test_the_first_aircraft_fixes_the_reference_and_keeps_a_slot_of_the_set():
    order, ref = assign_slots([2.0, 0.4], QUARTERS, TWO_PI, None)
    assert abs(wrap_w(2.0 - ref - QUARTERS[order[0]], TWO_PI)) < 1e-12
    assert len(set(order)) == 2


def _decider():
    return Decider.from_setup(setup_from_plan(load_plan(MISSION)))


def test_the_decider_shares_the_slots_by_order_along_the_circle():
    d = _decider()
    path = d.paths[0]
    # the aircraft of sysids 1 and 2 loiter at each other's slot
    pos = np.array([path.f(np.array(w)) for w in QUARTERS[[1, 0, 2, 3]]]) * 1.05
    w = d.initial_w(d.w_star.copy(), [], [0], pos, waiting_known=[1, 2, 3])
    assert np.allclose(d.w_star, QUARTERS[[1, 0, 2, 3]])
    assert abs(wrap_w(w[0] - d.w_star[0], TWO_PI)) < 0.05      # joined at its (new) slot
    w = d.initial_w(w, [0], [1, 2, 3], pos)
    coord = wrap_w((w - d.w_star) - (w[0] - d.w_star[0]), TWO_PI)
    assert np.max(np.abs(coord)) < 0.05


def test_aircraft_flying_keep_their_slots():
    d = _decider()
    path = d.paths[0]
    pos = np.array([path.f(np.array(w)) for w in QUARTERS])
    w = d.initial_w(d.w_star.copy(), [], [0, 1], pos)
    fixed = d.w_star[[0, 1]].copy()
    pos2 = np.array([path.f(np.array(w)) for w in QUARTERS[[0, 1, 3, 2]]])
    d.initial_w(w, [0, 1], [2], pos2, waiting_known=[3])
    assert np.array_equal(d.w_star[[0, 1]], fixed)
    assert np.allclose(d.w_star[[2, 3]], QUARTERS[[3, 2]])


def test_two_shards_never_take_one_slot():
    """Each shard shares out only its own aircraft's slots (station/shard.py, loop._init_w's `shareable`): shard 1
    owns sysids 1, 2 and shard 2 owns 3, 4; 1 and 2 loiter at each other's slots, 3 and 4 too. Shared over the
    whole pool, shard 1 gives aircraft 2 slot 4; shard 2, engaging later with shard 1's aircraft flying, shares
    its own two over its own slots and gives one of them slot 4 as well — two aircraft on one slot,
    a whole slot spacing (π/2) of coordination error that no consensus removes. With its own slots only, each shard
    permutes within its own pair: every slot is held once across the two."""
    pos = np.array([_decider().paths[0].f(np.array(w)) for w in QUARTERS[[1, 0, 3, 2]]]) * 1.05
    whole = _decider()
    whole.initial_w(whole.w_star.copy(), [], [0, 1], pos, waiting_known=[2, 3])
    assert np.isclose(whole.w_star[1], QUARTERS[3])              # the whole pool: aircraft 2 takes slot 4
    first, second = _decider(), _decider()
    first.initial_w(first.w_star.copy(), [], [0, 1], pos, waiting_known=[2, 3], shareable={0, 1})
    second.initial_w(second.w_star.copy(), [], [2, 3], pos, waiting_known=[0, 1], shareable={2, 3})
    flown = np.concatenate([first.w_star[[0, 1]], second.w_star[[2, 3]]])
    assert np.allclose(np.sort(flown), np.sort(QUARTERS))        # every slot once across the two shards
    assert np.allclose(first.w_star[[2, 3]], QUARTERS[[2, 3]])   # the other shard's slots untouched
    assert np.allclose(second.w_star[[0, 1]], QUARTERS[[0, 1]])
