"""Why no aircraft of the mission was heard on the --connect links, as one line with the fix: nothing listening
(a tcp URL refused), connected but silent, packets but no vehicle heartbeat, or only vehicles of other sysids (the
parameter that sets the sysid named for that autopilot and version)."""
from __future__ import annotations

import time

from dscvf_gcs.link import mav

MSG_ID_AUTOPILOT_VERSION = 148
CMD_REQUEST_MESSAGE = 512
VERSION_WAIT_WALL_S = 2.0            # for the AUTOPILOT_VERSION of the sysids heard instead


def sysid_param(flavour: str, version: tuple | None) -> str:
    """The autopilot parameter that sets its MAVLink system id: MAV_SYS_ID on PX4; on ArduPilot SYSID_THISMAV,
    renamed MAV_SYSID in 4.7 (both named when the version is unknown)."""
    if flavour == "px4":
        return "MAV_SYS_ID"
    if version is None:
        return "SYSID_THISMAV (MAV_SYSID on ArduPilot 4.7 and later)"
    return "MAV_SYSID" if tuple(version[:2]) >= (4, 7) else "SYSID_THISMAV"


def request_versions(link, sysids) -> None:
    """Ask each heard sysid for its AUTOPILOT_VERSION (REQUEST_MESSAGE 148) on every link, and wait for them a
    moment; the registry keeps the answers (unknown_versions)."""
    registry = link.registry
    for sysid in sysids:
        link.broadcast(mav.mavlink.MAVLink_command_long_message(int(sysid), 1, CMD_REQUEST_MESSAGE, 0,
                                                                MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
    deadline = time.monotonic() + VERSION_WAIT_WALL_S
    while time.monotonic() < deadline and not set(sysids) <= set(registry.unknown_versions):
        time.sleep(0.05)


def nobody_heard(link, sysids, waited_s: float, urls) -> str:
    """The one-line reason and fix when no mission aircraft was heard within waited_s on urls."""
    stats = link.stats()
    registry = link.registry
    others = sorted(set(registry.sysids()) | set(stats.get("unknown_sysids", {})))
    if stats["packets_rx"] == 0:
        refused = [(c.url.text, c.connect_error) for c in link.connections if getattr(c, "connect_error", "")]
        if refused:
            where = ", ".join(f"{url} ({error.lower()})" for url, error in refused)
            return (f"cannot connect to {where}: nothing listens there, tried for {waited_s:.0f} s. Fix: start the "
                    "autopilot or SITL first (ArduPilot SITL: SERIAL0 on tcp 5760 + 10 x instance), or correct the "
                    "host and port")
        return (f"nothing was received on {', '.join(urls)} within {waited_s:.0f} s. Fix: start the autopilot or "
                "SITL first, and check that it sends to this address and port (udpin needs the vehicle to send to "
                "it, e.g. ArduPilot's --out or MAVProxy's --out; a serial link needs the radio's baud rate)")
    if others:
        request_versions(link, [s for s in others if registry.unknown_autopilots.get(s) == "ardupilot"])
        names = {s: sysid_param(registry.unknown_autopilots.get(s, ""), registry.unknown_versions.get(s))
                 for s in others}
        fixes = "; ".join(f"sysid {s}: {name}" for s, name in names.items())
        return (f"no vehicle of the mission (sysids {list(sysids)}) was heard within {waited_s:.0f} s on "
                f"{', '.join(urls)}; heard sysids {others}. Fix: give the mission those sysids, or set each "
                f"autopilot's sysid parameter ({fixes}) to its mission sysid and reboot it")
    return (f"no vehicle heartbeat was heard within {waited_s:.0f} s on {', '.join(urls)} "
            f"({stats['packets_rx']} packets, none a vehicle's HEARTBEAT). Fix: check that this is the autopilot's "
            "MAVLink port (not a GCS's or a companion's) and that it sends HEARTBEAT")
