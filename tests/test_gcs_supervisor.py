"""Supervision state machine (engage / take-over / stale / release) and the watchdog, on plain track records."""
import time
from dataclasses import dataclass

import pytest

from dscvf_gcs.supervisor import State, SupervisionLimits, Supervisor, Watchdog, eligibility, is_stale


@dataclass
class Track:                      # the VehicleTrack fields the supervisor reads
    mode: str = "LOITER"
    armed: bool = True
    alt_rel_m: float = 100.0
    airspeed_mps: float = 22.0
    time_boot_ms: int | None = 1000
    last_position_wall_s: float = 0.0
    duplicate: bool = False
    duplicate_reason: str = ""
    custom_mode: int = 12


LIMITS = SupervisionLimits(min_alt_rel_m=20.0, stale_after_s=1.5, stale_min_wall_s=0.5, engage_retry_wall_s=2.0,
                           engage_attempts=2)


def make():
    events = []
    sup = Supervisor({1: 15.0, 2: 15.0}, LIMITS, lambda kind, **f: events.append((kind, f)))
    return sup, events


@pytest.mark.parametrize("change, reason", [
    (dict(armed=False), "disarmed"),
    (dict(alt_rel_m=5.0), "not airborne"),
    (dict(airspeed_mps=12.0), "airspeed"),
    (dict(time_boot_ms=None), "no position"),
    (dict(duplicate=True, duplicate_reason="two sources"), "duplicate"),
])
def test_not_eligible_reasons(change, reason):
    t = Track(**change)
    assert reason in eligibility(t, 15.0, LIMITS)
    assert eligibility(Track(), 15.0, LIMITS) == ""
    assert eligibility(None, 15.0, LIMITS) == "not heard"


def test_engage_only_when_eligible_then_confirmed():
    sup, events = make()
    assert not sup.update(1, Track(alt_rel_m=2.0), 10.0, 1.0)
    assert sup.state(1) is State.WAITING
    assert sup.update(1, Track(), 10.0, 1.0)           # eligible: engage now
    assert sup.state(1) is State.ENGAGING
    assert not sup.update(1, Track(), 10.1, 1.0)       # no second request while engaging
    sup.engage_result(1, True, "ok", 10.2)
    assert sup.state(1) is State.ENGAGED and sup.commanded(1)
    assert [e[0] for e in events] == ["engage_requested", "engage"]


def test_failed_engagement_retries_then_gives_up():
    sup, events = make()
    assert sup.update(2, Track(), 0.0, 1.0)
    sup.engage_result(2, False, "DENIED", 0.0)
    assert sup.state(2) is State.WAITING
    assert not sup.update(2, Track(), 1.0, 1.0)        # retry only after engage_retry_wall_s
    assert sup.update(2, Track(), 2.5, 1.0)
    sup.engage_result(2, False, "DENIED", 2.5)
    assert sup.state(2) is State.FAILED
    assert not sup.update(2, Track(), 100.0, 1.0)
    assert [e[0] for e in events].count("engage_failed") == 2


def engaged_sup():
    sup, events = make()
    sup.update(1, Track(), 0.0, 1.0)
    sup.engage_result(1, True, "ok", 0.0)
    return sup, events


def test_pilot_takeover_is_final():
    sup, events = engaged_sup()
    now = 5.0
    sup.update(1, Track(mode="GUIDED", last_position_wall_s=now), now, 1.0)
    assert sup.commanded(1)
    sup.update(1, Track(mode="FBWA", last_position_wall_s=now), now, 1.0)
    assert sup.state(1) is State.TAKEN_OVER and not sup.commanded(1)
    assert events[-1][0] == "takeover" and events[-1][1]["mode"] == "FBWA"
    # back in GUIDED by someone else: still not ours
    sup.update(1, Track(mode="GUIDED", last_position_wall_s=now), now, 1.0)
    assert sup.state(1) is State.TAKEN_OVER
    assert sup.failsafe_events == 1
    assert 1 not in sup.begin_release()


def test_a_snapshot_older_than_the_confirmation_is_not_a_takeover():
    """The GUIDED transaction runs on a worker thread: a control step's snapshot taken just before it confirmed
    still shows the mode we changed (SITL: the LOITER before our GUIDED, read as a take-over 1 ms after the
    engagement). Only a heartbeat at or after the one that confirmed GUIDED can show a pilot's take-over."""
    sup, events = make()
    assert sup.update(1, Track(), 10.0, 1.0)
    sup.engage_result(1, True, "ok", 10.2, heartbeat_wall_s=100.0)
    before = Track(mode="LOITER", last_position_wall_s=99.9)
    before.last_heartbeat_wall_s = 99.9                 # the snapshot predates the confirming heartbeat
    assert not sup.update(1, before, 10.3, 1.0)
    assert sup.state(1) is State.ENGAGED and sup.commanded(1)
    confirming = Track(mode="GUIDED", last_position_wall_s=100.0)
    confirming.last_heartbeat_wall_s = 100.0
    sup.update(1, confirming, 10.4, 1.0)
    assert sup.state(1) is State.ENGAGED
    pilot = Track(mode="FBWA", last_position_wall_s=100.1)
    pilot.last_heartbeat_wall_s = 100.1                 # newer: the pilot's
    sup.update(1, pilot, 10.5, 1.0)
    assert sup.state(1) is State.TAKEN_OVER and events[-1][0] == "takeover"


def test_stale_uses_vehicle_time_and_wall_floor():
    t = Track(last_position_wall_s=100.0)
    # sped-up clock: 0.3 s wall = 3 s vehicle, but below the wall floor (scheduling jitter)
    assert not is_stale(t, 100.3, 10.0, LIMITS)
    assert is_stale(t, 100.6, 10.0, LIMITS)
    # real time: needs the vehicle-time threshold
    assert not is_stale(t, 101.0, 1.0, LIMITS)
    assert is_stale(t, 101.6, 1.0, LIMITS)


def test_stale_then_resumed():
    sup, events = engaged_sup()
    sup.update(1, Track(mode="GUIDED", last_position_wall_s=10.0), 12.0, 1.0)
    assert sup.state(1) is State.STALE and not sup.commanded(1)
    assert events[-1][0] == "telemetry_lost"
    sup.update(1, Track(mode="GUIDED", last_position_wall_s=12.9), 13.0, 1.0)
    assert sup.state(1) is State.ENGAGED
    assert events[-1][0] == "telemetry_resumed"


def test_a_resume_waits_for_a_heartbeat_after_the_loss_and_an_rtl_then_is_a_takeover():
    """A position can arrive before the heartbeat that shows where the aircraft's own failsafe took it: the aircraft
    stays STALE (not commanded) until a heartbeat newer than the loss; one in RTL makes it TAKEN_OVER."""
    sup, events = engaged_sup()
    sup.update(1, Track(mode="GUIDED", last_position_wall_s=10.0), 12.0, 1.0)          # lost at 12.0
    assert sup.state(1) is State.STALE
    track = Track(mode="GUIDED", last_position_wall_s=12.9)
    track.last_heartbeat_wall_s = 9.9                                                    # the old heartbeat
    sup.update(1, track, 13.0, 1.0)
    assert sup.state(1) is State.STALE and not sup.commanded(1)
    track = Track(mode="RTL", custom_mode=11, last_position_wall_s=13.0)
    track.last_heartbeat_wall_s = 13.0                                                   # a new one: RTL
    sup.update(1, track, 13.1, 1.0)
    assert sup.state(1) is State.TAKEN_OVER and not sup.commanded(1)
    assert [e[0] for e in events][-2:] == ["telemetry_lost", "takeover"]


def test_release_marks_each_once():
    sup, events = engaged_sup()
    assert sup.begin_release() == [1]
    assert sup.state(1) is State.RELEASING
    sup.update(1, Track(mode="LOITER", last_position_wall_s=0.0), 0.0, 1.0)   # our own change: not a takeover
    assert sup.state(1) is State.RELEASING
    sup.release_result(1, True, "ok", "LOITER")
    assert sup.state(1) is State.RELEASED and sup.aircraft[1].final_mode == "LOITER"
    assert sup.begin_release() == []
    assert events[-1][0] == "release" and events[-1][1]["confirmed"] is True


def test_watchdog_trips_once_when_not_kicked():
    stalls = []
    dog = Watchdog(0.3, stalls.append, poll_wall_s=0.02).start()
    t_end = time.monotonic() + 0.6
    while time.monotonic() < t_end:      # a live loop kicks it
        dog.kick()
        time.sleep(0.02)
    assert not dog.tripped.is_set()
    assert dog.tripped.wait(2.0)          # then the loop stalls
    time.sleep(0.1)
    assert len(stalls) == 1 and stalls[0] > 0.3
    dog.stop()
