"""The rig under hostile input (SITL_JSBSIM.md "Hostile input"): absurd parameters, a TCP connection flood, a UDP
packet flood and one aircraft's failure, each against the real rig (JSBSim aircraft, real loopback sockets) with
pymavlink on the attacking side. Waits are on the vehicles' clock (time_boot_ms); wall-clock limits only guard
against hangs, and rates are judged against the configured stream rate."""
from __future__ import annotations

import contextlib
import math
import os
import random
import signal
import socket
import threading
import time

import pytest
import yaml

os.environ.setdefault("MAVLINK20", "1")
from rig import ROOT, count_rig, worker_pids  # noqa: E402
from sim.rig import fleet as rig_fleet  # noqa: E402
from sim.rig.autopilot import INTEGER_PARAMS, PARAM_RANGES, Autopilot, EquirectangularFrame, param_refusal  # noqa: E402
from sim.rig.mavlink_endpoint import DEFAULT_RATES_HZ, GLOBAL_POSITION_INT  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

PROFILE = yaml.safe_load((ROOT / "aircraft" / "aerosonde.yaml").read_text())
SPEEDUP = 5.0
GPI_RATE_HZ = DEFAULT_RATES_HZ[GLOBAL_POSITION_INT]   # per vehicle second
SAFETY_ARMED = 128
FLOOD_PACKETS_PER_S = 5000


class Link:
    """A pymavlink client (sysid 255) on one connection; reads are timed on the aircraft's own clock."""

    def __init__(self, url: str):
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.clock_ms: dict[int, int] = {}

    def recv(self, wall_timeout_s: float = 0.05):
        msg = self.conn.recv_match(blocking=True, timeout=wall_timeout_s)
        if msg is None or msg.get_type() == "BAD_DATA":
            return None
        t_ms = getattr(msg, "time_boot_ms", None)
        if t_ms is not None:
            sysid = msg.get_srcSystem()
            self.clock_ms[sysid] = max(self.clock_ms.get(sysid, 0), t_ms)
        return msg

    def drain(self) -> None:
        """Read what has queued up, so that the next wait starts at the aircraft's present time."""
        while self.conn.recv_match(blocking=False) is not None:
            pass
        self.clock_ms.clear()

    def watch(self, sysid: int, sim_s: float, wall_s: float = 60.0, each=None) -> list:
        """Every message from sysid during sim_s of its vehicle time (or until wall_s); `each` runs between reads."""
        out, wall_end = [], time.monotonic() + wall_s
        while sysid not in self.clock_ms and time.monotonic() < wall_end:
            msg = self.recv()
            if msg is not None and msg.get_srcSystem() == sysid:
                out.append(msg)
        start_ms = self.clock_ms.get(sysid, 0)
        while time.monotonic() < wall_end and self.clock_ms.get(sysid, 0) - start_ms < sim_s * 1000:
            if each is not None:
                each()
            msg = self.recv(0.002 if each is not None else 0.05)
            if msg is not None and msg.get_srcSystem() == sysid:
                out.append(msg)
        return out

    def first(self, sysid: int, kind: str, pred=lambda m: True, sim_s: float = 3.0):
        return next((m for m in self.watch(sysid, sim_s) if m.get_type() == kind and pred(m)), None)

    def param(self, sysid: int, name: str):
        self.drain()
        self.conn.mav.param_request_read_send(sysid, 1, name.encode(), -1)
        return self.first(sysid, "PARAM_VALUE", lambda m: m.param_id == name)

    def set_param(self, sysid: int, name: str, value: float) -> tuple:
        """(PARAM_VALUE answer, STATUSTEXTs) of one PARAM_SET, within 3 s of vehicle time."""
        self.drain()
        self.conn.mav.param_set_send(sysid, 1, name.encode(), value, 9)
        msgs = self.watch(sysid, 3.0)
        answer = next((m for m in msgs if m.get_type() == "PARAM_VALUE" and m.param_id == name), None)
        return answer, [m.text for m in msgs if m.get_type() == "STATUSTEXT"]


def _autopilot() -> Autopilot:
    return Autopilot(PROFILE, 1, EquirectangularFrame(0.0, 0.0, 0.0))


def test_every_parameter_has_a_range_that_holds_its_default():
    params = _autopilot().params
    assert set(params) == set(PARAM_RANGES)
    for name, value in params.items():
        assert param_refusal(name, value) is None, (name, value)


@pytest.mark.parametrize("name", sorted(PARAM_RANGES))
def test_a_set_outside_the_range_or_not_finite_is_refused_and_changes_nothing(name):
    ap = _autopilot()
    old = ap.params[name]
    lo, hi = PARAM_RANGES[name]
    span = hi - lo
    for value in (math.nan, math.inf, -math.inf, 1e30, -1e30, hi + 0.01 * span + 1.0, lo - 0.01 * span - 1.0):
        refusal = ap.set_param(name, value)
        assert refusal is not None and name in refusal and f"{lo:g}..{hi:g}" in refusal, (name, value, refusal)
        assert ap.params[name] == old
    assert ap.set_param(name, hi) is None and ap.params[name] == hi       # the bounds themselves are taken
    assert ap.set_param(name, lo) is None and ap.params[name] == lo


def test_integer_parameters_are_rounded_before_the_range_check():
    ap = _autopilot()
    assert ap.set_param("FS_GCS_ENABL", 3.4) is None and ap.params["FS_GCS_ENABL"] == 3.0
    assert ap.set_param("FS_GCS_ENABL", 3.6) is not None and ap.params["FS_GCS_ENABL"] == 3.0   # rounds to 4
    assert all(name in PARAM_RANGES for name in INTEGER_PARAMS)


def assert_flying(msgs: list, sim_s: float, sysid: int) -> None:
    """Telemetry at the configured rate over sim_s of vehicle time, armed, airborne (a crash freezes the aircraft
    on the ground, disarmed), at a flying speed."""
    gpis = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
    beats = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert len(gpis) >= GPI_RATE_HZ * sim_s - 2, f"sysid {sysid}: {len(gpis)} positions in {sim_s} s"
    assert beats and all(m.base_mode & SAFETY_ARMED for m in beats), f"sysid {sysid} not armed"
    assert min(m.relative_alt for m in gpis) / 1000.0 > 50.0, f"sysid {sysid} came down"
    # in calm air the ground speed is the true airspeed, never below AIRSPEED_MIN (the autopilot's floor) - 2 m/s
    speeds = [math.hypot(m.vx, m.vy) / 100.0 for m in gpis]
    assert min(speeds) > PROFILE["min_airspeed_mps"] - 2.0, f"sysid {sysid} at {min(speeds):.1f} m/s"


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_absurd_parameters_are_refused_and_every_aircraft_flies_on():
    with count_rig(2, speedup=SPEEDUP) as (rig, ready):
        one, two = Link(f"tcp:{ready['tcp'][0]}"), Link(f"tcp:{ready['tcp'][1]}")
        for value in (1e30, math.nan, math.inf, -1e30, 101.0):
            answer, texts = one.set_param(1, "THR_MIN", value)
            assert answer is not None and answer.param_value == 0.0, f"THR_MIN {value}: {answer}"
            assert any("THR_MIN" in t and "-100..100" in t for t in texts), texts
        answer, texts = two.set_param(2, "ROLL_LIMIT_DEG", 1e6)
        assert answer.param_value == PROFILE["roll_limit_deg"] and any("0..90" in t for t in texts), texts
        answer, texts = one.set_param(1, "THR_MIN", 10.0)            # in range: taken, no warning
        assert answer.param_value == 10.0 and not texts
        assert one.set_param(1, "THR_MIN", 0.0)[0].param_value == 0.0
        one.drain()
        one.conn.mav.param_set_send(2, 1, b"THR_MIN", 50.0, 9)         # for another system on this link: ignored
        assert not [m for m in one.watch(1, 3.0) if m.get_type() == "PARAM_VALUE"]
        assert two.param(2, "THR_MIN").param_value == 0.0
        assert one.set_param(1, "NO_SUCH_PARAM", 1.0) == (None, [])    # unknown: no answer, as the firmware
        for link, sysid in ((one, 1), (two, 2)):
            link.drain()
            assert_flying(link.watch(sysid, 10.0), 10.0, sysid)
        assert rig.poll() is None


def _served_and_closed(socks: list) -> tuple[int, int]:
    """Of a flood's sockets: how many the rig serves (telemetry arrives) and how many it closed."""
    served = closed = 0
    for sock in socks:
        try:
            data = sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            continue                                   # still waiting in the listen queue
        except OSError:
            closed += 1
            continue
        if data:
            served += 1
        else:
            closed += 1
    return served, closed


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_connection_flood_is_bounded_and_the_served_client_keeps_its_telemetry():
    with count_rig(2, speedup=SPEEDUP) as (rig, ready):
        host, port = ready["tcp"][0].split(":")
        client = Link(f"tcp:{ready['tcp'][0]}")
        assert_flying(client.watch(1, 2.0), 2.0, 1)
        worker = worker_pids(rig)[0]
        fds_before = len(os.listdir(f"/proc/{worker}/fd"))
        flood = []
        for _ in range(300):
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.setblocking(False)
            sock.connect_ex((host, int(port)))
            flood.append(sock)
        try:
            msgs = client.watch(1, 15.0)
            fds_during = len(os.listdir(f"/proc/{worker}/fd"))
            served, closed = _served_and_closed(flood)
        finally:
            for sock in flood:
                sock.close()
        assert served <= rig_fleet.TCP_MAX_CLIENTS - 1, f"{served} flood connections served"
        assert closed >= 1                              # the extra ones were closed, not left hanging
        assert fds_during <= fds_before + rig_fleet.TCP_MAX_CLIENTS - 1, (fds_before, fds_during)
        assert_flying(msgs, 15.0, 1)                    # the existing client: telemetry at the configured rate
        # the flood gone, its slots are free again: a new client is served once the rig has drained the flood's
        # connections still queued in the kernel (each taken and closed in turn)
        for _ in range(10):
            late = Link(f"tcp:{ready['tcp'][0]}")
            msgs = late.watch(1, 3.0, wall_s=5.0)
            if msgs:
                break
            late.conn.close()
        assert_flying(msgs, 3.0, 1)
        assert Link(f"tcp:{ready['tcp'][1]}").param(2, "THR_MIN") is not None
        assert rig.poll() is None


def _flood_packets() -> list[bytes]:
    """Valid MAVLink aimed at aircraft 1 (each asks for an answer; a PARAM_REQUEST_LIST for 25) from sysid 200."""
    mav = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
    return [m.pack(mav) for m in (
        mavlink.MAVLink_param_request_list_message(1, 1),
        mavlink.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0),     # REQUEST_MESSAGE
        mavlink.MAVLink_param_set_message(1, 1, b"THR_MIN", 1e30, 9),
        mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))]


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_udp_flood_does_not_stall_the_other_aircraft():
    gcs = Link("udpin:127.0.0.1:0")
    gcs_port = gcs.conn.port.getsockname()[1]
    with count_rig(2, "--single-port", str(gcs_port), "--gcs-host", "127.0.0.1", speedup=SPEEDUP) as (rig, _):
        gcs.watch(2, 1.0)
        rig_addr = next(iter(gcs.conn.clients))         # where the rig's datagrams come from: its GCS port
        valid, attacker = _flood_packets(), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sent = [0]
        t0 = time.monotonic()

        def flood() -> None:
            due = int((time.monotonic() - t0) * FLOOD_PACKETS_PER_S)
            while sent[0] < due:
                n = sent[0]
                data = valid[n % len(valid)] if n % 2 else os.urandom(random.randint(8, 280))
                with contextlib.suppress(OSError):
                    attacker.sendto(data, rig_addr)
                sent[0] += 1

        def rate(sim_s: float, each=None) -> float:
            """Aircraft 2's positions received per wall second, over sim_s of its vehicle time."""
            start = time.monotonic()
            gpis = [m for m in gcs.watch(2, sim_s, each=each) if m.get_type() == "GLOBAL_POSITION_INT"]
            return len(gpis) / (time.monotonic() - start)

        configured = GPI_RATE_HZ * SPEEDUP
        baseline = rate(5.0)
        t0 = time.monotonic()
        flooded = rate(10.0, each=flood)
        flood_per_s = sent[0] / (time.monotonic() - t0)
        assert flood_per_s > 0.5 * FLOOD_PACKETS_PER_S, f"the test sent only {flood_per_s:.0f} packets/s"
        # near the configured rate: within 30 % of what the same rig streamed just before (a starved host
        # lowers both), and never below half the configured rate
        assert flooded >= 0.7 * baseline and flooded >= 0.5 * configured, (configured, baseline, flooded)
        assert_flying(gcs.watch(1, 5.0), 5.0, 1)        # the flood's target flies on, THR_MIN untouched
        assert rig.poll() is None


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_tcp_client_flooding_requests_does_not_stall_the_other_aircraft():
    with count_rig(2, speedup=SPEEDUP) as (rig, ready):
        host, port = ready["tcp"][0].split(":")
        other = Link(f"tcp:{ready['tcp'][1]}")
        attacker = socket.create_connection((host, int(port)))
        attacker.setblocking(False)
        burst = b"".join(_flood_packets()) * 64
        sent = [0]

        def flood() -> None:                            # as much as the connection takes; never reads
            with contextlib.suppress(BlockingIOError):
                sent[0] += attacker.send(burst)

        def rate(sim_s: float, each=None) -> float:
            start = time.monotonic()
            gpis = [m for m in other.watch(2, sim_s, each=each) if m.get_type() == "GLOBAL_POSITION_INT"]
            return len(gpis) / (time.monotonic() - start)

        baseline = rate(5.0)
        flooded = rate(10.0, each=flood)
        attacker.close()
        # the attacker pushed more than its input budget for those 10 s (TCP_BYTES_PER_STEP a vehicle step)
        assert sent[0] > 10 * 60 * rig_fleet.TCP_BYTES_PER_STEP, f"the test sent only {sent[0]} bytes"
        assert flooded >= 0.7 * baseline and flooded >= 0.5 * GPI_RATE_HZ * SPEEDUP, (baseline, flooded)
        one = Link(f"tcp:{ready['tcp'][0]}")
        assert_flying(one.watch(1, 5.0), 5.0, 1)        # the flooded aircraft flies on, THR_MIN untouched
        assert one.param(1, "THR_MIN").param_value == 0.0
        assert rig.poll() is None


@contextlib.contextmanager
def _in_process_rig(count: int, workers: int = 1):
    """The rig's own Launcher in this process (its workers forked from it), TCP ports free: for fault injection
    into one vehicle. Yields (launcher, {sysid: port})."""
    profile = rig_fleet.load_profile("aerosonde")
    fleet = rig_fleet.fleet_on_circle(count, "aerosonde", 100.0, profile)
    fleet.profiles["aerosonde"] = profile
    opts = rig_fleet.WorkerOptions(speedup=SPEEDUP, tcp=True, tcp_host="127.0.0.1", base_port=0, gcs_addr=None,
                                   slew_commands_long=False, parent_pid=os.getpid())
    launcher = rig_fleet.Launcher(fleet, opts, workers)
    relay = None
    try:
        ports = launcher.start()
        relay = threading.Thread(target=launcher.relay_until_stopped, daemon=True)
        relay.start()
        yield launcher, ports
    finally:
        launcher.stopping = True
        if relay is not None:
            relay.join(5.0)
        launcher.stop()


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_one_aircraft_failing_leaves_the_others_flying(monkeypatch, capfd):
    from sim.rig.vehicle import SimVehicle
    original_step = SimVehicle.step

    def failing_step(self, dt_s):                       # the injected fault: aircraft 2's model raises at 3 s
        if self.sysid == 2 and self.sim_time_s >= 3.0:
            raise FloatingPointError("injected: the model diverged")
        original_step(self, dt_s)
    monkeypatch.setattr(SimVehicle, "step", failing_step)
    with _in_process_rig(3) as (launcher, ports):
        links = {sysid: Link(f"tcp:127.0.0.1:{port}") for sysid, port in ports.items()}
        texts, wall_end = [], time.monotonic() + 60.0
        while time.monotonic() < wall_end and not any("Simulation failed" in t for t in texts):
            msg = links[2].recv()
            if msg is not None and msg.get_type() == "STATUSTEXT":
                texts.append(msg.text)
        assert any("Simulation failed (model)" in t for t in texts), texts
        for sysid in (1, 3):
            links[sysid].drain()
            assert_flying(links[sysid].watch(sysid, 10.0), 10.0, sysid)
        links[2].drain()
        silent = links[2].watch(2, 1.0, wall_s=2.0)     # gone silent: its port closed, nothing streams
        assert not [m for m in silent if m.get_type() == "GLOBAL_POSITION_INT"]
        assert all(proc.is_alive() for proc in launcher.procs)
    assert "sysid 2 failed (model: FloatingPointError: injected: the model diverged)" in capfd.readouterr().err


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_worker_process_dying_leaves_the_other_workers_aircraft_flying():
    with count_rig(2, "--workers", "2", speedup=SPEEDUP) as (rig, ready):
        links = [Link(f"tcp:{hostport}") for hostport in ready["tcp"]]
        assert_flying(links[1].watch(2, 2.0), 2.0, 2)
        workers = worker_pids(rig)
        assert len(workers) == 2
        os.kill(workers[0], signal.SIGKILL)              # the worker of sysid 1 (fleet order, one each)
        assert_flying(links[1].watch(2, 10.0), 10.0, 2)
        assert rig.poll() is None
    output = rig.stdout.read()
    assert "worker process 0 (sysids 1) stopped unexpectedly" in output and "the others fly on" in output
