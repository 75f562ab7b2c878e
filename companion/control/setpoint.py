"""The setpoint that goes to PX4 each tick: attitude, normalized collective thrust, optional yaw torque."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class AttitudeSetpoint:
    """What goes to PX4: FRD/NED Euler angles, normalized thrust, optional normalized yaw torque."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust: float  # 0..1
    yaw_torque: float | None = None  # -1..1, sent as body_yaw_rate with MC_YAWRATE_FF = 1

    def is_finite(self) -> bool:
        values = [self.roll_rad, self.pitch_rad, self.yaw_rad, self.thrust]
        if self.yaw_torque is not None:
            values.append(self.yaw_torque)
        return all(math.isfinite(v) for v in values)
