"""pymavlink import point for the link layer: MAVLink 2, ardupilotmega dialect (AUTOPILOT_MAVLINK.md, Identity).

Everything in dscvf_gcs.link imports pymavlink through this module so that MAVLINK20 is set first.
"""

import os
import threading

os.environ.setdefault("MAVLINK20", "1")

from dscvf_gcs.field.physics import G_MPS2 as GRAVITY_MPS2  # noqa: E402, F401  (the link's name for g)
from dscvf_gcs.protocol import apply_signing  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

GCS_SYSID = 255
GCS_COMPID = 190  # MAV_COMP_ID_MISSIONPLANNER

# HEARTBEAT fields (numeric: pymavlink's enums are not complete for every release)
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_STATE_ACTIVE = 4

# HEARTBEAT.type values that are not vehicles (GCS, companions, payloads, peripherals): never registered.
NON_VEHICLE_TYPES = frozenset({6, 18, 26, 27, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42})

# COMMAND_ACK.result (handled numerically, AUTOPILOT_MAVLINK.md ACKs)
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_RESULT_IN_PROGRESS = 5
MAV_RESULT_CANCELLED = 6
RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                5: "IN_PROGRESS", 6: "CANCELLED", 7: "COMMAND_LONG_ONLY", 8: "COMMAND_INT_ONLY",
                9: "UNSUPPORTED_MAV_FRAME"}

# Command ids
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_CHANGE_ALTITUDE = 186
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_GUIDED_CHANGE_SPEED = 43000
MAV_CMD_GUIDED_CHANGE_ALTITUDE = 43001
MAV_CMD_GUIDED_CHANGE_HEADING = 43002

MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6


def result_name(result: int | None) -> str:
    if result is None:
        return "NO_ACK"
    return RESULT_NAMES.get(int(result), f"RESULT_{int(result)}")


def message_id(name: str) -> int:
    """MAVLink message id from its name (e.g. 'GLOBAL_POSITION_INT'); clear error for a typo."""
    key = "MAVLINK_MSG_ID_" + str(name).upper()
    if not hasattr(mavlink, key):
        raise ValueError(f"unknown MAVLink message name {name!r} in rates_hz: use names such as "
                         f"'GLOBAL_POSITION_INT', 'ATTITUDE', 'VFR_HUD', 'SYS_STATUS'")
    return int(getattr(mavlink, key))


class Encoder:
    """Thread-safe packer for the GCS identity (sysid 255, comp 190): one sequence counter for all links; with a
    signing key every packet is signed (dscvf_gcs/protocol.py), one increasing timestamp for all links."""

    def __init__(self, sysid: int = GCS_SYSID, compid: int = GCS_COMPID, signing_key: bytes | None = None):
        self._mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if signing_key is not None:
            apply_signing(self._mav, signing_key, sign_outgoing=True)
        self._lock = threading.Lock()

    def pack(self, msg) -> bytes:
        with self._lock:
            buf = msg.pack(self._mav)
            self._mav.seq = (self._mav.seq + 1) % 256
        return bytes(buf)


def new_parser(signing_key: bytes | None = None, guard=None):
    """A fresh MAVLink parser that reports bad CRC / garbage as MAVLink_bad_data instead of raising; with a
    signing key, unsigned and badly signed packets too (reason 'Invalid signature', dscvf_gcs/protocol.py).
    guard: the receiver's protocol.ReplayGuard, shared by all its parsers (replays across peers)."""
    parser = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
    parser.robust_parsing = True
    if signing_key is not None:
        apply_signing(parser, signing_key, sign_outgoing=False)
        if guard is not None:
            parser.check_signature = guard.check
    return parser
