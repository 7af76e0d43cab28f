"""Passing a tower that stands on the path with a real autopilot's lag: `gamma: reachable` and `w_episode: abreast`
(field options beyond DSCVF.md, off by default; missions/loiter.yaml flies them). The flight is the loiter mission's
first aircraft with both options set, 400 m of path before the tower, in the kinematic model with the roll-in lag
the GCS measured (sim.bench.loiterers.roll_in_flight). Each flight test also flies the paper's option, so it shows
the option is what makes the difference.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from dscvf_gcs.field import FieldOptions
from dscvf_gcs.field.reactive import floor_gain, margin_level, reactive_field, start_gamma
from dscvf_gcs.mission import load_plan, start_w
from dscvf_gcs.station.laws import TRACKING_LAG_S
from sim.bench.loiterers import STEP_S, roll_in_flight, tower_clearance_m

ROOT = Path(__file__).resolve().parents[1]
LOITER = ROOT / "missions" / "loiter.yaml"


@pytest.fixture(scope="module")
def plan():
    return load_plan(LOITER)


# docs/design/decisions/gamma-reachable.md and w-episode-abreast.md. The mission also flies `guard: towers`, which
# turns the lone aircraft away before the tower's trigger fires (tests/test_field_guard.py); off here, so that these
# flights are the episode's.
TOWER_OPTIONS = {"gamma": "reachable", "w_episode": "abreast", "guard": "off"}


def _pass(plan, **changes):
    options = dataclasses.replace(plan.options, **{**TOWER_OPTIONS, **changes})
    return roll_in_flight(plan, options, back_m=400.0, near_m=plan.obstacles().center_m[0], duration_s=60.0)


def _off_circle_m(flight, radius_m: float) -> np.ndarray:
    return np.abs(np.hypot(*flight["pos_m"].T) - radius_m)     # the loiter circle is centred on the origin


def _along_lag_m(plan, flight) -> np.ndarray:
    """Arc length between the aircraft's nearest path point and f(w) (w searched near the flight's own w)."""
    path = plan.paths[0]
    near = np.array([start_w(path, p, w) for p, w in zip(flight["pos_m"], flight["w"])])
    return np.abs(near - flight["w"]) * np.hypot(*path.df(np.zeros(1))[0])


# ---- the options themselves --------------------------------------------------------------------------------------
def test_reachable_latches_the_papers_level_and_its_floor_pushes_only_below_it():
    r_q = np.array([1.75, 1.75, 1.75])
    floor = margin_level(r_q, 0.4)                       # 1.56
    phi = np.array([3.19, 1.8, -0.2])                   # the robot at its trigger, just outside the floor, inside Q
    np.testing.assert_allclose(start_gamma(phi, "reachable", floor), np.maximum(phi, floor))   # R5, stored
    grad = np.array([[2.0, 0.0], [2.0, 0.0], [2.0, 0.0]])                # ∇φ along +x (the robot east of o)
    side = np.ones(3)
    x = reactive_field(phi, grad, floor, side, 1.0, "default", floor_only=True)
    radial = x[:, 0]
    assert radial[0] == 0.0 and radial[1] == 0.0        # outside the floor (φ > γ): circulation only, no pull in
    assert radial[2] > 0.0                              # below it: pushed out
    two_sided = reactive_field(phi, grad, floor, side, 1.0, "default")
    assert two_sided[0, 0] < 0.0                         # the paper's term pulls a robot outside its level in
    assert floor_gain(1.0, floor, r_q, np.full(3, 1.52))[0] == pytest.approx(1.0 / (np.sqrt(floor[0] + r_q[0] ** 2)
                                                                                  * 1.52))


def test_the_new_options_are_checked_by_name():
    with pytest.raises(ValueError, match="w_episode"):
        FieldOptions(w_episode="ahead")
    with pytest.raises(ValueError, match="reachable"):
        FieldOptions(gamma="reach")
    assert FieldOptions(gamma="reachable", gamma_margin_m=10.0).gamma == "reachable"


# ---- flights past the loiter mission's tower ---------------------------------------------------------------------
@pytest.mark.slow
def test_abreast_keeps_the_virtual_point_beside_the_aircraft_round_the_tower(plan):
    """w_episode: abreast. ẇ's along-track term k1·e·f̃′ pulls f(w) back abreast at the rate λ = v·k1·R/ℓ² (1/s);
    the projection of an aircraft at distance r from the circle's centre moves at (R/r)·v·cos χ along the path, so
    the arc between its nearest point and f(w) stays below ℓ²·|1 − R/r|/(k1·R) (plus one step of flight). The paper's
    R10 (zero w-component while avoiding) lets w crawl at ⊔ = a and stop inside Q, so f(w) falls behind."""
    radius_m = 250.0
    scale_m, k1 = plan.options.length_scale_m, plan.options.k1
    abreast = _pass(plan, w_episode="abreast")
    paper = _pass(plan, w_episode="paper")
    for flight in (abreast, paper):
        assert flight["avoiding"].any(), "the aircraft must meet the tower"
        assert tower_clearance_m(plan, flight) > 0.0
    r = np.hypot(*abreast["pos_m"].T)
    bound_m = scale_m ** 2 * float(np.max(np.abs(1.0 - radius_m / r))) / (k1 * radius_m) \
        + float(plan.ground_speed_max_mps[0]) * STEP_S
    assert _along_lag_m(plan, abreast).max() <= bound_m
    assert _along_lag_m(plan, paper).max() > bound_m


@pytest.mark.slow
def test_reachable_comes_back_to_the_path_sooner_than_the_latched_level(plan):
    """gamma: reachable with w_episode: abreast against the paper's latched γ, both at the mission's gains. The
    aircraft triggers ~125 m from the tower's centre with ρ = 76 m: it cannot hold that level (closest approach
    √(d² + ρ²) − ρ = 70 m), dives, and the latched level's radial term throws it out beyond it; at the level the
    trigger certified the reactive field circulates instead. Both clear the tower (summary.json's clearance)."""
    radius_m = 250.0
    latched = _pass(plan, gamma="adaptive", w_episode="paper")
    reach = _pass(plan, gamma="reachable", w_episode="abreast")
    for flight in (latched, reach):
        assert flight["avoiding"].any()
        assert tower_clearance_m(plan, flight) > 0.0
    assert _off_circle_m(reach, radius_m).max() < _off_circle_m(latched, radius_m).max()
    back = _off_circle_m(reach, radius_m) <= 10.0                  # within 10 m of the circle after the episode
    last_avoid = np.flatnonzero(reach["avoiding"])[-1]
    assert back[last_avoid:].any(), "the aircraft must come back onto its path within the flight"


def test_reachable_does_not_end_its_episode_at_the_trigger(plan):
    """With the level at Q + m the aircraft triggers already beyond the level exit (1 + exit_margin)·(r_Q + m)
    (R6); that exit is taken only while receding, so the episode covers the whole pass: the closest approach to the
    tower is flown inside it, and it ends with the aircraft going away from the tower."""
    options = dataclasses.replace(plan.options, **TOWER_OPTIONS)
    flight = roll_in_flight(plan, options, back_m=400.0, near_m=plan.obstacles().center_m[0], duration_s=60.0)
    tower = plan.obstacles()
    rel = flight["pos_m"] - tower.center_m[0]
    d = np.hypot(*rel.T)
    active = np.flatnonzero(flight["avoiding"])
    assert len(active) and np.all(np.diff(active) == 1), "one episode"
    first, last = active[0], active[-1]
    r_q = options.k_s * tower.radius_m[0] + flight["r_c_m"] + float(plan.ground_speed_max_mps[0]) * TRACKING_LAG_S
    assert d[first] > (1.0 + options.exit_margin) * (r_q + options.gamma_margin_m)
    assert first <= int(np.argmin(d)) <= last
    assert d[last + int(round(1.0 / STEP_S))] > d[last]        # a second after the end it is moving away
