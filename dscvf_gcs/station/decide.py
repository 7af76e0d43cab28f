"""The ground station's decision of one control step, pure: the fleet picture in, the commands out.

No link, no clocks, no events: the same code steers the SITL and real fleets (loop.py) and the kinematic model that
predicts their flights (sim/kinematic/gcs.py). One step (ARCHITECTURE.md "Time", DSCVF.md sections 4-5):
1. ū of each aircraft at V_air + |W| (R1); the sensed discs: commanded aircraft cooperative with their r_c, the rest
   non-cooperative with their lag margin, stale ones grown by v_max·age, every disc with its ground velocity;
2. one `dscvf_step` for the fleet with the lag-margin radii (docs/design/decisions/lag-margin.md), w integrated with
   the measured vehicle dt (R11); w of an aircraft not commanded stays frozen;
3. the heading rate that turns the ground course at u in wind (R1), its bank φ = atan(ψ̇·V_air/g) and its course
   setpoint θ + τ·ψ̇ (docs/design/decisions/heading-setpoint.md);
4. the speed law's ground-speed targets (docs/design/decisions/speed-law-spacing.md, speed-progress-feedforward.md)
   and the ground-speed hold that turns one into an airspeed setpoint (ground_speed_hold).

Silent aircraft (blind.py, silent.py) need the link's own records: the station computes their discs and blind rows
and hands them in through FleetPicture's optional fields.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from dscvf_gcs.field.cooperative import sub_laplacian
from dscvf_gcs.field.paths import lap_aligned, nearest_w
from dscvf_gcs.station.laws import (
    GROUND_SPEED_FILTER_S,
    GROUND_SPEED_INT_MAX_MPS,
    GROUND_SPEED_KI_PS,
    GROUND_SPEED_KP,
    HEADING_LOOP_TAU_S,
    JOIN_RAMP_S,
    PROGRESS_COS_MIN,
    PROGRESS_RATIO_MAX,
    SPEED_MARGIN_MPS,
    TRACKING_LAG_S,
    airspeed_for_ground_speed_mps,
    bank_for_turn_rate_rad,
    course_to_heading_rate_rps,
    ground_speed_band_mps,
    heading_setpoint_rad,
    planned_ground_speed_mps,
    separation_options,
    spacing_ground_speed_mps,
    static_safety_radius_m,
    turn_limit_rps,
    wdot_bound,
)
from dscvf_gcs.station.phase import PhaseMap
from dscvf_gcs.station.slots import assign_slots
from dscvf_gcs.station.timing import W_SUBSTEP_PERIODS

PATH_COURSE_SAMPLES = 256     # tangent courses per path for the flyable ground-speed band
PHASE_WIND_TOL_MPS = 0.5      # the phase maps are rebuilt when the fleet's wind estimate moves by more


@dataclass
class FleetPicture:
    """What one step knows of the fleet, (N,) arrays in mission order, dead-reckoned to the vehicles' now."""
    pos_m: np.ndarray                # (N, 2) ENU; rows of unknown aircraft are ignored
    course_rad: np.ndarray           # ground course
    ground_speed_mps: np.ndarray
    airspeed_mps: np.ndarray         # measured, else the planned airspeed
    turn_rate_rps: np.ndarray        # the coordinated turn of the measured roll
    known: np.ndarray                # bool: a usable position
    stale: np.ndarray                # bool: old data (a disc r_c + v_max·age, never extrapolated)
    controlled: np.ndarray           # bool: engaged with a w, commanded this step
    age_s: np.ndarray                # age of each sample
    wind_speed_mps: np.ndarray       # |W| of each aircraft: its autopilot's estimate, at least the mission's
    roll_limit_deg: np.ndarray       # φ_max of each aircraft (the profile's, or the autopilot's stricter one)
    dt_s: float                      # vehicle time since the last step (clipped, R11)
    # silent aircraft (blind.py): the extra radius of their disc (NaN: not silent) and the field's rows of the ones
    # steered blind; None: nobody silent
    silent_extra_m: np.ndarray | None = None
    blind: np.ndarray | None = None              # bool
    robot_pos_m: np.ndarray | None = None        # the field's inputs with the blind rows swapped in
    robot_course_rad: np.ndarray | None = None
    robot_speed_mps: np.ndarray | None = None
    w_field: np.ndarray | None = None            # w given to the field (a blind aircraft's own w_blind)
    blind_radius_m: np.ndarray | None = None     # the blind hypothesis' radius (NaN: not blind)
    # the wind vector of each aircraft (ENU m/s: its autopilot's estimate, else the mission's) and the airspeed range
    # the speed law flies in (the profile's within the autopilot's AIRSPEED_MIN/MAX); None: the mission's and the
    # profile's (decisions/wind-spacing.md)
    wind_enu_mps: np.ndarray | None = None       # (N, 2)
    airspeed_min_mps: np.ndarray | None = None
    airspeed_max_mps: np.ndarray | None = None


@dataclass
class Decision:
    """What one step commands."""
    commands: object                 # dscvf_gcs.field.Commands
    memory: object                   # the FieldMemory after the step (w of the aircraft not commanded frozen)
    w: np.ndarray                    # memory.w
    w_stepped: np.ndarray            # w as the field advanced it (before freezing: a blind aircraft's new w_blind)
    joined: np.ndarray               # bool: has been within r_c of f(w) (the progress feed-forward's gate)
    blind: np.ndarray
    robot_course: np.ndarray
    u_bar: np.ndarray
    roll_limit: np.ndarray           # deg
    static_radius_m: np.ndarray      # r_c against the towers given to the field
    heading_rate: np.ndarray         # ψ̇ that turns the course at u in wind
    bank_cmd: np.ndarray             # rad, MAVLink sign (positive rolls right)
    course_setpoint_rad: np.ndarray  # θ + τ·ψ̇ (ENU, CCW from east) of the robot course
    metres_per_w: np.ndarray         # |f′(w)|
    speed_target: np.ndarray         # ground-speed target of the speed law
    phase: np.ndarray | None = None  # the consensus' phase s(w) where it is not w (phase.py); None: s = w


@dataclass
class Decider:
    """The station's decision law for one resolved mission (constant over a flight)."""
    paths: list
    path_index: np.ndarray           # (N,) int
    w_star: np.ndarray
    safety_radius_m: np.ndarray      # r_c (metrics, the commanded aircraft's own disc)
    field_radius_m: np.ndarray       # r_c + V_ground,max·TRACKING_LAG_S (the field's radius)
    static_radius_m: np.ndarray      # r_c against the towers (laws.static_safety_radius_m)
    planned_airspeed_mps: np.ndarray
    max_airspeed_mps: np.ndarray
    mission_wind_mps: float
    laplacian: object
    obstacles: object                # dscvf_gcs.field.Obstacles
    options: object                  # FieldOptions, w sub-steps of at most W_SUBSTEP_PERIODS control periods
    min_airspeed_mps: np.ndarray | None = None
    mission_wind_enu_mps: np.ndarray | None = None   # (2,) the mission's wind vector
    heading_tau_s: np.ndarray | None = None  # (N,) the heading loop's τ of the course setpoint θ + τ·u
    _lap_keep: np.ndarray | None = field(default=None, repr=False)
    _lap_sub: object = field(default=None, repr=False)
    _phase_cache: tuple | None = field(default=None, repr=False)
    _avoid_speed: np.ndarray | None = field(default=None, repr=False)   # ground speed as each avoidance began
    _courses: list | None = field(default=None, repr=False)
    _join_weight: np.ndarray | None = field(default=None, repr=False)
    _last_dt_s: float | None = field(default=None, repr=False)

    @classmethod
    def from_setup(cls, setup) -> "Decider":
        """From a station ControlSetup (setup.py)."""
        from dscvf_gcs import field as fld
        from dscvf_gcs.mission.frame import wind_velocity_mps

        planned = np.array([a.airspeed_mps for a in setup.aircraft], dtype=float)
        safety = np.array([a.safety_radius_m for a in setup.aircraft], dtype=float)
        field_radius = safety + (planned + setup.wind_speed_mps) * TRACKING_LAG_S
        return cls(
            paths=list(setup.paths), path_index=np.array([a.path_index for a in setup.aircraft], dtype=int),
            w_star=np.array([a.w_star for a in setup.aircraft], dtype=float), safety_radius_m=safety,
            field_radius_m=field_radius,
            static_radius_m=static_safety_radius_m(safety, field_radius, setup.options),
            planned_airspeed_mps=planned,
            max_airspeed_mps=np.array([a.max_airspeed_mps for a in setup.aircraft], dtype=float),
            mission_wind_mps=float(setup.wind_speed_mps), laplacian=setup.laplacian,
            min_airspeed_mps=np.array([a.min_airspeed_mps for a in setup.aircraft], dtype=float),
            mission_wind_enu_mps=wind_velocity_mps(float(setup.wind_speed_mps), float(setup.wind_from_deg)),
            heading_tau_s=np.array([a.heading_tau_s for a in setup.aircraft], dtype=float),
            obstacles=fld.Obstacles(center_m=np.asarray(setup.obstacle_center_m, dtype=float).reshape(-1, 2),
                                    radius_m=np.asarray(setup.obstacle_radius_m, dtype=float)),
            # w in sub-steps of at most W_SUBSTEP_PERIODS (dscvf.py step 10), |ẇ| within what the fastest aircraft
            # can follow along the path (laws.wdot_bound)
            options=replace(separation_options(setup.options),
                            w_substep_s=min(setup.options.w_substep_s, W_SUBSTEP_PERIODS / setup.rate_hz),
                            wdot_max=min(setup.options.wdot_max, wdot_bound(
                                setup.paths, max(a.max_airspeed_mps for a in setup.aircraft)
                                + setup.wind_speed_mps))))

    def _tau(self) -> np.ndarray:
        return self.heading_tau_s if self.heading_tau_s is not None else np.full(self.n, HEADING_LOOP_TAU_S)

    @property
    def n(self) -> int:
        return len(self.w_star)

    # -- pieces (public: the station's silent discs need ū before the step) -----------------------------------
    def turn_limits(self, pic: FleetPicture) -> np.ndarray:
        """ū at max(V_air, V_planned) + |W| (R1)."""
        v_cmd = np.maximum(pic.airspeed_mps, self.planned_airspeed_mps)
        return turn_limit_rps(pic.roll_limit_deg, v_cmd, pic.wind_speed_mps)

    def laplacian_for(self, controlled: np.ndarray):
        """The graph of the commanded aircraft (cached while the set does not change)."""
        if self._lap_keep is None or not np.array_equal(self._lap_keep, controlled):
            self._lap_keep = np.array(controlled, dtype=bool)
            self._lap_sub = sub_laplacian(self.laplacian, controlled)
        return self._lap_sub

    def consensus_laplacian(self, controlled: np.ndarray, dt_s: float):
        """The graph the consensus acts on this step (updates the join weights): each commanded aircraft's weight
        grows from 0 to 1 over JOIN_RAMP_S of being commanded, an edge weighs the product of its ends'. A join far
        from its slot then moves its neighbours' consensus term over seconds, not in one step (the step of c is a
        step of θ̇_d, a bank command swung from one side to the other: decisions/slot-order.md)."""
        controlled = np.asarray(controlled, dtype=bool)
        if self._join_weight is None:
            self._join_weight = np.zeros(self.n)
        grown = self._join_weight + max(float(dt_s), 0.0) / JOIN_RAMP_S
        self._join_weight = np.where(controlled, np.minimum(grown, 1.0), 0.0)
        if np.all(self._join_weight[controlled] >= 1.0):
            return self.laplacian_for(controlled)
        return sub_laplacian(self.laplacian, self._join_weight)

    def sensed(self, pos_m, known, controlled, stale, age_s, silent_extra_m, course_rad, speed_mps, turn_rate_rps):
        """Every aircraft with a known position: cooperative when commanded; others are non-cooperative discs
        everybody avoids: silent ones the GCS steered with their dead-reckoned disc (silent.py), the rest (not
        engaged, taken over, old data) with r_c + v_max·age at their last position. Ground velocities (for the
        field's `trigger: relative`): the dead-reckoned course at the measured ground speed; zero when stale.
        Turn rates (the same trigger predicts a turning disc on its arc): the coordinated turn of the measured
        roll, clipped to the aircraft's ū, for the aircraft the GCS does not command (a loiter, an RTL, a pilot's
        turn); zero for the commanded ones (they avoid, and their next turn is the field's) and when stale."""
        from dscvf_gcs import field as fld

        idx = np.flatnonzero(known)
        # the other aircraft's own safety radius: the lag margin is the avoider's (its r_c in RobotStates), counted
        # once (twice flung crowded joins across the circle into each other) ... but an aircraft that does not avoid
        # (taken over, not engaged, silent) moves on during the avoider's lag as well: its own lag margin is added
        # (docs/design/decisions/lag-margin.md)
        r_c = np.where(controlled, self.safety_radius_m, self.field_radius_m)
        v_max = self.max_airspeed_mps + self.mission_wind_mps
        blind = np.where(stale, v_max * age_s, 0.0)
        radius = r_c + np.where(np.isfinite(silent_extra_m), silent_extra_m, blind)   # NaN: not a silent track
        heading = np.stack([np.cos(course_rad), np.sin(course_rad)], axis=-1)
        vel = np.where((known & ~stale)[:, None], np.asarray(speed_mps, dtype=float)[:, None] * heading, 0.0)
        turn = np.where(known & ~stale & ~controlled, np.asarray(turn_rate_rps, dtype=float), 0.0)
        return fld.Sensed(pos_m=pos_m[idx], radius_m=radius[idx], priority=idx.astype(int),
                          cooperative=controlled[idx], vel_mps=vel[idx], turn_rate_rps=turn[idx])

    # -- the step ----------------------------------------------------------------------------------------------
    def decide(self, pic: FleetPicture, memory, joined: np.ndarray) -> Decision:
        """One dscvf_step for the fleet; the turn, bank, course and ground-speed commands that realise it.
        memory: the FieldMemory before the step (not modified); joined: (N,) bool before the step."""
        from dscvf_gcs import field as fld

        n = self.n
        u_bar = self.turn_limits(pic)
        silent_extra = pic.silent_extra_m if pic.silent_extra_m is not None else np.full(n, np.nan)
        sensed = self.sensed(pic.pos_m, pic.known, pic.controlled, pic.stale, pic.age_s, silent_extra,
                             pic.course_rad, pic.ground_speed_mps, np.clip(pic.turn_rate_rps, -u_bar, u_bar))
        blind = pic.blind if pic.blind is not None else np.zeros(n, dtype=bool)
        robot_pos = pic.robot_pos_m if pic.robot_pos_m is not None else pic.pos_m
        robot_course = pic.robot_course_rad if pic.robot_course_rad is not None else pic.course_rad
        robot_speed = (pic.robot_speed_mps if pic.robot_speed_mps is not None
                       else np.maximum(pic.ground_speed_mps, 1.0))
        # against the towers a blind aircraft's r_c grows with the hypothesis' radius, up to the lag-margin radius
        static_radius = self.static_radius_m.copy()
        if pic.blind_radius_m is not None:
            for i in np.flatnonzero(blind):
                static_radius[i] = min(self.field_radius_m[i], static_radius[i] + pic.blind_radius_m[i])
        robots = fld.RobotStates(
            pos_m=robot_pos, course_rad=robot_course, speed_mps=robot_speed, turn_limit_rps=u_bar,
            safety_radius_m=self.field_radius_m, static_safety_radius_m=static_radius,
            priority=np.arange(n), path_index=self.path_index)
        w_before = np.array(memory.w, dtype=float)
        w_in = pic.w_field if pic.w_field is not None else w_before
        laplacian = self.consensus_laplacian(pic.controlled, pic.dt_s)
        coordination = fld.Coordination(laplacian=laplacian, w_star=self.w_star,
                                        consensus=self.phase_consensus(w_in, laplacian, pic))
        memory_in = fld.FieldMemory(np.array(w_in, dtype=float), memory.episodes)
        # a step on which no vehicle time passed (a starved loop's catch-up step on the median aircraft's old sample)
        # moves no w, but the field gets the last step's interval: its θ̇_d feed-forward then follows a w-rate flown
        # over an interval, not ẇ at the step's start, which near ẇ's zero swung u to the other limit for that one
        # step (ArduPlane flights at 8 of 10 Hz: 4 bank flips a flight; docs/design/ARDUPILOT_SITL.md)
        timed = pic.dt_s > 0 or self._last_dt_s is None
        dt_field = pic.dt_s if timed else self._last_dt_s
        commands, memory_out = fld.dscvf_step(self.paths, robots, memory_in, self.obstacles, sensed, coordination,
                                              self.options, dt_field)
        if pic.dt_s > 0:
            self._last_dt_s = float(pic.dt_s)
        w_stepped = np.array(memory_out.w if timed else w_in, dtype=float)
        w_after = w_stepped.copy()
        frozen = ~pic.controlled | ~np.isfinite(w_after)       # frozen: not commanded, stale, taken over (R11)
        w_after[frozen] = w_before[frozen]
        memory_out.w = w_after
        # wind (R1): the autopilot's bank turns the HEADING at g·tanφ/V_air; the course turns V_air/V_g of that
        heading_rate = course_to_heading_rate_rps(commands.turn_rate_cmd_rps, pic.ground_speed_mps, pic.airspeed_mps,
                                                  u_bar)
        roll_limit = np.asarray(pic.roll_limit_deg, dtype=float)
        bank_cmd = np.clip(bank_for_turn_rate_rad(heading_rate, pic.airspeed_mps), -np.radians(roll_limit),
                           np.radians(roll_limit))
        path_error_m = np.asarray(commands.path_error_m, dtype=float)
        joined = np.array(joined, dtype=bool) | (pic.controlled & (path_error_m <= self.safety_radius_m))
        metres_per_w, speed_target = self.speed_targets(pic, commands, w_after, joined)
        return Decision(commands=commands, memory=memory_out, w=w_after, w_stepped=w_stepped, joined=joined,
                        blind=blind, robot_course=robot_course, u_bar=u_bar, roll_limit=roll_limit,
                        static_radius_m=static_radius, heading_rate=heading_rate, bank_cmd=bank_cmd,
                        course_setpoint_rad=heading_setpoint_rad(
                            robot_course, full_turn_lead(heading_rate, commands, u_bar), self._tau()),
                        metres_per_w=metres_per_w, speed_target=speed_target, phase=self.phase_of(w_after, pic))

    def speed_targets(self, pic: FleetPicture, commands, w, joined) -> tuple[np.ndarray, np.ndarray]:
        """|f′(w)| (one call per path) and the speed law's ground-speed targets: the planned speed plus the
        spacing term (laws.spacing_ground_speed_mps), times the progress feed-forward (progress_ratio)."""
        metres_per_w = np.empty(self.n)
        for k, path in enumerate(self.paths):
            rows = self.path_index == k
            d1 = path.df(w[rows])
            metres_per_w[rows] = np.hypot(d1[:, 0], d1[:, 1])
        active = pic.controlled & joined & ~np.asarray(commands.avoiding, dtype=bool)
        progress = self.progress_ratio(w, pic.pos_m, pic.course_rad, active)
        degree = np.asarray(self.laplacian_for(pic.controlled).diagonal()).ravel()
        planned, metres_per_c = self.planned_ground_speeds(pic, w, metres_per_w)
        target = spacing_ground_speed_mps(planned, commands.coordination_error, degree, metres_per_c) * progress
        # an avoiding aircraft is not sped up past its ground speed as the avoidance began: a full turn's radius
        # grows as v², and the guards' certificates (limit circles at the measured speed) hold only while it does not
        # (DSCVF.md 8.4, 8.7)
        avoiding = np.asarray(commands.avoiding, dtype=bool)
        if self._avoid_speed is None:
            self._avoid_speed = np.full(self.n, np.nan)
        began = avoiding & ~np.isfinite(self._avoid_speed)
        self._avoid_speed = np.where(began, pic.ground_speed_mps, np.where(avoiding, self._avoid_speed, np.nan))
        return metres_per_w, np.where(avoiding, np.minimum(target, np.maximum(self._avoid_speed, planned)), target)

    # -- wind (decisions/wind-spacing.md) -------------------------------------------------------------------
    def _wind_vectors(self, pic: FleetPicture) -> np.ndarray:
        if pic.wind_enu_mps is not None:
            return np.asarray(pic.wind_enu_mps, dtype=float).reshape(self.n, 2)
        wind = self.mission_wind_enu_mps if self.mission_wind_enu_mps is not None else np.zeros(2)
        return np.broadcast_to(np.asarray(wind, dtype=float), (self.n, 2))

    def _airspeed_band(self, pic: FleetPicture) -> tuple[np.ndarray, np.ndarray]:
        """The airspeeds the speed law flies in: SPEED_MARGIN_MPS inside the range."""
        lo = pic.airspeed_min_mps if pic.airspeed_min_mps is not None else self.min_airspeed_mps
        hi = pic.airspeed_max_mps if pic.airspeed_max_mps is not None else self.max_airspeed_mps
        lo = np.zeros(self.n) if lo is None else np.asarray(lo, dtype=float)
        return lo + SPEED_MARGIN_MPS, np.asarray(hi, dtype=float) - SPEED_MARGIN_MPS

    def path_courses_rad(self) -> list:
        """Tangent courses of each path at PATH_COURSE_SAMPLES points (the courses its aircraft fly)."""
        if self._courses is None:
            self._courses = []
            for path in self.paths:
                d1 = path.df(path.sample_w(PATH_COURSE_SAMPLES))
                self._courses.append(np.arctan2(d1[:, 1], d1[:, 0]))
        return self._courses

    def phase_maps(self, pic: FleetPicture) -> list:
        """One PhaseMap per closed path (None for open ones), for the fleet's mean wind and the airspeed band every
        aircraft on that path can fly; rebuilt when the wind moves by more than PHASE_WIND_TOL_MPS."""
        wind = np.mean(self._wind_vectors(pic), axis=0)
        if self._phase_cache is not None and np.linalg.norm(self._phase_cache[0] - wind) <= PHASE_WIND_TOL_MPS:
            return self._phase_cache[1]
        lo, hi = self._airspeed_band(pic)
        maps = []
        for k, path in enumerate(self.paths):
            rows = np.flatnonzero(self.path_index == k)
            if path.period_w is None or len(rows) == 0:
                maps.append(None)
                continue
            maps.append(PhaseMap(path, wind, float(np.max(lo[rows])), float(np.min(hi[rows])),
                                 float(np.median(self.planned_airspeed_mps[rows]))))
        self._phase_cache = (wind, maps)
        return maps

    def phase_of(self, w, pic: FleetPicture):
        """s(w) of every aircraft on its path's phase map, or None when every map is the identity."""
        maps = self.phase_maps(pic)
        if all(m is None or m.identity for m in maps):
            return None
        s = np.array(w, dtype=float)
        for k, phase in enumerate(maps):
            rows = np.flatnonzero((self.path_index == k) & np.isfinite(s))
            if phase is not None and len(rows):
                s[rows] = phase.s(s[rows])
        return s

    def phase_consensus(self, w, laplacian, pic: FleetPicture):
        """c = −L(s(w) − w*) on the phase of each closed path; None where every map is the identity (the field then
        takes the paper's c = −L(w − w*))."""
        s = self.phase_of(w, pic)
        if s is None:
            return None
        s = np.where(np.isfinite(s), s, self.w_star)
        return -(laplacian @ (s - self.w_star))

    def planned_ground_speeds(self, pic: FleetPicture, w, metres_per_w) -> tuple[np.ndarray, np.ndarray]:
        """The ground speed each aircraft's speed law centres on — the planned airspeed where every course of its
        path flies it in the wind, else the nearest flyable one, or on a closed path where none is flyable the phase
        map's profile g(w) — and the path metres per unit of the consensus' phase."""
        planned = np.empty(self.n)
        metres_per_c = np.asarray(metres_per_w, dtype=float).copy()
        maps = self.phase_maps(pic)
        winds = self._wind_vectors(pic)
        lo, hi = self._airspeed_band(pic)
        courses = self.path_courses_rad()
        for k in range(len(self.paths)):
            rows = np.flatnonzero(self.path_index == k)
            phase = maps[k]
            if phase is None:        # open path: its own courses' band, per aircraft
                for i in rows:
                    planned[i] = planned_ground_speed_mps(
                        self.planned_airspeed_mps[i], ground_speed_band_mps(lo[i], hi[i], winds[i], courses[k]))
                continue
            w_k = np.where(np.isfinite(w[rows]), w[rows], 0.0)
            planned[rows] = phase.ground_speed_mps(w_k)
            metres_per_c[rows] = metres_per_c[rows] / phase.ds_dw(w_k)
        return planned, metres_per_c

    def progress_ratio(self, w, pos_m, course_rad, active) -> np.ndarray:
        """Progress feed-forward of the speed law: the ground speed that moves f(w) along the path at the target
        speed (Path.ground_per_progress), within 1/PROGRESS_RATIO_MAX..PROGRESS_RATIO_MAX, where `active`; 1
        elsewhere (only commanded aircraft are sent speeds): in an avoidance episode (the spacing term alone
        answers the detour; a faster turn is a wider one), before the aircraft first joined its path (a join from
        its loiter loses no progress: w starts at its nearest point) and without a w."""
        ratio = np.ones(self.n)
        for k, path in enumerate(self.paths):
            rows = np.flatnonzero((self.path_index == k) & np.isfinite(w) & active)
            if len(rows):
                ratio[rows] = path.ground_per_progress(w[rows], pos_m[rows], course_rad[rows], PROGRESS_COS_MIN)
        return np.clip(ratio, 1.0 / PROGRESS_RATIO_MAX, PROGRESS_RATIO_MAX)

    def initial_w(self, w, ready, new, pos_m, waiting_known=(), shareable=None) -> np.ndarray:
        """w of newly engaged aircraft (`new`, in order): nearest point of its path, on the lap that best matches
        the aircraft already flying (`ready`) or its own w*_i, so coordination does not chase whole laps
        (section 1). On a closed path the slots w*_i of the aircraft not flying yet (`new` and the rest of the
        path's aircraft) are first shared out by where the new ones and `waiting_known` (aircraft heard but not
        engaged yet, positions in pos_m) are along it (slots.py); self.w_star is updated in place. shareable: the
        aircraft whose slots may be shared out (None: all; a shard: its own, so that two shards never take one slot).
        Returns the new w array."""
        w = np.array(w, dtype=float)
        ready = list(ready)
        new = list(new)
        for k in dict.fromkeys(int(self.path_index[i]) for i in new):     # each path once, in the order of `new`
            path = self.paths[k]
            joining = [i for i in new if int(self.path_index[i]) == k]
            pool = [i for i in range(self.n) if int(self.path_index[i]) == k and i not in ready
                    and (shareable is None or i in shareable)]
            if path.period_w is not None and path.period_w > 0 and len(pool) >= 2:
                cands = [i for i in joining if i in pool]
                cands += [i for i in waiting_known if i in pool and i not in cands]
                w_near = [nearest_w(path, pos_m[i]) for i in cands]
                ref = float(np.mean([w[j] - self.w_star[j] for j in ready])) if ready else None
                slots = self.w_star[pool].copy()
                order, _ = assign_slots(w_near, slots, float(path.period_w), ref,
                                        current=[pool.index(i) for i in cands])
                taken = set(int(o) for o in order)
                rest = iter(s for s in range(len(pool)) if s not in taken)
                by_index = dict(zip(cands, order))
                for i in pool:
                    self.w_star[i] = slots[int(by_index[i])] if i in by_index else slots[next(rest)]
            for i in joining:
                w_near = nearest_w(path, pos_m[i], beyond=path.period_w is None)   # a start past a line's end
                if ready:
                    target = float(np.mean([w[j] - self.w_star[j] for j in ready])) + self.w_star[i]
                else:
                    target = self.w_star[i]
                w[i] = lap_aligned(w_near, target, path.period_w)
                ready.append(i)
        return w


@dataclass
class SpeedHold:
    """State of one aircraft's ground-speed hold: the low-passed measured ground speed and the PI's integral."""
    filtered_mps: float | None = None
    integral_mps: float = 0.0
    t_s: float | None = None


def ground_speed_hold(hold: SpeedHold, t_s: float, target_mps: float, course_rad: float, ground_speed_mps: float,
                      wind_enu_mps, lo_mps: float, hi_mps: float) -> float:
    """Ground-speed hold (updates `hold`): the airspeed that keeps the ground speed at target_mps — the wind
    triangle for the coming course, plus a PI on the low-passed measured ground speed for what the triangle misses
    (gusts, the wind estimate, EAS vs TAS); the integral is not wound up against lo_mps..hi_mps. Returns the raw
    airspeed (the caller clips it to lo..hi)."""
    v_sched = float(airspeed_for_ground_speed_mps(target_mps, course_rad, wind_enu_mps))
    dt = 0.0 if hold.t_s is None else float(np.clip(t_s - hold.t_s, 0.0, 1.0))
    hold.t_s = t_s
    if hold.filtered_mps is None:
        hold.filtered_mps = float(ground_speed_mps)
    hold.filtered_mps += dt / (GROUND_SPEED_FILTER_S + dt) * (ground_speed_mps - hold.filtered_mps)
    error = target_mps - hold.filtered_mps
    v_raw = v_sched + GROUND_SPEED_KP * error + hold.integral_mps
    if lo_mps < v_raw < hi_mps or error * (v_raw - 0.5 * (lo_mps + hi_mps)) < 0:   # anti-windup: not at a limit
        hold.integral_mps = float(np.clip(hold.integral_mps + GROUND_SPEED_KI_PS * error * dt,
                                          -GROUND_SPEED_INT_MAX_MPS, GROUND_SPEED_INT_MAX_MPS))
    return v_raw


FULL_TURN_LEAD = 1.25    # a full turn's course setpoint leads by this much more than θ + τ·u (below)


def full_turn_lead(heading_rate, commands, u_bar) -> np.ndarray:
    """The heading rate the course setpoint is built from: a full turn's (|u| at ū, the guards' backup) times
    FULL_TURN_LEAD, so the autopilot's course loop asks for more than the roll limit and flies the full turn at it.
    θ_sp = θ + τ·u alone decays between two sends (the commander's 1° / 5 Hz resend rules) and flies 92–96 % of it,
    and the certificates of DSCVF.md 8.4 and 8.7 rest on the full turn being flown."""
    full = np.abs(np.asarray(commands.turn_rate_cmd_rps, dtype=float)) >= np.asarray(u_bar, dtype=float) * (1 - 1e-9)
    return np.where(full, FULL_TURN_LEAD, 1.0) * np.asarray(heading_rate, dtype=float)

