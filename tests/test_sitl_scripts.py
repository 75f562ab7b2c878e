"""sitl/: the SIH patch provides the parameter interface the SITL tests drive, and the scripts refuse bad
arguments cleanly (exit 2, one line naming the option) before touching PX4."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

SITL = Path(__file__).resolve().parent.parent / "sitl"
PATCH = SITL / "sih-degradation.patch"


def _added_params() -> dict[str, tuple[str, str]]:
    added = "\n".join(ln[1:] for ln in PATCH.read_text().splitlines() if ln.startswith("+"))
    return {name: (kind, default) for kind, name, default in re.findall(r"PARAM_DEFINE_(\w+)\((\w+), ([^)]+)\)", added)}


def test_patch_defines_the_degradation_interface() -> None:
    params = _added_params()
    assert params == {
        "SIH_MOT_EFF1": ("FLOAT", "1.0f"),
        "SIH_MOT_EFF2": ("FLOAT", "1.0f"),
        "SIH_MOT_EFF3": ("FLOAT", "1.0f"),
        "SIH_MOT_EFF4": ("FLOAT", "1.0f"),
        "SIH_MOT_MODE": ("INT32", "0"),
        "SIH_ESC_EN": ("INT32", "1"),
        "SIH_ESC_MAXRPM": ("FLOAT", "10000.0f"),
    }


def test_patch_touches_only_the_sih_module() -> None:
    files = re.findall(r"^diff --git a/(\S+)", PATCH.read_text(), flags=re.MULTILINE)
    assert files and all(f.startswith("src/modules/simulation/simulator_sih/") for f in files)
    # the degradation acts on the command before SIH's first-order motor lag
    assert "+\t\t\t\tfloat u_sp = degraded_command(i, actuators_out.output[i]);" in PATCH.read_text()


def _run(script: str, *args: str, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["bash", str(SITL / script), *args], capture_output=True, text=True, timeout=30, cwd=tmp_path, check=False
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--instance", "12"], "--instance: '12' is not 0-9"),
        (["--law", "soft"], "--law: 'soft' is not cap or scale"),
        (["--bogus"], "unknown argument '--bogus'"),
        ([], "no PX4 build in"),
    ],
)
def test_start_refuses_bad_arguments(args: list[str], message: str, tmp_path: Path) -> None:
    res = _run("start.sh", "--dir", str(tmp_path / "none"), *args, tmp_path=tmp_path)
    assert res.returncode == 2
    assert res.stdout == ""
    assert res.stderr.startswith("start.sh: ") and message in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_build_refuses_bad_arguments(tmp_path: Path) -> None:
    res = _run("build.sh", "--mirrors", str(tmp_path / "nowhere"), "--dir", str(tmp_path / "px4"), tmp_path=tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip() == f"build.sh: --mirrors: '{tmp_path / 'nowhere'}' is not a folder"
    assert not (tmp_path / "px4").exists()  # nothing cloned or created
    res = _run("build.sh", "--frobnicate", tmp_path=tmp_path)
    assert res.returncode == 2 and "unknown argument '--frobnicate'" in res.stderr
