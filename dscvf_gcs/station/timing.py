"""The loop's clocks: each vehicle clock's rate against the wall clock, the GCS heartbeat period on it, and the loop's
own timing - steps that came late and steps that never happened (a starved loop flies worse: its figures are
not the field's; docs/design/decisions/late-steps.md)."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from dscvf_gcs.link.fleet import MIN_HEARTBEAT_PERIOD_S
from dscvf_gcs.link.registry import MAX_CLOCK_RATE

GCS_HEARTBEAT_VEHICLE_S = 0.5    # GCS heartbeat period in VEHICLE seconds on a sped-up clock (the GCS failsafe
                                 # counts FS_LONG_TIMEOUT in vehicle seconds); never slower than 1 Hz wall
MAX_DT_PERIODS = 5.0             # a longer gap is integrated as this many control periods (R11: hold w on gaps)
W_SUBSTEP_PERIODS = 2.0          # ... and a step longer than this in sub-steps (dscvf.py _integrate_w)
LATE_STEP_PERIODS = 3.0          # a step this many periods after the previous one is late
STARVED_FRACTION = 0.02          # more than this fraction of the steps late, or of the periods missed: starved
TICK_WINDOW_PERIODS = 0.5        # a step may move this many periods toward fresh telemetry (loop.py _tick_due)


def heartbeat_period_s(clock_rate: float) -> float:
    """Wall period of the GCS heartbeat for a vehicle clock running clock_rate times the wall clock: 1 s at real
    time; GCS_HEARTBEAT_VEHICLE_S vehicle seconds (2 per vehicle second) on a sped-up SITL."""
    rate = min(max(float(clock_rate), 1e-3), MAX_CLOCK_RATE)
    return 1.0 if rate <= 1.2 else min(1.0, max(MIN_HEARTBEAT_PERIOD_S, GCS_HEARTBEAT_VEHICLE_S / rate))


class ClockRate:
    """Rate of a vehicle clock against the wall clock (≈ the SITL speed-up), from recent position samples; never
    beyond MAX_CLOCK_RATE (the registry drops stamps that would need a faster clock)."""

    def __init__(self, initial: float = 1.0, window_wall_s: float = 3.0):
        self.rate = float(initial)
        self._samples: deque = deque()
        self._window = window_wall_s

    def add(self, wall_s: float, time_boot_ms: int | None) -> float:
        if time_boot_ms is None:
            return self.rate
        if self._samples and (self._samples[-1][1] == time_boot_ms or time_boot_ms < self._samples[-1][1]):
            if time_boot_ms < self._samples[-1][1]:
                self._samples.clear()     # reboot
            else:
                return self.rate
        self._samples.append((wall_s, time_boot_ms))
        while len(self._samples) > 2 and wall_s - self._samples[0][0] > self._window:
            self._samples.popleft()
        w0, t0 = self._samples[0]
        if wall_s - w0 > 0.5:
            self.rate = min(MAX_CLOCK_RATE, max(1e-3, (time_boot_ms - t0) * 1e-3 / (wall_s - w0)))
        return self.rate


@dataclass
class LoopTiming:
    """The control loop's timing in vehicle time, from the measured dt of each commanding step (R11): how many
    steps there were, how many came late (LATE_STEP_PERIODS after the last one), and how many periods passed
    without a step (missed: the vehicle time flown over rate_hz, less the steps taken)."""
    rate_hz: float
    steps: int = 0
    late_steps: int = 0
    longest_step_s: float = 0.0      # the longest measured step (vehicle s, before MAX_DT_PERIODS)
    span_s: float = 0.0              # vehicle time from the first commanding step to the last

    def add(self, dt_s: float) -> None:
        """One commanding step, dt_s (vehicle s, unclipped) after the previous one (0 for the first)."""
        self.steps += 1
        self.span_s += dt_s
        self.longest_step_s = max(self.longest_step_s, dt_s)
        if dt_s > LATE_STEP_PERIODS / self.rate_hz:
            self.late_steps += 1

    @property
    def expected_steps(self) -> int:
        return int(round(self.span_s * self.rate_hz)) + 1 if self.steps else 0

    @property
    def missed_steps(self) -> int:
        return max(0, self.expected_steps - self.steps)

    def summary(self) -> dict:
        """summary.json's control_rate_hz (ARCHITECTURE.md)."""
        expected = self.expected_steps
        return {"target": self.rate_hz, "achieved": (self.steps - 1) / self.span_s if self.span_s > 0 else 0.0,
                "steps": self.steps, "expected_steps": expected, "missed_steps": self.missed_steps,
                "late_steps": self.late_steps, "late_step_s": LATE_STEP_PERIODS / self.rate_hz,
                "longest_step_s": self.longest_step_s, "starved": starved(self.steps, expected, self.late_steps)}


def starved(steps: int, expected_steps: int, late_steps: int) -> bool:
    """A loop that missed or came late on more than STARVED_FRACTION of its periods (its figures are a starved
    loop's, not the field's)."""
    return (expected_steps - steps > STARVED_FRACTION * expected_steps
            or late_steps > STARVED_FRACTION * steps)


def starved_warning(rate: dict) -> str | None:
    """The CLI's warning for a starved flight (summary.json's control_rate_hz), None when it kept up."""
    try:
        steps, expected, late = int(rate["steps"]), int(rate["expected_steps"]), int(rate["late_steps"])
    except (KeyError, TypeError, ValueError):
        return None
    if steps <= 0 or not starved(steps, expected, late):
        return None
    return (f"dscvf-gcs: warning: the control loop was starved: {expected - steps} of {expected} control periods "
            f"had no step ({steps / max(expected, 1) * rate['target']:.2f} of {rate['target']:g} Hz) and {late} steps "
            f"came more than {rate['late_step_s']:g} s (vehicle time) after the previous one, the longest "
            f"{rate['longest_step_s']:.2g} s. The run's errors and clearances can be worse than the field's. Fix: a "
            "lower --speedup, or fewer other processes on this machine")
