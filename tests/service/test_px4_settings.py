"""What the service reads from PX4 before it monitors, and what it makes of it."""

from __future__ import annotations

import asyncio
import time

import pytest

from companion.errors import LinkError
from companion.service.px4_settings import HOVER_THRUST_BOUNDS, Px4Settings, read_px4_settings
from companion.service.scripted_link import DEFAULT_PARAMS, ScriptedLink


def read(params: dict[str, float]) -> Px4Settings:
    async def go() -> Px4Settings:
        return await read_px4_settings(ScriptedLink(time.monotonic, params={**DEFAULT_PARAMS, **params}))

    return asyncio.run(go())


def test_defaults_need_no_warning_and_name_the_failsafe_mode() -> None:
    px4 = read({})
    assert px4 == Px4Settings(0.5, 1.0, 4, 0)
    assert px4.offboard_loss_mode == "LAND"
    assert px4.warnings() == []


@pytest.mark.parametrize(("action", "mode"), [(3, "RETURN_TO_LAUNCH"), (5, "HOLD"), (0, None), (2, None)])
def test_offboard_loss_action_to_mode(action: int, mode: str | None) -> None:
    px4 = read({"COM_OBL_RC_ACT": float(action)})
    assert px4.offboard_loss_mode == mode
    assert any("COM_OBL_RC_ACT" in w for w in px4.warnings()) == (mode is None)


def test_hover_thrust_is_kept_in_px4s_range_and_actuator_failure_action_warned_about() -> None:
    px4 = read({"MPC_THR_HOVER": 0.95, "COM_ACT_FAIL_ACT": 1.0})
    assert px4.hover_thrust == HOVER_THRUST_BOUNDS[1]
    assert [w.split(":")[0] for w in px4.warnings()] == ["COM_ACT_FAIL_ACT=1"]


def test_a_parameter_that_cannot_be_read_is_a_link_error() -> None:
    params = dict(DEFAULT_PARAMS)
    del params["COM_OF_LOSS_T"]
    with pytest.raises(LinkError):
        asyncio.run(read_px4_settings(ScriptedLink(time.monotonic, params=params)))
