"""The fake's parts on their own: dialect, parameters, allocator, attitude control, modes, config, CLI."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import typer
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from companion.cli.sim import sim
from companion.errors import InputError
from companion.frames import quat_from_euler
from companion.model.mixer import desaturate
from companion.profile import Vehicle, bundled_profile_path, load_profile
from companion.sim import FakeConfig, FlightMode, ScheduledFault, read_record
from companion.sim.config import parse_hostport
from companion.sim.controller import (
    YAW_TORQUE_CUTOFF_HZ,
    Allocator,
    AttitudeTarget,
    Cascade,
    NedState,
    RateTarget,
    attitude_rate_setpoint,
    gains_from_params,
    normalized_allocation,
)
from companion.sim.dialect import load_dialect
from companion.sim.params import PARAM_SPECS, ParamStore, ParamType, decode_value, encode_value

REPO = Path(__file__).resolve().parents[2]

# ---------------------------------------------------------------------------------------------- dialect


def test_dialect_has_the_esc_messages_with_the_standard_crc() -> None:
    from pymavlink.dialects.v20 import common

    assert hasattr(common, "MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS")  # already in pymavlink's common
    assert not hasattr(common, "MAVLINK_MSG_ID_ESC_STATUS")  # why we ship a dialect
    d = load_dialect()
    assert (d.MAVLINK_MSG_ID_ESC_INFO, d.MAVLINK_MSG_ID_ESC_STATUS) == (290, 291)
    # CRC_EXTRA of the standard definitions (MAVSDK drops frames whose CRC_EXTRA differs)
    assert d.MAVLink_esc_info_message.crc_extra == 251
    assert d.MAVLink_esc_status_message.crc_extra == 10
    tx = d.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = d.MAVLink(None)
    frame = bytes(tx.esc_status_encode(0, 123, [3000, 3100, 0, -5], [16.0] * 4, [4.5, 4.6, 0.0, 4.4]).pack(tx))
    (msg,) = rx.parse_buffer(frame)
    assert list(msg.rpm) == [3000, 3100, 0, -5] and msg.index == 0
    frame = bytes(tx.esc_info_encode(0, 1, 7, 4, 5, 0b1011, [0, 0, 64, 0], [0] * 4, [3000] * 4).pack(tx))
    (msg,) = rx.parse_buffer(frame)
    assert msg.info == 0b1011 and list(msg.failure_flags) == [0, 0, 64, 0]


def test_dialect_generation_is_safe_when_two_processes_race(tmp_path: Path) -> None:
    env = {**os.environ, "COMPANION_DIALECT_DIR": str(tmp_path), "PYTHONPATH": str(REPO)}
    code = "from companion.sim.dialect import load_dialect; m = load_dialect(); print(m.MAVLINK_MSG_ID_ESC_INFO)"
    procs = [
        subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=60) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert all(o[0].strip() == b"290" for o in outs)
    generated = list(tmp_path.glob("companion_px4_*.py"))
    assert len(generated) == 1
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".gen-")]  # temporary dirs cleaned up


# ---------------------------------------------------------------------------------------------- parameters


def test_param_encoding_is_px4_bytewise() -> None:
    assert encode_value(1, ParamType.INT32) == pytest.approx(1.4e-45, rel=0.01)  # int bits in the float
    assert decode_value(encode_value(-7, ParamType.INT32), ParamType.INT32) == -7
    assert encode_value(0.55, ParamType.REAL32) == 0.55
    with pytest.raises(InputError):
        decode_value(1.0, 4)  # UINT16: PX4 does not use it


def test_param_store() -> None:
    seen: list[tuple[str, float]] = []
    p = ParamStore({"MC_YAWRATE_K": 0.0})
    p.subscribe(lambda n, v: seen.append((n, v)))
    assert p.get("MC_YAWRATE_K") == 0.0 and p.get("MPC_THR_HOVER") == 0.5
    assert p.set("COM_OBL_RC_ACT", 4.4) == 4.0  # INT32 rounds
    p.set("COM_OBL_RC_ACT", 4)  # unchanged: no notification
    assert seen == [("COM_OBL_RC_ACT", 4.0)]
    with pytest.raises(InputError):
        p.set("NOT_A_PARAM", 1.0)
    with pytest.raises(InputError):
        p.set("MPC_THR_HOVER", math.nan)
    assert all(len(s.name) <= 16 for s in PARAM_SPECS)
    assert len({s.name for s in PARAM_SPECS}) == len(PARAM_SPECS)
    required = {"MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "SYS_FAILURE_EN", "MPC_LAND_SPEED", "MC_YAW_P"}
    required |= {"MC_YAWRATE_P", "MC_YAWRATE_I", "MC_YAWRATE_D", "MC_YAWRATE_K", "MC_YAWRATE_FF", "MC_YR_INT_LIM"}
    required |= {"COM_ACT_FAIL_ACT", "SIM_MOT1_EFF", "SIM_MOT4_LAW", "SIM_MOT_SLOW_EFF"}
    assert required <= set(p)


def test_rate_gains_follow_px4_k_scaling() -> None:
    p = ParamStore({"MC_YAWRATE_K": 0.5, "MC_YAWRATE_FF": 1.0})
    g = gains_from_params(p.snapshot())
    assert g.rate.p[2] == pytest.approx(0.1) and g.rate.i[2] == pytest.approx(0.05)
    assert g.rate.ff[2] == 1.0  # FF is not scaled by K
    assert g.attitude.p[2] == pytest.approx(2.8 / 0.4)  # PX4 divides the yaw P by the yaw weight


# ---------------------------------------------------------------------------------------------- allocation


@pytest.fixture(scope="module")
def vehicles() -> list[Vehicle]:
    return [load_profile(bundled_profile_path(n)) for n in ("s500", "x500")]


def test_normalized_allocation_is_px4s(vehicles: list[Vehicle]) -> None:
    for v in vehicles:
        a = normalized_allocation(v)
        assert np.allclose(a[:, 0], 1.0)
        # PX4 normalizes a quad-X's roll and pitch columns to norm sqrt(4 / 2): entries +-1/sqrt(2), yaw +-1
        assert np.allclose(np.abs(a[:, 1:3]), 1.0 / np.sqrt(2.0))
        assert np.allclose(np.abs(a[:, 3]), 1.0)
        # PX4 quad-x: motor 1 front-right ccw -> roll -, pitch +, yaw + (FRD)
        assert (a[0] * np.array([1.0, np.sqrt(2.0), np.sqrt(2.0), 1.0])).tolist() == pytest.approx([1, -1, 1, 1])
        assert a[:, 3].tolist() == pytest.approx([1.0, 1.0, -1.0, -1.0])


@settings(max_examples=300, deadline=None)
@given(
    st.floats(0.0, 1.0),
    st.floats(-0.6, 0.6),
    st.floats(-0.6, 0.6),
    st.floats(-0.6, 0.6),
)
def test_allocator_fast_path_matches_desaturate(t: float, r: float, p: float, y: float) -> None:
    v = load_profile(bundled_profile_path("s500"))
    alloc = Allocator(v)
    got = alloc.allocate(t, (r, p, y)).commands
    ref = desaturate(np.array([t, r, p, y]), alloc.matrix, np.zeros(4), np.ones(4))
    assert np.allclose(got, ref, atol=1e-12)


def test_allocator_keeps_roll_and_pitch_and_gives_up_thrust(vehicles: list[Vehicle]) -> None:
    alloc = Allocator(vehicles[0])
    a = alloc.allocate(0.9, (0.3, 0.0, 0.0))
    u = np.array(a.commands)
    assert u.max() == pytest.approx(1.0) and u.min() >= 0.0
    achieved_roll = float(np.linalg.pinv(alloc.matrix)[1] @ u)
    assert achieved_roll == pytest.approx(0.3)  # roll kept ...
    assert float(u.mean()) < 0.9  # ... thrust reduced
    a = alloc.allocate(0.9, (0.0, 0.0, 0.5))  # yaw is given up first
    assert a.unallocated[2] > 0.0 and max(a.commands) <= 1.0


def test_yaw_torque_reaches_the_allocator_through_px4s_low_pass(vehicles: list[Vehicle]) -> None:
    # a yaw-rate step with P only: the rate controller asks 0.2 * 0.5 at once, the allocator gets it filtered
    gains = gains_from_params(ParamStore({"MC_YAWRATE_I": 0.0}).snapshot())
    cascade = Cascade(vehicles[0], gains)
    level = NedState((0.0, 0.0, -20.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    dt, tau = 0.004, 1.0 / (2.0 * math.pi * YAW_TORQUE_CUTOFF_HZ)
    torques = []
    for _ in range(round(0.5 / dt)):
        cascade.step_rates(RateTarget((0.0, 0.0, 0.5), 0.5), level, dt, landed=False)
        torques.append(cascade.last_torque[2])
    assert torques[0] == pytest.approx(0.1 * dt / (tau + dt))
    assert torques[round(tau / dt) - 1] == pytest.approx(0.1 * (1.0 - math.exp(-1.0)), rel=0.03)
    assert torques[-1] == pytest.approx(0.1, rel=0.01)
    cascade.reset()
    cascade.step_rates(RateTarget((0.0, 0.0, 0.0), 0.5), level, dt, landed=False)
    assert cascade.last_torque == (0.0, 0.0, 0.0)


def test_attitude_controller_ignores_yaw_when_its_gain_is_zero() -> None:
    gains = gains_from_params(ParamStore({"MC_YAW_P": 0.0}).snapshot()).attitude
    q = (1.0, 0.0, 0.0, 0.0)
    yawed = tuple(quat_from_euler(np.radians([0.0, 0.0, 90.0])).tolist())
    assert np.allclose(attitude_rate_setpoint(q, AttitudeTarget(yawed, 0.5), gains), 0.0, atol=1e-9)
    rolled = tuple(quat_from_euler(np.radians([10.0, 0.0, 0.0])).tolist())
    rate = attitude_rate_setpoint(q, AttitudeTarget(rolled, 0.5), gains)
    assert rate[0] == pytest.approx(6.5 * math.radians(10.0), rel=0.02) and abs(rate[1]) < 1e-9
    # a yaw-rate feed-forward passes even with yaw P = 0 (level: straight into the body z rate)
    rate = attitude_rate_setpoint(q, AttitudeTarget(q, 0.5, -0.4), gains)
    assert rate[2] == pytest.approx(-0.4)


# ---------------------------------------------------------------------------------------------- modes, config


def test_px4_custom_modes() -> None:
    assert FlightMode.HOLD.custom_mode == (4 << 16) | (3 << 24)
    assert FlightMode.OFFBOARD.custom_mode == 6 << 16
    assert FlightMode.POSITION.custom_mode == 3 << 16
    assert FlightMode.from_px4(4, 6) is FlightMode.LAND
    assert FlightMode.from_px4(6, 0) is FlightMode.OFFBOARD
    assert FlightMode.from_px4(4, 4) is None  # mission: not flown by the fake
    assert FlightMode.from_px4(1, 0) is None  # manual: needs RC


def test_config_validation() -> None:
    assert parse_hostport("udpout://127.0.0.1:14540") == ("127.0.0.1", 14540)
    for bad_kw in (
        {"motor_limits": (1.0, 1.2, 1.0, 1.0)},
        {"motor_laws": ("cap", "cut", "cap", "cap")},
        {"physics_rate_hz": 10.0},
        {"spawn_enu_m": (0.0, 0.0, -1.0)},
        {"remote": "nowhere"},
        {"stream_rates_hz": {"NOT_A_STREAM": 1.0}},
    ):
        with pytest.raises(InputError):
            FakeConfig(**bad_kw)  # type: ignore[arg-type]
    with pytest.raises(InputError):
        ScheduledFault(1.0, 5, 0.5)


# ---------------------------------------------------------------------------------------------- CLI


def _app() -> typer.Typer:
    app = typer.Typer()
    app.command()(sim)
    return app


def test_cli_runs_records_and_applies_a_timed_fault(tmp_path: Path) -> None:
    record = tmp_path / "run.jsonl"
    args = [
        "--profile",
        str(bundled_profile_path("s500")),
        "--port",
        "0",
        "--spawn",
        "10,20,5",
        "--motor-limit",
        "2:0.9",
        "--fault-at",
        "0.5",
        "--law",
        "scale",
        "--record",
        str(record),
        "--duration",
        "1.2",
    ]
    result = CliRunner().invoke(_app(), args)
    assert result.exit_code == 0, result.output
    assert "udpout://127.0.0.1:" in result.output
    lines = read_record(record)
    faults = [ln for ln in lines if ln.get("event") == "fault"]
    assert len(faults) == 1 and faults[0]["motor"] == 2 and faults[0]["law"] == "scale"
    assert faults[0]["t"] == pytest.approx(0.5, abs=0.01)
    states = [ln for ln in lines if ln["kind"] == "state"]
    assert states[-1]["pos_enu"] == pytest.approx([10.0, 20.0, 5.0], abs=0.3)
    assert states[-1]["effectiveness"] == [1.0, 0.9, 1.0, 1.0]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--profile", "no/such.toml"], "cannot read"),
        (["--motor-limit", "7:0.5"], "motor must be"),
        (["--spawn", "1,2"], "three comma-separated"),
        (["--law", "cut"], "cap"),
        (["--fault-at", "3"], "needs at least one --motor-limit"),
    ],
)
def test_cli_errors_exit_2(args: list[str], message: str) -> None:
    result = CliRunner().invoke(_app(), ["--port", "0", "--duration", "0.1", *args])
    assert result.exit_code == 2
    assert message in result.output


def test_gust_is_a_seeded_ornstein_uhlenbeck_acceleration(vehicles: list[Vehicle]) -> None:
    from companion.model.dynamics import hover_state
    from companion.sim.vehicle import Airframe, GustConfig

    def series(seed: int) -> np.ndarray[Any, Any]:
        af = Airframe(vehicles[0], hover_state((0.0, 0.0, 10.0)), np.random.default_rng(seed), GustConfig(0.5, 1.0))
        out = []
        for _ in range(20000):
            g = af._update_gust(0.004)
            assert g is not None
            out.append(g.copy())
        return np.array(out)

    a, b = series(3), series(3)
    assert np.array_equal(a, b)  # reproducible from the seed
    assert np.std(a[2000:], axis=0) == pytest.approx([0.5, 0.5, 0.5], rel=0.25)
    assert not np.array_equal(a, series(4))
    calm = Airframe(vehicles[0], hover_state((0.0, 0.0, 10.0)), np.random.default_rng(0))
    assert calm._update_gust(0.004) is None


def test_the_accelerometer_reads_specific_force(s500: Vehicle) -> None:
    # free fall (motors stopped, in the air): weightless; resting on the ground: -g on FRD z; the landing's jolt
    # shows as more than g for a moment
    from companion.model.dynamics import hover_state
    from companion.sim.vehicle import Airframe

    af = Airframe(s500, hover_state((0.0, 0.0, 3.0)), np.random.default_rng(0))
    dt = 1.0 / 250.0
    for _ in range(50):
        af.step([0.0] * 4, False, dt)
    assert np.allclose(af.specific_force_frd(), (0.0, 0.0, 0.0), atol=0.05)
    peak = 0.0
    while not af.contact:
        af.step([0.0] * 4, False, dt)
    for _ in range(10):
        af.step([0.0] * 4, False, dt)
        peak = max(peak, -af.specific_force_frd()[2])
    assert peak > 3 * s500.gravity_mps2  # a 7 m/s touchdown stopped in one step
    for _ in range(100):
        af.step([0.0] * 4, False, dt)
    assert np.allclose(af.specific_force_frd(), (0.0, 0.0, -s500.gravity_mps2), atol=0.05)
