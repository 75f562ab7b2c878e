"""A PX4-like multicopter cascade in NED / FRD: position -> attitude P -> rate PID -> control allocation.

The structure and the saturation handling follow PX4 v1.16 (``PositionControl``, ``AttitudeControl``,
``RateControl``, ``ControlAllocationSequentialDesaturation``) so that a degraded motor shows up as on a real
PX4: the allocator does NOT know about the degradation, clips motor commands to [0, 1], keeps roll and pitch
first and gives up yaw and then thrust (``companion.model.mixer.desaturate``). The rate integrators stop
growing in a direction the allocator reports as saturated.

Normalization (PX4 ``ControlAllocationPseudoInverse::updateControlAllocationMatrixScale``): the allocator's
columns are the model's allocation matrix with the thrust column scaled to 1 per motor, yaw to max |entry| 1,
and roll and pitch by one common factor that makes each column's norm sqrt(n / 2) for its n motors: for a
quad-X the command of motor i is ``u_i = T + (r_i R + p_i P) / sqrt(2) + y_i Y`` with ``r_i, p_i, y_i = +-1``.
A unit roll or pitch torque moves each motor by 0.71, not 1 (measured against PX4 v1.16 SIH: with entries of
+-1 the fake's roll/pitch loop had sqrt(2) too much gain and tilted 25-35 % less after a motor fault). The yaw
torque goes through PX4's first-order low-pass (``MC_YAW_TQ_CUTOFF``) before the allocator. Torques are in FRD.
Small-vector math is done on Python floats: for 3- and 4-vectors that is several times faster than numpy.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from companion.model.layout import U
from companion.model.mixer import YAW_HEADROOM, allocation_matrix
from companion.profile import Vehicle

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # [w, x, y, z], FRD body -> NED world

GRAVITY = 9.80665  # PX4's CONSTANTS_ONE_G
NAN3: Vec3 = (math.nan, math.nan, math.nan)
DESATURATION_EPS = 1e-12  # companion.model.mixer: an allocation entry this small does not count
TORQUE_ENTRY_EPS = 1e-3  # PX4's normalization: a motor with a smaller roll/pitch entry does not count
I_FACTOR_RATE_RADPS = math.radians(400.0)  # PX4 RateControl: the integrator slows down for errors near this
SATURATION_EPS = 1e-6  # unallocated torque beyond this: the axis is saturated (its integrator stops growing)
YAW_TORQUE_CUTOFF_HZ = 2.0  # PX4 v1.16 MC_YAW_TQ_CUTOFF default: low-pass of the yaw torque setpoint


# ---------------------------------------------------------------------------------------------- quaternion math


def qmul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def qmul_conj(a: Quat, b: Quat) -> Quat:
    """The conjugate of ``a`` times ``b``."""
    return qmul((a[0], -a[1], -a[2], -a[3]), b)


def qnormalize(q: Quat) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n < 1e-12:
        return (1.0, 0.0, 0.0, 0.0)
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def qcanonical(q: Quat) -> Quat:
    """The same rotation with a non-negative real part (first non-zero element positive)."""
    for c in q:
        if abs(c) > 1e-12:
            return q if c > 0 else (-q[0], -q[1], -q[2], -q[3])
    return q


def euler_to_quat(roll: float, pitch: float, yaw: float) -> Quat:
    """ZYX Euler angles -> unit quaternion ``[w, x, y, z]``: companion.frames.quat_from_euler on floats."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def dcm_z(q: Quat) -> Vec3:
    """Third column of the rotation matrix: the body z axis in world coordinates."""
    w, x, y, z = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def world_z_in_body(q: Quat) -> Vec3:
    """Third row of the rotation matrix: world z expressed in body coordinates (PX4 ``q.inversed().dcm_z()``)."""
    w, x, y, z = q
    return (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _norm(a: Vec3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def q_between(src: Vec3, dst: Vec3) -> Quat:
    """Shortest-arc rotation taking ``src`` to ``dst`` (PX4 ``Quatf(src, dst)``)."""
    cr = _cross(src, dst)
    dt = _dot(src, dst)
    if _norm(cr) < 1e-5 and dt < 0.0:
        a = (abs(src[0]), abs(src[1]), abs(src[2]))
        if a[0] < a[1]:
            axis = (1.0, 0.0, 0.0) if a[0] < a[2] else (0.0, 0.0, 1.0)
        else:
            axis = (0.0, 1.0, 0.0) if a[1] < a[2] else (0.0, 0.0, 1.0)
        cr = _cross(src, axis)
        w = 0.0
    else:
        w = dt + math.sqrt(_dot(src, src) * _dot(dst, dst))
    return qnormalize((w, cr[0], cr[1], cr[2]))


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def _finite(v: float) -> bool:
    return math.isfinite(v)


# ---------------------------------------------------------------------------------------------- data between parts


class NedState(NamedTuple):  # a named tuple: two are made every physics step
    """What the controller sees (the fake's estimator is the truth): NED position/velocity, FRD attitude/rates."""

    pos: Vec3
    vel: Vec3
    q: Quat
    rates: Vec3
    euler: Vec3  # roll, pitch, yaw (NED ZYX)

    @property
    def yaw(self) -> float:
        return self.euler[2]


@dataclass(frozen=True)
class PositionTarget:
    """Position-controller input; NaN components are not controlled (PX4's convention)."""

    pos: Vec3
    vel_ff: Vec3
    yaw: float
    max_vel_xy: float = math.inf
    max_vel_up: float = math.inf
    max_vel_down: float = math.inf


@dataclass(frozen=True)
class AttitudeTarget:
    """Attitude-controller input: quaternion, normalized collective thrust (not tilt compensated), yaw rate FF."""

    q: Quat
    thrust: float
    yaw_rate_ff: float = math.nan


class RateTarget(NamedTuple):
    """Rate-controller input (FRD rad/s) and normalized thrust, for offboard body-rate setpoints."""

    rates: Vec3
    thrust: float


@dataclass(frozen=True)
class PositionGains:
    pos_p: Vec3
    vel_p: Vec3
    vel_i: Vec3
    vel_d: Vec3
    hover_thrust: float
    thr_min: float
    thr_max: float
    tilt_max_rad: float
    vel_max_xy: float
    vel_max_up: float
    vel_max_down: float
    thr_xy_margin: float = 0.3


@dataclass(frozen=True)
class AttitudeGains:
    p: Vec3  # roll, pitch, yaw (yaw already divided by the yaw weight, as PX4 does)
    yaw_weight: float
    rate_max: Vec3


@dataclass(frozen=True)
class RateGains:
    p: Vec3  # already multiplied by K
    i: Vec3
    d: Vec3
    ff: Vec3  # NOT multiplied by K (PX4)
    int_lim: Vec3


@dataclass(frozen=True)
class Gains:
    position: PositionGains
    attitude: AttitudeGains
    rate: RateGains


def gains_from_params(get: dict[str, float]) -> Gains:
    """Build the cascade's gains from a parameter snapshot, the way PX4's modules read them."""
    r = math.radians
    yaw_w = _clamp(get["MC_YAW_WEIGHT"], 0.0, 1.0)
    yaw_p = get["MC_YAW_P"] / yaw_w if yaw_w > 1e-4 else get["MC_YAW_P"]
    k = (get["MC_ROLLRATE_K"], get["MC_PITCHRATE_K"], get["MC_YAWRATE_K"])

    def scaled(names: tuple[str, str, str]) -> Vec3:
        return (k[0] * get[names[0]], k[1] * get[names[1]], k[2] * get[names[2]])

    return Gains(
        position=PositionGains(
            pos_p=(get["MPC_XY_P"], get["MPC_XY_P"], get["MPC_Z_P"]),
            vel_p=(get["MPC_XY_VEL_P_ACC"], get["MPC_XY_VEL_P_ACC"], get["MPC_Z_VEL_P_ACC"]),
            vel_i=(get["MPC_XY_VEL_I_ACC"], get["MPC_XY_VEL_I_ACC"], get["MPC_Z_VEL_I_ACC"]),
            vel_d=(get["MPC_XY_VEL_D_ACC"], get["MPC_XY_VEL_D_ACC"], get["MPC_Z_VEL_D_ACC"]),
            hover_thrust=_clamp(get["MPC_THR_HOVER"], 0.05, 0.95),
            thr_min=get["MPC_THR_MIN"],
            thr_max=get["MPC_THR_MAX"],
            tilt_max_rad=r(_clamp(get["MPC_TILTMAX_AIR"], 1.0, 89.0)),
            vel_max_xy=get["MPC_XY_VEL_MAX"],
            vel_max_up=get["MPC_Z_VEL_MAX_UP"],
            vel_max_down=get["MPC_Z_VEL_MAX_DN"],
        ),
        attitude=AttitudeGains(
            p=(get["MC_ROLL_P"], get["MC_PITCH_P"], yaw_p),
            yaw_weight=yaw_w,
            rate_max=(r(get["MC_ROLLRATE_MAX"]), r(get["MC_PITCHRATE_MAX"]), r(get["MC_YAWRATE_MAX"])),
        ),
        rate=RateGains(
            p=scaled(("MC_ROLLRATE_P", "MC_PITCHRATE_P", "MC_YAWRATE_P")),
            i=scaled(("MC_ROLLRATE_I", "MC_PITCHRATE_I", "MC_YAWRATE_I")),
            d=scaled(("MC_ROLLRATE_D", "MC_PITCHRATE_D", "MC_YAWRATE_D")),
            ff=(get["MC_ROLLRATE_FF"], get["MC_PITCHRATE_FF"], get["MC_YAWRATE_FF"]),
            int_lim=(get["MC_RR_INT_LIM"], get["MC_PR_INT_LIM"], get["MC_YR_INT_LIM"]),
        ),
    )


# ---------------------------------------------------------------------------------------------- position control


def _limit_tilt(body_z: Vec3, max_angle: float) -> Vec3:
    """PX4 ``ControlMath::limitTilt`` against world up (0, 0, 1) in NED 'thrust-down' convention."""
    dot = _clamp(body_z[2], -1.0, 1.0)
    angle = min(math.acos(dot), max_angle)
    rej = (body_z[0], body_z[1], body_z[2] - dot)
    n = _norm(rej)
    if n < 1e-6:
        rej, n = (1.0, 0.0, 0.0), 1.0
    s, c = math.sin(angle), math.cos(angle)
    return (s * rej[0] / n, s * rej[1] / n, c + s * rej[2] / n)


def attitude_from_thrust(thr_sp: Vec3, yaw_sp: float) -> Quat:
    """PX4 ``ControlMath::bodyzToAttitude``: quaternion whose -z axis points along the thrust setpoint."""
    n = _norm(thr_sp)
    body_z = (-thr_sp[0] / n, -thr_sp[1] / n, -thr_sp[2] / n) if n > 1e-6 else (0.0, 0.0, 1.0)
    y_c = (-math.sin(yaw_sp), math.cos(yaw_sp), 0.0)
    body_x = _cross(y_c, body_z)
    if body_z[2] < 0.0:
        body_x = (-body_x[0], -body_x[1], -body_x[2])
    if abs(body_z[2]) < 1e-6:
        body_x = (0.0, 0.0, 1.0)
    nx = _norm(body_x)
    body_x = (body_x[0] / nx, body_x[1] / nx, body_x[2] / nx)
    body_y = _cross(body_z, body_x)
    # companion.frames.euler_from_rotation of the matrix with columns body_x, body_y, body_z, on floats
    roll = math.atan2(body_y[2], body_z[2])
    pitch = math.asin(_clamp(-body_x[2], -1.0, 1.0))
    yaw = math.atan2(body_x[1], body_x[0])
    return euler_to_quat(roll, pitch, yaw)


class PositionController:
    """PX4 ``PositionControl``: P on position, PID on velocity, acceleration -> thrust vector, anti-windup."""

    def __init__(self) -> None:
        self._vel_int = [0.0, 0.0, 0.0]
        self._prev_vel: Vec3 | None = None
        self._vel_dot = [0.0, 0.0, 0.0]

    def reset(self) -> None:
        self._vel_int = [0.0, 0.0, 0.0]
        self._prev_vel = None
        self._vel_dot = [0.0, 0.0, 0.0]

    def update(self, target: PositionTarget, est: NedState, g: PositionGains, dt: float) -> AttitudeTarget:
        # velocity setpoint: position error, plus feed-forward where the position is not controlled
        vel_sp = [0.0, 0.0, 0.0]
        for i in range(3):
            p = target.pos[i]
            ff = target.vel_ff[i]
            v = 0.0
            if _finite(p):
                v += (p - est.pos[i]) * g.pos_p[i]
            if _finite(ff):
                v += ff
            vel_sp[i] = v
        vmax_xy = min(g.vel_max_xy, target.max_vel_xy)
        nxy = math.hypot(vel_sp[0], vel_sp[1])
        if nxy > vmax_xy > 0.0:
            vel_sp[0] *= vmax_xy / nxy
            vel_sp[1] *= vmax_xy / nxy
        vel_sp[2] = _clamp(vel_sp[2], -min(g.vel_max_up, target.max_vel_up), min(g.vel_max_down, target.max_vel_down))

        # filtered acceleration estimate for the D term
        if self._prev_vel is not None and dt > 0.0:
            alpha = dt / (dt + 1.0 / (2.0 * math.pi * 5.0))
            for i in range(3):
                self._vel_dot[i] += alpha * ((est.vel[i] - self._prev_vel[i]) / dt - self._vel_dot[i])
        self._prev_vel = est.vel

        vel_err = [vel_sp[i] - est.vel[i] for i in range(3)]
        acc = [vel_err[i] * g.vel_p[i] + self._vel_int[i] - self._vel_dot[i] * g.vel_d[i] for i in range(3)]

        # acceleration -> thrust vector (PX4 _accelerationControl)
        hover = g.hover_thrust
        body_z = (-acc[0], -acc[1], GRAVITY - acc[2])
        nb = _norm(body_z)
        body_z = (body_z[0] / nb, body_z[1] / nb, body_z[2] / nb)
        body_z = _limit_tilt(body_z, g.tilt_max_rad)
        thrust_ned_z = acc[2] * (hover / GRAVITY) - hover
        collective = min(thrust_ned_z / max(body_z[2], 1e-3), -g.thr_min)
        thr = [body_z[0] * collective, body_z[1] * collective, body_z[2] * collective]

        # vertical anti-windup
        if (thr[2] >= -g.thr_min and vel_err[2] >= 0.0) or (thr[2] <= -g.thr_max and vel_err[2] <= 0.0):
            vel_err[2] = 0.0
        # vertical first, keeping a horizontal margin
        thr_xy = math.hypot(thr[0], thr[1])
        thr_max2 = g.thr_max * g.thr_max
        allocated_xy = min(thr_xy, g.thr_xy_margin)
        thr[2] = max(thr[2], -math.sqrt(max(thr_max2 - allocated_xy * allocated_xy, 0.0)))
        thr_max_xy = math.sqrt(max(thr_max2 - thr[2] * thr[2], 0.0))
        if thr_xy > thr_max_xy:
            thr[0] *= thr_max_xy / thr_xy
            thr[1] *= thr_max_xy / thr_xy
        # horizontal tracking anti-windup
        prod = (thr[0] * GRAVITY / hover, thr[1] * GRAVITY / hover)
        if acc[0] ** 2 + acc[1] ** 2 > prod[0] ** 2 + prod[1] ** 2:
            arw = 2.0 / max(g.vel_p[0], 1e-6)
            vel_err[0] -= arw * (acc[0] - prod[0])
            vel_err[1] -= arw * (acc[1] - prod[1])
        thr[2] = _clamp(thr[2], -g.thr_max, -g.thr_min)

        for i in range(3):
            self._vel_int[i] += vel_err[i] * g.vel_i[i] * dt
        self._vel_int[2] = math.copysign(min(abs(self._vel_int[2]), GRAVITY), self._vel_int[2])

        thr_v = (thr[0], thr[1], thr[2])
        return AttitudeTarget(attitude_from_thrust(thr_v, target.yaw), _norm(thr_v), math.nan)


# ---------------------------------------------------------------------------------------------- attitude control


def attitude_rate_setpoint(q: Quat, target: AttitudeTarget, g: AttitudeGains) -> Vec3:
    """PX4 ``AttitudeControl::update``: reduced (tilt-first) attitude error, yaw weighted, rate limits."""
    qd = qnormalize(target.q)
    e_z = dcm_z(q)
    e_z_d = dcm_z(qd)
    qd_red = q_between(e_z, e_z_d)
    # a 180 degree tilt error has no unique reduced attitude: take the full one
    qd_red = qd if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5 else qmul(qd_red, q)
    q_mix = qcanonical(qmul_conj(qd_red, qd))
    w = _clamp(q_mix[0], -1.0, 1.0)
    z = _clamp(q_mix[3], -1.0, 1.0)
    yw = g.yaw_weight
    qd = qmul(qd_red, (math.cos(yw * math.acos(w)), 0.0, 0.0, math.sin(yw * math.asin(z))))
    qe = qcanonical(qmul_conj(q, qd))
    kr, kp, ky = g.p
    rr, rp, ry = 2.0 * qe[1] * kr, 2.0 * qe[2] * kp, 2.0 * qe[3] * ky
    ff = target.yaw_rate_ff
    if _finite(ff):
        wx, wy, wz = world_z_in_body(q)
        rr, rp, ry = rr + wx * ff, rp + wy * ff, ry + wz * ff
    mr, mp, my = g.rate_max
    return _clamp(rr, -mr, mr), _clamp(rp, -mp, mp), _clamp(ry, -my, my)


class RateController:
    """PX4 ``RateControl``: P + I + D(on measured angular acceleration) + FF, saturation-aware integrator."""

    D_CUTOFF_HZ = 30.0

    def __init__(self) -> None:
        self._d_tau_s = 1.0 / (2.0 * math.pi * self.D_CUTOFF_HZ)  # of the D term's low-pass
        self._int = [0.0, 0.0, 0.0]
        self._prev_rates: Vec3 | None = None
        self._accel = [0.0, 0.0, 0.0]
        self.sat_pos = [False, False, False]
        self.sat_neg = [False, False, False]

    def reset_integral(self) -> None:
        self._int = [0.0, 0.0, 0.0]

    @property
    def integral(self) -> Vec3:
        return (self._int[0], self._int[1], self._int[2])

    def update(self, rate_sp: Vec3, rates: Vec3, g: RateGains, dt: float, landed: bool) -> Vec3:
        accel = self._accel
        prev = self._prev_rates
        if prev is not None and dt > 0.0:
            alpha = dt / (dt + self._d_tau_s)
            for i in range(3):
                accel[i] += alpha * ((rates[i] - prev[i]) / dt - accel[i])
        self._prev_rates = rates
        integral = self._int
        out = []
        for i in range(3):
            sp = rate_sp[i]
            err = sp - rates[i]
            out.append(_clamp(g.p[i] * err + integral[i] - g.d[i] * accel[i] + g.ff[i] * sp, -1.0, 1.0))
            if landed:
                continue
            if self.sat_pos[i]:
                err = min(err, 0.0)
            if self.sat_neg[i]:
                err = max(err, 0.0)
            i_factor = err / I_FACTOR_RATE_RADPS
            i_factor = max(0.0, 1.0 - i_factor * i_factor)
            new = integral[i] + i_factor * g.i[i] * err * dt
            # a non-finite step is dropped; the limit applies at once either way, so MC_YR_INT_LIM=0 clears an
            # integrator frozen by a zero I gain
            lim = g.int_lim[i]
            integral[i] = _clamp(new if math.isfinite(new) else integral[i], -lim, lim)
        if landed:
            self.reset_integral()
        return (out[0], out[1], out[2])


# ---------------------------------------------------------------------------------------------- allocation


def _roll_pitch_scale(column: FloatArray) -> float:
    """PX4's scale of a roll or pitch column: its norm over sqrt(half the motors that act on the axis)."""
    acting = int(np.count_nonzero(np.abs(column) > TORQUE_ENTRY_EPS))
    return math.sqrt(float(np.sum(column * column)) / (acting / 2.0)) if acting else 1.0


def normalized_allocation(vehicle: Vehicle) -> FloatArray:
    """(n, 4) allocation in PX4's normalized units: columns thrust, roll, pitch, yaw about FRD axes.

    From the model's allocation matrix (FLU, rpm^2 per N / N m): thrust column to mean 1, yaw to max |entry| 1,
    roll and pitch both divided by the larger of their PX4 scales (see the module docstring; +-1/sqrt(2) for a
    quad-X); flip pitch and yaw since FRD's y and z point the other way.
    """
    a = np.array(allocation_matrix(vehicle), dtype=np.float64)
    a[:, U.PITCH] = -a[:, U.PITCH]
    a[:, U.YAW] = -a[:, U.YAW]
    a[:, U.THRUST] /= np.mean(a[:, U.THRUST])
    a[:, U.YAW] /= np.max(np.abs(a[:, U.YAW]))
    # both torque columns by their largest entry first (one factor, their ratio kept), so that PX4's absolute
    # threshold applies to entries of order 1 as in PX4's own effectiveness units
    a[:, [U.ROLL, U.PITCH]] /= np.max(np.abs(a[:, [U.ROLL, U.PITCH]]))
    rp = max(_roll_pitch_scale(a[:, U.ROLL]), _roll_pitch_scale(a[:, U.PITCH]))
    a[:, U.ROLL] /= rp
    a[:, U.PITCH] /= rp
    a.setflags(write=False)
    return a


class Allocation(NamedTuple):
    commands: tuple[float, ...]  # one per motor, in [0, 1]
    unallocated: Vec3  # torque setpoint minus what the commands give (allocator's view)


def _desaturation_gain(vec: list[float], sp: list[float], hi: float) -> float:
    """companion.model.mixer's computeDesaturationGain for one vector, bounds [0, ``hi``]."""
    k_min = k_max = 0.0
    for v, s in zip(vec, sp, strict=True):
        if 0.0 <= s <= hi or abs(v) <= DESATURATION_EPS:  # in bounds: a gain of 0, which moves neither
            continue
        k = (0.0 - s) / v if s < 0.0 else (hi - s) / v
        if k < k_min:
            k_min = k
        elif k > k_max:
            k_max = k
    return k_min + k_max


def _desaturate_along(sp: list[float], vec: list[float], hi: float, reduce_only: bool = False) -> list[float]:
    gain = _desaturation_gain(vec, sp, hi)
    if reduce_only:
        gain = min(gain, 0.0)
    sp = [s + gain * v for s, v in zip(sp, vec, strict=True)]
    half = 0.5 * _desaturation_gain(vec, sp, hi)
    return [s + half * v for s, v in zip(sp, vec, strict=True)]


def desaturate(mix: list[float], columns: tuple[list[float], ...], yaw: float) -> list[float]:
    """:func:`companion.model.mixer.desaturate` for one setpoint, bounds [0, 1], on floats (~20x faster).

    ``mix`` is the thrust + roll + pitch mix per motor, ``columns`` the allocation's thrust, roll, pitch and yaw
    columns; the sequence of desaturations and the arithmetic are the model's.
    """
    thrust, roll, pitch, yaw_col = columns
    sp = _desaturate_along(mix, thrust, 1.0, reduce_only=True)
    sp = _desaturate_along(sp, roll, 1.0)
    sp = _desaturate_along(sp, pitch, 1.0)
    sp = [s + c * yaw for s, c in zip(sp, yaw_col, strict=True)]
    sp = _desaturate_along(sp, yaw_col, 1.0 + YAW_HEADROOM)
    sp = _desaturate_along(sp, thrust, 1.0, reduce_only=True)
    return [0.0 if s < 0.0 else 1.0 if s > 1.0 else s for s in sp]


def _within_unit(values: list[float]) -> bool:
    """Every value in [0, 1] (NaN is not)."""
    for v in values:  # noqa: SIM110 (a loop: twice as fast as all() over a generator, twice per step)
        if not 0.0 <= v <= 1.0:
            return False
    return True


class Allocator:
    """PX4's sequential desaturation with bounds [0, 1] on the normalized motor commands."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.matrix = normalized_allocation(vehicle)
        self._effectiveness = np.linalg.pinv(self.matrix)
        self._rows: list[tuple[float, float, float, float]] = [
            (float(r[0]), float(r[1]), float(r[2]), float(r[3])) for r in self.matrix
        ]
        self._columns = tuple([float(v) for v in self.matrix[:, k]] for k in range(4))

    def allocate(self, thrust: float, torque: Vec3) -> Allocation:
        # Fast path: when neither the thrust+roll+pitch mix nor the full mix leaves [0, 1], every
        # desaturation gain is zero and the result is the plain mix.
        rows = self._rows
        roll, pitch, yaw = torque
        pre = [t * thrust + r * roll + p * pitch for t, r, p, _ in rows]
        if _within_unit(pre):
            full = [v + row[3] * yaw for v, row in zip(pre, rows, strict=True)]
            if _within_unit(full):
                return Allocation(tuple(full), (0.0, 0.0, 0.0))
        u = desaturate(pre, self._columns, torque[2])
        achieved = (self._effectiveness @ np.array(u)).tolist()
        return Allocation(tuple(u), (torque[0] - achieved[1], torque[1] - achieved[2], torque[2] - achieved[3]))


# ---------------------------------------------------------------------------------------------- the cascade


class Cascade:
    """Position (optional) -> attitude -> rate -> yaw torque low-pass -> allocation, holding the controllers' state."""

    def __init__(self, vehicle: Vehicle, gains: Gains) -> None:
        self.gains = gains
        self.position = PositionController()
        self.rate = RateController()
        self.allocator = Allocator(vehicle)
        self.last_rate_sp: Vec3 = (0.0, 0.0, 0.0)
        self.last_torque: Vec3 = (0.0, 0.0, 0.0)
        self.last_thrust = 0.0
        self._yaw_torque = 0.0  # PX4 MulticopterRateControl's _output_lpf_yaw state
        self._yaw_tau_s = 1.0 / (2.0 * math.pi * YAW_TORQUE_CUTOFF_HZ)

    def reset(self) -> None:
        self.position.reset()
        self.rate.reset_integral()
        self._yaw_torque = 0.0

    def step_attitude(self, target: AttitudeTarget, est: NedState, dt: float, landed: bool) -> Allocation:
        return self._step(attitude_rate_setpoint(est.q, target, self.gains.attitude), target.thrust, est, dt, landed)

    def step_rates(self, target: RateTarget, est: NedState, dt: float, landed: bool) -> Allocation:
        return self._step(target.rates, target.thrust, est, dt, landed)

    def _step(self, rate_sp: Vec3, thrust_sp: float, est: NedState, dt: float, landed: bool) -> Allocation:
        torque = self.rate.update(rate_sp, est.rates, self.gains.rate, dt, landed)
        # PX4 AlphaFilter: alpha = dt / (tau + dt), on the yaw torque only ("high frequency torque caused by rotor
        # acceleration"); the allocator and its saturation feedback see the filtered value
        self._yaw_torque += dt / (self._yaw_tau_s + dt) * (torque[2] - self._yaw_torque)
        torque = (torque[0], torque[1], self._yaw_torque)
        thrust = _clamp(thrust_sp, 0.0, 1.0)
        alloc = self.allocator.allocate(thrust, torque)
        ur, up, uy = alloc.unallocated
        rate = self.rate
        rate.sat_pos = [ur > SATURATION_EPS, up > SATURATION_EPS, uy > SATURATION_EPS]
        rate.sat_neg = [ur < -SATURATION_EPS, up < -SATURATION_EPS, uy < -SATURATION_EPS]
        self.last_rate_sp = rate_sp
        self.last_torque = torque
        self.last_thrust = thrust
        return alloc
