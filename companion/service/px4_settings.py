"""The PX4 parameters the service relies on, read at start and again while monitoring, and what they imply.

``MPC_THR_HOVER`` seeds the tracker's hover thrust (until the calibration measures it); ``COM_OF_LOSS_T`` and
``COM_OBL_RC_ACT`` say what PX4 does when the setpoints stop (the mode it switches to counts as PX4's own doing,
not a pilot's, when the link returns); ``COM_ACT_FAIL_ACT`` non-zero means PX4 would act on its own motor-failure
flag and fight the service.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.service.link import Link

HOVER_THRUST_BOUNDS = (0.1, 0.8)  # PX4's own range for MPC_THR_HOVER
DEFAULT_HOVER_THRUST = 0.5
# COM_OBL_RC_ACT values a companion without RC can live with, and the mode PX4 switches to for each
OFFBOARD_LOSS_MODES = {3: "RETURN_TO_LAUNCH", 4: "LAND", 5: "HOLD"}
NO_ACTUATOR_FAILURE_ACTION = 0


@dataclass(frozen=True)
class Px4Settings:
    hover_thrust: float = DEFAULT_HOVER_THRUST
    offboard_loss_s: float | None = None
    offboard_loss_action: int | None = None
    actuator_failure_action: int | None = None

    @property
    def offboard_loss_mode(self) -> str | None:
        """The mode PX4's offboard-loss failsafe switches to, when it is one without a pilot."""
        return None if self.offboard_loss_action is None else OFFBOARD_LOSS_MODES.get(self.offboard_loss_action)

    def warnings(self) -> list[str]:
        """Where PX4's configuration would fight the service."""
        out = []
        if self.offboard_loss_action is not None and self.offboard_loss_mode is None:
            out.append(f"COM_OBL_RC_ACT={self.offboard_loss_action}: on offboard loss PX4 would switch to a "
                       "manual-pilot mode; a companion without RC needs 4 (Land)")
        if self.actuator_failure_action not in (None, NO_ACTUATOR_FAILURE_ACTION):
            out.append(f"COM_ACT_FAIL_ACT={self.actuator_failure_action}: PX4 will take over on its own "
                       "motor-failure flag")
        return out


async def read_px4_settings(link: Link) -> Px4Settings:
    """Read them over ``link``; raises LinkError."""
    hover = await link.get_param("MPC_THR_HOVER")
    return Px4Settings(
        hover_thrust=min(max(hover, HOVER_THRUST_BOUNDS[0]), HOVER_THRUST_BOUNDS[1]),
        offboard_loss_s=await link.get_param("COM_OF_LOSS_T"),
        offboard_loss_action=int(await link.get_param("COM_OBL_RC_ACT")),
        actuator_failure_action=int(await link.get_param("COM_ACT_FAIL_ACT")),
    )
