"""What the SITL rig (sim.rig) and the ground station share: MAVLink 2 signing, the rig's ports and its ready line.

Both sides import this module and nothing of each other; it imports neither (no link layer, no service, no sim),
only the standard library.

MAVLink 2 message signing: with a key, every packet a side sends is signed, and every packet it receives must carry
a valid signature (HMAC: SHA-256 of key + packet, 48 bits, with a 48-bit timestamp in 10 µs units since 2015-01-01
that may never go back per stream) - an unsigned or forged packet (a spoofed HEARTBEAT with one of our sysids, a
replay) is dropped before the registry sees it and counted. A receiver with many peers keeps ONE ReplayGuard for all
of them: a stream's (link id, sysid, compid) newest timestamp is the same whichever socket or address a packet came
from, so a signed packet replayed from a new address is as old there as on the first (one parser per peer with its own
state would take it as a new stream), and the timestamp is committed only after the signature checked (a forged
one cannot push a stream's timestamp ahead and lock the real sender out). The only unsigned message accepted is
RADIO_STATUS: SiK telemetry radios inject it themselves, unsigned (ArduPilot accepts it unsigned for the same
reason).

The key file: 64 hexadecimal characters (the 32-byte key itself), or a passphrase on its first line, whose SHA-256
is the key - the convention of MAVProxy's `signing setup` and Mission Planner, so a key set on an autopilot with
either is used here with the same passphrase. The key is never written to the run folder or the log.

The rig's ports (like ArduPilot SITL instances): instance i (the i-th aircraft, 0-based) serves TCP on
base + PORT_STRIDE*i, base = `--base-port` (DEFAULT_BASE_PORT). Its ready line, exactly one line on stdout once
every aircraft flies (the fields always in this order, separated by "; "):

    dscvf-sitl: <N> aircraft ready; sysids: 1,2,3; GCS: udpin:0.0.0.0:14550; tcp: 127.0.0.1:5760,...; speedup: 10

`GCS:` is the pymavlink URL of the GCS side of `--single-port`, or `none`; `tcp:` host:port per aircraft in sysid
order, or `none`; `speedup:` a number or `max`. A launcher waits for a line starting with READY_PREFIX and containing
READY_MARK (parse_ready_line).
"""
from __future__ import annotations

import hashlib
import hmac
import threading
import time
from pathlib import Path

# ---------------------------------------------------------------- MAVLink 2 signing
SIGNING_KEY_BYTES = 32
SIGNING_EPOCH_S = 1420070400             # MAVLink signing timestamps count from 2015-01-01 00:00 UTC
MSG_ID_RADIO_STATUS = 109
UNSIGNED_ALLOWED = frozenset({MSG_ID_RADIO_STATUS})


class SigningKeyError(ValueError):
    """A signing key file that cannot be used (missing, empty, unreadable)."""


def load_signing_key(path) -> bytes:
    """The 32-byte key from a key file (see the module docstring)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SigningKeyError(f"signing key file {str(p)!r} does not exist; give a file holding the passphrase "
                              f"(or 64 hex characters) that was set on the autopilots") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningKeyError(f"signing key file {str(p)!r} cannot be read ({exc}); give a text file holding the "
                              f"passphrase (or 64 hex characters)") from None
    line = text.splitlines()[0].strip() if text.strip() else ""
    if not line:
        raise SigningKeyError(f"signing key file {str(p)!r} is empty; put the passphrase (or 64 hex characters) "
                              f"on its first line")
    if len(line) == 2 * SIGNING_KEY_BYTES:
        try:
            return bytes.fromhex(line)
        except ValueError:
            pass                              # 64 characters that are not hex: a passphrase
    return hashlib.sha256(line.encode("utf-8")).digest()


def signing_timestamp_now() -> int:
    """The signing timestamp of now (10 µs units since 2015-01-01)."""
    return int((time.time() - SIGNING_EPOCH_S) * 1e5)


def _allow_unsigned(_mav, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ALLOWED


def apply_signing(mav, key: bytes, sign_outgoing: bool, link_id: int = 0) -> None:
    """Set up a pymavlink MAVLink object: check every incoming packet's signature (unsigned ones rejected but for
    UNSIGNED_ALLOWED) and, with sign_outgoing, sign what it packs."""
    if len(key) != SIGNING_KEY_BYTES:
        raise SigningKeyError(f"a MAVLink signing key is {SIGNING_KEY_BYTES} bytes (got {len(key)})")
    mav.signing.secret_key = bytes(key)
    mav.signing.link_id = int(link_id) & 0xFF
    mav.signing.sign_outgoing = bool(sign_outgoing)
    mav.signing.timestamp = signing_timestamp_now()
    mav.signing.allow_unsigned_callback = _allow_unsigned


NEW_STREAM_WINDOW = 60 * 100_000          # a stream never heard before may start at most 1 min behind now (MAVLink)


class ReplayGuard:
    """The signature and timestamp check of every parser of one receiver (module docstring); thread-safe. Use it as
    the parsers' check_signature (mav.new_parser)."""

    def __init__(self, key: bytes):
        if len(key) != SIGNING_KEY_BYTES:
            raise SigningKeyError(f"a MAVLink signing key is {SIGNING_KEY_BYTES} bytes (got {len(key)})")
        self._key = bytes(key)
        self._streams: dict[tuple, int] = {}
        self._lock = threading.Lock()
        self.replays = 0            # well-signed packets refused for their timestamp (replayed or too old)

    def check(self, msgbuf, src_system: int, src_component: int) -> bool:
        packet = bytes(msgbuf)
        digest = hashlib.sha256(self._key + packet[:-6]).digest()[:6]
        if not hmac.compare_digest(digest, packet[-6:]):
            return False
        stamp = int.from_bytes(packet[-12:-6], "little")
        stream = (packet[-13], int(src_system), int(src_component))
        with self._lock:
            last = self._streams.get(stream)
            fresh = stamp > last if last is not None else stamp + NEW_STREAM_WINDOW >= signing_timestamp_now()
            if not fresh:
                self.replays += 1
                return False
            self._streams[stream] = stamp
        return True


# ---------------------------------------------------------------- the rig's ports and ready line
RIG_PROG = "dscvf-sitl"
DEFAULT_BASE_PORT = 5760                 # TCP port of instance 0
PORT_STRIDE = 10                         # instance i: base + PORT_STRIDE * i
READY_PREFIX = f"{RIG_PROG}: "
READY_MARK = " aircraft ready; "


def ready_line(sysids, gcs_url: str | None, tcp: list[str] | None, speedup: float) -> str:
    """The rig's ready line: sysids in order, the GCS URL of --single-port (None: `none`), host:port per aircraft in
    sysid order (None: TCP off, `none`), the speed-up (<= 0: `max`)."""
    sysids = list(sysids)
    gcs = gcs_url if gcs_url else "none"
    tcp_text = ",".join(tcp) if tcp is not None else "none"
    speed = "max" if speedup <= 0 else f"{speedup:g}"
    return (f"{READY_PREFIX}{len(sysids)}{READY_MARK}sysids: {','.join(map(str, sysids))}; GCS: {gcs}; "
            f"tcp: {tcp_text}; speedup: {speed}")


def parse_ready_line(line: str) -> dict | None:
    """{"count", "sysids", "gcs", "tcp", "speedup"} from the ready line; None for any other line."""
    line = line.strip()
    if not line.startswith(READY_PREFIX) or READY_MARK not in line:
        return None
    head, rest = line.split(READY_MARK, 1)
    fields = dict(item.split(": ", 1) for item in rest.split("; ") if ": " in item)
    gcs = fields.get("GCS", "none")
    tcp = fields.get("tcp", "none")
    return {"count": int(head[len(READY_PREFIX):]),
            "sysids": [int(s) for s in fields.get("sysids", "").split(",") if s],
            "gcs": None if gcs == "none" else gcs,
            "tcp": [] if tcp == "none" else tcp.split(","),
            "speedup": fields.get("speedup")}
