"""FleetLink: the GCS side of one or several MAVLink connections carrying a fleet (AUTOPILOT_MAVLINK.md).

Threads: one receiver per connection (decode -> registry, ACKs -> tracker, every packet -> tlog) and one
housekeeping thread (GCS HEARTBEAT every heartbeat_period_s, ACK retries, lost-vehicle checks).

heartbeat_period_s: 1 s for real aircraft (AUTOPILOT_MAVLINK.md). The autopilot's GCS failsafe counts its own
(vehicle) seconds, so a SITL sped up X times needs a period of at most 1/X wall seconds; the period can be
changed while running (e.g. once the vehicle clock rate has been measured). course_rate_clock: the clock of the
commanders' course rate limits ("vehicle" or "wall", see commander.py). signing_key: MAVLink 2 signing
(dscvf_gcs/protocol.py): every packet sent is signed, every packet received must be; the rejected ones are counted
(`unsigned_rejected`) and reported with their source (`signature_rejected` events, rate-limited).
"""

import os
import threading
import time
from collections import deque
from typing import Callable

from dscvf_gcs.link import mav
from dscvf_gcs.link.acks import RETRY_S, AckTracker
from dscvf_gcs.link.ardupilot import ArduPlaneCommander
from dscvf_gcs.link.commander import RATE_CLOCKS, Commander, CommandRefused
from dscvf_gcs.link.connection import Connection
from dscvf_gcs.link.forward import Forwarder
from dscvf_gcs.link.px4 import PX4Commander
from dscvf_gcs.link.registry import VehicleRegistry, VehicleTrack
from dscvf_gcs.link.tlog import TlogWriter
from dscvf_gcs.protocol import ReplayGuard

mavlink = mav.mavlink

HEARTBEAT_PERIOD_S = 1.0
HOUSEKEEPING_PERIOD_S = 0.05       # also the shortest heartbeat period the housekeeping thread can keep
MIN_HEARTBEAT_PERIOD_S = 0.01
FOREIGN_ACK_EVENT_PERIOD_S = 10.0   # foreign_command events: at most one per vehicle per this many wall seconds
DIALECTS = {"ardupilot": ArduPlaneCommander, "px4": PX4Commander}


class FleetLink:
    def __init__(self, urls: list[str], tlog_path: str | None, allowed_sysids: set[int] | None = None,
                 on_event: Callable[[dict], None] | None = None, log_sent: bool = True,
                 heartbeat_period_s: float = HEARTBEAT_PERIOD_S, course_rate_clock: str = "vehicle",
                 signing_key: bytes | None = None, forward: list[str] | None = None):
        if isinstance(urls, str):
            urls = [urls]
        if not urls:
            raise ValueError("urls is empty: give at least one connection URL such as udpin:127.0.0.1:14550")
        self.signing = signing_key is not None
        self.signing_guard = ReplayGuard(signing_key) if signing_key is not None else None   # all peers, one state
        self.connections = [Connection(url, i, signing_key, self.signing_guard)                 # parses URLs now
                            for i, url in enumerate(urls)]
        self.tlog_path = tlog_path
        self.allowed_sysids = None if allowed_sysids is None else {int(s) for s in allowed_sysids}
        if course_rate_clock not in RATE_CLOCKS:
            raise ValueError(f"course_rate_clock {course_rate_clock!r} is not one of {RATE_CLOCKS}; use 'vehicle' "
                             "(rate limits on time_boot_ms) or 'wall'")
        self.course_rate_clock = course_rate_clock
        self._heartbeat_period_s = HEARTBEAT_PERIOD_S
        self.heartbeat_period_s = heartbeat_period_s
        self._on_event = on_event
        self._log_sent = log_sent
        self.events: deque = deque(maxlen=2000)
        # this process's GCS heartbeat carries a random session token as custom_mode (unused by GCS heartbeats): a
        # GCS heartbeat with our sysid but another token is another GCS (registry.py, Other ground stations)
        self.heartbeat_token = int.from_bytes(os.urandom(4), "little")
        self.registry = VehicleRegistry(on_event=self.emit, on_reconnect=self._on_reconnect,
                                        allowed_sysids=self.allowed_sysids,
                                        own_gcs=(mav.GCS_SYSID, mav.GCS_COMPID, self.heartbeat_token))
        self.tracker = AckTracker(self._send_tracked, RETRY_S)
        self.tracker_retry_s = RETRY_S
        self._encoder = mav.Encoder(signing_key=signing_key)
        self.unsigned_rejected = 0
        self._commanders: dict[int, Commander] = {}
        self._tlog: TlogWriter | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self.packets_rx = 0
        self.packets_tx = 0
        self.receiver_errors = 0
        self.foreign_acks = 0                       # COMMAND_ACKs our vehicles sent to another ground station
        self._foreign_ack_event_s: dict[int, float] = {}
        self.started = False
        # --forward: the fleet relayed to invited ground stations (forward.py); parses the URLs now
        self.forwarder = Forwarder(list(forward)) if forward else None
        if self.forwarder is not None:
            self.forwarder.attach(self)

    # -- lifecycle ---------------------------------------------------------------------------------------
    def start(self) -> None:
        if self.started:
            return
        if self.tlog_path is not None:
            self._tlog = TlogWriter(self.tlog_path, on_failure=lambda reason: self.emit(dict(
                event="recording_failed", file=os.path.basename(self.tlog_path), reason=reason,
                hint="the flight goes on without its tlog; free space in the run folder's file system")))
        for conn in self.connections:
            try:
                conn.open()
            except OSError as exc:
                self.close()
                raise OSError(f"cannot open connection {conn.url.text!r}: {exc}; is the port in use?") from exc
        if self.forwarder is not None:
            try:
                self.forwarder.start()
            except OSError:
                self.close()
                raise
        self.started = True
        for conn in self.connections:
            self._spawn(self._receive_loop, conn, name=f"mav-rx-{conn.index}")
        self._spawn(self._housekeeping_loop, name="mav-housekeeping")
        self.emit(dict(event="link_started", urls=[c.url.text for c in self.connections]))

    def _spawn(self, target, *args, name: str) -> None:
        thread = threading.Thread(target=target, args=args, name=name, daemon=True)
        thread.start()
        self._threads.append(thread)

    def close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._threads.clear()
        if self.forwarder is not None:
            self.forwarder.close()
        self.tracker.cancel_all()
        for conn in self.connections:
            conn.close()
        if self._tlog is not None:
            self._tlog.close()
        self.started = False

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close()

    def local_ports(self) -> list[int]:
        """Bound local port of each connection (useful with port 0)."""
        return [conn.local_port() for conn in self.connections]

    def stats(self) -> dict:
        """Link counters (JSON-serialisable) for summaries and status displays."""
        return dict(packets_rx=self.packets_rx, packets_tx=self.packets_tx,
                    bad_packets=self.registry.bad_packets, receiver_errors=self.receiver_errors,
                    signing=self.signing, unsigned_rejected=self.unsigned_rejected,
                    replays_rejected=self.signing_guard.replays if self.signing_guard is not None else 0,
                    ignored_heartbeats=self.registry.ignored_heartbeats,
                    unregistered_packets=self.registry.unregistered_packets,
                    foreign_packets=self.registry.foreign_packets,
                    unknown_sysids=dict(sorted(self.registry.unknown_sysids.items())),
                    other_gcs=[dict(v) for v in self.registry.other_gcs.values()],
                    unmatched_acks=self.tracker.unmatched_acks, foreign_acks=self.foreign_acks,
                    tlog_packets=self._tlog.packets_written if self._tlog is not None else 0,
                    tlog_failed=(self._tlog.failed or "") if self._tlog is not None else "",
                    invited_gcs_heartbeats=self.registry.invited_heartbeats,
                    **({"forward": self.forwarder.stats()} if self.forwarder is not None else {}))

    @property
    def heartbeat_period_s(self) -> float:
        return self._heartbeat_period_s

    @heartbeat_period_s.setter
    def heartbeat_period_s(self, period_s: float) -> None:
        period = float(period_s)
        if not (period >= MIN_HEARTBEAT_PERIOD_S and period <= 10.0):
            raise ValueError(f"heartbeat_period_s must be within {MIN_HEARTBEAT_PERIOD_S}..10 s (got {period_s!r}); "
                             "use 1 s for real aircraft, at most 1/X for a SITL sped up X times")
        self._heartbeat_period_s = period

    # -- events ------------------------------------------------------------------------------------------
    def emit(self, event: dict) -> None:
        event.setdefault("wall_s", time.time())
        self.events.append(event)
        if self._on_event is not None:
            try:
                self._on_event(event)
            except Exception:   # the caller's sink must never stop the link
                pass

    # -- access ------------------------------------------------------------------------------------------
    def vehicle(self, sysid: int) -> VehicleTrack:
        return self.registry.snapshot(int(sysid))

    def wait_for_vehicles(self, sysids, timeout_s: float) -> set[int]:
        wanted = {int(s) for s in sysids}
        self.registry.wait_until(lambda: wanted <= self.registry.sysids(), timeout_s)
        return wanted & self.registry.sysids()

    def wait_for_positions(self, newer_than_wall_s: dict[int, float], timeout_s: float) -> bool:
        """Wait (up to timeout_s) until every sysid of newer_than_wall_s has a position received after its stamp
        (e.g. the stamps of the samples the last control step used); True when they all have. Lets a control loop
        step on fresh telemetry instead of at a fixed phase to it."""
        wanted = {int(s): float(t) for s, t in newer_than_wall_s.items()}

        def fresh() -> bool:
            for sysid, stamp in wanted.items():
                track = self.registry.track_locked(sysid)
                if track is None or not track.last_position_wall_s > stamp:
                    return False
            return True
        return self.registry.wait_until(fresh, max(0.0, float(timeout_s)), positions_only=True)

    def commander(self, sysid: int) -> Commander:
        sysid = int(sysid)
        if self.allowed_sysids is not None and sysid not in self.allowed_sysids:
            raise CommandRefused(f"sysid {sysid} is not in allowed_sysids {sorted(self.allowed_sysids)}; "
                                 f"add it to the mission to command it")
        with self._lock:
            if sysid in self._commanders:
                return self._commanders[sysid]
            track = self.vehicle(sysid)
            dialect = DIALECTS.get(track.autopilot)
            if dialect is None:
                raise CommandRefused(f"sysid {sysid}: autopilot flavour {track.autopilot!r} is not supported; "
                                     f"only ArduPilot (HEARTBEAT.autopilot 3) and PX4 (12) can be commanded")
            commander = dialect(self, sysid, rate_clock=self.course_rate_clock)
            self._commanders[sysid] = commander
            return commander

    # -- sending -----------------------------------------------------------------------------------------
    def send(self, sysid: int, msg) -> bool:
        """Send one message to the connection and peer that sysid's heartbeats came from."""
        try:
            track = self.registry.snapshot(sysid)
        except KeyError:
            return False
        if not track.source:
            return False
        index, address = track.source
        buf = self._encoder.pack(msg)
        sent = self.connections[index].send(buf, address)
        self._log_tx(buf, sent)
        return sent

    def send_raw(self, sysid: int, buf: bytes) -> bool:
        """A packet a forward peer sent (forward.py), as it is, to the link and peer sysid was heard on."""
        try:
            track = self.registry.snapshot(int(sysid))
        except KeyError:
            return False
        if not track.source:
            return False
        index, address = track.source
        return self.connections[index].send(buf, address)

    def send_raw_all(self, buf: bytes) -> bool:
        """An unaddressed packet of a forward peer (its heartbeat) to every aircraft's link and peer, once each."""
        sources = set()
        for sysid in self.registry.sysids():
            source = self.vehicle(sysid).source
            if source:
                sources.add((source[0], tuple(source[1])))
        sent = False
        for index, address in sources:
            sent = self.connections[index].send(buf, address) or sent
        return sent

    def log_peer_packet(self, buf: bytes, wall_s: float) -> None:
        """A forward peer's packet into the tlog (flushed: it is rare)."""
        if self._tlog is not None:
            self._tlog.write(buf, wall_s)

    def _send_tracked(self, sysid: int, msg) -> bool:
        return self.send(sysid, msg)

    def broadcast(self, msg) -> None:
        buf = self._encoder.pack(msg)
        sent = False
        for conn in self.connections:
            sent = conn.send(buf) or sent
        self._log_tx(buf, sent)

    def _log_tx(self, buf: bytes, sent: bool) -> None:
        if sent:
            self.packets_tx += 1
            if self._tlog is not None and self._log_sent:
                self._tlog.write(buf)

    # -- threads -----------------------------------------------------------------------------------------
    def _receive_loop(self, conn: Connection) -> None:
        """Runs until close(); nothing that goes wrong in one pass (a packet, the tlog, a sink) ends it."""
        connects = [conn.connects]
        while not self._stop.is_set():
            try:
                self._receive_once(conn, connects)
            except Exception as exc:
                self._receiver_error(exc)
                time.sleep(0.1)

    def _receive_once(self, conn: Connection, connects: list[int]) -> None:
        if conn.connects > connects[0] > 0:     # a tcp link came back: its vehicles need their streams again
            for sysid in self.registry.sysids():
                if self.vehicle(sysid).source[:1] == (conn.index,):
                    self._on_reconnect(sysid, "tcp_reconnect")
        connects[0] = conn.connects
        items = conn.receive(0.1)
        # the batch is in the tlog (one flush) before any of it is handled: a crash loses none of it
        kept = []
        for address, msg, wall_s in items:
            try:
                if self._record(address, msg, wall_s):
                    kept.append((address, msg, wall_s))
            except Exception as exc:   # malformed input must never kill the receiver
                self._receiver_error(exc)
        if kept and self._tlog is not None:
            self._tlog.flush()          # never raises (tlog.py: a failing disk stops the tlog, not the link)
        if kept and self.forwarder is not None:
            self.forwarder.relay([msg.get_msgbuf() for _, msg, _ in kept])
        for address, msg, wall_s in kept:
            try:
                self._handle(conn.index, address, msg, wall_s)
            except Exception as exc:
                self._receiver_error(exc)

    def _receiver_error(self, exc: Exception) -> None:
        self.receiver_errors += 1
        if self.receiver_errors <= 10 or self.receiver_errors % 1000 == 0:
            self.emit(dict(event="receiver_error", error=repr(exc), count=self.receiver_errors))

    def _record(self, address: tuple, msg, wall_s: float) -> bool:
        """Count and log one received packet (tlog, not flushed); False for garbage and rejected signatures."""
        if msg.get_type() == "BAD_DATA":
            sysid = _header_sysid(bytes(getattr(msg, "data", b"")))
            if "signature" in str(getattr(msg, "reason", "")):       # unsigned, forged or replayed (protocol.py)
                self.unsigned_rejected += 1
                n = self.unsigned_rejected
                if n <= 10 or n % 1000 == 0:
                    self.emit(dict(event="signature_rejected", sysid=sysid, source=list(address)[:2], count=n,
                                   hint="a sender without our signing key (or a replay): not one of our aircraft, "
                                        "or its key differs"))
                return False
            self.registry.count_bad(sysid)
            return False
        self.packets_rx += 1
        if self._tlog is not None:
            self._tlog.write(msg.get_msgbuf(), wall_s, flush=False)
        return True

    def _handle(self, index: int, address: tuple, msg, wall_s: float) -> None:
        """wall_s: when the packet reached this host (connection.py), the registry's clock for it."""
        if msg.get_type() == "COMMAND_ACK":
            sysid, command = msg.get_srcSystem(), int(msg.command)
            if (self.forwarder is not None and not self.tracker.waiting(sysid, command)
                    and self.forwarder.claims_ack(sysid, command, wall_s)):
                self.registry.handle(index, address, msg, wall_s)     # the peer's ACK (forward.py): relayed
                return
            self._foreign_ack(index, address, msg, wall_s)
            self.tracker.handle_ack(sysid, msg)
        self.registry.handle(index, address, msg, wall_s)

    def _foreign_ack(self, index: int, address: tuple, msg, wall_s: float) -> None:
        """A vehicle acknowledging a command of another ground station (COMMAND_ACK's target is not us): someone else
        commands it. Reported per vehicle, at most once per FOREIGN_ACK_EVENT_PERIOD_S."""
        target = (int(getattr(msg, "target_system", 0)), int(getattr(msg, "target_component", 0)))
        if target[0] == 0 or (target[0] == mav.GCS_SYSID and target[1] in (0, mav.GCS_COMPID)):
            return                       # unaddressed, or ours
        sysid = msg.get_srcSystem()
        try:
            track = self.registry.snapshot(sysid)
        except KeyError:
            return
        if track.source != (index, tuple(address)):
            return                       # not from the vehicle's own link (registry.py, Binding)
        self.foreign_acks += 1
        last = self._foreign_ack_event_s.get(sysid, -float("inf"))
        if wall_s - last >= FOREIGN_ACK_EVENT_PERIOD_S:
            self._foreign_ack_event_s[sysid] = wall_s
            self.emit(dict(event="foreign_command", sysid=sysid, command=int(msg.command), result=int(msg.result),
                           commander=f"sysid {target[0]} comp {target[1]}", count=self.foreign_acks,
                           hint="another ground station commands this aircraft: stop it, or this GCS and it fight"))

    def _housekeeping_loop(self) -> None:
        heartbeat = mavlink.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0,
                                                      self.heartbeat_token, mav.MAV_STATE_ACTIVE, 3)
        last_heartbeat = -float("inf")
        next_check = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            period = self._heartbeat_period_s
            try:
                if now - last_heartbeat >= period - 1e-3:
                    last_heartbeat = now
                    self.broadcast(heartbeat)
                if now >= next_check:
                    next_check = now + HEARTBEAT_PERIOD_S
                    self.registry.check_timeouts()
                self.tracker.tick()
            except Exception as exc:
                self._receiver_error(exc)
            wait = min(HOUSEKEEPING_PERIOD_S, max(0.0, last_heartbeat + period - time.monotonic()))
            self._stop.wait(max(wait, MIN_HEARTBEAT_PERIOD_S))

    def _on_reconnect(self, sysid: int, reason: str) -> None:
        commander = self._commanders.get(sysid)
        if commander is not None:
            self.emit(dict(event="streams_rerequested", sysid=sysid, reason=reason))
            commander.resend_streams()


def _header_sysid(data: bytes) -> int | None:
    """Source sysid from a (possibly corrupt) packet header, to attribute a bad packet."""
    if len(data) >= 6 and data[0] == 0xFD:
        return data[5]
    if len(data) >= 4 and data[0] == 0xFE:
        return data[3]
    return None
