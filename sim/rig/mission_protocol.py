"""The MAVLink mission protocol of one rig aircraft: mission, fence and rally lists, as ArduPilot answers it.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT seq 0 .. count-1 -> MISSION_ITEM_INT (or MISSION_ITEM) each ->
MISSION_ACK ACCEPTED, and the list replaces the stored one; count 0 clears it. Download: MISSION_REQUEST_LIST ->
MISSION_COUNT -> MISSION_REQUEST_INT (MISSION_ITEM_INT) or MISSION_REQUEST (MISSION_ITEM) per seq. MISSION_CLEAR_ALL
empties one list. The answers are the firmware's (libraries/GCS_MAVLink/MissionItemProtocol.cpp):
- an item whose seq is not the one requested: MISSION_ACK INVALID_SEQUENCE, the upload goes on;
- an item when no upload is under way: ERROR;
- a second GCS starting an upload, or any download during an upload: DENIED;
- a request for a seq past the end: MISSION_COUNT (the real size), then INVALID_SEQUENCE.
Item 0 of the MISSION list is home, as ArduPilot keeps it: a download always sends the aircraft's home there and
an empty mission has count 1. The lists are stored only: the rig flies no AUTO mission, fence or rally point.
"""
from __future__ import annotations

from typing import Callable

MISSION, FENCE, RALLY = 0, 1, 2
MISSION_TYPES = (MISSION, FENCE, RALLY)
MISSION_TYPE_ALL = 255

# MAV_MISSION_RESULT
ACCEPTED, ERROR, UNSUPPORTED, NO_SPACE, INVALID_SEQUENCE, DENIED = 0, 1, 3, 4, 13, 14

MAX_ITEMS = {MISSION: 724, FENCE: 84, RALLY: 10}     # ArduPlane SITL's storage, about
CMD_NAV_WAYPOINT = 16
FRAME_GLOBAL = 0
# frames whose x/y are latitude/longitude: MISSION_ITEM carries degrees, MISSION_ITEM_INT degE7
GLOBAL_FRAMES = (0, 3, 5, 6, 10, 11)

ITEM_FIELDS = ("frame", "command", "current", "autocontinue", "param1", "param2", "param3", "param4", "x", "y", "z")


def item_from_message(msg) -> dict:
    """A MISSION_ITEM_INT's fields (a float MISSION_ITEM converted as ArduPilot does: degrees to degE7)."""
    item = {name: getattr(msg, name) for name in ITEM_FIELDS}
    if msg.get_type() == "MISSION_ITEM" and item["frame"] in GLOBAL_FRAMES:
        item["x"], item["y"] = int(round(item["x"] * 1e7)), int(round(item["y"] * 1e7))
    else:
        item["x"], item["y"] = int(item["x"]), int(item["y"])
    return item


class MissionProtocol:
    """Stored lists and the upload state of one aircraft. `mav` is its pymavlink MAVLink object; `home` returns
    (lat_deg, lon_deg, alt_amsl_m)."""

    def __init__(self, mav, home: Callable[[], tuple[float, float, float]]):
        self.mav = mav
        self._home = home
        self.lists: dict[int, list[dict]] = {kind: [] for kind in MISSION_TYPES}
        self._upload: dict | None = None        # {"type", "count", "items", "next", "source"}

    def handle(self, msg) -> bool:
        """Process a mission-protocol message; False if it is none."""
        handler = {"MISSION_COUNT": self._count, "MISSION_REQUEST_LIST": self._request_list,
                   "MISSION_REQUEST_INT": self._request, "MISSION_REQUEST": self._request,
                   "MISSION_ITEM_INT": self._item, "MISSION_ITEM": self._item,
                   "MISSION_CLEAR_ALL": self._clear_all, "MISSION_ACK": lambda m: None}.get(msg.get_type())
        if handler is None:
            return False
        handler(msg)
        return True

    def items(self, kind: int) -> list[dict]:
        """What a download of this list returns (MISSION: home at seq 0)."""
        stored = self.lists[kind]
        if kind != MISSION:
            return stored
        lat, lon, alt = self._home()
        home = {"frame": FRAME_GLOBAL, "command": CMD_NAV_WAYPOINT, "current": 0, "autocontinue": 1,
                "param1": 0.0, "param2": 0.0, "param3": 0.0, "param4": 0.0,
                "x": int(round(lat * 1e7)), "y": int(round(lon * 1e7)), "z": float(alt)}
        return [home, *stored[1:]]

    # ---------------------------------------------------------------- answers
    def _ack(self, msg, kind: int, result: int) -> None:
        self.mav.mission_ack_send(msg.get_srcSystem(), msg.get_srcComponent(), result, kind)

    @staticmethod
    def _source(msg) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    def _type(self, msg) -> int | None:
        kind = int(getattr(msg, "mission_type", MISSION))
        if kind not in MISSION_TYPES:
            self._ack(msg, kind, UNSUPPORTED)
            return None
        return kind

    def _send_request(self) -> None:
        upload = self._upload
        self.mav.mission_request_int_send(upload["source"][0], upload["source"][1], upload["next"], upload["type"])

    def _count(self, msg) -> None:
        kind = self._type(msg)
        if kind is None:
            return
        if self._upload is not None and self._upload["source"] != self._source(msg):
            self._ack(msg, kind, DENIED)
            return
        self._upload = None                     # the same GCS may restart its upload
        if msg.count > MAX_ITEMS[kind]:
            self._ack(msg, kind, NO_SPACE)
            return
        if msg.count == 0:
            self.lists[kind] = []
            self._ack(msg, kind, ACCEPTED)
            return
        self._upload = {"type": kind, "count": int(msg.count), "items": [], "next": 0, "source": self._source(msg)}
        self._send_request()

    def _item(self, msg) -> None:
        kind = self._type(msg)
        if kind is None:
            return
        upload = self._upload
        if upload is None or upload["type"] != kind:
            self._ack(msg, kind, ERROR)
            return
        if msg.seq != upload["next"]:
            self._ack(msg, kind, INVALID_SEQUENCE)
            return
        if self._source(msg) != upload["source"]:
            self._ack(msg, kind, DENIED)
            return
        upload["items"].append(item_from_message(msg))
        upload["next"] += 1
        if upload["next"] < upload["count"]:
            self._send_request()
            return
        self.lists[kind] = upload["items"]
        self._upload = None
        self._ack(msg, kind, ACCEPTED)

    def _readable(self, msg):
        """The list a download asks for, or None (unknown type, or DENIED while an upload is under way)."""
        kind = self._type(msg)
        if kind is not None and self._upload is not None:
            self._ack(msg, kind, DENIED)
            return None
        return kind

    def _request_list(self, msg) -> None:
        kind = self._readable(msg)
        if kind is None:
            return
        self.mav.mission_count_send(msg.get_srcSystem(), msg.get_srcComponent(), len(self.items(kind)), kind)

    def _request(self, msg) -> None:
        kind = self._readable(msg)
        if kind is None:
            return
        items = self.items(kind)
        if not 0 <= msg.seq < len(items):
            self.mav.mission_count_send(msg.get_srcSystem(), msg.get_srcComponent(), len(items), kind)
            self._ack(msg, kind, INVALID_SEQUENCE)
            return
        item = items[msg.seq]
        target = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.get_type() == "MISSION_REQUEST_INT":
            self.mav.mission_item_int_send(*target, msg.seq, item["frame"], item["command"], item["current"],
                                           item["autocontinue"], item["param1"], item["param2"], item["param3"],
                                           item["param4"], item["x"], item["y"], item["z"], kind)
            return
        scale = 1e-7 if item["frame"] in GLOBAL_FRAMES else 1.0
        self.mav.mission_item_send(*target, msg.seq, item["frame"], item["command"], item["current"],
                                   item["autocontinue"], item["param1"], item["param2"], item["param3"],
                                   item["param4"], item["x"] * scale, item["y"] * scale, item["z"], kind)

    def _clear_all(self, msg) -> None:
        kind = int(getattr(msg, "mission_type", MISSION))
        if kind == MISSION_TYPE_ALL:
            kinds = MISSION_TYPES
        elif kind in MISSION_TYPES:
            kinds = (kind,)
        else:
            self._ack(msg, kind, UNSUPPORTED)
            return
        if self._upload is not None and self._upload["source"] != self._source(msg):
            self._ack(msg, kind, DENIED)
            return
        self._upload = None
        for each in kinds:
            self.lists[each] = []
        self._ack(msg, kind, ACCEPTED)
