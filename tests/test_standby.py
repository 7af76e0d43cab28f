"""Hot standby (station/standby.py): the take-over decision, refusing to start without a bus, and on the real JSBSim
rig with real Zenoh on loopback the standby sending nothing while the primary lives, then taking over from a
SIGKILLed primary with no aircraft leaving GUIDED and the w carried on."""
from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest

from dscvf_gcs.link.bus import AircraftState
from dscvf_gcs.station import standby
from gcs_process import MISSION, ROOT, SYSIDS, finish, read_events, start_gcs, wait_events

STANDBY_SPEEDUP = 2.0     # 1 s of wall without a GCS heartbeat is 2 vehicle s: under the rig's FS_LONG_TIMEOUT 5 s
MAV_CMD_DO_SET_MODE = 176
TAKEOVER_TARGET_S = 1.0   # the target, printed beside the measurement (never asserted: a wall-clock time)


def state(seq: int, t_s: float, w: float, engaged: bool = True) -> AircraftState:
    return AircraftState(sysid=1, shard=0, seq=seq, vehicle_time_s=t_s, stale_age_s=0.0, east_m=0.0, north_m=0.0,
                         course_rad=0.0, ground_speed_mps=20.0, airspeed_mps=20.0, turn_rate_rps=0.0,
                         engaged=engaged, w=w if engaged else math.nan)


# ---------------------------------------------------------------- the decision
def test_a_primary_that_handed_everything_back_has_ended_whatever_its_links_still_carry():
    """Its token gone TOKEN_ABSENT_WALL_S and every aircraft last published released: a normal end, even though its
    last heartbeats may still come over the links after the token (the rule that holds a take-over for a living
    primary must not hold the standby for ever when there is nothing to take)."""
    f = standby.Follower(SimpleNamespace(alive_shards=set()), [1, 2])
    assert not f.ended_normally(100.0)                                 # nothing heard yet
    f.followed[1].add(state(1, 5.0, 0.0, engaged=False), 99.0)
    f.token_lost_wall_s = 100.0
    assert not f.ended_normally(100.0 + standby.TOKEN_ABSENT_WALL_S / 2)
    assert f.ended_normally(100.0 + standby.TOKEN_ABSENT_WALL_S)
    f.followed[2].add(state(2, 5.0, 1.0, engaged=True), 99.0)        # one still engaged: not a normal end
    assert not f.ended_normally(100.0 + standby.TOKEN_ABSENT_WALL_S)


def test_no_takeover_while_the_token_is_there_or_just_gone():
    assert standby.takeover_verdict(True, None, 0.0, -math.inf, 10.0)
    assert "token" in standby.takeover_verdict(False, 10.0, 9.0, -math.inf, 10.0 + standby.TOKEN_ABSENT_WALL_S / 2)
    assert standby.takeover_verdict(False, 10.0, 9.0, -math.inf, 10.0 + standby.TOKEN_ABSENT_WALL_S) == ""


def test_states_or_a_heartbeat_after_the_token_went_mean_the_primary_lives():
    later = 10.0 + 2 * standby.TOKEN_ABSENT_WALL_S
    assert "states" in standby.takeover_verdict(False, 10.0, later - standby.TOKEN_ABSENT_WALL_S / 2, -math.inf, later)
    assert standby.takeover_verdict(False, 10.0, 10.01, -math.inf, later) == ""    # the last one, on its way
    heartbeat = 10.0 + 2 * standby.HEARTBEAT_GRACE_S
    assert "heartbeat" in standby.takeover_verdict(False, 10.0, 9.9, heartbeat, later)
    assert standby.takeover_verdict(False, 10.0, 9.9, 10.0 + standby.HEARTBEAT_GRACE_S / 2, later) == ""


def test_w_is_carried_on_at_the_published_rate_and_held_when_unknown():
    f = standby.Followed()
    f.add(state(1, 100.0, 2.0), 1.0)
    assert f.w_at(101.0) == 2.0                              # one state: no rate, w held
    f.add(state(2, 100.1, 2.01), 1.1)
    f.add(state(2, 100.1, 2.01), 1.2)                        # the same message twice is one state
    assert f.before.seq == 1
    assert f.w_rate() == pytest.approx(0.1)
    assert f.w_at(100.6) == pytest.approx(2.06)
    assert f.w_at(100.0) == pytest.approx(2.01)              # never carried backwards
    f.add(state(3, 100.2, math.nan, engaged=False), 1.3)
    assert f.w_rate() == 0.0


def test_a_udpout_link_cannot_be_followed_silently():
    assert "udpout" in standby.refuse_links(["udpout:127.0.0.1:14550"])
    assert "--connect" in standby.refuse_links([])
    assert standby.refuse_links(["tcp:127.0.0.1:5760", "udpin:0.0.0.0:14551"]) == ""


def _cli(*args, timeout_s=60.0):
    env = dict(os.environ, MPLBACKEND="Agg", JSBSIM_DEBUG="0")
    return subprocess.run([sys.executable, "-m", "dscvf_gcs.cli", "--mission", str(MISSION), *args], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=timeout_s)


def test_the_standby_refuses_to_start_without_a_bus(tmp_path):
    proc = _cli("--standby", "--connect", "tcp:127.0.0.1:9", "--out", str(tmp_path / "a"))
    assert proc.returncode == 2 and "--zenoh" in proc.stderr and "Traceback" not in proc.stderr
    proc = _cli("--standby", "--connect", "udpout:127.0.0.1:9", "--zenoh", "tcp/127.0.0.1:9", "--out",
                str(tmp_path / "b"))
    assert proc.returncode == 2 and "udpout" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_the_standby_refuses_to_run_with_no_primary_on_the_bus(tmp_path):
    """A bus with nobody on it: the standby never takes over a primary it has not seen."""
    pytest.importorskip("zenoh")
    proc = _cli("--standby", "--connect", f"tcp:127.0.0.1:{_free_port()}", "--zenoh", f"tcp/127.0.0.1:{_free_port()}",
                "--standby-wait", "2", "-q", "--out", str(tmp_path / "c"))
    assert proc.returncode == 2 and "no primary on the bus" in proc.stderr and "Traceback" not in proc.stderr
    kinds = [e["event"] for e in read_events(tmp_path / "c")]
    assert "standby_takeover" not in kinds


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------- on the rig
def _connect(addresses):
    return [arg for a in addresses for arg in ("--connect", f"tcp:{a}")]


def _kill(proc):
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


@pytest.mark.sitl
@pytest.mark.slow
def test_the_standby_takes_over_from_a_sigkilled_primary(tmp_path):
    """Primary and standby on the same rig (the standby through recording TCP taps): nothing from the standby while
    the primary lives; the primary SIGKILLed; the standby commands every aircraft without a mode change, on the w the
    primary published, and no aircraft leaves GUIDED until the standby's own hand-back (LOITER)."""
    pytest.importorskip("zenoh")
    from relays import TcpTap
    from rig import FleetWatch, tcp_rig

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    with tcp_rig(MISSION, speedup=STANDBY_SPEEDUP) as addresses:
        watch = FleetWatch(addresses, SYSIDS).start()
        taps = [TcpTap(a).start() for a in addresses]
        primary = standby_proc = None
        try:
            primary = start_gcs(tmp_path / "primary", *_connect(addresses), "--zenoh-listen", endpoint,
                                "--duration", "900", speedup=STANDBY_SPEEDUP)
            wait_events(tmp_path / "primary", primary,
                        lambda ev: {e["sysid"] for e in ev if e["event"] == "engage"} == set(SYSIDS), 180.0)
            standby_proc = start_gcs(tmp_path / "standby", "--standby", *_connect(t.address for t in taps),
                                     "--zenoh", endpoint, "--duration", "20", speedup=STANDBY_SPEEDUP)
            wait_events(tmp_path / "standby", standby_proc,
                        lambda ev: any(e["event"] == "standby_following" for e in ev), 60.0)
            time.sleep(5.0)                                      # following, muted
            kill_wall_s = time.time()
            _kill(primary)
            quiet = [t.sent_between(0.0, kill_wall_s) for t in taps]
            events = wait_events(tmp_path / "standby", standby_proc,
                                 lambda ev: any(e["event"] == "standby_commanding" for e in ev), 30.0)
            time.sleep(3.0)
            code, _, err = finish(_interrupt(standby_proc), 90.0)
        finally:
            for proc in (primary, standby_proc):
                if proc is not None:
                    _kill(proc)
            watch.close()
            for t in taps:
                t.close()
    assert code == 0, err[-2000:]
    assert quiet == [[] for _ in taps]                         # not one packet while the primary lived
    sent = sorted(m for t in taps for m in t.sent_between(kill_wall_s, math.inf))
    commands = [w for w, kind in sent if kind.startswith("COMMAND_")]
    takeover_s = commands[0] - kill_wall_s
    print(f"\nstandby take-over: first command {takeover_s:.3f} s after the SIGKILL "
          f"(target {TAKEOVER_TARGET_S:g} s)")
    events = read_events(tmp_path / "standby")
    signal_wall_s = next(_wall(e) for e in events if e["event"] == "signal")       # our Ctrl-C: the hand-back
    mode_changes = {f"COMMAND_LONG:{MAV_CMD_DO_SET_MODE}", f"COMMAND_INT:{MAV_CMD_DO_SET_MODE}", "SET_MODE"}
    assert [k for w, k in sent if k in mode_changes and w < signal_wall_s - EVENT_STAMP_S] == []   # LOITER only
    assert len([k for w, k in sent if k in mode_changes]) >= len(SYSIDS)
    took = next(e for e in events if e["event"] == "standby_takeover")
    assert took["engaged"] == SYSIDS and took["left_alone"] == {} and took["muted_packets"] > 0
    engaged = {e["sysid"]: e for e in events if e["event"] == "standby_engaged"}
    assert sorted(engaged) == SYSIDS
    for e in engaged.values():       # the primary's w carried on at its ẇ (flying along), not a new nearest point
        gap_s = e["vehicle_time_s"] - e["published_vehicle_time_s"]
        assert e["w_rate"] != 0.0
        assert e["w"] == pytest.approx(e["w_published"] + e["w_rate"] * min(max(gap_s, 0.0), standby.W_RATE_MAX_GAP_S))
    assert not [e for e in events if e["event"] in ("w_initialised", "engage_requested")]
    for sysid in SYSIDS:             # GUIDED from the primary's engagement to the standby's LOITER, nothing between
        modes = [m for k, (_, m, _) in enumerate(watch.modes[sysid]) if k == 0 or watch.modes[sysid][k - 1][1] != m]
        assert modes[modes.index("GUIDED"):] == ["GUIDED", "LOITER"], (sysid, watch.modes[sysid])


@pytest.mark.sitl
@pytest.mark.slow
def test_a_shards_standby_takes_its_aircraft_over_and_the_other_shard_sees_them_back(tmp_path):
    """The loiter mission in two shards (1 and 2 on shard 1, 3 and 4 on shard 2), a standby of shard 2 (`--standby
    --shard 2/2`, links to 3 and 4 through recording taps). Shard 2 SIGKILLed: the standby sends nothing before,
    then commands 3 and 4 (never 1 or 2) without a mode change on the published w and slots, publishing them as
    shard 2 again; shard 1, which saw shard 2 vanish and modelled 3 and 4 silent, sees them resume and flies on;
    3 and 4 stay GUIDED until the standby's own hand-back."""
    pytest.importorskip("zenoh")
    from relays import TcpTap
    from rig import FleetWatch, tcp_rig

    e1, e2 = (f"tcp/127.0.0.1:{_free_port()}" for _ in range(2))
    with tcp_rig(MISSION, speedup=STANDBY_SPEEDUP) as addresses:
        watch = FleetWatch(addresses, SYSIDS).start()
        taps = [TcpTap(a).start() for a in addresses[2:]]
        procs = {}
        try:
            procs["shard-1"] = start_gcs(tmp_path / "shard-1", "--shard", "1/2", *_connect(addresses[:2]),
                                         "--zenoh-listen", e1, "--duration", "900", speedup=STANDBY_SPEEDUP)
            procs["shard-2"] = start_gcs(tmp_path / "shard-2", "--shard", "2/2", *_connect(addresses[2:]),
                                         "--zenoh-listen", e2, "--zenoh", e1, "--duration", "900",
                                         speedup=STANDBY_SPEEDUP)
            for k, own in (("shard-1", {1, 2}), ("shard-2", {3, 4})):
                wait_events(tmp_path / k, procs[k],
                            lambda ev, own=own: {e["sysid"] for e in ev if e["event"] == "engage"} == own, 180.0)
            procs["standby"] = start_gcs(tmp_path / "standby", "--standby", "--shard", "2/2",
                                         *_connect(t.address for t in taps), "--zenoh", e1, "--duration", "20",
                                         speedup=STANDBY_SPEEDUP)
            wait_events(tmp_path / "standby", procs["standby"],
                        lambda ev: any(e["event"] == "standby_following" for e in ev), 60.0)
            time.sleep(5.0)                                      # following, muted
            kill_wall_s = time.time()
            _kill(procs["shard-2"])
            quiet = [t.sent_between(0.0, kill_wall_s) for t in taps]
            wait_events(tmp_path / "standby", procs["standby"],
                        lambda ev: any(e["event"] == "standby_commanding" for e in ev), 30.0)
            resumed = wait_events(tmp_path / "shard-1", procs["shard-1"],
                                  lambda ev: {e["sysid"] for e in ev if e["event"] == "remote_resumed"} == {3, 4}, 30.0)
            time.sleep(3.0)
            code, _, err = finish(_interrupt(procs["standby"]), 90.0)
            first_code, _, first_err = finish(_interrupt(procs["shard-1"]), 90.0)
        finally:
            for proc in procs.values():
                _kill(proc)
            watch.close()
            for t in taps:
                t.close()
    assert code == 0, err[-2000:]
    assert first_code == 0, first_err[-2000:]
    assert quiet == [[] for _ in taps]                         # not one packet while shard 2 lived
    sent = sorted(m for t in taps for m in t.sent_between(kill_wall_s, math.inf))
    commands = [w for w, kind in sent if kind.startswith("COMMAND_")]
    print(f"\nshard standby take-over: first command {commands[0] - kill_wall_s:.3f} s after the SIGKILL "
          f"(target {TAKEOVER_TARGET_S:g} s)")
    events = read_events(tmp_path / "standby")
    following = next(e for e in events if e["event"] == "standby_following")
    assert following["sysids"] == [3, 4] and following["shard"] == "2/2"
    took = next(e for e in events if e["event"] == "standby_takeover")
    assert took["engaged"] == [3, 4] and took["left_alone"] == {}
    assert not [e for e in events if e["event"] in ("w_initialised", "engage_requested")]
    assert {e["sysid"] for e in events if e["event"] == "remote_heard"} >= {1, 2}     # shard 1's, as remote rows
    signal_wall_s = next(_wall(e) for e in events if e["event"] == "signal")
    mode_changes = {f"COMMAND_LONG:{MAV_CMD_DO_SET_MODE}", f"COMMAND_INT:{MAV_CMD_DO_SET_MODE}", "SET_MODE"}
    assert [k for w, k in sent if k in mode_changes and w < signal_wall_s - EVENT_STAMP_S] == []   # LOITER only
    first = read_events(tmp_path / "shard-1")
    assert {e["sysid"] for e in first if e["event"] == "remote_silent"} == {3, 4}     # shard 2 vanished ...
    assert {e["sysid"] for e in resumed if e["event"] == "remote_resumed"} == {3, 4}  # ... and came back
    for sysid in (3, 4):             # GUIDED under shard 2 and then the standby, LOITER at the standby's end (what
        # comes after, with no ground station left on its link, is its own GCS failsafe)
        modes = [m for k, (_, m, _) in enumerate(watch.modes[sysid]) if k == 0 or watch.modes[sysid][k - 1][1] != m]
        assert modes[modes.index("GUIDED"):][:2] == ["GUIDED", "LOITER"], (sysid, watch.modes[sysid])
    summary = json.loads((tmp_path / "standby" / "summary.json").read_text())
    assert [a["commands_sent"] for a in summary["aircraft"] if a["sysid"] in (1, 2)] == [0, 0]


EVENT_STAMP_S = 0.001     # events.jsonl stamps are milliseconds


def _wall(event) -> float:
    from datetime import datetime
    return datetime.fromisoformat(event["wall_time_utc"]).timestamp()


def _interrupt(proc):
    os.kill(proc.pid, signal.SIGINT)
    return proc


def test_a_primary_heard_after_the_takeover_makes_the_standby_stand_down():
    """Behind a partition of the bus the primary may live: its heartbeat on our link after the take-over mutes the
    links again, leaves every aircraft to it and stops the loop (a fake station: the sink's logic alone)."""

    import numpy as np

    from dscvf_gcs.link.connection import Connection
    from dscvf_gcs.supervisor import Aircraft, State

    conns = [Connection("tcp:127.0.0.1:9"), Connection("udpin:127.0.0.1:0")]
    link = SimpleNamespace(connections=conns)
    aircraft = {1: Aircraft(1, 10.0, state=State.ENGAGED), 2: Aircraft(2, 10.0, state=State.TAKEN_OVER)}
    stops = []
    station = SimpleNamespace(supervisor=SimpleNamespace(aircraft=aircraft), request_stop=stops.append)
    firsts, downs = [], []
    sink = standby.Commanding(link, 100.0, firsts.append, downs.append)
    pic = SimpleNamespace(tracks=[SimpleNamespace(other_gcs_wall_s=99.0)], controlled=np.array([True]))
    sink(station, pic, object())
    assert firsts and not downs and not any(c.muted for c in conns)
    pic.tracks[0].other_gcs_wall_s = 100.0 + 2 * standby.HEARTBEAT_GRACE_S
    sink(station, pic, object())
    assert downs and stops == ["stood down"] and all(c.muted for c in conns)
    assert aircraft[1].state is State.TAKEN_OVER and aircraft[2].state is State.TAKEN_OVER
    assert conns[0].send(b"x") is False and conns[0].muted_packets == 1      # muted: nothing leaves


@pytest.mark.sitl
@pytest.mark.slow
def test_a_primary_that_ends_normally_leaves_nothing_to_take_over(tmp_path):
    """The primary's own end (its --duration): it hands its aircraft back (LOITER) and publishes them released before
    its token goes; the standby then takes nothing over and never sends a packet."""
    pytest.importorskip("zenoh")
    from relays import TcpTap
    from rig import tcp_rig

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    with tcp_rig(MISSION, speedup=STANDBY_SPEEDUP) as addresses:
        taps = [TcpTap(a).start() for a in addresses]
        primary = standby_proc = None
        try:
            primary = start_gcs(tmp_path / "primary", *_connect(addresses), "--zenoh-listen", endpoint,
                                "--duration", "20", speedup=STANDBY_SPEEDUP)
            wait_events(tmp_path / "primary", primary, lambda ev: any(e["event"] == "bus_started" for e in ev), 60.0)
            standby_proc = start_gcs(tmp_path / "standby", "--standby", *_connect(t.address for t in taps),
                                     "--zenoh", endpoint, speedup=STANDBY_SPEEDUP)
            primary_code, _, primary_err = finish(primary, 240.0)
            standby_code, _, standby_err = finish(standby_proc, 60.0)
        finally:
            for proc in (primary, standby_proc):
                if proc is not None:
                    _kill(proc)
            for t in taps:
                t.close()
    assert primary_code == 0, primary_err[-2000:]
    assert standby_code == 0, standby_err[-2000:]
    assert "no aircraft to take over" in standby_err
    assert all(t.sent_bytes == 0 for t in taps)
    kinds = [e["event"] for e in read_events(tmp_path / "standby")]
    assert "standby_nothing_to_take" in kinds and "standby_commanding" not in kinds


def test_the_takeover_seeds_a_station_from_the_published_states_and_commands_without_a_mode_change(station):
    """A primary station (the stand-in link) publishes its steps; a second station seeded from those states commands
    the aircraft that are GUIDED on its link on the carried-on w, changes no mode, initialises no w, and leaves the
    one the pilot took back (FBWA) alone."""
    import numpy as np

    from dscvf_gcs.link.bus import decode, encode
    from dscvf_gcs.station.loop import GroundStation
    from dscvf_gcs.supervisor import State
    from fakes import FakeLink, engage_all

    st, link, _ = station
    engage_all(st, link)
    st.w_star[[0, 1]] = st.w_star[[1, 0]].copy()        # the primary's share of the slots (slots.py), not the mission's
    published = []
    # through the wire format: an engaged state must carry its slot
    st.snapshot_sink = lambda s, pic, dec: published.append(
        [decode(encode(x)) for x in standby.states_of_step(s, pic, dec)])
    for _ in range(5):
        link.advance(0.1)
        st.step(time.monotonic())
    follower = standby.Follower(None, st.sysids)
    seq = 0
    for step_states in published[-2:]:
        for s in step_states:
            seq += 1
            s.seq = seq
            follower.followed[s.sysid].add(s, time.time())
    assert all(s.engaged and math.isfinite(s.w) and s.mode == "GUIDED" for s in published[-1])

    mirror = FakeLink(st.setup)
    for sysid, track in mirror.tracks.items():
        track.time_boot_ms = link.tracks[sysid].time_boot_ms + 300        # 0.3 vehicle s after the last state
        track.mode = "FBWA" if sysid == 4 else "GUIDED"
    events = []
    st2 = GroundStation(st.setup, mirror, lambda kind, **f: events.append((kind, f)), duration_s=None,
                        clock_rate_hint=1.0, watchdog_wall_s=0.5)
    try:
        took = standby.seed_station(st2, follower, lambda kind, **f: events.append((kind, f)))
        assert took["engaged"] == [1, 2, 3] and list(took["left_alone"]) == [4] and "FBWA" in took["left_alone"][4]
        last = {s.sysid: s for s in published[-1]}
        for i, sysid in enumerate(st2.sysids[:3]):
            f = follower.followed[sysid]
            assert f.w_rate() != 0.0
            assert st2.memory.w[i] == pytest.approx(last[sysid].w + f.w_rate() * (mirror.tracks[sysid].time_boot_ms
                                                                                  * 1e-3 - last[sysid].vehicle_time_s))
        mirror.advance(0.1)
        st2.step(time.monotonic())
        assert [st2.supervisor.state(s) for s in st2.sysids] == [State.ENGAGED] * 3 + [State.TAKEN_OVER]
        assert all(mirror.commanders[s].courses for s in (1, 2, 3)) and not mirror.commanders[4].courses
        assert all(not c.modes for c in mirror.commanders.values())            # no mode change
        assert not [k for k, _ in events if k in ("w_initialised", "engage_requested")]
        assert np.all(np.isfinite(np.asarray(st2.memory.w)[:3]))
        assert np.array_equal(st2.w_star[:3], st.w_star[:3])      # the slots the primary flew, carried over
    finally:
        st2.watchdog.stop()
        st2._workers.shutdown(wait=True)


@pytest.mark.slow
def test_the_primary_publishes_its_steps_and_a_normal_end_over_real_zenoh(station):
    """The primary's publisher on a loopback bus (real Zenoh, peer to peer): a follower sees its token and every
    aircraft's state, engaged with its w; at the publisher's close the aircraft come as released, then the token
    ends, and the take-over verdict opens on a fleet with nothing engaged."""
    pytest.importorskip("zenoh")
    from dscvf_gcs.link.bus import StateBus
    from fakes import engage_all

    st, link, _ = station
    engage_all(st, link)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    publisher = standby.PrimaryPublisher(st.setup, [endpoint]).open()
    publisher.attach(st)
    follower = standby.Follower(None, st.sysids)
    bus = StateBus(st.setup.name, 0xFFFF, connect=[endpoint], on_shard=follower.on_shard,
                   token_key=standby.standby_token_key(st.setup.name))
    follower.bus = bus
    try:
        bus.open()
        bus.subscribe(st.sysids)
        deadline = time.monotonic() + 10.0
        while not (follower.token_alive and all(f.last is not None for f in follower.followed.values())):
            assert time.monotonic() < deadline, "no token or states over the bus"
            link.advance(0.1)
            st.step(time.monotonic())
            time.sleep(0.05)
            follower.poll()
        assert all(f.last.engaged and math.isfinite(f.last.w) for f in follower.followed.values())
        assert standby.takeover_verdict(follower.token_alive, follower.token_lost_wall_s,
                                        follower.last_state_wall_s(), -math.inf, time.time())
        publisher.close()
        deadline = time.monotonic() + 10.0
        while follower.token_alive or any(f.last.engaged for f in follower.followed.values()):
            assert time.monotonic() < deadline, "the primary's end did not come over the bus"
            time.sleep(0.02)
            follower.poll()
        time.sleep(2 * standby.TOKEN_ABSENT_WALL_S)
        follower.poll()
        assert standby.takeover_verdict(False, follower.token_lost_wall_s, follower.last_state_wall_s(),
                                        -math.inf, time.time()) == ""
    finally:
        bus.close()
        publisher.bus.close()          # a no-op after publisher.close()
