"""A second StateBus in a process of its own, for the bus tests: `python tests/bus_peer.py LISTEN SHARD SYSID`.

It listens on LISTEN, declares shard SHARD's token, puts one malformed message under SYSID's state key, then
publishes SYSID's state at 20 Hz (w = 0.01 × seq) until it is killed. Prints `ready` once its token is declared."""
import math
import struct
import sys
import time

from dscvf_gcs.link.bus import AircraftState, StateBus, encode, state_key

MISSION = "bus test"


def state(sysid: int, shard: int, k: int) -> AircraftState:
    return AircraftState(sysid=sysid, shard=shard, seq=0, vehicle_time_s=0.05 * k, stale_age_s=0.02,
                         east_m=10.0 * math.cos(0.05 * k), north_m=10.0 * math.sin(0.05 * k), course_rad=0.05 * k,
                         ground_speed_mps=20.0, airspeed_mps=19.5, turn_rate_rps=0.05, engaged=True, w=0.01 * k,
                         w_star=0.0, mode="GUIDED")


def main() -> None:
    listen, shard, sysid = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    bus = StateBus(MISSION, shard, listen=[listen]).open()
    print("ready", flush=True)
    k = 0
    while True:
        if k % 20 == 0:    # malformed: too short; then one of the right size with a NaN position
            bus.session.put(state_key(MISSION, sysid), b"\x00garbage")
            bad = bytearray(encode(state(sysid, shard, k)))
            bad[32:40] = struct.pack("<d", math.nan)                      # east_m
            bus.session.put(state_key(MISSION, sysid), bytes(bad))
        k += 1
        bus.publish(state(sysid, shard, k))
        time.sleep(0.05)


if __name__ == "__main__":
    main()
