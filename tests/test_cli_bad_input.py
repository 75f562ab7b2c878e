"""Every bad input exits 2 with one line naming the field: no traceback, no hang, nothing flown or written.

The commands that would fly (``demo``, ``run``) get their flight replaced by a function that fails the test,
so these tests prove the validation happens before any work.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from companion.cli import app
from companion.cli.options import parse_motor_limits
from companion.errors import ConfigError, InputError
from companion.profile import bundled_profile_path
from companion.service.config import check_url, parse_config

runner = CliRunner()
S500_TEXT = bundled_profile_path("s500").read_text()


def _invoke(*args: str) -> tuple[int, str]:
    res = runner.invoke(app, list(args))
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    return res.exit_code, res.stderr


def _bad(*args: str, names: str) -> str:
    """Run a command that must refuse its input: exit 2, a single ``error:`` line naming ``names``."""
    code, err = _invoke(*args)
    lines = err.strip().splitlines()
    assert code == 2, (args, err)
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert names in lines[0], lines[0]
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(autouse=True)
def _never_fly(monkeypatch: pytest.MonkeyPatch) -> None:
    """Flying would take half a minute; a test that reaches it has validated too late."""

    async def refuse(*_args: Any, **_kwargs: Any) -> Any:
        raise AssertionError("the command started working before validating its input")

    monkeypatch.setattr("companion.demo.run_demo", refuse)
    monkeypatch.setattr("companion.cli.run.run_service", refuse)


@pytest.fixture
def garbage(tmp_path: Path) -> Path:
    p = tmp_path / "garbage.toml"
    p.write_bytes(bytes([0xBF, 0xFE, 0x00, 0x81]) * 200)
    return p


def test_negative_seed(tmp_path: Path) -> None:
    _bad("demo", "--seed", "-1", names="--seed -1")
    _bad("sim", "--seed", "-1", "--duration", "1", names="--seed -1")


def test_binary_profile_in_every_command(garbage: Path) -> None:
    record = garbage.with_suffix(".jsonl")
    record.write_text('{"type": "actuator_outputs", "t_s": 0.0, "active": 4, "actuator": [1500, 1500, 1500, 1500]}\n')
    for args in (
        ("demo", "--profile", str(garbage)),
        ("sim", "--profile", str(garbage)),
        ("detect", str(record), "--profile", str(garbage)),
        ("run", "--profile", str(garbage)),
        ("profile", "show", str(garbage)),
    ):
        _bad(*args, names="garbage.toml: not a text file")
    code, err = _invoke("profile", "validate", str(garbage))
    assert code == 2 and "garbage.toml: not a text file" in err and "Traceback" not in err
    _bad("run", "--config", str(garbage), names="garbage.toml: not a text file")


def test_demo_numbers_and_choices() -> None:
    _bad("demo", "--fault-at", "1e9", names="--fault-at 1000000000.0: must be below 90 s")
    _bad("demo", "--fault-at", "-1", names="--fault-at -1.0")
    _bad("demo", "--cost", "fastest", names="--cost")
    _bad("demo", "--law", "half", names="--law 'half'")
    _bad("run", "--cost", "fastest", names="planner.cost")


def test_vehicle_mismatch_options(tmp_path: Path) -> None:
    for cmd in ("demo", "sim"):
        _bad(cmd, "--mass-scale", "0", names="--mass-scale 0.0: must be a factor between 0.5 and 2")
        _bad(cmd, "--thrust-scale", "nan", names="--thrust-scale nan")
        _bad(cmd, "--motor-thrust-scale", "5:0.9", names="--motor-thrust-scale '5:0.9': motor must be 1..4")
        _bad(cmd, "--motor-thrust-scale", "2:3", names="--motor-thrust-scale '2:3': the factor must be in [0.5, 1.5]")
    # each factor is plausible, together they cannot fly: the scaled profile says why
    _bad("demo", "--mass-scale", "2", "--thrust-scale", "0.5", names="cannot fly even healthy")


def test_output_paths_are_checked_before_any_work(tmp_path: Path) -> None:
    _bad("demo", "--plot", str(tmp_path / "x.xyz"), names="--plot")
    _bad("demo", "--json", str(tmp_path / "no" / "such" / "dir.json"), "--plot", str(tmp_path), names="--plot")
    _bad("demo", "--record", str(tmp_path), names="--record")
    _bad("run", "--record", str(tmp_path), names="--record")
    config = tmp_path / "c.toml"
    config.write_text(f'[record]\npath = "{tmp_path}"\n')
    _bad("run", "--config", str(config), names="record.path")
    blocker = tmp_path / "file"
    blocker.write_text("")
    _bad("demo", "--json", str(blocker / "out.json"), names="--json")
    _bad("demo", "--plot", str(tmp_path / "no" / "demo.png"), names="--plot")  # savefig makes no folders
    _bad("detect", str(config), "--json", str(tmp_path / "no" / "d.json"), names="no such directory")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "file"]  # nothing written


def test_report_rejects_what_is_not_a_flight_record(tmp_path: Path, garbage: Path) -> None:
    cases = {
        "empty.jsonl": "",
        "huge.jsonl": '{"type": "state", "t_s": 1e999, "old": "MONITOR", "new": "DEGRADED", "reason": "x"}\n',
        "digits.jsonl": '{"type": "state", "t_s": ' + "9" * 5000 + "}\n",
        "other.jsonl": '{"kind": "state", "t": 1.0}\n[1, 2]\nnot json\n',
    }
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
        _bad("report", str(tmp_path / name), names=f"{name}: not a flight record")
    ulog = tmp_path / "flight.ulg"
    ulog.write_bytes(b"ULog\x01\x12\x35\x01" + bytes(range(256)))
    _bad("report", str(ulog), names="flight.ulg: not a JSONL text file")
    _bad("report", str(garbage), names="not a JSONL text file")
    _bad("report", str(tmp_path / "empty.jsonl"), "--plot", str(tmp_path / "r.xyz"), names="--plot")
    assert not (tmp_path / "r.xyz").exists()


def test_report_skips_implausible_lines_of_a_real_record(tmp_path: Path) -> None:
    good = {"type": "state", "t_s": 1.0, "old": "MONITOR", "new": "DEGRADED", "reason": "motors [2]"}
    bad = [
        {"type": "telemetry", "t_s": 2.0, "position_ned_m": [1e308, 0.0, 0.0], "velocity_ned_mps": [0, 0, 0]},
        {"type": "setpoint", "t_s": 1e300, "roll_rad": 0.0, "pitch_rad": 0.0, "thrust": 0.5,
         "position_error_m": 0.0, "hover_thrust": 0.5},
    ]
    rec = tmp_path / "r.jsonl"
    rec.write_text("\n".join(json.dumps(x) for x in [good, *bad]) + "\n")
    res = runner.invoke(app, ["report", str(rec), "--json", "--plot", str(tmp_path / "r.png")])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["skipped_lines"] == 2 and doc["setpoints"] == 0
    assert doc["outcome"] == "aborted"  # the record ends while the service was acting


def _actuator_lines(times: list[float]) -> str:
    return "".join(
        json.dumps({"type": "actuator_outputs", "t_s": t, "active": 4, "actuator": [1500.0] * 4}) + "\n"
        for t in times
    )


def test_detect_is_bounded_whatever_the_timestamps(tmp_path: Path) -> None:
    jump = tmp_path / "jump.jsonl"
    jump.write_text(_actuator_lines([0.02 * k + (1e7 if k > 100 else 0.0) for k in range(200)]))
    huge = tmp_path / "huge.jsonl"
    huge.write_text(_actuator_lines([0.02 * k for k in range(100)] + [1e308]))
    started = time.monotonic()
    res = runner.invoke(app, ["detect", str(jump), "--every", "0.01"])
    assert res.exit_code == 0, res.output
    assert "gap in the record: no samples from 2.000 s to 10000002.020 s" in res.stdout
    res = runner.invoke(app, ["detect", str(huge), "--json", "-"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["bad_times"] == 1
    assert time.monotonic() - started < 10.0


def test_detect_says_when_there_is_no_usable_evidence(tmp_path: Path) -> None:
    nan = tmp_path / "nan.jsonl"
    nan.write_text("".join(
        json.dumps({"type": t, "t_s": 0.02 * k, **f}) + "\n"
        for k in range(300)
        for t, f in (("actuator_outputs", {"active": 4, "actuator": [None] * 4}),
                     ("esc_status", {"index": 0, "rpm": [None] * 4}))
    ))
    res = runner.invoke(app, ["detect", str(nan)])
    assert res.exit_code == 0, res.output
    assert "no usable evidence" in res.stdout and "0.00 0.00" not in res.stdout
    res = runner.invoke(app, ["detect", str(nan), "--json", "-"])
    assert json.loads(res.stdout)["usable_evidence"] is False


def test_detect_shows_healthy_motors_as_ok(tmp_path: Path) -> None:
    rec = tmp_path / "hover.jsonl"
    rec.write_text(_actuator_lines([0.02 * k for k in range(300)]))
    res = runner.invoke(app, ["detect", str(rec)])
    lines = res.stdout.splitlines()
    table = lines[lines.index(next(ln for ln in lines if "t [s]" in ln)) + 1 : lines.index("changes:") - 1]
    assert table[-1].split()[1:] == ["ok"] * 4, res.stdout
    assert not any(">=" in row for row in table)


def test_degenerate_profile_fails_validate(tmp_path: Path) -> None:
    head, first, second, *rest = S500_TEXT.split("[[motors]]")
    second = second.replace("x_m = -0.171827", "x_m = 0.171827").replace("y_m = -0.171827", "y_m = 0.171827")
    twin = tmp_path / "twin.toml"
    twin.write_text("[[motors]]".join([head, first, second, *rest]))
    code, err = _invoke("profile", "validate", str(twin))
    assert code == 2 and "twin.toml: motors[2] is at the position of motors[1]" in err


def test_repeated_motor_limits_are_rejected() -> None:
    _bad("demo", "--motor-limit", "2:0.6", "--motor-limit", "2:0.8", names="motor 2 is given more than once")
    _bad("demo", "--motor-limit", "2:0.6", "--motor-limit", "all:0.8", names="'all' must come first")
    assert parse_motor_limits(["all:0.9", "2:0.6"]) == (0.9, 0.6, 0.9, 0.9)
    with pytest.raises(InputError, match="only once"):
        parse_motor_limits(["all:0.9", "all:0.8"])


def test_inconsistent_service_config_pairs() -> None:
    with pytest.raises(ConfigError, match=r"tracking: replan_error_m \(13.0\) must be below abort_error_m \(12.0\)"):
        parse_config("[tracking]\nreplan_error_m = 13.0\n", "c.toml")
    with pytest.raises(ConfigError, match=r"setpoints: max_age_s \(0.05\) must be at least 3 setpoint periods"):
        parse_config("[setpoints]\nmax_age_s = 0.05\n", "c.toml")
    assert parse_config("[tracking]\nreplan_error_m = 3.0\nabort_error_m = 5.0\n").tracking.abort_error_m == 5.0


@pytest.mark.parametrize(
    "url",
    ["udpin://0.0.0.0:14540", "udpout://127.0.0.1:14600", "tcpin://0.0.0.0:5760", "tcpout://[::1]:5760",
     "serial:///dev/ttyAMA0:921600", "serial:///dev/serial/by-id/usb-PX4-if00:57600"],
)
def test_mavsdk_urls_accepted(url: str) -> None:
    assert check_url(url) == url


def test_bad_urls_exit_2_naming_the_field(tmp_path: Path) -> None:
    for url in ("bogus", "udpin://0.0.0.0", "udpin://0.0.0.0:99999", "udp://:14540", "serial:///dev/ttyS0"):
        _bad("run", "--url", url, names=f"--url '{url}'")
    config = tmp_path / "c.toml"
    config.write_text('[connection]\nurl = "udpin//0.0.0.0:14540"\n')
    _bad("run", "--config", str(config), names="c.toml: connection.url: 'udpin//0.0.0.0:14540' is not a MAVSDK URL")


def test_bundled_profile_names_work_from_any_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    rec = tmp_path / "hover.jsonl"
    rec.write_text(_actuator_lines([0.02 * k for k in range(100)]))
    res = runner.invoke(app, ["detect", str(rec)])  # the default profile, outside the repository
    assert res.exit_code == 0, res.output
    assert "profile: S500 (s500)" in res.stdout
    res = runner.invoke(app, ["detect", str(rec), "--profile", "x500"])
    assert "profile: X500 (x500)" in res.stdout
    _bad("detect", str(rec), "--profile", "s501", names="s501: cannot read: no such profile file (and not a bundled")


def test_help_shows_flags_as_flags_and_units() -> None:
    env = {"COLUMNS": "200", "TERM": "dumb"}
    run_help = runner.invoke(app, ["run", "--help"], env=env).stdout
    dry = next(ln for ln in run_help.splitlines() if "--dry-run" in ln)
    assert "<bool>" not in dry
    detect_help = runner.invoke(app, ["detect", "--help"], env=env).stdout
    assert "SECONDS" in next(ln for ln in detect_help.splitlines() if "--every" in ln)
    assert "<bool>" not in next(ln for ln in detect_help.splitlines() if "--outputs-only" in ln)
    sim_help = runner.invoke(app, ["sim", "--help"], env=env).stdout
    assert "HZ" in next(ln for ln in sim_help.splitlines() if "--rate" in ln)


def test_ctrl_c_exits_130_without_a_traceback(tmp_path: Path) -> None:
    rec = tmp_path / "long.jsonl"
    rec.write_text(_actuator_lines([0.004 * k for k in range(150_000)]))  # a ~10 s replay
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    for delay_s in (0.4, 2.5):  # while importing the commands (about 1 s), and in the middle of the replay
        proc = subprocess.Popen(
            [sys.executable, "-m", "companion", "detect", str(rec)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, env=env,
        )
        time.sleep(delay_s)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 130, err[-2000:]
        assert "Traceback" not in err
