"""The SITL harness's own logic, without PX4: runs in the default suite."""

from __future__ import annotations

import math
import os
import stat
import time
from pathlib import Path

import pytest

from companion.errors import ConfigError
from companion.service.config import parse_config
from companion.sitl import analysis, fidelity
from companion.sitl.cases import read_record, service_config, state_times
from companion.sitl.gcs import PARAM_TYPE_INT32, PARAM_TYPE_REAL32, _decode_param, _encode_param
from companion.sitl.process import ENV_PX4_BIN, Px4Build, Px4Process
from companion.sitl.recording import TruthSample


def _truth(t_s: float, down_m: float, vd_mps: float, vn_mps: float = 0.0) -> TruthSample:
    return TruthSample(t_s, (0.0, 0.0, down_m), (vn_mps, 0.0, vd_mps), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_int_parameters_travel_bytewise() -> None:
    raw = _encode_param(4, PARAM_TYPE_INT32)
    assert raw != 4.0  # the int's bytes, not its value
    assert _decode_param(raw, PARAM_TYPE_INT32) == 4
    assert _decode_param(_encode_param(0.5212, PARAM_TYPE_REAL32), PARAM_TYPE_REAL32) == pytest.approx(0.5212)


def test_contact_speed_is_the_last_airborne_sample() -> None:
    # on the ground before takeoff, climb to 2 m, fall at 3 m/s, SIH stops the vehicle dead at contact
    truth = [_truth(0.0, 0.0, 0.0), _truth(1.0, -2.0, 0.0)]
    truth += [_truth(1.0 + 0.01 * k, -2.0 + 0.03 * k, 3.0, 0.4) for k in range(1, 67)]
    truth += [_truth(1.68, 0.01, 0.0), _truth(1.7, 0.01, 0.0)]
    contact = analysis.first_contact(truth, 0.0)
    assert contact is not None
    assert contact.t_s == pytest.approx(1.68)
    assert contact.vertical_mps == pytest.approx(3.0)
    assert contact.horizontal_mps == pytest.approx(0.4)
    assert analysis.first_contact(truth[:10], 0.0) is None  # still airborne: no contact
    assert analysis.first_contact(truth[:1], 0.0) is None  # on the ground, never airborne: no contact
    assert analysis.first_stop(truth, contact.t_s) == pytest.approx(1.68)  # a hard hit: stopped at contact


def test_a_vehicle_at_hover_thrust_sinks_through_sihs_ground_before_it_stops() -> None:
    # reaches height 0 at 0.2 m/s braking (thrust above weight): SIH's ground does not push, it sinks 7 cm on,
    # slowing, and stops only when its thrust drops below its weight (2 cm/s left: stopped dead)
    truth = [_truth(0.0, -1.0, 0.2), _truth(4.9, -0.02, 0.2)]
    truth += [_truth(5.0 + 0.1 * k, 0.02 * k, 0.2 - 0.025 * k) for k in range(8)]
    truth += [_truth(5.8, 0.074, 0.0), _truth(5.9, 0.074, 0.0)]
    contact = analysis.first_contact(truth, 0.0)
    assert contact is not None and contact.t_s == pytest.approx(4.9)
    assert contact.vertical_mps == pytest.approx(0.2)
    assert analysis.first_stop(truth, contact.t_s) == pytest.approx(5.8)
    assert analysis.first_stop(truth[:-2], contact.t_s) is None  # still moving at the end of the recording


def test_service_config_is_valid_and_points_at_the_instance(tmp_path: Path) -> None:
    text = service_config(Path("/opt/s500.toml"), 3, tmp_path / "flight.jsonl", dry_run=True)
    cfg = parse_config(text, "generated")
    assert cfg.connection.url == "udpin://0.0.0.0:14543"
    assert cfg.dry_run is True
    assert cfg.record.path == str(tmp_path / "flight.jsonl")
    assert [(s.north_m, s.east_m, s.down_m) for s in cfg.landing_sites] == [(0.0, 0.0, 0.0)]


def test_state_times_are_on_the_wall_clock(tmp_path: Path) -> None:
    path = tmp_path / "flight.jsonl"
    path.write_text('{"type":"event","t_s":0.5,"what":"start","wall_time_s":1000.0}\n'
                    '{"type":"state","t_s":2.0,"old":"MONITOR","new":"DEGRADED","reason":"m2"}\n'
                    '{"type":"state","t_s":2.5,"old":"DEGRAD')  # torn last line
    assert state_times(read_record(path)) == [(1002.0, "DEGRADED", "m2")]


def test_px4_build_from_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv(ENV_PX4_BIN, raising=False)
    assert Px4Build.from_env() is None
    monkeypatch.setenv(ENV_PX4_BIN, str(tmp_path / "missing"))
    with pytest.raises(ConfigError, match=ENV_PX4_BIN):
        Px4Build.from_env()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat_path = Path(f"/proc/{pid}/stat")
    return not (stat_path.exists() and stat_path.read_text().split()[2] == "Z")


def test_stop_kills_the_whole_process_group(tmp_path: Path) -> None:
    """A PX4 stand-in that ignores SIGTERM and leaves a child behind: stop() still ends both."""
    etc = tmp_path / "etc"
    (etc / "init.d-posix").mkdir(parents=True)
    binary = tmp_path / "px4"
    binary.write_text("#!/bin/sh\ntrap '' TERM\nsleep 60 &\necho $! > child.pid\nwhile true; do sleep 1; done\n")
    binary.chmod(binary.stat().st_mode | stat.S_IXUSR)
    proc = Px4Process(Px4Build(binary, etc), instance=9, run_dir=tmp_path / "run")
    proc.start()
    child_file = tmp_path / "run" / "child.pid"
    deadline = time.monotonic() + 5.0
    while not (child_file.exists() and child_file.read_text().strip()) and time.monotonic() < deadline:
        time.sleep(0.05)
    child = int(child_file.read_text())
    leader = proc.pid
    assert leader is not None and proc.alive() and _alive(child)
    proc.stop()
    assert not proc.alive()
    deadline = time.monotonic() + 2.0
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(child)


def test_attitude_step_metrics_on_a_known_response() -> None:
    # roll reaches 90 % at 0.2 s; yaw goes 5 deg past a 45 deg target at 0.8 s and is 2 deg off at 1.5 s
    target = (math.radians(20.0), math.radians(-10.0), math.radians(45.0))
    def sample(t: float, roll_deg: float, yaw_deg: float) -> tuple[float, tuple[float, float, float]]:
        return t, (math.radians(roll_deg), target[1], math.radians(yaw_deg))
    got = fidelity.step_response([sample(0.1, 10.0, 10.0), sample(0.2, 18.5, 30.0), sample(0.8, 20.0, 50.0),
                                  sample(1.5, 21.0, 47.0), sample(2.5, 20.0, 45.0)], target)
    assert got["roll_90pct_s"] == pytest.approx(0.2)
    assert got["yaw_overshoot_deg"] == pytest.approx(5.0)
    assert got["max_yaw_error_1_2s_deg"] == pytest.approx(2.0)
    assert got["max_roll_error_1_2s_deg"] == pytest.approx(1.0)
    assert got["max_pitch_error_1_2s_deg"] == pytest.approx(0.0, abs=1e-9)


def test_hover_noise_figures_map_to_the_metric_names() -> None:
    noise = {"accel_std_mps2": [0.3, 1.2, 1.0], "gyro_std_radps": [0.13, 0.06, 0.03], "max_tilt_deg": 2.2}
    got = fidelity.sitl_hover_metrics(noise)
    assert got["accel_std_z_mps2"] == 1.0 and got["gyro_std_x_radps"] == 0.13 and got["max_tilt_deg"] == 2.2
    assert {k for k, _ in fidelity.HOVER_METRICS} == set(got)
