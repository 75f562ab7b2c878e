"""Named layouts of the state and input vectors (the paper's frame: x, y horizontal, z up; ENU world, FLU body).

State ``x`` (..., 12): position, velocity, Euler angles (ZYX roll-pitch-yaw), body rates.
Input ``u`` (..., 4): collective thrust ``u_z`` [N] and body moments ``u_phi, u_theta, u_psi`` [N m] of eqs. (16)-(19).
"""

from __future__ import annotations

from enum import IntEnum


class S(IntEnum):
    """Indices of the state vector."""

    X = 0
    Y = 1
    Z = 2
    VX = 3
    VY = 4
    VZ = 5
    ROLL = 6
    PITCH = 7
    YAW = 8
    P = 9
    Q = 10
    R = 11


class U(IntEnum):
    """Indices of the input vector."""

    THRUST = 0
    ROLL = 1
    PITCH = 2
    YAW = 3


N_STATE = len(S)
N_INPUT = len(U)
POS = slice(S.X, S.Z + 1)
VEL = slice(S.VX, S.VZ + 1)
EULER = slice(S.ROLL, S.YAW + 1)
RATES = slice(S.P, S.R + 1)
