"""The physical envelope a mission must fit, and the size caps that keep `validate` bounded (≤ 2 s, ≤ 300 MB).

Each number's reason is in ARCHITECTURE.md "Mission files: what validate refuses"; the altitude floor's measurement is
docs/design/decisions/altitude-floor.md.
"""
from __future__ import annotations

# ---------------------------------------------------------------- sizes (validate's cost grows with them)
GCS_SYSID = 255                       # the ground station's own MAVLink system id (link/mav.py)
MAX_VEHICLES = 254                    # one MAVLink network: sysids 1..255 less the GCS's own
MAX_OBSTACLES = 100                   # towers; path checks cost paths × towers × samples
MAX_PATHS = 16                        # the mission's path plus distinct own paths of vehicles
MAX_EDGES = MAX_VEHICLES * (MAX_VEHICLES - 1) // 2   # the complete graph on 254 vehicles
MAX_WAYPOINTS = 200                   # spline waypoints
MAX_LISSAJOUS_FREQUENCY = 20          # ≥ 100 of the checks' 4096 samples per lobe
MAX_NAME_CHARS = 64                   # mission name: it names the run folder

# ---------------------------------------------------------------- physical ranges
MAX_DISTANCE_M = 20_000.0             # |x|, |y|, radii: the flat local frame sags d²/2R = 31 m at 20 km
ALTITUDE_FLOOR_M = 50.0               # aircraft, above the origin's ground (altitude-floor.md)
ALTITUDE_CEILING_M = 5_000.0          # above the service ceiling of the small UAVs flown (Aerosonde: ~4.5 km)
MIN_ROLL_LIMIT_DEG = 5.0              # below, turbulence moves the bank more than the limit allows
MAX_ROBOT_SPEED_MPS = 100.0           # paper robots (kinematic only)
MAX_ROBOT_TURN_RATE_RPS = 20.0        # paper robots; the paper's are 1-4 rad/s
MAX_WIND_MPS = 50.0                   # above any wind a small UAV is flown in
MIN_RATE_HZ = 1.0                     # the heading setpoint is re-sent at >= 1 Hz (heading-setpoint.md)
MAX_RATE_HZ = 1_000.0                 # kinematic simulator (the paper's Fig. 4 runs at 500 Hz)
MAX_AIRCRAFT_RATE_HZ = 50.0           # telemetry is requested at rate_hz: 80 B a step fills a 57.6 kbaud radio
MAX_DURATION_S = 86_400.0             # one day
MIN_PATH_SPEED_RATIO = 0.01           # min |f'(w)| / max |f'(w)| over a lap: below, the path stops (a cusp)
MAX_TOWER_COVER_FRACTION = 0.5        # of a closed path's length inside the towers' repulsive discs
