"""MAVLink 2 message signing: the shared secret key, and a pymavlink MAVLink object set up to sign and to check.

With a key, every packet the GCS sends is signed, and every packet it receives must carry a valid signature (HMAC:
SHA-256 of key + packet, 48 bits, with a 48-bit timestamp in 10 µs units since 2015-01-01 that may never go back
per stream) - an unsigned or forged packet (a spoofed HEARTBEAT with one of our sysids, a replay) is dropped before
the registry sees it and counted. The only unsigned message accepted is RADIO_STATUS: SiK telemetry radios inject
it themselves, unsigned (ArduPilot accepts it unsigned for the same reason).

The key file: 64 hexadecimal characters (the 32-byte key itself), or a passphrase on its first line, whose SHA-256
is the key - the convention of MAVProxy's `signing setup` and Mission Planner, so a key set on an autopilot with
either is used here with the same passphrase. The key is never written to the run folder or the log.
"""
from __future__ import annotations

import hashlib
import time
from pathlib import Path

KEY_BYTES = 32
EPOCH_2015_S = 1420070400                 # MAVLink signing timestamps count from 2015-01-01 00:00 UTC
MSG_ID_RADIO_STATUS = 109
UNSIGNED_ALLOWED = frozenset({MSG_ID_RADIO_STATUS})


class SigningKeyError(ValueError):
    """A signing key file that cannot be used (missing, empty, unreadable)."""


def load_key(path) -> bytes:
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
    if len(line) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(line)
        except ValueError:
            pass                              # 64 characters that are not hex: a passphrase
    return hashlib.sha256(line.encode("utf-8")).digest()


def timestamp_now() -> int:
    """The signing timestamp of now (10 µs units since 2015-01-01)."""
    return int((time.time() - EPOCH_2015_S) * 1e5)


def _allow_unsigned(_mav, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ALLOWED


def apply(mav, key: bytes, sign_outgoing: bool, link_id: int = 0) -> None:
    """Set up a pymavlink MAVLink object: check every incoming packet's signature (unsigned ones rejected but for
    UNSIGNED_ALLOWED) and, with sign_outgoing, sign what it packs."""
    if len(key) != KEY_BYTES:
        raise SigningKeyError(f"a MAVLink signing key is {KEY_BYTES} bytes (got {len(key)})")
    mav.signing.secret_key = bytes(key)
    mav.signing.link_id = int(link_id) & 0xFF
    mav.signing.sign_outgoing = bool(sign_outgoing)
    mav.signing.timestamp = timestamp_now()
    mav.signing.allow_unsigned_callback = _allow_unsigned
