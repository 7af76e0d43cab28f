"""Lissajous figure f(w) = (A_x sin(a w + δx) + c_x, A_y sin(b w + δy) + c_y).

The paper's Fig. 5 path is A = (0.6, 0.6), (a, b) = (3, 2), δ = 0, c = (1, 1). Frequencies are positive integers so
the figure closes; its period is 2π / gcd(a, b).
"""
from __future__ import annotations

import math

import numpy as np

from .base import Path


class Lissajous(Path):
    def __init__(self, amplitude_m=(0.6, 0.6), frequency=(3, 2), phase_rad=(0.0, 0.0), center_m=(1.0, 1.0)):
        amp = np.asarray(amplitude_m, dtype=float)
        if amp.shape != (2,) or not np.all(amp > 0):
            raise ValueError(f"lissajous amplitude_m must be two numbers > 0, got {amplitude_m}")
        freq = tuple(frequency)
        if len(freq) != 2 or not all(float(k).is_integer() and k > 0 for k in freq):
            raise ValueError(f"lissajous frequency must be two positive integers [a, b] so the figure closes, "
                             f"got {frequency}")
        self.amplitude_m = amp
        self.frequency = np.array([int(k) for k in freq], dtype=float)
        self.phase_rad = np.asarray(phase_rad, dtype=float)
        self.center_m = np.asarray(center_m, dtype=float)
        self.period_w = 2.0 * np.pi / math.gcd(int(freq[0]), int(freq[1]))

    def _arg(self, w):
        return np.asarray(w, dtype=float)[..., None] * self.frequency + self.phase_rad

    def f(self, w):
        return self.center_m + self.amplitude_m * np.sin(self._arg(w))

    def df(self, w):
        return self.amplitude_m * self.frequency * np.cos(self._arg(w))

    def d2f(self, w):
        return -self.amplitude_m * self.frequency ** 2 * np.sin(self._arg(w))
