"""The fake's physics step on Python floats: the project's model (eqs. 1-22) for ONE vehicle, RK4 at 250 Hz.

:mod:`companion.model` is written over a leading batch axis for the planner; for a single 12-state vector
numpy's per-call overhead dominates (~0.7 ms per RK4 step), so the fake integrates the very same equations
with scalar arithmetic in the same order of operations (same motor curve, degradation laws, lag, mixer sums,
gyroscopic term, drag terms). ``tests/sim/test_physics.py`` checks it against the batched model.
"""

from __future__ import annotations

from collections.abc import Sequence
from math import cos, pi, sin, sqrt, tan

import numpy as np

from companion.model.motor import DegradationLaw
from companion.profile import Vehicle

State = list[float]  # 12 entries, layout companion.model.layout.S
Derivative = tuple[float, float, float, float, float, float, float, float, float, float, float, float]
RPM_TO_RADPS = 2.0 * pi / 60.0  # a Python float: numpy scalars would slow every later step


class RigidBody:
    """Constants of one vehicle's model, and its derivative and RK4 step on plain floats."""

    def __init__(self, vehicle: Vehicle, prop_thrust_scales: Sequence[float] | None = None) -> None:
        """``prop_thrust_scales``: each rotor's thrust and drag coefficient over the profile's (worn or
        mismatched propellers; None: as profiled)."""
        v = vehicle
        scales = [1.0] * len(v.yaw_sign) if prop_thrust_scales is None else [float(k) for k in prop_thrust_scales]
        self.mass_kg = v.mass_kg
        self.gravity_mps2 = v.gravity_mps2
        drag = v.drag_lin_ns_per_m / v.mass_kg  # as the batched model: (k / m) * velocity
        ix, iy, iz = (float(i) for i in v.inertia_kgm2)
        self._inertia = (ix, iy, iz)
        jt = v.rotor_inertia_kgm2
        # what the derivative reads, in its order: drag / m, g, inertias, gyroscopic coupling, rotational drag
        # (quadratic, linear) and the rotor's inertia over the body's
        self._constants = (
            float(drag[0]), float(drag[1]), float(drag[2]), self.gravity_mps2, ix, iy, iz,
            (iy - iz) / ix, (iz - ix) / iy, (ix - iy) / iz,
            *(float(k) for k in v.rot_drag_quad), *(float(k) for k in v.rot_damping_lin), jt / ix, jt / iy,
        )
        b, d = v.thrust_coeff, v.drag_coeff
        xy = v.motor_xy_flu_m
        # per motor: its column of the mixer (companion.model.mixer.mixer_matrix) and its yaw sign; the sums run
        # over the motors in order, as _lincomb does
        self._per_motor = [
            (b * k, float(b * k * xy[i, 1]), float(-b * k * xy[i, 0]), float(d * k * s), float(s))
            for i, (k, s) in enumerate(zip(scales, v.yaw_sign, strict=True))
        ]
        self._k_thr = v.thrust_model_factor
        self._idle2 = v.idle_rpm**2
        self._span2 = v.max_rpm**2 - self._idle2
        self._max_rpm = v.max_rpm
        self._tau_s = v.motor_time_constant_s
        self._alpha: dict[float, float] = {}

    # -- motors ---------------------------------------------------------------------------------------------

    def rotor_targets(self, commands: Sequence[float], limits: Sequence[float],
                      laws: Sequence[DegradationLaw]) -> list[float]:
        """Rotor speeds [rpm] the motors settle at for clipped ``commands`` (the healthy curve, then the law)."""
        k, k1, idle2, span2, max_rpm = self._k_thr, 1.0 - self._k_thr, self._idle2, self._span2, self._max_rpm
        out = []
        for c, e, law in zip(commands, limits, laws, strict=True):
            w = sqrt(idle2 + (k1 * c + k * c * c) * span2)
            out.append(e * w if law == "scale" else min(w, e * max_rpm))
        return out

    def lag(self, rpm: Sequence[float], target: Sequence[float], dt_s: float) -> list[float]:
        """Exact first-order response over ``dt_s`` (the factor as companion.model.motor.lag_step computes it)."""
        alpha = self._alpha.get(dt_s)
        if alpha is None:
            alpha = self._alpha[dt_s] = 1.0 - float(np.exp(-dt_s / self._tau_s))
        return [w + alpha * (t - w) for w, t in zip(rpm, target, strict=True)]

    def loads(self, rpm: Sequence[float]) -> tuple[tuple[float, float, float, float], float]:
        """Eqs. (16)-(19) and (15) in one pass over the motors: ``[u_z, u_phi, u_theta, u_psi]`` and the signed
        sum of rotor speeds in rad/s, from rotor speeds [rpm] (each sum over the motors in order)."""
        uz = ur = up = uy = gyro = 0.0
        for (cz, cr, cp, cy, sign), w in zip(self._per_motor, rpm, strict=True):
            w2 = w * w
            uz = uz + cz * w2
            ur = ur + cr * w2
            up = up + cp * w2
            uy = uy + cy * w2
            gyro = gyro + sign * w
        return (uz, ur, up, uy), gyro * RPM_TO_RADPS

    def inputs(self, rpm: Sequence[float]) -> tuple[float, float, float, float]:
        """Eqs. (16)-(19): ``[u_z, u_phi, u_theta, u_psi]`` from rotor speeds [rpm]."""
        return self.loads(rpm)[0]

    def gyro_radps(self, rpm: Sequence[float]) -> float:
        """Eq. (15): signed sum of rotor speeds, in rad/s."""
        return self.loads(rpm)[1]

    # -- rigid body -----------------------------------------------------------------------------------------

    def _rates(self, s: Sequence[float], accel: float, torque: tuple[float, float, float], gyro: float,
               ext: Sequence[float] | None) -> Derivative:
        """``xdot = f(x, u)`` of companion.model.dynamics.state_derivative for one state: ``s`` is entries 3-11
        (the velocities, angles and rates; the positions enter no derivative), ``accel`` is ``u_z / m`` and
        ``torque`` the moments over the inertias, ``u_phi / I_x`` etc. All 12 entries are returned, the
        positions' derivative being the velocity itself."""
        vx, vy, vz, phi, theta, psi, p, q, r = s
        sphi, cphi = sin(phi), cos(phi)
        sth, cth = sin(theta), cos(theta)
        spsi, cpsi = sin(psi), cos(psi)
        kx, ky, kz, g, ix, iy, iz, cx, cy, cz, kq0, kq1, kq2, kl0, kl1, kl2, jt0, jt1 = self._constants
        tx, ty, tz = torque
        ax = (spsi * sphi + cpsi * sth * cphi) * accel - kx * vx  # the batched model subtracts 0.0 here: a no-op
        ay = (-cpsi * sphi + spsi * sth * cphi) * accel - ky * vy
        az = (cth * cphi) * accel - kz * vz - g
        if ext is not None:
            ax, ay, az = ax + ext[0], ay + ext[1], az + ext[2]
        tth = tan(theta)
        return (
            vx, vy, vz, ax, ay, az,
            p + q * sphi * tth + r * cphi * tth,
            q * cphi - r * sphi,
            (q * sphi + r * cphi) / cth,
            cx * q * r + tx - (kq0 * p * abs(p) + kl0 * p) / ix + jt0 * q * gyro,
            cy * p * r + ty - (kq1 * q * abs(q) + kl1 * q) / iy - jt1 * p * gyro,
            cz * p * q + tz - (kq2 * r * abs(r) + kl2 * r) / iz,
        )

    def rk4(self, x: Sequence[float], u: tuple[float, float, float, float], dt_s: float, gyro: float,
            ext: Sequence[float] | None) -> State:
        """One classic RK4 step with ``u`` held (companion.model.integrate.rk4_step for one state).

        The positions enter no derivative, so the intermediate states carry entries 3-11 only; the positions'
        stages are those states' velocities (the same sums as over the full vectors)."""
        h = 0.5 * dt_s
        ix, iy, iz = self._inertia
        accel, torque = u[0] / self.mass_kg, (u[1] / ix, u[2] / iy, u[3] / iz)
        rates = self._rates
        s0 = x[3:12]
        d1 = rates(s0, accel, torque, gyro, ext)
        d2 = rates(_stage(s0, d1, h), accel, torque, gyro, ext)
        d3 = rates(_stage(s0, d2, h), accel, torque, gyro, ext)
        d4 = rates(_stage(s0, d3, dt_s), accel, torque, gyro, ext)
        w = dt_s / 6.0
        return [a + w * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, d1, d2, d3, d4, strict=True)]


def _stage(s: Sequence[float], d: Derivative, k: float) -> tuple[float, ...]:
    """An RK4 stage's state, entries 3-11: ``s + k * d`` (``d`` a full derivative, its entries 3-11 used)."""
    s0, s1, s2, s3, s4, s5, s6, s7, s8 = s
    _, _, _, d0, d1, d2, d3, d4, d5, d6, d7, d8 = d
    return (s0 + k * d0, s1 + k * d1, s2 + k * d2, s3 + k * d3, s4 + k * d4, s5 + k * d5, s6 + k * d6,
            s7 + k * d7, s8 + k * d8)
