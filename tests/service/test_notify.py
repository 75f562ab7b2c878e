from __future__ import annotations

import os
import shutil
import socket
import subprocess
from pathlib import Path

import pytest

from companion.service.notify import SystemdNotifier

ROOT = Path(__file__).resolve().parents[2]


def _receiver(tmp_path: Path) -> tuple[socket.socket, str]:
    path = str(tmp_path / "notify.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(1.0)
    return s, path


def test_ready_status_watchdog_stopping(tmp_path: Path) -> None:
    sock, path = _receiver(tmp_path)
    with sock:
        n = SystemdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid())})
        assert n.enabled and n.watchdog_interval_s == 2.0
        n.ready("monitoring")
        n.watchdog()
        n.status("landing")
        n.stopping()
        got = [sock.recv(256).decode() for _ in range(4)]
    assert got == ["READY=1\nSTATUS=monitoring", "WATCHDOG=1", "STATUS=landing", "STOPPING=1"]


def test_abstract_socket(tmp_path: Path) -> None:
    name = f"companion-test-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
        s.bind("\0" + name)
        s.settimeout(1.0)
        SystemdNotifier({"NOTIFY_SOCKET": "@" + name}).ready()
        assert s.recv(64) == b"READY=1"


def test_not_under_systemd_is_a_no_op() -> None:
    n = SystemdNotifier({})
    assert not n.enabled and n.watchdog_interval_s is None
    n.ready()  # nothing to send to, nothing raised
    # another process's watchdog is not ours
    assert SystemdNotifier({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"}).watchdog_interval_s is None


def test_vanished_socket_never_raises(tmp_path: Path) -> None:
    SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "gone.sock")}).watchdog()


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_unit_verifies_and_scores_ok(tmp_path: Path) -> None:
    unit = ROOT / "systemd" / "companion.service"
    proc = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(unit)], capture_output=True, text=True, check=False
    )
    # verify complains about the ExecStart binary missing on this machine; nothing else may be reported
    problems = [ln for ln in proc.stderr.splitlines() if ln.strip() and "is not executable" not in ln
                and "Command /opt/companion" not in ln]
    assert problems == [], proc.stderr
    sec = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", str(unit)], capture_output=True, text=True, check=False
    )
    score_line = next(ln for ln in sec.stdout.splitlines() if "Overall exposure level" in ln)
    score = float(score_line.split("level for")[1].split(":")[1].split()[0])
    assert score <= 2.0, sec.stdout
