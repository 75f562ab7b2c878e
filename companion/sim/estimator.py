"""What PX4's EKF reports instead of the truth: slowly wandering biases on altitude and vertical speed.

Measured on PX4 v1.16 SITL (SIH, S500): the altitude estimate was off by -0.4 to +0.8 m at touchdown (most often
high), its vertical speed by up to 0.5 m/s during a fast descent, and on the ground it kept reading ~0.2 m/s of
descent while the vehicle spun. Modelled as Ornstein-Uhlenbeck biases (seeded by the fake's generator), larger
while the vehicle sinks fast; PX4's own controller flies on the estimate, so the fake's does too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.sim.controller import NedState
from companion.sim.draws import NormalDraws

FAST_SINK_MPS = 2.0  # above this descent speed the vertical-speed bias grows (baro lag, accelerometer clipping)


@dataclass(frozen=True)
class EstimatorConfig:
    """Bias magnitudes (1 sigma) and their correlation times; :meth:`off` for a perfect estimate."""

    altitude_bias_m: float = 0.35
    altitude_tau_s: float = 15.0
    max_altitude_bias_m: float = 0.9
    vertical_speed_bias_mps: float = 0.06
    vertical_speed_tau_s: float = 2.0
    stressed_speed_bias_mps: float = 0.2  # while sinking fast (added, one-sided: reads more descent)

    @classmethod
    def off(cls) -> EstimatorConfig:
        return cls(0.0, 1.0, 0.0, 0.0, 1.0, 0.0)


class EstimatorModel:
    """Applies the biases to the true NED state, one physics step at a time."""

    def __init__(self, config: EstimatorConfig, rng: np.random.Generator | NormalDraws) -> None:
        self._c = config
        self._draws = NormalDraws.of(rng)
        self._alt = 0.0
        self._vz = 0.0
        self._stress = 0.0
        self._dt = math.nan  # the step the factors below are for
        self._alt_factors = self._vz_factors = (0.0, 0.0)

    def _ou(self, x: float, sigma: float, factors: tuple[float, float]) -> float:
        """One step of an OU process of std ``sigma``: ``factors`` are the decay and the noise's gain."""
        if sigma <= 0.0:
            return 0.0
        a, gain = factors
        return a * x + gain * self._draws.one()

    def step(self, truth: NedState, dt: float) -> NedState:
        c = self._c
        if dt != self._dt:
            self._dt = dt
            self._alt_factors = _ou_factors(c.altitude_bias_m, c.altitude_tau_s, dt)
            self._vz_factors = _ou_factors(c.vertical_speed_bias_mps, c.vertical_speed_tau_s, dt)
        alt = self._ou(self._alt, c.altitude_bias_m, self._alt_factors)
        self._alt = min(max(alt, -c.max_altitude_bias_m), c.max_altitude_bias_m)
        self._vz = self._ou(self._vz, c.vertical_speed_bias_mps, self._vz_factors)
        stressed = truth.vel[2] > FAST_SINK_MPS
        target = c.stressed_speed_bias_mps if stressed else 0.0
        self._stress += (target - self._stress) * min(dt / c.vertical_speed_tau_s, 1.0)
        if not (self._alt or self._vz or self._stress):
            return truth
        pos = (truth.pos[0], truth.pos[1], truth.pos[2] - self._alt)  # NED: a positive bias reads higher
        vel = (truth.vel[0], truth.vel[1], truth.vel[2] + self._vz + self._stress)
        return NedState(pos, vel, truth.q, truth.rates, truth.euler)


def _ou_factors(sigma: float, tau_s: float, dt: float) -> tuple[float, float]:
    """An OU step's decay ``exp(-dt / tau)`` and its noise gain ``sigma sqrt(1 - decay^2)``."""
    a = math.exp(-dt / tau_s)
    return a, sigma * math.sqrt(1.0 - a * a)
