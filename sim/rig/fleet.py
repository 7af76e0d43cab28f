"""`dscvf-sitl`: a fleet of JSBSim aircraft, each behind an ArduPlane-compatible MAVLink endpoint, on loopback.

Usage:
    dscvf-sitl --mission missions/loiter.yaml [--speedup X] [--wind SPEED FROM_DEG] [--turbulence]
    dscvf-sitl --count N [--type aerosonde] ...
    ... [--param [SYSID:]NAME=VALUE]   (repeatable: an autopilot parameter at start, e.g. 2:FS_GCS_ENABL=0)

Every aircraft is spawned airborne, armed, in LOITER around its start point at its start altitude (mission:
`vehicles[].start`, altitude `start.alt_m` / `altitude_m` / `control.altitude_m`; --count: N aircraft on a circle
around the origin, sysids 1..N).

Port scheme (like ArduPilot SITL instances; instance i = the i-th aircraft, 0-based, in mission order):
- TCP (default): instance i serves MAVLink on tcp 127.0.0.1:(BASE_PORT + 10*i), BASE_PORT = --base-port (5760).
  Connect with `tcp:127.0.0.1:5760`, `tcp:127.0.0.1:5770`, ... At most TCP_MAX_CLIENTS (4) clients per aircraft;
  further connections are closed at once. A ground station's HEARTBEAT from one client is forwarded to the others,
  as ArduPilot's MAVLink routing does.
  `--base-port 0` picks free ports (read them from the ready line).
- `--single-port PORT`: the whole fleet behind ONE UDP socket that sends every aircraft's packets to
  GCS_HOST:PORT (default 127.0.0.1); the GCS listens with `udpin:0.0.0.0:PORT` and tells aircraft apart by source
  system; packets the GCS sends back are demultiplexed by target_system (0 = every aircraft). With
  --single-port the TCP endpoints are off unless --tcp is given too.

Ready line: once every aircraft is flying and every socket is open, exactly one line goes to stdout (flushed):

    dscvf-sitl: <N> aircraft ready; sysids: 1,2,3; GCS: udpin:0.0.0.0:14550; tcp: 127.0.0.1:5760,...; speedup: 10

The fields always appear in this order, separated by '; '. `GCS:` is the pymavlink URL for the GCS side of
--single-port, or `none`; `tcp:` lists host:port per aircraft in sysid order as above, or `none`; `speedup:` is a
number or `max`. A program that launches the rig waits for a line starting with "dscvf-sitl: " and containing
" aircraft ready; ". Errors go to stderr as "dscvf-sitl: error: ..." with exit status 2.

Speed: vehicle clocks (time_boot_ms) run --speedup times faster than the wall clock (0 or 'max': as fast as
possible). --workers K runs the fleet in K processes (the GIL serialises JSBSim); vehicle clocks of all workers are
kept within 0.1 s of one another. Default K = min(cores, ceil(N/8)).

GCS heartbeats: the GCS failsafe (FS_GCS_ENABL 1, FS_LONG_TIMEOUT 5 s) runs on the vehicle clock; at --speedup X
send the GCS HEARTBEAT at 1 Hz of vehicle time (X Hz of wall time), or the aircraft leave GUIDED for RTL. A rig that
cannot keep up (a starved CPU) runs slower than X and never bursts to catch up, so a GCS sending at that rate stays
ahead of the failsafe (a GCS should measure the rate from time_boot_ms, as dscvf-gcs does).

Shutdown: SIGINT or SIGTERM stops the workers, joins them and exits 0. Workers ignore SIGINT (Ctrl-C reaches the
whole process group; the parent coordinates) and exit by themselves if the parent disappears.

Hostile input (SITL_JSBSIM.md): one aircraft's failure takes only that aircraft out (it goes silent), a dead worker
only its own aircraft; TCP clients per port are bounded; input is budgeted per vehicle step, and the --single-port
relay never blocks on a busy worker.
"""
from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import selectors
import signal
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from dscvf_gcs import protocol  # noqa: E402
from dscvf_gcs.protocol import DEFAULT_BASE_PORT, PORT_STRIDE, SigningKeyError, apply_signing, load_signing_key  # noqa: E402
from sim.rig.mavlink_endpoint import MavlinkEndpoint  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

PROG = protocol.RIG_PROG
STEP_S = 1.0 / 60.0                  # vehicle time per worker step (2 JSBSim substeps at 120 Hz)
MAX_CLOCK_SKEW_S = 0.1               # between workers
PARENT_CHECK_WALL_S = 0.5           # workers exit by themselves this soon after the launcher disappears
CATCH_UP_MAX_WALL_S = 0.05           # behind the speed-up by more than this (wall): the clock resumes from where it
                                     # is (a 1 s allowance let a starved rig burst 8 vehicle s through the failsafe)
RELAY_RCVBUF_BYTES = 4 << 20         # the GCS relay's receive buffer (Launcher.start), capped at rmem_max
IO_POLL_WALL_S = 0.002               # at 'max' speed, poll sockets at most this often (wall clock)
TCP_MAX_BUFFER_BYTES = 1 << 20       # per client; a client that stops reading loses whole packets beyond this
TCP_MAX_CLIENTS = 4                  # per aircraft port (SITL_JSBSIM.md "Hostile input"): ArduPilot SITL serves one
                                     # client per SERIAL port and MAVProxy plus a GCS is the realistic most; two more
                                     # for a logger and a reconnect whose old socket is not closed yet. Further
                                     # connections are closed at once, so clients can never exhaust descriptors
TCP_ACCEPTS_PER_POLL = 64            # a connection flood is drained in slices between simulation steps
ACCEPT_RETRY_WALL_S = 0.5            # accept() failed (descriptors exhausted elsewhere): retry this much later
WARN_INTERVAL_WALL_S = 5.0           # repeated warnings of one kind and aircraft: at most one per interval
SEVERITY_CRITICAL = 2
# Input budgets per vehicle step (1/60 s), as a link's bandwidth (SITL_JSBSIM.md "Hostile input"): what arrives
# beyond them waits in the kernel, and a full queue drops datagrams at the relay. dscvf-gcs sends ~3 datagrams a
# step to 16 aircraft (one command each at 10 Hz, heartbeats); a 57600-baud radio carries ~100 bytes a step.
RELAY_DATAGRAMS_PER_STEP = 8         # per worker, from the --single-port relay (480 per vehicle second)
TCP_BYTES_PER_STEP = 512             # per TCP client (30 kB per vehicle second)
RELAY_QUEUE_BYTES = 128 << 10        # per worker; ~340 datagrams (a few vehicle steps' worth of GCS bursts; under a
                                     # flood, ~40 steps of budget: the latency a flood adds stays well below 1 s)
MAVLINK_MAGIC = (0xFD, 0xFE)         # a datagram that does not start with one is no MAVLink: dropped at the relay
DEFAULT_ORIGIN = (-35.3632621, 149.1652374, 584.0)   # lat, lon, alt AMSL (ArduPilot's SITL default site)
AIRCRAFT_ROOT = Path(__file__).resolve().parents[2] / "aircraft"


class SitlError(Exception):
    """A bad option, mission or port: the message names the field and the fix."""


# ---------------------------------------------------------------- fleet description
@dataclass
class AircraftSpec:
    sysid: int
    type: str
    start_east_m: float
    start_north_m: float
    start_alt_agl_m: float
    start_heading_deg: float            # compass heading, clockwise from north
    instance: int = 0                   # position in the fleet: TCP port = base + 10*instance


@dataclass
class FleetSpec:
    origin: tuple[float, float, float]
    aircraft: list[AircraftSpec]
    wind_speed_mps: float = 0.0
    wind_from_deg: float = 0.0
    turbulence: str = "none"
    profiles: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)   # --param: sysid (None: every aircraft) -> {name: value}


def load_profile(type_name: str, aircraft_root: Path = AIRCRAFT_ROOT) -> dict:
    import yaml
    path = aircraft_root / f"{type_name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in aircraft_root.glob("*.yaml"))
        raise SitlError(f"vehicles[].type '{type_name}': no profile aircraft/{type_name}.yaml; "
                        f"fix: use one of {', '.join(known) or '(none found)'}")
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    if not isinstance(data, dict):
        raise SitlError(f"aircraft/{type_name}.yaml: must be a YAML mapping of profile keys")
    return data


def fleet_from_mission(path: str) -> FleetSpec:
    """Aircraft of a mission file (paper robots without a type are skipped)."""
    from dscvf_gcs.mission import load as mission_load
    try:
        mission = mission_load.load_mission(path)
    except ValueError as exc:            # MissionError names the file, the field and the fix
        raise SitlError(str(exc)) from None
    if mission.origin is None:
        raise SitlError(f"{path}: origin: missing; fix: add origin: {{lat_deg: ..., lon_deg: ..., alt_amsl_m: ...}}")
    aircraft = []
    for i, v in enumerate(mission.vehicles):
        if not v.is_aircraft:
            continue
        if v.start is None:
            raise SitlError(f"{path}: vehicles[{i}].start: missing; a rig spawns each aircraft at its start; "
                            "fix: add start: {pos_m: [x, y], course_deg: ...}, or fly real aircraft with "
                            "dscvf-gcs --connect")
        alt_m = next(a for a in (v.start.alt_m, v.altitude_m, mission.control.altitude_m) if a is not None)
        heading_deg = (90.0 - v.start.course_deg) % 360.0     # mission course is CCW from east
        aircraft.append(AircraftSpec(v.sysid, v.type, float(v.start.pos_m[0]), float(v.start.pos_m[1]),
                                     float(alt_m), heading_deg, len(aircraft)))
    if not aircraft:
        raise SitlError(f"{path}: vehicles: no aircraft (every vehicle is a paper robot); "
                        "fix: give at least one vehicle a type: <profile>")
    origin = (mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_amsl_m)
    wind = mission.wind
    return FleetSpec(origin, aircraft, wind.speed_mps, wind.from_deg, wind.turbulence)


def fleet_on_circle(count: int, type_name: str, alt_agl_m: float, profile: dict) -> FleetSpec:
    """N aircraft evenly on a circle about the origin, each loitering where it starts; loiter circles 4 radii apart."""
    loiter_radius_m = float(profile.get("loiter_radius_m", 100.0))
    spacing_m = 4.0 * loiter_radius_m
    radius_m = max(2.0 * spacing_m, count * spacing_m / (2.0 * math.pi))
    aircraft = []
    for i in range(count):
        bearing = 2.0 * math.pi * i / count
        east, north = radius_m * math.sin(bearing), radius_m * math.cos(bearing)
        heading_deg = (math.degrees(bearing) + 90.0) % 360.0          # tangent, clockwise round the circle
        aircraft.append(AircraftSpec(i + 1, type_name, east, north, alt_agl_m, heading_deg, i))
    return FleetSpec(DEFAULT_ORIGIN, aircraft)


# ---------------------------------------------------------------- transports (used inside a worker)
class TcpClient:
    def __init__(self, sock: socket.socket, signing_key: bytes | None = None):
        self.sock = sock
        self.parser = _parser(signing_key)
        self.out = bytearray()
        self.budget_bytes = TCP_BYTES_PER_STEP     # input left in this step

    def flush(self) -> bool:
        """Send what the kernel takes; False when the peer is gone."""
        while self.out:
            try:
                sent = self.sock.send(self.out)
            except (BlockingIOError, InterruptedError):
                return True
            except OSError:
                return False
            del self.out[:sent]
        return True


class TcpServer:
    """One aircraft's TCP endpoint: accepts clients, broadcasts every packet to all of them."""

    def __init__(self, host: str, port: int, label: str):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise SitlError(f"{label}: cannot listen on tcp {host}:{port} ({exc.strerror}); fix: choose another "
                            "--base-port (or 0 for free ports), or stop the program using it") from None
        self.sock.listen(16)
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.clients: list[TcpClient] = []

    def accept_pending(self, signing_key: bytes | None) -> tuple[list[TcpClient], int]:
        """Accept what is waiting (up to TCP_ACCEPTS_PER_POLL): (new clients, connections refused). Beyond
        TCP_MAX_CLIENTS a connection is closed as soon as it is accepted; the existing clients are not touched.
        OSError other than 'nothing waiting' (e.g. EMFILE) is the caller's."""
        new, refused = [], 0
        for _ in range(TCP_ACCEPTS_PER_POLL):
            try:
                sock, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionAbortedError:
                continue
            if len(self.clients) >= TCP_MAX_CLIENTS:
                sock.close()
                refused += 1
                continue
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = TcpClient(sock, signing_key)
            self.clients.append(client)
            new.append(client)
        return new, refused

    def send(self, data: bytes) -> None:
        for client in self.clients:
            if len(client.out) < TCP_MAX_BUFFER_BYTES:
                client.out += data

    def flush(self) -> list[TcpClient]:
        """Send what each client takes; the clients whose peer is gone are dropped and returned (the caller
        unregisters and closes them: a closed socket left in the selector would clash with the next one on its fd)."""
        alive = [c for c in self.clients if c.flush()]
        gone = [c for c in self.clients if c not in alive]
        self.clients = alive
        return gone

    def close(self) -> None:
        for client in self.clients:
            client.sock.close()
        self.clients = []
        self.sock.close()


def _parser(signing_key: bytes | None = None):
    """A parser for one client; with a signing key it drops what is unsigned or badly signed, as ArduPilot does
    with a key set (RADIO_STATUS excepted: dscvf_gcs.protocol)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    if signing_key is not None:
        apply_signing(parser, signing_key, sign_outgoing=False)
    return parser


def _parse(parser, data: bytes) -> list:
    try:
        return parser.parse_buffer(data) or []
    except mavlink.MAVError:
        return []


# ---------------------------------------------------------------- worker process
@dataclass
class WorkerOptions:
    speedup: float                     # <= 0: as fast as possible
    tcp: bool
    tcp_host: str
    base_port: int
    gcs_addr: tuple[str, int] | None   # --single-port destination
    slew_commands_long: bool
    parent_pid: int
    signing_key: bytes | None = None   # MAVLink 2 signing: sign every packet, accept signed ones only


class FleetWorker:
    """Steps a share of the fleet and serves its endpoints; driven by `run()`."""

    def __init__(self, index: int, fleet: FleetSpec, specs: list[AircraftSpec], opts: WorkerOptions,
                 conn, udp_sock: socket.socket | None, clocks, relay_in: socket.socket | None = None):
        self.index = index
        self.opts = opts
        self.conn = conn
        self.udp_sock = udp_sock
        self.clocks = clocks
        self.stop = False
        self.selector = selectors.DefaultSelector()
        self.udp_parser = _parser(opts.signing_key)
        self.vehicles, self.endpoints, self.servers = [], {}, {}
        self.failed: dict[int, str] = {}        # sysid -> why: that aircraft is out of the simulation, silent
        self._accept_paused: dict[int, float] = {}   # sysid -> wall time its listener is watched again
        self._last_warning: dict[tuple, float] = {}
        self.sim_time_s = 0.0
        for spec in specs:
            self._add_aircraft(fleet, spec)
        self.selector.register(conn.fileno(), selectors.EVENT_READ, ("relay", None))
        # the --single-port datagrams: a packet socket the relay writes without blocking (a full queue drops)
        self.relay_data = relay_in
        self._relay_budget = RELAY_DATAGRAMS_PER_STEP
        self._paused: list = []                    # (socket, data) of inputs whose budget for this step is spent
        if relay_in is not None:
            relay_in.setblocking(False)
            self.selector.register(relay_in, selectors.EVENT_READ, ("datagrams", None))

    def _add_aircraft(self, fleet: FleetSpec, spec: AircraftSpec) -> None:
        from sim.rig.vehicle import SimVehicle
        profile = fleet.profiles[spec.type]
        wind = {"speed_mps": fleet.wind_speed_mps, "from_deg": fleet.wind_from_deg, "turbulence": fleet.turbulence,
                "seed": spec.sysid}
        vehicle = SimVehicle(profile, spec.sysid, fleet.origin[0], fleet.origin[1], fleet.origin[2],
                             spec.start_east_m, spec.start_north_m, spec.start_alt_agl_m, spec.start_heading_deg,
                             wind=wind)
        server = None
        if self.opts.tcp:
            port = self.opts.base_port + PORT_STRIDE * spec.instance if self.opts.base_port else 0
            server = TcpServer(self.opts.tcp_host, port, f"aircraft sysid {spec.sysid} (instance {spec.instance})")
            self.selector.register(server.sock, selectors.EVENT_READ, ("accept", spec.sysid))
            self.servers[spec.sysid] = server
        # --param: as a PARAM_SET before the first packet (the autopilot's own table, sim/rig/autopilot.py)
        for name, value in {**fleet.params.get(None, {}), **fleet.params.get(spec.sysid, {})}.items():
            vehicle.autopilot.params[name] = value
        endpoint = MavlinkEndpoint(vehicle, spec.sysid, self._sender(server),
                                   slew_commands_long=self.opts.slew_commands_long)
        if self.opts.signing_key is not None:
            apply_signing(endpoint.mav, self.opts.signing_key, sign_outgoing=True, link_id=spec.instance)
        self.vehicles.append(vehicle)
        self.endpoints[spec.sysid] = endpoint

    def _sender(self, server: TcpServer | None):
        udp, addr = self.udp_sock, self.opts.gcs_addr

        def send(data: bytes) -> None:
            if server is not None:
                server.send(data)
            if udp is not None:
                try:
                    udp.sendto(data, addr)
                except OSError:
                    pass              # UDP: a busy or absent GCS loses packets, like a radio link
        return send

    def tcp_ports(self) -> dict[int, int]:
        return {sysid: server.port for sysid, server in self.servers.items()}

    # ---- input
    def _dispatch(self, msgs: list, only_sysid: int | None = None) -> None:
        for msg in msgs:
            target = getattr(msg, "target_system", 0)
            if only_sysid is not None:
                self._handle(self.endpoints[only_sysid], msg)
            elif target == 0:
                for endpoint in self.endpoints.values():
                    self._handle(endpoint, msg)
            elif target in self.endpoints:
                self._handle(self.endpoints[target], msg)

    def _warn(self, key: tuple, text: str) -> None:
        """A warning on stderr, at most one per WARN_INTERVAL_WALL_S for each key (a flood must not flood the log)."""
        now = time.monotonic()
        if now - self._last_warning.get(key, -math.inf) < WARN_INTERVAL_WALL_S:
            return
        self._last_warning[key] = now
        print(f"{PROG}: warning: {text}", file=sys.stderr, flush=True)

    def _handle(self, endpoint: MavlinkEndpoint, msg) -> None:
        """One bad packet must not take the aircraft down: report it and keep flying."""
        if endpoint.sysid in self.failed:
            return
        try:
            endpoint.handle_message(msg)
        except Exception as exc:  # noqa: BLE001 - logged, the rig keeps serving
            self._warn(("handle", endpoint.sysid), f"sysid {endpoint.sysid}: could not handle {msg.get_type()} "
                       f"({type(exc).__name__}: {exc})")

    def _fail(self, sysid: int, part: str, exc: Exception) -> None:
        """Take one aircraft out (SITL_JSBSIM.md "Hostile input"): reported on stderr and, while its link works, in
        a CRITICAL STATUSTEXT; then it goes silent (no telemetry, input ignored, its TCP port closed), as an
        ArduPilot SITL instance that died. The others fly on."""
        why = f"{part}: {type(exc).__name__}: {exc}"
        self.failed[sysid] = why
        print(f"{PROG}: error: sysid {sysid} failed ({why}); it is silent from now on, the other aircraft fly on",
              file=sys.stderr, flush=True)
        try:
            self.endpoints[sysid].statustext(f"Simulation failed ({part}): aircraft lost", SEVERITY_CRITICAL)
        except Exception:  # noqa: BLE001 - its link may be what failed
            pass
        server = self.servers.pop(sysid, None)
        if server is not None:
            for client in server.flush() + server.clients:
                self._drop_client(client)
            server.clients = []
            if sysid not in self._accept_paused:
                self.selector.unregister(server.sock)
            self._accept_paused.pop(sysid, None)
            server.close()

    def poll_io(self, timeout_s: float) -> None:
        if self._accept_paused:
            now = time.monotonic()
            for sysid, until in list(self._accept_paused.items()):
                if now >= until:
                    del self._accept_paused[sysid]
                    self.selector.register(self.servers[sysid].sock, selectors.EVENT_READ, ("accept", sysid))
        for key, _ in self.selector.select(timeout_s):
            kind, sysid = key.data
            if kind == "relay":
                self._relay_in()
            elif kind == "datagrams":
                self._datagrams_in()
            elif kind == "accept":
                self._accept(sysid)
            else:
                self._tcp_in(sysid, key.fileobj)

    def _relay_in(self) -> None:
        while self.conn.poll():
            try:
                data = self.conn.recv_bytes()
            except (EOFError, OSError):
                self.stop = True
                return
            if data == b"STOP":
                self.stop = True
                return
            self._dispatch(_parse(self.udp_parser, data))

    def _accept(self, sysid: int) -> None:
        server = self.servers.get(sysid)
        if server is None:
            return
        try:
            new, refused = server.accept_pending(self.opts.signing_key)
        except OSError as exc:               # EMFILE/ENFILE: stop watching the listener for a while, keep flying
            self.selector.unregister(server.sock)
            self._accept_paused[sysid] = time.monotonic() + ACCEPT_RETRY_WALL_S
            self._warn(("accept", sysid), f"sysid {sysid}: cannot accept TCP connections ({exc.strerror}); "
                       f"retrying in {ACCEPT_RETRY_WALL_S:g} s")
            return
        for client in new:
            self.selector.register(client.sock, selectors.EVENT_READ, ("tcp", (sysid, client)))
        if refused:
            self._warn(("refused", sysid), f"sysid {sysid}: TCP connection(s) refused: at most {TCP_MAX_CLIENTS} "
                       "clients per aircraft")

    def _datagrams_in(self) -> None:
        while self._relay_budget > 0:
            try:
                data = self.relay_data.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if not data:                           # the launcher's end is closed: nothing more will come
                self.selector.unregister(self.relay_data)
                return
            self._relay_budget -= 1
            self._dispatch(_parse(self.udp_parser, data))
        self._pause(self.relay_data, ("datagrams", None))

    def _pause(self, sock, data) -> None:
        """This input's budget for the step is spent: stop watching it until the next step (resume_inputs)."""
        self.selector.unregister(sock)
        self._paused.append((sock, data))

    def _resume_inputs(self) -> None:
        self._relay_budget = RELAY_DATAGRAMS_PER_STEP
        for server in self.servers.values():
            for client in server.clients:
                client.budget_bytes = TCP_BYTES_PER_STEP
        if not self._paused:
            return
        live = {id(c) for server in self.servers.values() for c in server.clients}
        for sock, data in self._paused:
            if data[0] == "tcp" and id(data[1][1]) not in live:
                continue                           # dropped meanwhile
            self.selector.register(sock, selectors.EVENT_READ, data)
        self._paused = []

    def _drop_client(self, client: TcpClient) -> None:
        try:
            self.selector.unregister(client.sock)
        except (KeyError, ValueError):
            pass
        client.sock.close()

    def _tcp_in(self, key_data, sock) -> None:
        sysid, client = key_data
        try:
            data = sock.recv(client.budget_bytes)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            server = self.servers.get(sysid)
            if server is not None and client in server.clients:
                server.clients.remove(client)
            self._drop_client(client)
            return
        client.budget_bytes -= len(data)
        if client.budget_bytes <= 0:
            self._pause(sock, ("tcp", key_data))
        msgs = _parse(client.parser, data)
        server = self.servers.get(sysid)
        if server is not None:
            self._route_gcs_heartbeats(server, client, msgs)
        self._dispatch(msgs, only_sysid=sysid)

    @staticmethod
    def _route_gcs_heartbeats(server: "TcpServer", sender: TcpClient, msgs: list) -> None:
        """ArduPilot's MAVLink routing forwards a broadcast message - a ground station's HEARTBEAT among them - to
        its other channels: each GCS connected to an aircraft hears the others (AUTOPILOT_MAVLINK.md, Identity)."""
        for msg in msgs:
            if msg.get_type() == "HEARTBEAT" and msg.type == 6:      # MAV_TYPE_GCS
                for other in server.clients:
                    if other is not sender and len(other.out) < TCP_MAX_BUFFER_BYTES:
                        other.out += bytes(msg.get_msgbuf())

    # ---- main loop
    def step(self) -> None:
        """One step of every aircraft still flying; a failure in one aircraft's model, autopilot or telemetry
        takes that aircraft out (_fail), never the worker."""
        for vehicle in self.vehicles:
            if vehicle.sysid in self.failed:
                continue
            try:
                vehicle.step(STEP_S)
            except Exception as exc:  # noqa: BLE001 - isolated to this aircraft
                self._fail(vehicle.sysid, "model", exc)
        for sysid, endpoint in self.endpoints.items():
            if sysid in self.failed:
                continue
            try:
                endpoint.update()
            except Exception as exc:  # noqa: BLE001 - isolated to this aircraft
                self._fail(sysid, "telemetry", exc)
        for server in self.servers.values():
            for client in server.flush():
                self._drop_client(client)
        self._resume_inputs()
        self.sim_time_s += STEP_S
        self.clocks[self.index] = self.sim_time_s

    def _behind_slowest(self) -> bool:
        return self.sim_time_s - min(self.clocks) > MAX_CLOCK_SKEW_S

    def run(self) -> None:
        speedup = self.opts.speedup
        wall0 = time.monotonic()
        last_poll = last_parent_check = 0.0
        while not self.stop:
            now = time.monotonic()
            if now - last_parent_check > PARENT_CHECK_WALL_S:
                last_parent_check = now
                if os.getppid() != self.opts.parent_pid:
                    break                                # the launcher died: do not become an orphan
            if speedup > 0:
                due = wall0 + (self.sim_time_s + STEP_S) / speedup
                if due - now > 0.5:                     # should never happen; keep the loop responsive
                    due = now + 0.5
                if now - due > CATCH_UP_MAX_WALL_S:     # fell behind (CPU starved): resume from here, do not
                    wall0 = now - self.sim_time_s / speedup   # burst - a catch-up at full speed runs vehicle
                    due = now                                 # seconds between two GCS heartbeats (failsafe)
                self.poll_io(max(0.0, due - now))
                last_poll = time.monotonic()
                if time.monotonic() < due:
                    continue
            elif now - last_poll >= IO_POLL_WALL_S:
                self.poll_io(0.0)
                last_poll = now
            if self._behind_slowest():                   # another worker lags: wait for it
                self.poll_io(0.001)
                continue
            self.step()

    def close(self) -> None:
        for server in self.servers.values():
            server.close()
        self.selector.close()


def _worker_main(index, fleet, specs, opts, conn, udp_sock, clocks, relay_in=None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)          # the parent turns Ctrl-C into an orderly stop
    worker = None

    def on_term(signum, frame):
        if worker is not None:
            worker.stop = True
        else:
            os._exit(0)
    signal.signal(signal.SIGTERM, on_term)
    try:
        worker = FleetWorker(index, fleet, specs, opts, conn, udp_sock, clocks, relay_in)
    except Exception as exc:  # report any start-up failure (bad model, port in use) to the parent
        conn.send(("error", str(exc) if isinstance(exc, SitlError) else f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", worker.tcp_ports()))
    try:
        worker.run()
    finally:
        worker.close()


# ---------------------------------------------------------------- launcher (parent process)
def default_workers(count: int) -> int:
    return max(1, min(os.cpu_count() or 1, math.ceil(count / 8)))


class Launcher:
    """Starts worker processes, relays --single-port traffic to them, prints the ready line, stops cleanly."""

    def __init__(self, fleet: FleetSpec, opts: WorkerOptions, workers: int):
        self.fleet = fleet
        self.opts = opts
        self.n_workers = max(1, min(workers, len(fleet.aircraft)))
        self.procs, self.conns = [], []
        self.relay_out: list[socket.socket] = []      # per worker: the datagram socket the relay writes to
        self.shares: list[list[AircraftSpec]] = []
        self.clocks = None
        self.udp_sock = None
        self.stopping = False
        self.parent_pid: int | None = None    # --exit-with-parent: stop once this is no longer the parent

    def start(self) -> dict[int, int]:
        if self.opts.gcs_addr is not None:
            self.udp_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            # the GCS's commands and heartbeats arrive in bursts; the default ~200 KB buffer overflowed while the
            # workers were busy, and lost heartbeats sent the fleet to RTL (GCS failsafe) - capped at rmem_max
            self.udp_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RELAY_RCVBUF_BYTES)
            self.udp_sock.bind((self.opts.tcp_host, 0))
            self.udp_sock.setblocking(False)
        ctx = multiprocessing.get_context("fork")
        clocks = self.clocks = ctx.Array("d", self.n_workers, lock=False)
        shares = self.shares = [self.fleet.aircraft[i::self.n_workers] for i in range(self.n_workers)]
        for index, specs in enumerate(shares):
            parent_conn, child_conn = ctx.Pipe()
            relay_out = relay_in = None
            if self.udp_sock is not None:
                # SEQPACKET: datagrams whose queue is bounded by the send buffer (a DGRAM pair queues only
                # net.unix.max_dgram_qlen, 10 by default, which a 16-aircraft command burst overflows)
                relay_out, relay_in = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
                relay_out.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, RELAY_QUEUE_BYTES)
                relay_out.setblocking(False)
                self.relay_out.append(relay_out)
            proc = ctx.Process(target=_worker_main, name=f"{PROG}-worker-{index}",
                               args=(index, self.fleet, specs, self.opts, child_conn, self.udp_sock, clocks, relay_in))
            proc.daemon = True
            proc.start()
            child_conn.close()
            if relay_in is not None:
                relay_in.close()
            self.procs.append(proc)
            self.conns.append(parent_conn)
        ports: dict[int, int] = {}
        for conn, proc in zip(self.conns, self.procs):
            while not conn.poll(0.2):
                if self.stopping:                       # SIGINT/SIGTERM during start-up: just stop
                    return ports
                if not proc.is_alive():
                    raise SitlError("a worker process exited during start-up (see messages above)")
            try:
                kind, payload = conn.recv()
            except EOFError:
                raise SitlError("a worker process exited during start-up (see messages above)") from None
            if kind == "error":
                raise SitlError(payload)
            ports.update(payload)
        return ports

    def relay_until_stopped(self) -> int:
        """Forward datagrams from the GCS to every worker until a signal or a worker failure; exit status."""
        selector = selectors.DefaultSelector()
        if self.udp_sock is not None:
            selector.register(self.udp_sock, selectors.EVENT_READ, "udp")
        for index, proc in enumerate(self.procs):
            selector.register(proc.sentinel, selectors.EVENT_READ, index)
        status, alive = 0, set(range(len(self.procs)))
        while not self.stopping:
            if self.parent_pid is not None and os.getppid() != self.parent_pid:
                print(f"{PROG}: the process that started the rig exited; shutting down", file=sys.stderr, flush=True)
                self.stopping, status = True, 0
                break
            for key, _ in selector.select(0.5):
                if key.data == "udp":
                    self._relay_datagrams()
                elif not self.stopping:
                    self._worker_lost(key.data)
                    selector.unregister(key.fileobj)
                    alive.discard(key.data)
                    if not alive:
                        print(f"{PROG}: error: no worker process left; shutting down", file=sys.stderr, flush=True)
                        self.stopping, status = True, 2
        selector.close()
        return status

    def _worker_lost(self, index: int) -> None:
        """A worker process died (SITL_JSBSIM.md "Hostile input"): its aircraft are lost, the others fly on; its
        clock no longer holds the other workers back."""
        self.clocks[index] = math.inf
        sysids = ",".join(str(spec.sysid) for spec in self.shares[index])
        print(f"{PROG}: error: worker process {index} (sysids {sysids}) stopped unexpectedly "
              f"(exit code {self.procs[index].exitcode}); those aircraft are lost, the others fly on",
              file=sys.stderr, flush=True)

    def _relay_datagrams(self) -> None:
        """Forward what the GCS sent to every worker. Never blocks: a worker whose queue is full (its input budget
        is spent, e.g. under a flood) loses the datagram, as a congested radio link does; a datagram that is not
        MAVLink is dropped here, before any worker parses it."""
        for _ in range(256):
            try:
                data = self.udp_sock.recv(65536)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return
            if not data or data[0] not in MAVLINK_MAGIC:
                continue
            for out in self.relay_out:
                try:
                    out.send(data)
                except OSError:
                    pass                  # full (BlockingIOError) or the worker is gone

    def stop(self, timeout_s: float = 5.0) -> None:
        for conn in self.conns:
            try:
                conn.send_bytes(b"STOP")
            except OSError:
                pass
        deadline = time.monotonic() + timeout_s
        for proc in self.procs:
            proc.join(max(0.0, deadline - time.monotonic()))
        for proc in self.procs:
            if proc.is_alive():
                proc.terminate()
                proc.join(1.0)
            if proc.is_alive():
                proc.kill()
                proc.join(1.0)
        for conn in self.conns:
            conn.close()
        for out in self.relay_out:
            out.close()
        if self.udp_sock is not None:
            self.udp_sock.close()


def ready_line(fleet: FleetSpec, opts: WorkerOptions, ports: dict[int, int]) -> str:
    """The ready line of this fleet (dscvf_gcs.protocol.ready_line; a launcher parses it with parse_ready_line)."""
    sysids = [a.sysid for a in sorted(fleet.aircraft, key=lambda a: a.sysid)]
    gcs = f"udpin:0.0.0.0:{opts.gcs_addr[1]}" if opts.gcs_addr else None
    tcp = [f"{opts.tcp_host}:{ports[s]}" for s in sysids] if opts.tcp else None
    return protocol.ready_line(sysids, gcs, tcp, opts.speedup)


def _speedup(text: str) -> float:
    if text.strip().lower() == "max":
        return 0.0
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speedup '{text}': give a number > 0, or 0 / max for as fast as "
                                         "possible") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"--speedup {text}: must be >= 0 (0 or max = as fast as possible)")
    return value


def build_parser() -> argparse.ArgumentParser:
    doc = __doc__.split("\n\n", 1)[1]
    parser = argparse.ArgumentParser(prog=PROG, description="JSBSim SITL fleet speaking MAVLink like ArduPlane.",
                                     epilog=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--mission", metavar="FILE", help="mission YAML: origin, vehicles (sysid, type, start), wind")
    source.add_argument("--count", type=int, metavar="N", help="N aircraft on a circle around the origin")
    parser.add_argument("--type", default="aerosonde", help="aircraft profile for --count (aircraft/<type>.yaml)")
    parser.add_argument("--altitude", type=float, default=100.0, metavar="M", help="--count: altitude above origin")
    parser.add_argument("--speedup", type=_speedup, default=1.0, metavar="X",
                        help="vehicle clock / wall clock (0 or max: as fast as possible); default 1")
    parser.add_argument("--wind", nargs=2, type=float, metavar=("SPEED", "FROM_DEG"),
                        help="steady wind m/s from compass degrees (overrides the mission's)")
    parser.add_argument("--turbulence", action="store_true", help="moderate turbulence (costs ~30%% speed)")
    parser.add_argument("--base-port", type=int, default=DEFAULT_BASE_PORT, metavar="P",
                        help="TCP port of instance 0; instance i uses P + 10*i; 0 = free ports (default 5760)")
    parser.add_argument("--single-port", type=int, metavar="PORT",
                        help="send the whole fleet over one UDP socket to GCS_HOST:PORT (GCS: udpin:0.0.0.0:PORT)")
    parser.add_argument("--gcs-host", default="127.0.0.1", help="destination host for --single-port (loopback)")
    parser.add_argument("--tcp", action="store_true", help="serve the TCP endpoints too when --single-port is given")
    parser.add_argument("--workers", type=int, metavar="K", help="worker processes (default min(cores, ceil(N/8)))")
    parser.add_argument("--signing-key", metavar="FILE",
                        help="MAVLink 2 signing, as an autopilot with a key set: sign every packet, drop unsigned "
                             "ones; FILE holds the passphrase (key = its SHA-256) or 64 hex characters")
    parser.add_argument("--param", action="append", default=[], metavar="[SYSID:]NAME=VALUE",
                        help="start with this autopilot parameter (repeatable), every aircraft or only SYSID's; "
                             "e.g. --param 2:FS_GCS_ENABL=0 (ArduPlane's default, for the preflight audit)")
    parser.add_argument("--firmware", choices=("jsbsim", "arduplane", "px4"), default="jsbsim",
                        help="jsbsim: this rig (default); arduplane: real ArduPlane SITL instances from --binary, "
                             "SERIAL0 on tcp 5760+10*i (sim/rig/arduplane.py); px4: real PX4 SITL instances with "
                             "its SIH simulator, the fleet on udp 14550 (sim/rig/px4.py)")
    parser.add_argument("--binary", metavar="PATH",
                        help="--firmware arduplane: the arduplane SITL executable; px4: build/<target>/bin/px4")
    parser.add_argument("--defaults", metavar="FILE",
                        help="--firmware arduplane: parameter defaults (default: plane.parm of the binary's tree)")
    parser.add_argument("--workdir", metavar="DIR",
                        help="--firmware arduplane or px4: the instances' working directories")
    parser.add_argument("--exit-with-parent", action="store_true",
                        help="stop when the process that started the rig exits (the GCS's embedded rig: a GCS killed "
                             "with SIGKILL does not leave its simulated fleet flying)")
    parser.add_argument("--slew-commands-long", action="store_true",
                        help="accept GUIDED_CHANGE_* and DO_REPOSITION as COMMAND_LONG (firmware >= 4.5); "
                             "default: COMMAND_INT only, COMMAND_LONG -> UNSUPPORTED")
    return parser


def parse_param(text: str) -> tuple[int | None, str, float]:
    """--param [SYSID:]NAME=VALUE -> (sysid or None for every aircraft, NAME, VALUE)."""
    fix = "fix: e.g. --param FS_GCS_ENABL=0 (every aircraft) or --param 2:FS_GCS_ENABL=0 (sysid 2)"
    target, sep, value_text = text.partition("=")
    if not sep:
        raise SitlError(f"--param {text!r}: expected [SYSID:]NAME=VALUE; {fix}")
    sysid_text, colon, name = target.rpartition(":")
    sysid = None
    if colon:
        try:
            sysid = int(sysid_text)
        except ValueError:
            raise SitlError(f"--param {text!r}: SYSID {sysid_text!r} is not an integer; {fix}") from None
    try:
        value = float(value_text)
    except ValueError:
        raise SitlError(f"--param {text!r}: VALUE {value_text!r} is not a number; {fix}") from None
    if not math.isfinite(value):
        raise SitlError(f"--param {text!r}: VALUE must be finite; {fix}")
    return sysid, name.strip().upper(), value


def apply_params(fleet: FleetSpec, texts: list[str]) -> None:
    """Check each --param against the rig's parameter table and the fleet's sysids; store it in fleet.params."""
    from sim.rig.autopilot import default_params
    sysids = {a.sysid for a in fleet.aircraft}
    spec = fleet.aircraft[0]
    known = default_params(fleet.profiles[spec.type], spec.sysid)
    for text in texts:
        sysid, name, value = parse_param(text)
        if name not in known:
            raise SitlError(f"--param {text!r}: {name} is not a parameter of the rig; fix: one of "
                            f"{', '.join(sorted(known))}")
        if sysid is not None and sysid not in sysids:
            raise SitlError(f"--param {text!r}: no aircraft with sysid {sysid}; fix: one of "
                            f"{', '.join(str(s) for s in sorted(sysids))}")
        from sim.rig.autopilot import param_refusal
        refusal = param_refusal(name, value)          # the same ranges as a PARAM_SET (autopilot.PARAM_RANGES)
        if refusal is not None:
            raise SitlError(f"--param {text!r}: {refusal}")
        fleet.params.setdefault(sysid, {})[name] = value


def _check_port(name: str, port: int | None, allow_zero: bool) -> None:
    if port is None:
        return
    low = 0 if allow_zero else 1
    if not low <= port <= 65535:
        raise SitlError(f"{name} {port}: must be in {low}..65535")


def firmware_params(texts: list[str]) -> dict:
    """--param texts -> {sysid or None: {NAME: value}} for real firmware (its own table: not checked here)."""
    params: dict = {}
    for text in texts:
        sysid, name, value = parse_param(text)
        params.setdefault(sysid, {})[name] = value
    return params


def _run_arduplane(fleet: FleetSpec, args) -> int:
    """--firmware arduplane (sim/rig/arduplane.py): the same fleet and ready line, real firmware."""
    from sim.rig import arduplane
    if args.binary is None:
        raise SitlError("--firmware arduplane needs --binary PATH (an ArduPlane SITL build, e.g. "
                        "ardupilot/build/sitl/bin/arduplane; docs/design/ARDUPILOT_SITL.md)")
    if args.single_port is not None or args.signing_key is not None:
        raise SitlError("--firmware arduplane serves one TCP port per aircraft (5760+10*i) and no signing key; fix: "
                        "drop --single-port / --signing-key")
    params = firmware_params(args.param)
    try:
        arduplane.start_altitude_ok(fleet)
        return arduplane.run(fleet, args.binary, args.speedup, args.defaults, args.workdir, params)
    except arduplane.FirmwareError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2


def _run_px4(fleet: FleetSpec, args) -> int:
    """--firmware px4 (sim/rig/px4.py): the same fleet and ready line, real PX4 firmware with its SIH simulator."""
    from sim.rig import px4
    if args.binary is None:
        raise SitlError("--firmware px4 needs --binary PATH (the px4 of a PX4 SITL build, e.g. "
                        "PX4-Autopilot/build/px4_sitl_default/bin/px4; docs/design/ARDUPILOT_SITL.md, PX4)")
    if args.single_port is not None or args.signing_key is not None or args.defaults is not None:
        raise SitlError("--firmware px4 sends the fleet to udp 14550 as PX4 SITL does, unsigned, with PX4's own "
                        "defaults; fix: drop --single-port / --signing-key / --defaults (use --param NAME=VALUE)")
    params = firmware_params(args.param)
    try:
        start_altitude_ok(fleet, "PX4")
        return px4.run(fleet, args.binary, args.speedup, args.workdir, params)
    except px4.FirmwareError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2


def start_altitude_ok(fleet: FleetSpec, firmware: str) -> None:
    """Real firmware takes off to the start altitude: at least 30 m."""
    for spec in fleet.aircraft:
        if not (math.isfinite(spec.start_alt_agl_m) and spec.start_alt_agl_m >= 30.0):
            raise SitlError(f"sysid {spec.sysid}: start altitude {spec.start_alt_agl_m:g} m: {firmware} takes off to "
                            "it; fix: at least 30 m")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        _check_port("--base-port", args.base_port, allow_zero=True)
        _check_port("--single-port", args.single_port, allow_zero=False)
        if args.count is not None:
            if args.count < 1:
                raise SitlError(f"--count {args.count}: must be >= 1")
            if args.count > 254:
                raise SitlError(f"--count {args.count}: at most 254 aircraft (sysids 1..254)")
            fleet = fleet_on_circle(args.count, args.type, args.altitude, load_profile(args.type))
        else:
            fleet = fleet_from_mission(args.mission)
        if args.base_port and args.base_port + PORT_STRIDE * (len(fleet.aircraft) - 1) > 65535:
            raise SitlError(f"--base-port {args.base_port}: {len(fleet.aircraft)} aircraft need ports up to "
                            f"{args.base_port + PORT_STRIDE * (len(fleet.aircraft) - 1)}; fix: a lower --base-port")
        if args.wind is not None:
            fleet.wind_speed_mps, fleet.wind_from_deg = args.wind
            if fleet.wind_speed_mps < 0:
                raise SitlError("--wind SPEED: must be >= 0 m/s")
        if args.turbulence:
            fleet.turbulence = "moderate"
        for spec in fleet.aircraft:
            if spec.type not in fleet.profiles:
                fleet.profiles[spec.type] = load_profile(spec.type)
        if args.firmware == "arduplane":
            return _run_arduplane(fleet, args)
        if args.firmware == "px4":
            return _run_px4(fleet, args)
        for type_name, profile in fleet.profiles.items():
            if not profile.get("jsbsim_model"):
                raise SitlError(f"aircraft/{type_name}.yaml: jsbsim_model: none, so the JSBSim rig cannot fly a "
                                f"{type_name}; fix: use a profile with a model (aerosonde, aerosonde_xl), add "
                                "--firmware arduplane --binary PATH, or fly the real aircraft with dscvf-gcs --connect")
        if args.binary or args.defaults or args.workdir:
            raise SitlError("--binary, --defaults and --workdir go with --firmware arduplane; fix: add it, or drop "
                            "them for the JSBSim rig")
        apply_params(fleet, args.param)
        if args.workers is not None and args.workers < 1:
            raise SitlError(f"--workers {args.workers}: must be >= 1")
        key = None if args.signing_key is None else load_signing_key(args.signing_key)
    except SigningKeyError as exc:
        print(f"{PROG}: error: --signing-key: {exc}", file=sys.stderr)
        return 2
    except SitlError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    opts = WorkerOptions(speedup=args.speedup, tcp=args.single_port is None or args.tcp, tcp_host="127.0.0.1",
                         base_port=args.base_port,
                         gcs_addr=(args.gcs_host, args.single_port) if args.single_port else None,
                         slew_commands_long=args.slew_commands_long, parent_pid=os.getpid(), signing_key=key)
    launcher = Launcher(fleet, opts, args.workers or default_workers(len(fleet.aircraft)))
    if args.exit_with_parent:
        launcher.parent_pid = os.getppid()

    def on_signal(signum, frame):
        launcher.stopping = True
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    status = 0
    try:
        ports = launcher.start()
        if not launcher.stopping:
            print(ready_line(fleet, opts, ports), flush=True)
            status = launcher.relay_until_stopped()
    except SitlError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        status = 2
    finally:
        launcher.stop()
    return status


if __name__ == "__main__":
    sys.exit(main())
