"""Encounters between moving aircraft: the `trigger: relative` option (field/encounter.py) and the latched-γ margin
(`gamma_margin_m`, field/reactive.py). Each flight test also asserts the old failure, so it shows the option is what
makes the difference. Scenarios are the benchmark's own rows (sim/bench/scenarios.py), flown in the kinematic simulator.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dscvf_gcs.field import (
    Coordination,
    FieldMemory,
    FieldOptions,
    Obstacles,
    RobotStates,
    Sensed,
    dscvf_step,
    edges_graph,
    limit_circle_clearance,
    with_robot_velocities,
)
from dscvf_gcs.field.encounter import SAMPLES, clearance_bound, relative_clearance
from dscvf_gcs.field.paths import Line
from sim import kinematic
from sim.bench import scenarios
from sim.kinematic import arc_step

ROOT = Path(__file__).resolve().parents[1]


def _fly(name: str, **changes):
    """Min separation (centre distance − r_ci − r_cj, continuous), the run and its summary for one benchmark row."""
    spec = next(s for s in scenarios.suite() if s.name == name)
    sc = scenarios.build(spec, 0).scenario
    options = FieldOptions(**{**sc.options.__dict__, **changes})
    log = {"u_first_avoiding": None}

    def controller(paths, robots, memory, obstacles, sensed, coordination, _options, dt_s):
        cmd, memory = dscvf_step(paths, robots, memory, obstacles, with_robot_velocities(sensed, robots),
                                 coordination, options, dt_s)
        if log["u_first_avoiding"] is None and cmd.avoiding.all():
            log["u_first_avoiding"] = cmd.turn_rate_cmd_rps.copy()
        return cmd, memory
    result = kinematic.run(sc, record_hz=10.0, controller=controller)
    fleet = kinematic.summarize(result)["fleet"]
    return fleet["min_separation_m"], result, log


# ---- the clearance itself ----------------------------------------------------------------------------------------
def test_relative_clearance_over_one_turn_is_r4_for_a_static_disc():
    """With v_j = 0 and a full-turn horizon the min over the turn of the distance to a point is |‖o − c‖ − ρ| (R4)."""
    rng = np.random.default_rng(3)
    p = 400
    pos, center = rng.normal(0, 2, (p, 2)), rng.normal(0, 2, (p, 2))
    course, rho, speed = rng.uniform(-np.pi, np.pi, p), rng.uniform(0.2, 2.0, p), rng.uniform(0.5, 2.0, p)
    r_q = rng.uniform(0.1, 1.0, p)
    dp, dm = relative_clearance(pos, course, rho, speed, center, np.zeros((p, 2)), r_q, horizon_turns=1.0)
    sp, sm = limit_circle_clearance(pos, course, rho, center, r_q)
    # ‖·‖² along the circle is A − B·cos(ψ − ψ0), B = 2ρ‖o − c‖; the true minimum lies within h/2 of a sample,
    # so even unrefined (at the wrap ψ = 0 ≡ 2π) the sampled ‖·‖² is within B·(1 − cos(h/2)) of it
    h = 2 * np.pi / (SAMPLES - 1)
    for rel, r4, c_sign in ((dp, sp, 1.0), (dm, sm, -1.0)):
        normal = np.stack([-np.sin(course), np.cos(course)], 1)
        b = 2 * rho * np.hypot(*(center - pos - c_sign * rho[:, None] * normal).T)
        np.testing.assert_array_less(np.abs((rel + r_q) ** 2 - (r4 + r_q) ** 2), b * (1 - np.cos(h / 2)) + 1e-12)


def test_relative_clearance_sees_an_oncoming_aircraft_the_static_one_misses():
    """S1-uav geometry (ρ = 58 m, r_Q = 20 m), the other aircraft 80 m ahead closing at 20 m/s: both full turns
    clear its current disc (no static trigger) but not its predicted one."""
    rho, r_q, v = 58.3, 20.0, 20.0
    pos, center = np.zeros((1, 2)), np.array([[80.0, 0.0]])
    sp, sm = limit_circle_clearance(pos, np.zeros(1), np.array([rho]), center, np.array([r_q]))
    assert sp[0] > 0 and sm[0] > 0
    dp, dm = relative_clearance(pos, np.zeros(1), np.array([rho]), np.array([v]), center, np.array([[-v, 0.0]]),
                                np.array([r_q]))
    assert dp[0] < 0 and dm[0] < 0
    # a disc flying away at the same speed is never hit (clearance stays its current gap − r_Q)
    dp, dm = relative_clearance(pos, np.zeros(1), np.array([rho]), np.array([v]), center, np.array([[v, 0.0]]),
                                np.array([r_q]))
    assert dp[0] > 0 and dm[0] > 0


def test_clearance_bound_never_exceeds_the_clearance():
    """The cheap bound used to skip the sampled minimum must be a lower bound, or a trigger could be missed."""
    rng = np.random.default_rng(8)
    p = 500
    pos, center = rng.normal(0, 2, (p, 2)), rng.normal(0, 2, (p, 2))
    course, rho, speed = rng.uniform(-np.pi, np.pi, p), rng.uniform(0.2, 2.0, p), rng.uniform(0.5, 2.0, p)
    vel, r_q = rng.normal(0, 1.5, (p, 2)), rng.uniform(0.1, 1.0, p)
    exact = relative_clearance(pos, course, rho, speed, center, vel, r_q)
    bound = clearance_bound(pos, course, rho, speed, center, vel, r_q)
    for e, b in zip(exact, bound):
        assert np.all(b <= e + 1e-12)
        assert np.mean(b > -r_q) > 0.2          # and not trivially −r_Q everywhere (it does cull pairs)


def test_a_turning_disc_is_predicted_on_its_arc():
    """disc_track: a disc turning at ω stays on its circle of radius |v|/ω about o + E v/ω, at angle ω·t; ω = 0 is
    the straight line, bit for bit, and so is relative_clearance with zero turn rates."""
    from dscvf_gcs.field.encounter import disc_track
    center, vel = np.array([[1.0, 2.0], [0.0, 0.0]]), np.array([[0.0, -2.0], [3.0, 1.0]])
    t = np.tile(np.linspace(0.0, 9.0, 40), (2, 1))
    x, y = disc_track(center, vel, np.array([-0.5, 0.0]), t)
    pivot = center[0] + np.array([vel[0, 1], -vel[0, 0]]) / 0.5      # o + E v/ω with E v = (−v_y, v_x), ω = −0.5
    np.testing.assert_allclose(np.hypot(x[0] - pivot[0], y[0] - pivot[1]), 2.0 / 0.5, rtol=1e-12)
    np.testing.assert_array_equal(x[1], center[1, 0] + vel[1, 0] * t[1])
    np.testing.assert_array_equal(y[1], center[1, 1] + vel[1, 1] * t[1])
    rng = np.random.default_rng(5)
    p = 60
    args = (rng.normal(0, 2, (p, 2)), rng.uniform(-np.pi, np.pi, p), rng.uniform(0.2, 2.0, p), rng.uniform(0.5, 2, p),
            rng.normal(0, 2, (p, 2)), rng.normal(0, 1.5, (p, 2)), rng.uniform(0.1, 1.0, p))
    for straight, zero in zip(relative_clearance(*args), relative_clearance(*args, disc_turn_rps=np.zeros(p))):
        np.testing.assert_array_equal(straight, zero)


def test_clearance_bound_stays_a_lower_bound_for_turning_discs():
    rng = np.random.default_rng(9)
    p = 500
    args = (rng.normal(0, 2, (p, 2)), rng.uniform(-np.pi, np.pi, p), rng.uniform(0.2, 2.0, p), rng.uniform(0.5, 2, p),
            rng.normal(0, 2, (p, 2)), rng.normal(0, 1.5, (p, 2)), rng.uniform(0.1, 1.0, p))
    turn = rng.uniform(-1.5, 1.5, p)
    exact = relative_clearance(*args, disc_turn_rps=turn)
    bound = clearance_bound(*args, disc_turn_rps=turn)
    for e, b in zip(exact, bound):
        assert np.all(b <= e + 1e-12)
    # the exact one is the brute-force minimum over the turn (to the refinement of the sampled minimum)
    pos, course, rho, speed, center, vel, r_q = args
    psi = np.linspace(0.0, np.pi, 4001)
    t = psi[None, :] * (rho / speed)[:, None]
    from dscvf_gcs.field.encounter import disc_track
    dx, dy = disc_track(center, vel, turn, t)
    normal = np.stack([-np.sin(course), np.cos(course)], 1)
    for sign, e in ((1.0, exact[0]), (-1.0, exact[1])):
        c = pos + sign * rho[:, None] * normal
        ang = course[:, None] + sign * psi[None, :]
        px, py = c[:, 0:1] + sign * rho[:, None] * np.sin(ang), c[:, 1:2] - sign * rho[:, None] * np.cos(ang)
        brute = np.min(np.hypot(px - dx, py - dy), axis=1) - r_q
        # the true minimum lies within half a sample step h of a sample, and per radian of turn the relative
        # position moves at most ρ (the robot) + |v_j|·ρ/v_i (the disc): the sampled minimum is within that of it,
        # and the parabola's refinement moves it less than the step it interpolates (brute force: 4000 steps)
        step = (np.pi / (SAMPLES - 1) + np.pi / 4000) / 2 * (rho + np.hypot(*vel.T) * rho / speed)
        assert np.all(np.abs(e - brute) <= step), np.max(np.abs(e - brute) / step)


# ---- flights: the relative trigger -------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("avoidance", ["paper", "symmetric"])
@pytest.mark.parametrize("row", ["S1-uav-mixed_rhoF-offset_rho0", "S2-uav-angle_deg90"])
def test_relative_trigger_keeps_separation_where_the_static_one_collides(row, avoidance):
    static_sep, _, _ = _fly(row, avoidance=avoidance)
    relative_sep, result, _ = _fly(row, avoidance=avoidance, trigger="relative")
    assert static_sep < 0.0                      # the paper's trigger: the discs overlap (the measured failure)
    assert relative_sep >= 0.0                   # relative: never closer than r_ci + r_cj (continuous check)
    final = result.pos_m[-1]
    start = result.pos_m[0]
    assert np.all(np.sum((final - start) * (-start), axis=1) > 0)      # both flew on through the crossing point


@pytest.mark.slow
def test_relative_trigger_keeps_the_papers_overtaking_and_never_starts_later():
    """S3 (the faster aircraft overtakes, paper rule): the relative test alone fires too late for a disc that moves
    away almost as fast (measured −0.25 m); R4 still fires under `relative`, so the first episode starts no later."""
    row = "S3-paper-speed_ratio1.2"
    static_sep, static_run, _ = _fly(row)
    relative_sep, relative_run, _ = _fly(row, trigger="relative")
    assert static_sep >= 0.0 and relative_sep >= 0.0
    first = [np.flatnonzero(run.avoiding.any(axis=1))[0] for run in (static_run, relative_run)]
    assert first[1] <= first[0]


def test_symmetric_relative_head_on_pair_turns_the_same_way():
    """A head-on pair under `avoidance: symmetric` both turn right (u < 0), rules of the air, and pass
    left-to-left."""
    sep, result, log = _fly("S1-uav-mixed_rhoF-offset_rho0", avoidance="symmetric", trigger="relative")
    assert sep >= 0.0
    assert log["u_first_avoiding"] is not None and np.all(log["u_first_avoiding"] < 0.0)
    closest = np.nanargmin(np.hypot(*(result.pos_m[:, 0] - result.pos_m[:, 1]).T))
    a, b = result.pos_m[closest]
    assert a[1] < b[1]              # 0 (heading east) is south of 1 (heading west): each has the other on its left


# ---- the γ margin -----------------------------------------------------------------------------------------------
def _tower_clearance(margin, offset, dt_s=0.02):
    """One robot (v = 1, ū = 2, ρ = 0.5, k_θ·dt = 0.2) on a line past a disc of r_Q = 1: min ‖ξ − o‖ − r_Q."""
    paths = [Line([0.0, offset], [20.0, offset])]
    robots = RobotStates(np.array([[0.0, offset]]), np.zeros(1), np.ones(1), np.array([2.0]), np.zeros(1),
                         np.array([0]), np.array([0]))
    obstacles = Obstacles(np.array([[5.0, 0.0]]), np.array([1.0]))
    mem, coordination = FieldMemory.initial(np.zeros(1)), Coordination(edges_graph(1, []), np.zeros(1))
    options = FieldOptions(k_theta=10.0, gamma_margin_m=margin)
    clearance, avoided = np.inf, False
    for _ in range(int(20.0 / dt_s)):
        cmd, mem = dscvf_step(paths, robots, mem, obstacles, Sensed.none(), coordination, options, dt_s)
        avoided |= bool(cmd.avoiding[0])
        robots.pos_m, robots.course_rad = arc_step(robots.pos_m, robots.course_rad, robots.speed_mps,
                                                   cmd.turn_rate_cmd_rps, dt_s)
        clearance = min(clearance, float(np.hypot(*(robots.pos_m[0] - [5.0, 0.0]))) - 1.0)
    assert avoided and robots.pos_m[0, 0] > 15.0 and cmd.path_error_m[0] < 0.1     # went round and back on line
    return clearance


@pytest.mark.slow
@pytest.mark.parametrize("offset", [0.0, 0.3, -0.6])
def test_gamma_margin_holds_the_robot_outside_q(offset):
    """The trigger certifies a full turn grazing r_Q + m and fires at most one step (v·dt) late relative to the
    continuous one, and the latched level is never inside r_Q + m: clearance ≥ m − v·dt. Without the margin the
    paper's trigger flies Q's edge (clearance < m/2)."""
    m, v_dt = 0.2, 1.0 * 0.02
    assert _tower_clearance(m, offset) >= m - v_dt
    assert _tower_clearance(0.0, offset) < m / 2


# ---- defaults unchanged, and where the option must not act -------------------------------------------------------
def _steps(options, sensed_velocity, obstacles, n_steps=300):
    """A 3-robot fleet with a tower between them, flown n_steps; returns every command and the final memory."""
    paths = [Line([0.0, 0.0], [20.0, 0.0]), Line([12.0, 0.4], [-8.0, 0.4]), Line([6.0, -6.0], [6.0, 14.0])]
    robots = RobotStates(np.array([[0.0, 0.0], [12.0, 0.4], [6.0, -6.0]]), np.array([0.0, np.pi, np.pi / 2]),
                         np.ones(3), np.full(3, 2.0), np.full(3, 0.2), np.array([0, 1, 2]), np.arange(3))
    mem, coordination = FieldMemory.initial(np.zeros(3)), Coordination(edges_graph(3, []), np.zeros(3))
    out = []
    for _ in range(n_steps):
        sensed = Sensed.from_robots(robots)
        if not sensed_velocity:
            sensed = Sensed(sensed.pos_m, sensed.radius_m, sensed.priority, sensed.cooperative)
        cmd, mem = dscvf_step(paths, robots, mem, obstacles, sensed, coordination, options, 0.02)
        out.append(np.concatenate([cmd.turn_rate_cmd_rps, cmd.wdot, np.nan_to_num(cmd.gamma, nan=-1.0)]))
        robots.pos_m, robots.course_rad = arc_step(robots.pos_m, robots.course_rad, robots.speed_mps,
                                                   cmd.turn_rate_cmd_rps, 0.02)
    return np.array(out), mem


TOWER = Obstacles(np.array([[6.0, -1.5]]), np.array([0.6]))


def test_static_trigger_ignores_sensed_velocities_bit_for_bit():
    a, mem_a = _steps(FieldOptions(k_theta=10.0), True, TOWER)
    b, mem_b = _steps(FieldOptions(k_theta=10.0), False, TOWER)
    assert np.array_equal(a, b) and np.array_equal(mem_a.w, mem_b.w)
    # ... while the relative trigger does use them (the comparison above can tell a difference)
    c, _ = _steps(FieldOptions(k_theta=10.0, trigger="relative"), True, TOWER)
    assert not np.array_equal(a, c)


def test_relative_trigger_leaves_static_obstacles_to_r4_bit_for_bit():
    """Robot-robot avoidance off: only the tower is a disc, and the relative option must not change a bit."""
    a, mem_a = _steps(FieldOptions(k_theta=10.0, avoidance="off"), True, TOWER)
    b, mem_b = _steps(FieldOptions(k_theta=10.0, avoidance="off", trigger="relative"), True, TOWER)
    assert np.any(a[:, 6:] >= 0)                         # the tower episode happened
    assert np.array_equal(a, b) and np.array_equal(mem_a.w, mem_b.w)


# ---- bad input --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, words", [
    ({"trigger": "moving"}, ["trigger", "static", "relative"]),
    ({"trigger_horizon_turns": 1.5}, ["trigger_horizon_turns", "(0, 1]"]),
    ({"trigger_horizon_turns": 0.0}, ["trigger_horizon_turns", "> 0"]),
    ({"gamma_margin_m": -0.1}, ["gamma_margin_m", ">= 0"]),
    ({"gamma_margin_m": 0.2, "gamma": 1.0}, ["gamma_margin_m", "adaptive"]),
])
def test_bad_options_name_the_field_and_the_fix(kwargs, words):
    with pytest.raises(ValueError) as err:
        FieldOptions(**kwargs)
    for word in words:
        assert word in str(err.value)


def test_bad_sensed_velocity_shape_is_named():
    robots = RobotStates(np.zeros((1, 2)), np.zeros(1), np.ones(1), np.ones(1), np.zeros(1), np.array([0]),
                         np.array([0]))
    sensed = Sensed(np.ones((2, 2)), np.ones(2), np.array([3, 4]), np.ones(2, bool), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="sensed.vel_mps"):
        dscvf_step([Line([0.0, 0.0], [10.0, 0.0])], robots, FieldMemory.initial(np.zeros(1)), Obstacles.none(),
                   sensed, Coordination(edges_graph(1, []), np.zeros(1)), FieldOptions(trigger="relative"), 0.02)
    for bad in (np.zeros(3), np.array([0.1, np.nan])):          # wrong shape, not finite
        sensed = Sensed(np.ones((2, 2)), np.ones(2), np.array([3, 4]), np.ones(2, bool), np.zeros((2, 2)), bad)
        with pytest.raises(ValueError, match="sensed.turn_rate_rps"):
            dscvf_step([Line([0.0, 0.0], [10.0, 0.0])], robots, FieldMemory.initial(np.zeros(1)), Obstacles.none(),
                       sensed, Coordination(edges_graph(1, []), np.zeros(1)), FieldOptions(trigger="relative"), 0.02)


# ---- an aircraft that does not avoid, loitering on the path (the ground station's case) --------------------------
CENTRE = (0.0, -250.0)


def _loiter_track(phase_rad: float, duration_s: float = 60.0) -> np.ndarray:
    """An aircraft loitering clockwise at 22 m/s on an 80 m circle (the rig's WP_LOITER_RAD for the Aerosonde)
    about (0, −250), a point of the loiter mission's circle, from `phase_rad` round it: rows t, e, n, v_e, v_n."""
    from sim.bench.loiterers import loiter_track
    return loiter_track(CENTRE, 80.0, 22.0, phase_rad, clockwise=True, duration_s=duration_s)


@pytest.mark.slow
def test_an_aircraft_loitering_on_the_path_is_passed_clear_with_the_relative_trigger():
    """The loiter mission flies `trigger: relative` for this case: an aircraft in RTL loitering round its home on the
    circle, or still waiting in LOITER (docs/design/decisions/relative-trigger.md). One commanded aircraft (kinematic,
    with the GCS's lag-margin radius and a roll-in, sim.bench.loiterers) starts 400 m of path before the loiter: seen as
    a static disc where it is, the paper's trigger lets it through the loiter; judged by its motion, every phase of the
    loiter is passed outside 2 r_c."""
    from dscvf_gcs.mission import load_plan
    from sim.bench.loiterers import encounter
    plan = load_plan(ROOT / "missions" / "loiter.yaml")
    assert plan.options.trigger == "relative"
    static = FieldOptions(**{**plan.options.__dict__, "trigger": "static"})
    phases = np.radians(np.arange(0.0, 360.0, 30.0))
    limit_m = 2 * float(plan.safety_radius_m[0])
    static_m = [encounter(plan, static, _loiter_track(p), 0.0, 400.0, near_m=CENTRE)[0] for p in phases]
    assert min(static_m) < limit_m                                                    # the measured failure
    relative = [encounter(plan, plan.options, _loiter_track(p), 0.0, 400.0, near_m=CENTRE)[0] for p in phases]
    assert min(relative) >= limit_m, np.round(relative, 1)


@pytest.mark.slow
def test_a_loiterer_turning_into_the_path_is_passed_clear_once_its_turn_is_known():
    """A counter-clockwise 80 m loiter 220 m of path before the loiter mission's tower, from 120° round it: predicted
    straight on, the loiterer turns into the commanded aircraft's path and is passed inside 2 r_c; with its turn
    rate (what the GCS gives an aircraft it does not command, from its roll) it is passed clear, and so is the tower."""
    from dscvf_gcs.mission import load_plan
    from sim.bench.loiterers import encounter, loiter_track, path_point_before
    plan = load_plan(ROOT / "missions" / "loiter.yaml")
    centre = path_point_before(plan, plan.obstacles().center_m[0], 220.0)
    track = loiter_track(centre, 80.0, float(plan.speed_mps[0]), np.radians(120.0), clockwise=False)
    limit_m = 2 * float(plan.safety_radius_m[0])
    straight, _, _ = encounter(plan, plan.options, track, 0.0, 400.0, near_m=centre)
    assert straight < limit_m                                              # the measured failure
    closest, tower, _ = encounter(plan, plan.options, track, 0.0, 400.0, near_m=centre, turning=True)
    assert closest >= limit_m and tower >= 0.0
