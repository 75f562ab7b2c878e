"""The quadrotor model of the paper (section II), pure numpy over a leading batch axis."""

from companion.model.dynamics import (
    angular_acceleration,
    euler_rates,
    hover_state,
    state_derivative,
    thrust_direction,
    translational_acceleration,
)
from companion.model.integrate import rk4_step, simulate
from companion.model.layout import EULER, N_INPUT, N_STATE, POS, RATES, VEL, S, U
from companion.model.mixer import (
    Allocation,
    allocate,
    allocation_matrix,
    check_motor_limits,
    desaturate,
    gyro_speed_radps,
    inputs_from_rotor_speeds,
    mixer_matrix,
    rotor_speed_bounds_rpm2,
)

__all__ = [
    "EULER",
    "N_INPUT",
    "N_STATE",
    "POS",
    "RATES",
    "VEL",
    "Allocation",
    "S",
    "U",
    "allocate",
    "allocation_matrix",
    "angular_acceleration",
    "check_motor_limits",
    "desaturate",
    "euler_rates",
    "gyro_speed_radps",
    "hover_state",
    "inputs_from_rotor_speeds",
    "mixer_matrix",
    "rk4_step",
    "rotor_speed_bounds_rpm2",
    "simulate",
    "state_derivative",
    "thrust_direction",
    "translational_acceleration",
]
