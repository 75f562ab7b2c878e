"""The demo's figure: every motor visible, estimates from the detection on, planned and flown thrust."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from companion.demo import DemoOutcome, Truth, plot_demo
from companion.report import FlightLog
from companion.service.service import ServiceResult

DETECTED_S = 5.2


def _outcome() -> DemoOutcome:
    t = np.arange(0.0, 10.0, 0.05)
    state = np.zeros((t.size, 12))
    state[:, 2] = np.linspace(20.0, 0.0, t.size)
    eff = np.ones((t.size, 4))
    eff[t >= 5.0, 1] = 0.6
    summary: dict[str, Any] = {
        "touchdown_speed_mps": 0.3, "estimated_motor_limits": [1.0, 0.57, 1.0, 1.0], "detected_s": DETECTED_S,
        "states": [{"t_s": DETECTED_S, "state": "DEGRADED", "reason": ""}], "profile": "S500",
        "motor_limits": [1.0, 0.6, 1.0, 1.0], "outcome": "landed",
    }
    truth = Truth(t_s=list(t), state=state.tolist(), effectiveness=eff.tolist())
    return DemoOutcome(summary, truth, ServiceResult(), sim_offset_s=1.0, weight_n=16.7)


@pytest.fixture
def figure(monkeypatch: pytest.MonkeyPatch) -> list[Figure]:
    """The figure plot_demo draws, caught before it is closed."""
    caught: list[Figure] = []
    close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig: (caught.append(fig), close(fig)))
    return caught


def test_motors_estimates_and_flown_thrust(tmp_path: Path, figure: list[Figure]) -> None:
    flight = FlightLog(setpoints=[{"t_s": 4.5 + 0.02 * k, "thrust": 0.55} for k in range(100)])
    plot_demo(_outcome(), tmp_path / "demo.png", flight)
    assert (tmp_path / "demo.png").stat().st_size > 10_000
    axes = figure[0].axes
    eff = next(a for a in axes if a.get_title() == "motor effectiveness")
    truth = [ln for ln in eff.get_lines() if "(truth)" in str(ln.get_label())]
    assert len(truth) == 4 and len({str(ln.get_linestyle()) for ln in truth}) == 4  # the healthy three differ
    (estimate,) = [c for c in eff.collections if isinstance(c, LineCollection)]
    assert estimate.get_segments()[0][0][0] == pytest.approx(DETECTED_S)  # not from t = 0
    flown = [ln for a in axes for ln in a.get_lines() if str(ln.get_label()).startswith("flown setpoint")]
    assert len(flown) == 1 and flown[0].get_xdata()[0] == pytest.approx(5.5)  # service clock + offset


def test_without_a_flight_record_only_the_truth(tmp_path: Path, figure: list[Figure]) -> None:
    plot_demo(_outcome(), tmp_path / "demo.svg")
    labels = [str(ln.get_label()) for a in figure[0].axes for ln in a.get_lines()]
    assert not any(lb.startswith("flown setpoint") for lb in labels)
    assert (tmp_path / "demo.svg").read_text().startswith("<?xml")
