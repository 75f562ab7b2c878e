"""The paper's figures for one plan: positions, velocities, Euler angles, thrust and rotor speeds against time.

matplotlib is optional (the ``plot`` extra) and imported only here, when a plot is asked for.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from companion.errors import CompanionError
from companion.planner.plan import Plan

log = logging.getLogger(__name__)


class PlotUnavailableError(CompanionError):
    """matplotlib is not installed."""


def plot_plan(plan: Plan, path: str | Path) -> None:
    """Write the figure to ``path`` (format from the suffix, e.g. ``.png``)."""
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise PlotUnavailableError(
            "plotting needs matplotlib: pip install 'companion[plot]' (or pip install matplotlib)"
        ) from None
    tr = plan.trajectory
    t = tr.t_s
    fig = Figure(figsize=(9.0, 12.0), layout="constrained")
    axes = fig.subplots(5, 1, sharex=True)
    panels = (
        ("position [m]", tr.position_m, ("x", "y", "z")),
        ("velocity [m/s]", tr.velocity_mps, ("vx", "vy", "vz")),
        ("Euler angles [deg]", np.degrees(tr.euler_rad), ("roll", "pitch", "yaw")),
        ("thrust u_z [N]", tr.thrust_n[:, None], ("u_z",)),
        ("rotor speed [rpm]", tr.rotor_rpm, ("motor 1", "motor 2", "motor 3", "motor 4")),
    )
    for ax, (label, data, names) in zip(axes, panels, strict=True):
        for k, name in enumerate(names):
            ax.plot(t, data[:, k], label=name, linewidth=1.2)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small", ncol=len(names))
    axes[-1].set_xlabel("time [s]")
    r = plan.request
    status = "feasible" if plan.feasible else "INFEASIBLE"
    fig.suptitle(
        f"{plan.profile} {r.strategy} {r.algorithm} {r.cost}, motor limits {list(r.motor_limits)}, "
        f"yaw {r.yaw_mode}: {status}"
    )
    fig.savefig(path, dpi=110)
    log.info("plot written to %s", path)
