"""Online metrics for summary.json: continuous separation / clearance, violations, settled path error,
coordination error on edges, curvature check."""
import math

import numpy as np
import pytest

from dscvf_gcs.metrics import FleetMetrics, StepSample, segment_min_distance_m, stats_rms_p95_max


def sample(t, pos, n=2, controlled=True, w=None, path_error=None, u=None, u_bar=0.5, avoiding=False, bank=None):
    pos = np.asarray(pos, dtype=float)
    ones = np.ones(n, dtype=bool)
    u = np.zeros(n) if u is None else np.asarray(u, dtype=float)
    return StepSample(
        t_s=t, pos_m=pos, measured=ones, controlled=ones & controlled,
        w=np.zeros(n) if w is None else np.asarray(w, dtype=float),
        path_error_m=np.zeros(n) if path_error is None else np.asarray(path_error, dtype=float),
        avoiding=np.full(n, avoiding), roll_rad=np.zeros(n), turn_rate_cmd_rps=u,
        turn_limit_rps=np.full(n, u_bar), bank_cmd_rad=np.zeros(n) if bank is None else np.asarray(bank),
        bank_limit_rad=np.full(n, math.radians(40.0)), metres_per_w=np.full(n, 250.0))


def metrics(n=2, obstacles=((), ()), edges=((0, 1),), w_star=None, settle=0.0, r_c=10.0):
    centers, radii = obstacles
    return FleetMetrics(safety_radius_m=np.full(n, r_c), obstacle_center_m=np.asarray(centers, dtype=float),
                        obstacle_radius_m=np.asarray(radii, dtype=float), edges=np.asarray(edges),
                        w_star=np.zeros(n) if w_star is None else np.asarray(w_star), settle_time_s=settle)


def test_segment_min_distance_finds_crossing_between_samples():
    d0 = np.array([[-100.0, 5.0]])
    d1 = np.array([[100.0, 5.0]])
    assert segment_min_distance_m(d0, d1)[0] == pytest.approx(5.0)
    # endpoints when the closest approach lies outside the segment
    assert segment_min_distance_m(np.array([[10.0, 0.0]]), np.array([[20.0, 0.0]]))[0] == pytest.approx(10.0)
    assert segment_min_distance_m(np.array([[3.0, 4.0]]), np.array([[3.0, 4.0]]))[0] == pytest.approx(5.0)


def test_head_on_pass_between_samples_is_a_violation():
    m = metrics()
    # two aircraft swap places along x with 5 m lateral offset; samples only far apart
    m.record(sample(0.0, [[-100.0, 0.0], [100.0, 5.0]]))
    m.record(sample(1.0, [[100.0, 0.0], [-100.0, 5.0]]))
    fleet = m.fleet_summary()
    assert fleet["min_separation_m"] == pytest.approx(5.0 - 20.0)
    assert fleet["separation_violations"] == 1
    # consecutive violating segments are one violation; leaving and re-entering is a second one
    m.record(sample(2.0, [[-100.0, 0.0], [100.0, 5.0]]))
    assert m.fleet_summary()["separation_violations"] == 1
    m.record(sample(3.0, [[-100.0, 0.0], [100.0, 500.0]]))
    assert m.fleet_summary()["separation_violations"] == 1
    m.record(sample(4.0, [[0.0, 0.0], [0.0, 5.0]]))
    assert m.fleet_summary()["separation_violations"] == 2


def test_obstacle_clearance_counts_edge_minus_safety_radius():
    m = metrics(n=1, obstacles=([[0.0, 0.0]], [40.0]), edges=())
    m.record(sample(0.0, [[-200.0, 60.0]], n=1))
    m.record(sample(1.0, [[200.0, 60.0]], n=1))
    s = m.aircraft_summary(0)
    assert s["min_obstacle_clearance_m"] == pytest.approx(60.0 - 40.0 - 10.0)
    assert m.fleet_summary()["obstacle_violations"] == 0
    m.record(sample(2.0, [[200.0, 45.0]], n=1))      # segment at y 60 → 45 near x = 200: still clear
    assert m.fleet_summary()["obstacle_violations"] == 0
    m.record(sample(3.0, [[-200.0, 45.0]], n=1))     # passes 45 m from the centre: 5 m inside r_c
    assert m.fleet_summary()["obstacle_violations"] == 1
    assert m.fleet_summary()["min_obstacle_clearance_m"] == pytest.approx(-5.0)


def test_path_error_only_after_settle_time():
    m = metrics(settle=10.0)
    for k in range(21):
        err = 100.0 if k < 10 else 2.0 * (k % 2)
        m.record(sample(float(k), [[0.0, 0.0], [1000.0, 0.0]], path_error=[err, err]))
    pe = m.aircraft_summary(0)["path_error_m"]
    assert pe["max"] == pytest.approx(2.0)
    samples = [2.0 * (k % 2) for k in range(10, 21)]
    assert pe["rms"] == pytest.approx(math.sqrt(np.mean(np.square(samples))))


def test_coordination_error_on_edges_in_w_and_metres():
    m = metrics(w_star=[0.0, math.pi])
    # w_1 − w_0 should be π; it is π + 0.02 → error 0.02 w = 5 m on a 250 m circle
    m.record(sample(0.0, [[0.0, 0.0], [1000.0, 0.0]], w=[1.0, 1.0 + math.pi + 0.02]))
    ce = m.aircraft_summary(1)["coordination_error"]
    assert ce["max"] == pytest.approx(0.02)
    assert ce["max_m"] == pytest.approx(5.0)


def test_curvature_violation_only_when_command_exceeds_limit():
    m = metrics()
    m.record(sample(0.0, [[0.0, 0.0], [1000.0, 0.0]], u=[0.5, -0.5], u_bar=0.5))
    assert m.fleet_summary()["curvature_violations"] == 0
    m.record(sample(0.1, [[0.0, 0.0], [1000.0, 0.0]], u=[0.51, 0.0], u_bar=0.5))
    assert m.fleet_summary()["curvature_violations"] == 1
    m.record(sample(0.2, [[0.0, 0.0], [1000.0, 0.0]], bank=[math.radians(41.0), 0.0]))
    assert m.fleet_summary()["curvature_violations"] == 2
    assert m.aircraft_summary(0)["max_turn_rate_cmd_dps"] == pytest.approx(math.degrees(0.51))


def test_stats_empty_is_null_and_avoidance_fraction():
    assert stats_rms_p95_max([]) == {"rms": None, "p95": None, "max": None}
    m = metrics()
    m.record(sample(0.0, [[0.0, 0.0], [1000.0, 0.0]], avoiding=True))
    m.record(sample(0.1, [[0.0, 0.0], [1000.0, 0.0]], avoiding=False))
    assert m.aircraft_summary(0)["avoidance_active_frac"] == pytest.approx(0.5)


def test_free_path_error_skips_episodes_and_the_recovery_time():
    m = FleetMetrics(safety_radius_m=np.full(2, 10.0), obstacle_center_m=np.zeros((0, 2)),
                     obstacle_radius_m=np.zeros(0), edges=np.array([(0, 1)]), w_star=np.zeros(2), settle_time_s=0.0,
                     recover_time_s=np.array([5.0, 0.0]))
    for k in range(21):
        t = float(k)
        avoiding = np.array([k in (4, 5), False])
        err = [50.0 if 4 <= k < 10 else 1.0, 1.0]           # aircraft 0 detours at t 4-5 and recovers by t 10
        s = sample(t, [[0.0, 0.0], [1000.0, 0.0]], w=[0.0, 0.01 if avoiding[0] else 0.0], path_error=err)
        s.avoiding = avoiding
        m.record(s)
    a0 = m.aircraft_summary(0)
    assert a0["path_error_m"]["max"] == pytest.approx(50.0)             # the original key keeps every sample
    assert a0["path_error_free_m"]["max"] == pytest.approx(1.0)         # t 4..9 (episode + 5 s) left out
    assert a0["path_error_samples"] == {"settled": 21, "free": 21 - 6}   # t = 4..9 are not free (10 - 5 >= 5)
    assert a0["free_recover_time_s"] == pytest.approx(5.0)
    # coordination: only samples when nobody in the fleet avoids
    assert a0["coordination_error"]["max"] == pytest.approx(0.01)
    assert a0["coordination_error_free"]["max"] == pytest.approx(0.0)
    assert m.aircraft_summary(1)["coordination_samples"] == {"settled": 21, "free": 19}
    fleet = m.fleet_summary()
    assert fleet["path_error_free_p95_m"] == pytest.approx(1.0)
    assert fleet["coordination_error_max"] == pytest.approx(0.01)


def test_recover_time_must_be_a_time():
    with pytest.raises(ValueError, match="recover_time_s"):
        FleetMetrics(safety_radius_m=np.full(1, 10.0), obstacle_center_m=np.zeros((0, 2)),
                     obstacle_radius_m=np.zeros(0), edges=np.zeros((0, 2)), w_star=np.zeros(1), settle_time_s=0.0,
                     recover_time_s=-1.0)


def test_roll_flown_past_the_limit_is_counted_though_no_command_was():
    """ArduPlane rolls past ROLL_LIMIT_DEG with commands inside it: curvature_violations stays 0, the flown roll is
    counted against the autopilot's limit (here 40 deg), per aircraft and for the fleet."""
    m = metrics(n=2, edges=())
    rolls_deg = [[10.0, -39.9], [41.0, -43.5], [40.0, 20.0], [-44.0, 0.0]]
    for k, rolls in enumerate(rolls_deg):
        s = sample(float(k), [[0.0, 0.0], [500.0, 0.0]], bank=np.radians([40.0, 40.0]))
        s.roll_rad = np.radians(rolls)
        m.record(s)
    s = sample(4.0, [[0.0, 0.0], [500.0, 0.0]], controlled=False)
    s.roll_rad = np.radians([60.0, 60.0])          # not commanded: not the GCS's to count
    m.record(s)
    fleet = m.fleet_summary()
    assert fleet["curvature_violations"] == 0
    assert fleet["roll_over_limit_steps"] == 3 and fleet["roll_over_limit_frac"] == pytest.approx(3 / 8)
    assert fleet["roll_max_deg"] == pytest.approx(44.0) and fleet["roll_over_limit_max_deg"] == pytest.approx(4.0)
    first, second = m.aircraft_summary(0), m.aircraft_summary(1)
    assert first["roll_over_limit_steps"] == 2 and first["roll_over_limit_max_deg"] == pytest.approx(4.0)
    assert second["roll_over_limit_steps"] == 1 and second["roll_over_limit_max_deg"] == pytest.approx(3.5)
