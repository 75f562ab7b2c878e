"""Every conversion between the paper's frames and PX4's, in one module.

- Paper / model frame: world **ENU** (x east, y north, z up), body **FLU** (x forward, y left, z up),
  ZYX Euler angles (roll phi, pitch theta, yaw psi). Yaw is measured from east, counter-clockwise; a positive
  pitch tilts the thrust towards +x (nose down).
- PX4 frame: world **NED** (x north, y east, z down), body **FRD** (x forward, y right, z down), ZYX Euler
  angles with yaw from north, clockwise; a positive pitch is nose up.

The rotation between the two conventions: ``R_ned_frd = T @ R_enu_flu @ F`` with ``T`` the ENU->NED axis swap
and ``F = diag(1, -1, -1)`` (FRD->FLU), which gives roll_frd = roll_flu, pitch_frd = -pitch_flu and
yaw_ned = pi/2 - yaw_enu.

Quaternions are ``[w, x, y, z]`` (MAVLink order), Hamilton convention, rotating body vectors into the world.
Collective thrust: PX4's normalized thrust is ``hover_thrust * thrust_n / weight_n`` (not tilt-compensated).
All functions take and return arrays with a leading batch shape, except the ``*_floats`` ones: the same
conversions of one vector on plain floats, for the per-setpoint paths (numpy's per-call cost on 3-vectors was
most of a setpoint's); they share the arithmetic with the array versions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeVar

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
Num = TypeVar("Num", float, FloatArray)
Vec3 = tuple[float, float, float]

_ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def _wrap(a: Num) -> Num:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def wrap_angle(angle_rad: npt.ArrayLike) -> FloatArray:
    """Wrap to [-pi, pi)."""
    return _wrap(np.asarray(angle_rad, dtype=np.float64))


def wrap_angle_float(angle_rad: float) -> float:
    return _wrap(float(angle_rad))


def enu_to_ned(v_enu: npt.ArrayLike) -> FloatArray:
    """Position or velocity (..., 3) from ENU (paper) to NED (PX4)."""
    v = np.asarray(v_enu, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v_ned: npt.ArrayLike) -> FloatArray:
    """Position or velocity (..., 3) from NED (PX4) to ENU (paper)."""
    v = np.asarray(v_ned, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu_floats(v: Sequence[float]) -> Vec3:
    """:func:`ned_to_enu` of one vector (the swap is its own inverse: also ENU -> NED)."""
    return (float(v[1]), float(v[0]), -float(v[2]))


enu_to_ned_floats = ned_to_enu_floats


def flu_to_frd(v_flu: npt.ArrayLike) -> FloatArray:
    """Body vector (..., 3), e.g. body rates, from FLU to FRD (its own inverse)."""
    v = np.asarray(v_flu, dtype=np.float64)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


frd_to_flu = flu_to_frd


def euler_enu_to_ned(euler_enu: npt.ArrayLike) -> FloatArray:
    """ZYX Euler angles (..., 3) of an FLU body in ENU -> of the same attitude as FRD body in NED."""
    e = np.asarray(euler_enu, dtype=np.float64)
    return np.stack([e[..., 0], -e[..., 1], wrap_angle(np.pi / 2 - e[..., 2])], axis=-1)


def euler_ned_to_enu(euler_ned: npt.ArrayLike) -> FloatArray:
    """Inverse of :func:`euler_enu_to_ned`."""
    e = np.asarray(euler_ned, dtype=np.float64)
    return np.stack([e[..., 0], -e[..., 1], wrap_angle(np.pi / 2 - e[..., 2])], axis=-1)


def rotation_from_euler(euler: npt.ArrayLike) -> FloatArray:
    """ZYX rotation matrix (..., 3, 3), body -> world, ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    e = np.asarray(euler, dtype=np.float64)
    cr, sr = np.cos(e[..., 0]), np.sin(e[..., 0])
    cp, sp = np.cos(e[..., 1]), np.sin(e[..., 1])
    cy, sy = np.cos(e[..., 2]), np.sin(e[..., 2])
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
            np.stack([-sp, cp * sr, cp * cr], axis=-1),
        ],
        axis=-2,
    )


def euler_from_rotation(r: npt.ArrayLike) -> FloatArray:
    """Inverse of :func:`rotation_from_euler` (pitch in [-pi/2, pi/2])."""
    m = np.asarray(r, dtype=np.float64)
    roll = np.arctan2(m[..., 2, 1], m[..., 2, 2])
    pitch = np.arcsin(np.clip(-m[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(m[..., 1, 0], m[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def enu_flu_rotation_to_ned_frd(r_enu_flu: npt.ArrayLike) -> FloatArray:
    """Attitude as a matrix: ``R_ned_frd = T @ R_enu_flu @ F``."""
    return _ENU_TO_NED @ np.asarray(r_enu_flu, dtype=np.float64) @ _FLU_TO_FRD


def _quat(cr: Num, sr: Num, cp: Num, sp: Num, cy: Num, sy: Num) -> tuple[Num, Num, Num, Num]:
    """The quaternion from the cosines and sines of the half angles."""
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_from_euler(euler: npt.ArrayLike) -> FloatArray:
    """ZYX Euler angles (..., 3) -> unit quaternion (..., 4) ``[w, x, y, z]`` (as MAVLink and MAVSDK use)."""
    h = np.asarray(euler, dtype=np.float64) / 2
    c, s = np.cos(h), np.sin(h)
    return np.stack(_quat(c[..., 0], s[..., 0], c[..., 1], s[..., 1], c[..., 2], s[..., 2]), axis=-1)


def quat_from_euler_floats(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """:func:`quat_from_euler` of one attitude."""
    r, p, y = roll_rad / 2, pitch_rad / 2, yaw_rad / 2
    return _quat(math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y))


def euler_from_quat(q: npt.ArrayLike) -> FloatArray:
    """Unit quaternion (..., 4) ``[w, x, y, z]`` -> ZYX Euler angles (..., 3); normalizes first."""
    qa = np.asarray(q, dtype=np.float64)
    qa = qa / np.linalg.norm(qa, axis=-1, keepdims=True)
    w, x, y, z = qa[..., 0], qa[..., 1], qa[..., 2], qa[..., 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def thrust_n_to_normalized(thrust_n: npt.ArrayLike, hover_thrust: float, weight_n: float) -> FloatArray:
    """Collective thrust [N] -> PX4's normalized thrust, given the normalized thrust that hovers ``weight_n``."""
    return np.asarray(thrust_n, dtype=np.float64) * (hover_thrust / weight_n)


def normalized_to_thrust_n(thrust_norm: npt.ArrayLike, hover_thrust: float, weight_n: float) -> FloatArray:
    """Inverse of :func:`thrust_n_to_normalized`."""
    return np.asarray(thrust_norm, dtype=np.float64) * (weight_n / hover_thrust)


def attitude_from_acceleration_ned(
    accel_ned_mps2: npt.ArrayLike, yaw_ned_rad: npt.ArrayLike, mass_kg: float, gravity_mps2: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Roll, pitch (FRD/NED, rad) and collective thrust [N] that produce a world acceleration at a given yaw.

    The thrust vector is ``m (a - g)`` with ``g = [0, 0, g]`` in NED; the body z axis points against it.
    """
    a = np.asarray(accel_ned_mps2, dtype=np.float64)
    yaw = np.asarray(yaw_ned_rad, dtype=np.float64)
    fx, fy, fz, thrust2 = _heading_thrust(a[..., 0], a[..., 1], a[..., 2], np.cos(yaw), np.sin(yaw), mass_kg,
                                          gravity_mps2)
    thrust = np.sqrt(thrust2)
    safe = np.where(thrust > _NO_THRUST_N, thrust, 1.0)
    roll = np.arcsin(np.clip(fy / safe, -1.0, 1.0))
    pitch = np.arctan2(-fx, -fz)
    return roll, pitch, thrust


def attitude_from_acceleration_ned_floats(
    accel_ned_mps2: Sequence[float], yaw_ned_rad: float, mass_kg: float, gravity_mps2: float
) -> Vec3:
    """:func:`attitude_from_acceleration_ned` of one acceleration."""
    fx, fy, fz, thrust2 = _heading_thrust(accel_ned_mps2[0], accel_ned_mps2[1], accel_ned_mps2[2],
                                          math.cos(yaw_ned_rad), math.sin(yaw_ned_rad), mass_kg, gravity_mps2)
    thrust = math.sqrt(thrust2)
    safe = thrust if thrust > _NO_THRUST_N else 1.0
    return math.asin(min(max(fy / safe, -1.0), 1.0)), math.atan2(-fx, -fz), thrust


_NO_THRUST_N = 1e-9


def _heading_thrust(ax: Num, ay: Num, az: Num, cy: Num, sy: Num, mass_kg: float,
                    gravity_mps2: float) -> tuple[Num, Num, Num, Num]:
    """The thrust vector ``m (a - g)`` in the yaw-aligned (heading) frame, and its squared norm."""
    f0, f1, fz = mass_kg * ax, mass_kg * ay, mass_kg * (az - gravity_mps2)
    fx = cy * f0 + sy * f1
    fy = -sy * f0 + cy * f1
    return fx, fy, fz, fx * fx + fy * fy + fz * fz


EARTH_RADIUS_M = 6_371_000.0


def geodetic_to_local_ned(
    lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, home_lat_deg: float, home_lon_deg: float
) -> FloatArray:
    """Latitude/longitude -> local north/east (..., 2) about home, flat-earth (fine over a few km)."""
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    lat0, lon0 = np.radians(home_lat_deg), np.radians(home_lon_deg)
    north = (lat - lat0) * EARTH_RADIUS_M
    east = wrap_angle(lon - lon0) * EARTH_RADIUS_M * np.cos(lat0)
    return np.stack([north, east], axis=-1)


def local_ned_to_geodetic(
    north_m: npt.ArrayLike, east_m: npt.ArrayLike, home_lat_deg: float, home_lon_deg: float
) -> FloatArray:
    """Inverse of :func:`geodetic_to_local_ned`: (..., 2) latitude, longitude in degrees."""
    lat0 = np.radians(home_lat_deg)
    lat = home_lat_deg + np.degrees(np.asarray(north_m, dtype=np.float64) / EARTH_RADIUS_M)
    lon = home_lon_deg + np.degrees(np.asarray(east_m, dtype=np.float64) / (EARTH_RADIUS_M * np.cos(lat0)))
    return np.stack([lat, lon], axis=-1)

