"""`--forward URL`: the fleet's MAVLink relayed to other ground stations, as MAVProxy's `--out` does
(AUTOPILOT_MAVLINK.md "Forwarding to another GCS").

Every packet received from the fleet's links (after the signature check; garbage dropped) is sent as received to
every forward peer, so QGroundControl or MAVProxy there shows the fleet live. This GCS's own packets (its heartbeat,
its setpoints) are not relayed. What a peer sends is written to the tlog and passed, as sent, to the aircraft it
addresses (its target_system; an unaddressed packet such as the peer's heartbeat goes to every aircraft link) —
never to another peer.

The peer is a ground station the user invited, identified by the forward connection it arrives on, not by its
sysid (QGroundControl uses 255/190, as this GCS does):
- its heartbeats are not `other_gcs` (the registry is told its identity: `invited_gcs`), so its presence blocks no
  engagement;
- a command to a mission aircraft (COMMAND_LONG, COMMAND_INT, SET_MODE, position, attitude or mission items) is
  passed on and reported as a `forward_command` event (sysid, message, command, whether this GCS commands that
  aircraft). A mode change away from GUIDED is then seen in the aircraft's heartbeat and is a take-over by the
  supervisor's rules (supervisor.py): this GCS stops commanding it, the others avoid it. Any other command to an
  aircraft this GCS commands is overridden by its next setpoints; the event says so;
- the aircraft's COMMAND_ACK to such a command (addressed to 255/190 too) is the peer's, not an ACK of ours: for
  ACK_CLAIM_S after forwarding command C to aircraft S, an ACK of C from S that this GCS does not wait for is left
  to the peer (relayed, counted `forward_acks`), not reported as a foreign command.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

from dscvf_gcs.link.connection import Connection

COMMAND_TYPES = frozenset({"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_LOCAL_NED",
                           "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET", "MISSION_ITEM",
                           "MISSION_ITEM_INT", "MISSION_COUNT", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
                           "PARAM_SET", "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE"})
ACK_CLAIM_S = 5.0              # an ACK of a forwarded command within this many wall seconds is the peer's
EVENT_PERIOD_S = 1.0           # forward_command: at most one per (aircraft, command) per this many wall seconds


class Forwarder:
    """The forward peers of one FleetLink: `relay(bufs)` from its receiver threads, a receiver thread per peer."""

    def __init__(self, urls: list[str], index_base: int = 1000):
        self.connections = [Connection(url, index_base + i) for i, url in enumerate(urls)]   # parses the URLs
        self.link = None                  # the FleetLink (attach)
        self.commanded: Callable[[int], bool] = lambda sysid: False
        self.packets_out = 0
        self.packets_in = 0
        self.packets_to_aircraft = 0
        self.undeliverable = 0            # addressed to a sysid no fleet link has heard
        self.commands = 0
        self.forward_acks = 0
        self.peer_gcs: dict[tuple, dict] = {}
        self._claims: dict[tuple, float] = {}     # (sysid, command) -> wall time forwarded
        self._event_s: dict[tuple, float] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    @property
    def urls(self) -> list[str]:
        return [c.url.text for c in self.connections]

    def attach(self, link) -> None:
        self.link = link

    def start(self) -> None:
        for conn in self.connections:
            try:
                conn.open()
            except OSError as exc:
                self.close()
                raise OSError(f"--forward {conn.url.text}: cannot open ({exc}). Fix: a free local port for "
                              "udpin/tcpin, a reachable host for udpout/tcp") from exc
        for conn in self.connections:
            thread = threading.Thread(target=self._receive_loop, args=(conn,), name=f"mav-fwd-{conn.index}",
                                      daemon=True)
            thread.start()
            self._threads.append(thread)

    def close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._threads.clear()
        for conn in self.connections:
            conn.close()

    def stats(self) -> dict:
        return dict(urls=self.urls, packets_out=self.packets_out, packets_in=self.packets_in,
                    packets_to_aircraft=self.packets_to_aircraft, undeliverable=self.undeliverable,
                    commands=self.commands, forward_acks=self.forward_acks,
                    peers=[dict(v) for v in self.peer_gcs.values()])

    # -- fleet → peers (the fleet link's receiver threads) --------------------------------------------------------
    def relay(self, bufs: list[bytes]) -> None:
        for conn in self.connections:
            for buf in bufs:
                if conn.send(buf):
                    self.packets_out += 1

    def claims_ack(self, sysid: int, command: int, wall_s: float) -> bool:
        """True when a COMMAND_ACK of `command` from `sysid` answers a command a peer sent (module docstring)."""
        with self._lock:
            t = self._claims.get((int(sysid), int(command)))
            if t is None or wall_s - t > ACK_CLAIM_S:
                return False
            del self._claims[(int(sysid), int(command))]
            self.forward_acks += 1
            return True

    # -- peers → fleet --------------------------------------------------------------------------------------------
    def _receive_loop(self, conn: Connection) -> None:
        while not self._stop.is_set():
            try:
                items = conn.receive(0.1)
                for address, msg, wall_s in items:
                    self._handle(conn, address, msg, wall_s)
            except Exception as exc:   # a peer's garbage never stops the relay
                if self.link is not None:
                    self.link.emit(dict(event="forward_error", url=conn.url.text, error=repr(exc)))
                time.sleep(0.1)

    def _handle(self, conn: Connection, address: tuple, msg, wall_s: float) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            return
        link = self.link
        self.packets_in += 1
        buf = msg.get_msgbuf()
        if link is not None:
            link.log_peer_packet(buf, wall_s)
        if mtype == "HEARTBEAT":
            self._peer_heartbeat(conn, address, msg)
        target = int(getattr(msg, "target_system", 0) or 0)
        if link is None:
            return
        if mtype in COMMAND_TYPES and target:
            self._report_command(conn, msg, mtype, target, wall_s)
        if target:
            delivered = link.send_raw(target, buf)
        else:
            delivered = link.send_raw_all(buf)
        if delivered:
            self.packets_to_aircraft += 1
        else:
            self.undeliverable += 1

    def _peer_heartbeat(self, conn: Connection, address: tuple, msg) -> None:
        identity = (msg.get_srcSystem(), msg.get_srcComponent(), int(msg.custom_mode))
        known = self.peer_gcs.get(identity)
        if known is None:
            known = self.peer_gcs[identity] = dict(sysid=identity[0], compid=identity[1], url=conn.url.text,
                                                   address=list(address)[:2], heartbeats=0)
            if self.link is not None:
                self.link.registry.invited_gcs.add(identity)
                self.link.emit(dict(event="forward_peer", sysid=identity[0], compid=identity[1], url=conn.url.text,
                                    address=list(address)[:2],
                                    hint="an invited ground station (--forward): its heartbeats are not other_gcs; "
                                         "its commands reach the aircraft and are reported (forward_command)"))
        known["heartbeats"] += 1

    def _report_command(self, conn: Connection, msg, mtype: str, target: int, wall_s: float) -> None:
        command = int(getattr(msg, "command", -1)) if mtype in ("COMMAND_LONG", "COMMAND_INT") else None
        self.commands += 1
        if command is not None:
            with self._lock:
                self._claims[(target, command)] = wall_s
        key = (target, mtype, command)
        if wall_s - self._event_s.get(key, -float("inf")) < EVENT_PERIOD_S:
            return
        self._event_s[key] = wall_s
        commanded = bool(self.commanded(target))
        ours = self.link.allowed_sysids is None or target in self.link.allowed_sysids
        what = ("a mode change away from GUIDED is a take-over (this GCS stops commanding it); other commands are "
                "overridden by this GCS's next setpoints") if commanded else "passed to the aircraft"
        self.link.emit(dict(event="forward_command", sysid=target, message=mtype, command=command,
                            custom_mode=int(getattr(msg, "custom_mode", -1)) if mtype == "SET_MODE" else None,
                            peer=f"sysid {msg.get_srcSystem()} comp {msg.get_srcComponent()}", url=conn.url.text,
                            commanded=commanded, mission_aircraft=ours, hint=what))
