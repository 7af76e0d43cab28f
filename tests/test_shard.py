"""A ground-station shard's pieces (station/shard.py): the split, the subscriptions, and the remote rows merged into
the station's picture from real Zenoh sessions on loopback (two StateBus peers in this process; the station around
the rows is a stand-in: the flights are tests/test_shards_sitl.py)."""
import math
import socket
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from dscvf_gcs.mission import load_plan
from dscvf_gcs.station.setup import setup_from_plan
from dscvf_gcs.station.shard import ShardError, ShardSpec, interest_range_m, neighbours, owners, parse_shard
from dscvf_gcs.supervisor import SupervisionLimits

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("text, spec", [("1/2", ShardSpec(1, 2)), (" 3 / 3 ", ShardSpec(3, 3)),
                                        ("1/1", ShardSpec(1, 1))])
def test_parse_shard(text, spec):
    assert parse_shard(text) == spec


@pytest.mark.parametrize("text, message", [("2", "is not K/N. Fix: e.g. --shard 1/2"), ("0/2", "K must be 1..2"),
                                           ("3/2", "K must be 1..2"), ("a/b", "is not K/N")])
def test_parse_shard_refuses_with_the_fix(text, message):
    with pytest.raises(ShardError, match=message):
        parse_shard(text)


@pytest.mark.parametrize("n, count", [(4, 2), (4, 3), (5, 2), (64, 2), (256, 7), (3, 3), (1, 1)])
def test_owners_are_contiguous_blocks_covering_everyone(n, count):
    own = owners(n, count)
    assert len(own) == n and set(own) == set(range(1, count + 1))      # every shard owns at least one
    assert np.all(np.diff(own) >= 0)                                   # contiguous in mission order
    sizes = np.bincount(own)[1:]
    assert sizes.max() - sizes.min() <= 1                              # balanced
    assert np.array_equal(own, owners(n, count))                       # deterministic


def test_more_shards_than_aircraft_is_refused():
    with pytest.raises(ShardError, match="a shard needs at least one. Fix: at most --shards 4"):
        owners(4, 5)


def _setup(name="loiter.yaml"):
    return setup_from_plan(load_plan(ROOT / "missions" / name))


def test_a_ring_crosses_the_block_boundary_at_two_edges():
    setup = _setup()
    own = owners(4, 2) == 1                    # sysids 1, 2 on shard 1; the ring 1-2-3-4-1
    nb = neighbours(setup.laplacian, own)
    assert nb.tolist() == [False, False, True, True]      # 2-3 and 4-1 cross; own aircraft are not neighbours


def test_interest_range_is_a_turn_of_closing_flight():
    setup = _setup()
    rng = interest_range_m(setup)
    v_max = max(a.max_airspeed_mps for a in setup.aircraft) + setup.wind_speed_mps
    assert rng > 2 * v_max * 10.0              # at least ten seconds of head-on closing (a turn takes longer)
    assert math.isfinite(rng)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Station:
    """The parts of GroundStation the remote rows read and write."""

    def __init__(self, setup):
        n = len(setup.aircraft)
        self.memory = SimpleNamespace(w=np.zeros(n))
        self.w_star = np.array([a.w_star for a in setup.aircraft], dtype=float)
        self.metrics = SimpleNamespace(w_star=self.w_star.copy())
        self.live = [SimpleNamespace(w_ready=False, roll_limit_deg=a.roll_limit_deg) for a in setup.aircraft]
        self.supervisor = SimpleNamespace(limits=SupervisionLimits())
        self.t_ctrl_s = 0.0

    @staticmethod
    def _fleet_clock_rate():
        return 1.0


def _picture(n):
    from dscvf_gcs.station.loop import Picture
    z = np.zeros(n)
    return Picture(tracks=[None] * n, states=[None] * n, known=np.zeros(n, bool), stale=np.zeros(n, bool),
                   old_data=np.zeros(n, bool), controlled=np.zeros(n, bool), pos=np.full((n, 2), np.nan),
                   course=z.copy(), speed=z.copy(), airspeed=z.copy(), roll=z.copy(), age_s=z.copy(),
                   turn_rate=z.copy(), pos_dr=np.full((n, 2), np.nan), course_dr=z.copy(), dt_s=0.1)


def _wait(predicate, timeout_wall_s):
    deadline = time.monotonic() + timeout_wall_s
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.02)
    return predicate()


@pytest.mark.slow
def test_remote_rows_fresh_then_silent_when_the_owner_shard_goes():
    """Shard 2 (a second StateBus) publishes sysids 3 and 4 engaged; shard 1's RemoteFleet makes them cooperative
    rows with the published w advanced by its rate over the latency and positions dead-reckoned; when shard 2's
    session ends its token goes and the rows become silent discs (held course, then the published RTL failsafe)."""
    pytest.importorskip("zenoh")
    from dscvf_gcs.link.bus import AircraftState, StateBus
    from dscvf_gcs.station.shard import RemoteFleet

    setup = _setup()
    port = _free_port()
    events = []
    b = StateBus(setup.name, 2, listen=[f"tcp/127.0.0.1:{port}"]).open()
    a = StateBus(setup.name, 1, connect=[f"tcp/127.0.0.1:{port}"]).open()
    try:
        remote = RemoteFleet(setup, ShardSpec(1, 2), a, on_event=lambda k, **f: events.append((k, f)))
        assert a.subscribed == {3, 4}
        station, pic = _Station(setup), _picture(4)
        t0 = time.time()

        def put(k):
            for sysid, east in ((3, 0.0), (4, -250.0)):
                b.publish(AircraftState(
                    sysid=sysid, shard=2, seq=0, vehicle_time_s=100.0 + 0.1 * k, stale_age_s=0.05, east_m=east,
                    north_m=-250.0 + 2.0 * k, course_rad=math.pi / 2, ground_speed_mps=20.0, airspeed_mps=20.0,
                    turn_rate_rps=0.0, engaged=True, w=1.0 + 0.01 * k, w_star={3: 4.5, 4: 3.0}[sysid],
                    roll_limit_deg=30.0, course_setpoint_rad=1.5,
                    airspeed_setpoint_mps=20.0, failsafe_after_s=5.0, failsafe_rtl=True, home_east_m=0.0,
                    home_north_m=0.0, loiter_radius_m=80.0, mode="GUIDED"))

        assert _wait(lambda: (put(0), a.latest(4) is not None and 2 in a.alive_shards)[1], 20.0)
        for k in range(1, 6):
            put(k)
            time.sleep(0.1)
        assert _wait(lambda: a.latest(4) is not None and a.latest(4).state.w == pytest.approx(1.05), 10.0)
        remote.merge(station, pic)
        assert pic.known.tolist() == [False, False, True, True] and pic.controlled.tolist() == [False] * 2 + [True] * 2
        assert not pic.stale[2:].any()
        latency = time.time() - a.latest(4).state.sent_wall_s
        assert 0.0 < latency < time.time() - t0
        # w: the published 1.05 plus 0.1 w/s (its rate between messages, within the mission's |ẇ| bound) over the
        # latency; never stepped here
        assert remote.wdot_max > 0.1
        assert station.memory.w[3] == pytest.approx(1.05 + 0.1 * latency, abs=0.1 * 0.05)
        assert station.memory.w[3] > 1.05
        assert station.live[3].w_ready and station.live[3].roll_limit_deg == 30.0
        # the slots its owner gave them (slots.py), not the mission's: the consensus runs on w − w*
        assert station.w_star[2:].tolist() == [4.5, 3.0] and station.metrics.w_star[2:].tolist() == [4.5, 3.0]
        # dead-reckoned north along its course by 20 m/s × latency (+ the published sample's age in the age)
        assert pic.pos_dr[3][1] - pic.pos[3][1] == pytest.approx(20.0 * latency, abs=20.0 * 0.05)
        assert pic.age_s[3] == pytest.approx(0.05 + latency, abs=0.05)
        b.close()
        b = None
        assert _wait(lambda: 2 not in a.alive_shards, 20.0)
        time.sleep(0.5)
        remote.merge(station, pic)
        assert pic.stale[2:].all() and not pic.controlled[2:].any() and not pic.old_data[2:].any()
        assert [k for k, _ in events].count("remote_silent") == 2
        extra, pos_dr = np.full(4, np.nan), pic.pos_dr.copy()
        remote.silent_discs(extra, pos_dr, pic.age_s)
        assert np.isnan(extra[:2]).all() and np.all(np.isfinite(extra[2:]))
        # held course (north, the setpoint 1.5 rad ≈ 86°) for the age: the centre moved north, the disc grows at the
        # physical rate of silent.py, never more than the blind bound v_max·age
        age = float(pic.age_s[3])
        assert pos_dr[3][1] > pic.pos[3][1]
        v_max = setup.aircraft[3].max_airspeed_mps
        assert 0.0 < extra[3] <= v_max * age + 1e-6
    finally:
        for bus_ in (a, b):
            if bus_ is not None:
                bus_.close()


@pytest.mark.parametrize("extra, message", [
    (["--shard", "1/2"], "--shard flies its share of the aircraft over its own links: it needs --connect URL"),
    (["--shard", "3/2", "--connect", "tcp:127.0.0.1:5760"], "--shard 3/2: K must be 1..2"),
    (["--shards", "2", "--connect", "tcp:127.0.0.1:5760"], "--shards N starts its own JSBSim rig"),
    (["--shards", "0"], "--shards 0: at least 1"),
    (["--shard", "1/2", "--shards", "2"], "give one"),
    (["--shards", "2", "--zenoh", "tcp/127.0.0.1:7447"], "--shards N chooses loopback endpoints itself"),
    (["--standby", "--shards", "2", "--zenoh", "tcp/127.0.0.1:7447"], "--shards N chooses loopback endpoints"),
    (["--shard", "1/2", "--connect", "tcp:127.0.0.1:5760", "--zenoh", "localhost:7447"],
     "--zenoh 'localhost:7447' is not a Zenoh endpoint. Fix:"),
])
def test_bad_shard_flags_are_one_line_with_the_fix(capsys, extra, message):
    from dscvf_gcs.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["--mission", str(ROOT / "missions" / "loiter.yaml"), *extra])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_merged_summary_takes_each_aircraft_from_its_owner():
    from dscvf_gcs.shards import merge_summaries

    def shard(k, own_errors, sep, violations, late):
        return {"mission": "m", "sim_time_s": 100.0 - k, "complete": True, "shard": {"index": k},
                "control_rate_hz": {"target": 10.0, "steps": 1000, "expected_steps": 1000, "missed_steps": 0,
                                    "late_steps": late, "achieved": 10.0, "starved": False},
                "fleet": {"separation_violations": violations, "obstacle_violations": 0, "failsafe_events": 0,
                          "curvature_violations": 0},
                "aircraft": [{"sysid": s, "owner_shard": o, "path_error_m": {"p95": e}, "path_error_free_m": {"p95": e},
                              "coordination_error": {"max": e / 100}, "coordination_error_free": {"max": e / 100},
                              "min_separation_m": sep, "min_obstacle_clearance_m": 50.0, "max_roll_deg_observed": 30.0}
                             for s, o, e in own_errors]}

    # shard 1 owns 1, 2; shard 2 owns 3, 4; each also reports the other's aircraft (its remote rows): not taken
    s1 = shard(1, [(1, 1, 5.0), (2, 1, 6.0), (3, 2, 99.0), (4, 2, 99.0)], 30.0, 0, 1)
    s2 = shard(2, [(1, 1, 99.0), (2, 1, 99.0), (3, 2, 7.0), (4, 2, 8.0)], 25.0, 1, 2)
    merged = merge_summaries([s1, s2], 12.0, [0, 0])
    assert [a["sysid"] for a in merged["aircraft"]] == [1, 2, 3, 4]
    assert merged["fleet"]["path_error_p95_m"] == 8.0 and merged["fleet"]["coordination_error_max"] == 0.08
    assert merged["fleet"]["min_separation_m"] == 25.0 and merged["fleet"]["separation_violations"] == 1
    assert merged["control_rate_hz"]["late_steps"] == 3 and merged["sim_time_s"] == 98.0 and merged["complete"]
    assert not merge_summaries([s1, None], 12.0, [0, -9])["complete"]


def test_w_rate_needs_half_a_period_between_samples_and_stays_within_the_bound():
    """The owner's w moves every step but its vehicle time only with fresh telemetry: two states 1 ms apart in
    vehicle time would make a w-rate of tens of w/s and fling the extrapolated w across the circle."""
    from dscvf_gcs.link.bus import AircraftState
    from dscvf_gcs.station.shard import RemoteFleet, RemoteRow

    setup = _setup()
    remote = RemoteFleet(setup, ShardSpec(1, 2), SimpleNamespace(subscribe=lambda sysids: None))

    def st(t, w):
        return AircraftState(sysid=3, shard=2, seq=int(t * 1000), vehicle_time_s=t, stale_age_s=0.0, east_m=0.0,
                             north_m=0.0, course_rad=0.0, ground_speed_mps=20.0, airspeed_mps=20.0,
                             turn_rate_rps=0.0, engaged=True, w=w, w_star=0.0)

    row = RemoteRow()
    remote._new_state(row, st(10.1, 1.008), st(10.0, 1.0), 0.0)
    assert row.wdot == pytest.approx(0.08)                        # 20 m/s on the 250 m circle
    remote._new_state(row, st(10.101, 1.016), st(10.1, 1.008), 0.0)
    assert row.wdot == pytest.approx(0.08)                        # 1 ms apart: the last good rate is kept
    remote._new_state(row, st(10.2, 2.0), st(10.1, 1.0), 0.0)
    assert row.wdot == pytest.approx(remote.wdot_max)             # a jump: no faster than any aircraft can follow


def test_the_first_engagement_waits_for_the_other_shards_aircraft_and_later_joins_do_not(monkeypatch):
    """fleet_barrier (station/shard.py): shard 1 of 2 holds its eligible aircraft, publishing them ready, until
    aircraft 3 and 4 are published ready or engaged; then it lets them go (`fleet_ready`), and never holds again.
    Aircraft that cannot be engaged yet are not ready and not held by it (their own reason stands)."""
    import dscvf_gcs.supervisor as sup_mod
    from dscvf_gcs.link.bus import AircraftState
    from dscvf_gcs.station.shard import RemoteFleet
    from dscvf_gcs.supervisor import State

    setup = _setup()
    latest = {}
    bus = SimpleNamespace(subscribe=lambda sysids: None,
                          latest=lambda sysid: SimpleNamespace(state=latest[sysid]) if sysid in latest else None)
    events = []
    remote = RemoteFleet(setup, ShardSpec(1, 2), bus, on_event=lambda k, **f: events.append((k, f)))
    states = {s: State.WAITING for s in setup.sysids}
    station = SimpleNamespace(supervisor=SimpleNamespace(
        state=lambda s: states[s], limits=SupervisionLimits(),
        aircraft={s: SimpleNamespace(min_airspeed_mps=15.0) for s in setup.sysids}))
    tracks = ["eligible", "eligible", None, None]
    monkeypatch.setattr(sup_mod, "eligibility", lambda track, *a: "" if track == "eligible" else "not heard")

    def remote_state(sysid, **kw):
        return AircraftState(sysid=sysid, shard=2, seq=1, vehicle_time_s=1.0, stale_age_s=0.0, east_m=0.0,
                             north_m=0.0, course_rad=0.0, ground_speed_mps=20.0, airspeed_mps=20.0,
                             turn_rate_rps=0.0, **kw)

    holds = remote.fleet_barrier(station, tracks, ["", "the gate's reason", "", ""], 0.0)
    assert remote.ready_own == {0} and "fleet engages together" in holds[0] and holds[1] == "the gate's reason"
    latest[3] = remote_state(3, engaged=False, ready=True)
    holds = remote.fleet_barrier(station, tracks, [""] * 4, 0.0)          # 4 not heard yet: still held
    assert remote.ready_own == {0, 1} and all("fleet engages together" in h for h in holds[:2])
    latest[4] = remote_state(4, engaged=True, w=1.0, w_star=0.0)
    assert remote.fleet_barrier(station, tracks, [""] * 4, 0.0) == [""] * 4     # 3 ready, 4 engaged: go
    assert [k for k, _ in events] == ["fleet_ready"]
    latest.clear()                                           # later: nobody else ready, but the wave is done
    states[1] = State.ENGAGED
    assert remote.fleet_barrier(station, tracks, [""] * 4, 0.0) == [""] * 4 and remote.ready_own == set()


def test_the_fleet_barrier_gives_up_after_its_limit(monkeypatch):
    """A shard whose peers never become ready engages anyway after FLEET_BARRIER_WALL_S (`fleet_barrier_timeout`
    names the missing sysids): a dead or broken shard cannot keep the others on the ground's side forever."""
    import dscvf_gcs.station.shard as shard_mod
    import dscvf_gcs.supervisor as sup_mod
    from dscvf_gcs.station.shard import RemoteFleet
    from dscvf_gcs.supervisor import State

    setup = _setup()
    bus = SimpleNamespace(subscribe=lambda sysids: None, latest=lambda sysid: None)
    events = []
    remote = RemoteFleet(setup, ShardSpec(2, 2), bus, on_event=lambda k, **f: events.append((k, f)))
    station = SimpleNamespace(supervisor=SimpleNamespace(
        state=lambda s: State.WAITING, limits=SupervisionLimits(),
        aircraft={s: SimpleNamespace(min_airspeed_mps=15.0) for s in setup.sysids}))
    monkeypatch.setattr(sup_mod, "eligibility", lambda *a: "")
    clock = [100.0]
    monkeypatch.setattr(shard_mod.time, "monotonic", lambda: clock[0])
    assert all("fleet engages together" in h for h in remote.fleet_barrier(station, [None] * 4, [""] * 4, 0.0)[2:])
    clock[0] += shard_mod.FLEET_BARRIER_WALL_S + 0.1
    assert remote.fleet_barrier(station, [None] * 4, [""] * 4, 0.0) == [""] * 4
    assert events == [("fleet_barrier_timeout", {"missing": [1, 2], "waited_wall_s": pytest.approx(
        shard_mod.FLEET_BARRIER_WALL_S + 0.1)})]
