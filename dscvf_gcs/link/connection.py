"""One MAVLink transport from a pymavlink-style URL: udpin / udp, udpout, tcp (client, reconnecting), tcpin, and
serial (a telemetry radio or an autopilot's USB port: serial:DEVICE:BAUD, or pymavlink's DEVICE,BAUD; reopened when
the device comes back after an unplug; POSIX only).

Unlike pymavlink's mavudp, every packet is returned with the address it came from and parsed by a parser of
its own per peer (needed for duplicate-sysid detection, AUTOPILOT_MAVLINK.md Identity), and a packet can be
sent to one peer only (the one a vehicle was heard from) instead of every peer.

Receive time: each packet comes with the wall time (time.time()) it reached this host. On Linux a UDP datagram's is the
kernel's receive stamp (SO_TIMESTAMPNS), so a receiver thread that runs late (the GIL held by the control loop) does not
make old positions look fresh (docs/design/decisions/arrival-stamps.md). On a tcp stream it is the kernel's stamp of the
newest segment in a read (the older packets of a backlog look a little fresher than they are); elsewhere (serial, other
systems) the read time.
"""

import os
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass

from dscvf_gcs.link.mav import new_parser

_KINDS = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpin": "tcpin"}
_URL_HELP = ("use udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or serial:DEVICE:BAUD "
             "(pymavlink syntax; DEVICE,BAUD also works)")
PEER_ALIVE_S = 10.0       # a udpin peer silent for longer gets no broadcasts
TCP_RETRY_S = 1.0
SERIAL_RETRY_S = 1.0
UDP_RCVBUF_BYTES = 4 << 20   # a fleet's telemetry in bursts (a sped-up SITL, a busy host): the default ~200 KB
                             # overflowed (decisions/arrival-stamps.md); the kernel caps it at net.core.rmem_max
UDP_DRAIN_MAX = 64            # datagrams read per wake-up (one select, then non-blocking reads: fewer GIL hand-offs)
# Linux's SO_TIMESTAMPNS (asm-generic value; Python does not export it): a (sec, nsec) receive stamp per datagram
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35) if sys.platform.startswith("linux") else None
_TIMESPEC = struct.Struct("@qq")
_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)
STAMP_SANITY_S = 5.0          # a kernel stamp this far from time.time() is not trusted (read time instead)
SERIAL_DEFAULT_BAUD = 57600    # SiK telemetry radios
SERIAL_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000, 1500000, 2000000)


def _stamp_socket(sock) -> bool:
    """Ask the kernel to stamp what this socket receives (module docstring); False where it cannot."""
    if SO_TIMESTAMPNS is None:
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        return True
    except OSError:
        return False


def _kernel_stamp(ancillary) -> float:
    """The SO_TIMESTAMPNS stamp of one datagram as time.time() would give it; the read time when absent or absurd."""
    now = time.time()
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(data)
            stamp = sec + nsec * 1e-9
            return stamp if abs(now - stamp) < STAMP_SANITY_S else now
    return now


@dataclass(frozen=True)
class LinkUrl:
    kind: str
    host: str
    port: int
    text: str


def _parse_serial(url: str) -> LinkUrl:
    text = str(url)
    body = text[len("serial:"):] if text.startswith("serial:") else text
    device, sep, baud_text = body.rpartition("," if "," in body else ":")
    if not sep:
        device, baud_text = body, str(SERIAL_DEFAULT_BAUD)
    if not device:
        raise ValueError(f"connection URL {url!r}: no serial device; {_URL_HELP}")
    try:
        baud = int(baud_text)
    except ValueError:
        raise ValueError(f"connection URL {url!r}: baud rate {baud_text!r} is not a number; {_URL_HELP}") from None
    if baud not in SERIAL_BAUDS:
        raise ValueError(f"connection URL {url!r}: baud rate {baud} is not one of {SERIAL_BAUDS} "
                         f"(a SiK radio's default is {SERIAL_DEFAULT_BAUD})")
    return LinkUrl(kind="serial", host=device, port=baud, text=text)


def parse_url(url: str) -> LinkUrl:
    text = str(url)
    if text.startswith("serial:") or text.startswith("/dev/") or text.upper().startswith("COM"):
        return _parse_serial(text)
    parts = text.split(":")
    if len(parts) != 3 or parts[0] not in _KINDS:
        raise ValueError(f"connection URL {url!r} is not supported: {_URL_HELP}")
    try:
        port = int(parts[2])
    except ValueError:
        raise ValueError(f"connection URL {url!r}: port {parts[2]!r} is not a number; {_URL_HELP}") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"connection URL {url!r}: port {port} is outside 0..65535")
    return LinkUrl(kind=_KINDS[parts[0]], host=parts[1] or "0.0.0.0", port=port, text=str(url))


class Connection:
    """Sockets of one URL. receive() and send() may be called from different threads."""

    def __init__(self, url: str, index: int = 0, signing_key: bytes | None = None, signing_guard=None):
        self.url = parse_url(url)
        self.index = index
        self.signing_key = signing_key          # MAVLink 2 signing: every peer's parser checks signatures ...
        self.signing_guard = signing_guard      # ... against one replay guard (protocol.ReplayGuard), if given
        self._udp: socket.socket | None = None
        self._listen: socket.socket | None = None
        self._tcp: dict[tuple, socket.socket] = {}   # peer address -> stream socket
        self._parsers: dict[tuple, object] = {}
        self.peers_last_rx: dict[tuple, float] = {}
        self._tcp_next_try_s = 0.0
        self._serial_fd: int | None = None
        self._serial_next_try_s = 0.0
        self.connects = 0        # successful (re)connections of a tcp client
        self.connect_error = ""  # why the last tcp connect failed (e.g. "Connection refused"), "" once connected
        self.closed = False
        self.kernel_stamps = False   # UDP datagrams carry the kernel's receive time (module docstring)
        self.muted = False           # a listening standby (station/standby.py): send() sends nothing, counts it
        self.muted_packets = 0

    # -- lifecycle ---------------------------------------------------------------------------------------
    def open(self) -> None:
        kind, host, port = self.url.kind, self.url.host, self.url.port
        if kind == "udpin":
            self._udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._udp.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_BYTES)
            self._udp.bind((host, port))
            self._enable_stamps()
        elif kind == "udpout":
            self._udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_BYTES)
            self._udp.bind(("0.0.0.0", 0))
            self._enable_stamps()
            self.peers_last_rx[(socket.gethostbyname(host), port)] = 0.0
        elif kind == "serial":
            self._try_serial_open(first=True)
        elif kind == "tcpin":
            self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listen.bind((host, port))
            self._listen.listen(8)
        else:
            self._try_tcp_connect()

    def _enable_stamps(self) -> None:
        self.kernel_stamps = _stamp_socket(self._udp)

    def _try_serial_open(self, first: bool = False) -> None:
        """Open the device raw at the URL's baud rate; a missing device is retried (a radio plugged in later)."""
        now = time.monotonic()
        if self._serial_fd is not None or (now < self._serial_next_try_s and not first):
            return
        self._serial_next_try_s = now + SERIAL_RETRY_S
        try:
            import termios
            import tty
        except ImportError:
            raise ValueError(f"connection URL {self.url.text!r}: serial links need a POSIX system (termios)") from None
        try:
            fd = os.open(self.url.host, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            if first and not os.path.exists(self.url.host):
                raise ValueError(f"connection URL {self.url.text!r}: no device {self.url.host}; plug the radio in "
                                 "or fix the name (e.g. /dev/ttyUSB0 for a SiK radio, /dev/ttyACM0 for an "
                                 "autopilot's USB port)") from None
            if first:
                raise ValueError(f"connection URL {self.url.text!r}: cannot open {self.url.host}: {exc.strerror}; "
                                 "check the device name and that you may read and write it (e.g. the dialout "
                                 "group)") from None
            return
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{self.url.port}")
            attrs[4] = attrs[5] = speed            # ispeed, ospeed
            attrs[2] &= ~(termios.CRTSCTS if hasattr(termios, "CRTSCTS") else 0)   # no hardware flow control
            attrs[2] |= termios.CLOCAL | termios.CREAD
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (termios.error, AttributeError, OSError) as exc:
            os.close(fd)
            raise ValueError(f"connection URL {self.url.text!r}: {self.url.host} is not a serial device or does "
                             f"not take {self.url.port} baud ({exc})") from None
        self._serial_fd = fd
        self._parsers.pop(self._serial_addr, None)
        self.connects += 1

    @property
    def _serial_addr(self) -> tuple:
        return (self.url.host, self.url.port)

    def _drop_serial(self) -> None:
        if self._serial_fd is not None:
            try:
                os.close(self._serial_fd)
            except OSError:
                pass
        self._serial_fd = None
        self._parsers.pop(self._serial_addr, None)

    def local_port(self) -> int:
        sock = self._udp or self._listen
        return sock.getsockname()[1] if sock else 0

    def close(self) -> None:
        self.closed = True
        for sock in [self._udp, self._listen, *self._tcp.values()]:
            if sock is not None:
                try:
                    sock.close()
                except OSError:
                    pass
        self._tcp.clear()
        self._drop_serial()

    def _try_tcp_connect(self) -> None:
        now = time.monotonic()
        if self._tcp or now < self._tcp_next_try_s:
            return
        self._tcp_next_try_s = now + TCP_RETRY_S
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.settimeout(1.0)
        try:
            sock.connect((self.url.host, self.url.port))
        except OSError as exc:
            self.connect_error = exc.strerror or type(exc).__name__
            sock.close()
            return
        self.connect_error = ""
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(None)
        _stamp_socket(sock)
        addr = (self.url.host, self.url.port)
        self._tcp[addr] = sock
        self._parsers.pop(addr, None)
        self.connects += 1

    def _drop_tcp(self, addr) -> None:
        sock = self._tcp.pop(addr, None)
        if sock is not None:
            sock.close()
        self._parsers.pop(addr, None)

    # -- receive -----------------------------------------------------------------------------------------
    def receive(self, timeout_s: float) -> list[tuple[tuple, object, float]]:
        """Wait up to timeout_s; return [(peer address, message, receive wall time)] incl. MAVLink_bad_data for
        garbage/bad CRC. A ready UDP socket is drained (up to UDP_DRAIN_MAX datagrams) in one call."""
        if self.closed:
            time.sleep(timeout_s)
            return []
        if self.url.kind == "tcp":
            self._try_tcp_connect()
        if self.url.kind == "serial":
            return self._receive_serial(timeout_s)
        socks = [s for s in [self._udp, self._listen, *self._tcp.values()] if s is not None]
        if not socks:
            time.sleep(min(timeout_s, 0.1))
            return []
        try:
            ready, _, _ = select.select(socks, [], [], timeout_s)
        except (OSError, ValueError):
            return []
        out = []
        for sock in ready:
            for addr, data, wall_s in self._read(sock):
                out.extend((addr, msg, wall_s) for msg in self._parse(addr, data))
        return out

    def _receive_serial(self, timeout_s: float) -> list:
        self._try_serial_open()
        fd = self._serial_fd
        if fd is None:
            time.sleep(min(timeout_s, 0.1))
            return []
        try:
            ready, _, _ = select.select([fd], [], [], timeout_s)
            data = os.read(fd, 65535) if ready else b""
        except BlockingIOError:
            return []
        except OSError:                     # unplugged (EIO / ENXIO): reopen later
            self._drop_serial()
            return []
        if ready and not data:              # end of file: the other side of a pty closed; a radio went away
            self._drop_serial()
            return []
        wall_s = time.time()
        return [(self._serial_addr, msg, wall_s) for msg in self._parse(self._serial_addr, data)] if data else []

    def _read_udp(self) -> list[tuple[tuple, bytes, float]]:
        """The datagrams waiting on the UDP socket (select said one is there), each with its stamp. The reads do not
        wait (the socket stays blocking for send()): a datagram the kernel drops after select (bad checksum) must not
        park the receiver."""
        out = []
        flags = _DONTWAIT
        for _ in range(UDP_DRAIN_MAX):
            try:
                if self.kernel_stamps:
                    data, ancillary, _, addr = self._udp.recvmsg(65535, 64, flags)
                    out.append((addr, data, _kernel_stamp(ancillary)))
                else:
                    data, addr = self._udp.recvfrom(65535, flags)
                    out.append((addr, data, time.time()))
            except (BlockingIOError, InterruptedError):
                break
            except OSError:                  # e.g. ICMP port unreachable on udpout: keep what was read
                break
            if not flags:                    # no MSG_DONTWAIT here (Windows): one datagram per select
                break
        return out

    def _read(self, sock) -> list[tuple[tuple, bytes, float]]:
        try:
            if sock is self._udp:
                return self._read_udp()
            if sock is self._listen:
                client, addr = sock.accept()
                client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                _stamp_socket(client)
                self._tcp[addr] = client
                return []
            addr = next(a for a, s in self._tcp.items() if s is sock)
            if SO_TIMESTAMPNS is not None:
                data, ancillary, _, _ = sock.recvmsg(65535, 64)
                wall_s = _kernel_stamp(ancillary)
            else:
                data, wall_s = sock.recv(65535), time.time()
        except (OSError, StopIteration):
            self._drop_peer_of(sock)
            return []
        if not data:   # orderly close by the peer
            self._drop_peer_of(sock)
            return []
        return [(addr, data, wall_s)]

    def _drop_peer_of(self, sock) -> None:
        for addr, s in list(self._tcp.items()):
            if s is sock:
                self._drop_tcp(addr)

    def _parse(self, addr, data: bytes) -> list:
        parser = self._parsers.get(addr)
        if parser is None:
            parser = self._parsers[addr] = new_parser(self.signing_key, self.signing_guard)
        self.peers_last_rx[addr] = time.monotonic()
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception as exc:  # pymavlink can raise on pathological input; never let it kill the receiver
            self._parsers[addr] = new_parser(self.signing_key, self.signing_guard)
            return [_Garbage(data, f"parser error: {exc}")]
        return msgs

    # -- send --------------------------------------------------------------------------------------------
    def peers(self) -> list[tuple]:
        if self.url.kind == "serial":
            return [self._serial_addr] if self._serial_fd is not None else []
        if self.url.kind in ("tcp", "tcpin"):
            return list(self._tcp)
        if self.url.kind == "udpout":
            return list(self.peers_last_rx)
        now = time.monotonic()
        return [a for a, t in self.peers_last_rx.items() if now - t < PEER_ALIVE_S]

    def send(self, buf: bytes, addr: tuple | None = None) -> bool:
        """Send to one peer (addr) or to every live peer (addr None). Returns False if nothing was sent (always
        while muted: every packet of the link passes here)."""
        if self.muted:
            self.muted_packets += 1
            return False
        targets = [addr] if addr is not None else self.peers()
        sent = False
        for target in targets:
            try:
                if self.url.kind == "serial":
                    if self._serial_fd is None:
                        continue
                    view = memoryview(buf)
                    deadline = time.monotonic() + 0.5
                    while view:                      # a slow radio: wait for room, at most 0.5 s per packet
                        try:
                            view = view[os.write(self._serial_fd, view):]
                        except BlockingIOError:
                            if time.monotonic() > deadline:
                                break
                            select.select([], [self._serial_fd], [], 0.05)
                    sent = sent or not view
                elif self._udp is not None:
                    self._udp.sendto(buf, target)
                    sent = True
                elif target in self._tcp:
                    self._tcp[target].sendall(buf)
                    sent = True
            except OSError:
                if self.url.kind == "serial":
                    self._drop_serial()
                if target in self._tcp:
                    self._drop_tcp(target)
        return sent


class _Garbage:
    """Stand-in for MAVLink_bad_data when the parser itself failed."""

    def __init__(self, data: bytes, reason: str):
        self.data = data
        self.reason = reason

    def get_type(self) -> str:
        return "BAD_DATA"
