"""The paper's figures for one plan: positions, velocities, Euler angles, thrust and rotor speeds against time,
above a top view and a side view of the path with the keep-out zones it avoids.

matplotlib is optional (the ``plot`` extra) and imported only here, when a plot is asked for.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from companion.errors import CompanionError
from companion.planner.plan import Plan
from companion.planner.zones import CylinderZone, KeepOutZone, footprint_polygon, horizontal_clearance_m

if TYPE_CHECKING:
    from matplotlib.axes import Axes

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
    fig = Figure(figsize=(9.0, 15.0), layout="constrained")
    grid = fig.add_gridspec(2, 1, height_ratios=(1.0, 3.2))
    top, bottom = fig.add_subfigure(grid[0]), fig.add_subfigure(grid[1])
    _draw_path(top.subplots(1, 2), plan)
    axes = bottom.subplots(5, 1, sharex=True)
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


def _draw_path(axes: np.ndarray, plan: Plan) -> None:  # axes: two matplotlib Axes
    """Top view (x east, y north) and side view (distance from the start against z) with the zones."""
    top, side = axes
    pos = plan.trajectory.position_m
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pos[:, :2], axis=0).T))])
    for zone, clearance in zip(plan.request.keep_out, plan.keep_out_clearance_m, strict=True):
        _draw_zone(top, zone, f"{zone.name} ({clearance:.1f} m)")
        # the zone's extent along the path, where the path passes within its margin
        near = _near_samples(zone, pos)
        if near.any():
            side.fill_between(along, zone.bottom_z_m, zone.top_z_m, where=near, color="tab:red", alpha=0.25)
    top.plot(pos[:, 0], pos[:, 1], color="tab:blue", linewidth=1.5, label="path")
    top.plot(*pos[0, :2], "o", color="tab:green", label="start")
    top.plot(*plan.request.target_m[:2], "x", color="black", label="target")
    top.set_xlabel("x east [m]")
    top.set_ylabel("y north [m]")
    top.set_aspect("equal", adjustable="datalim")
    top.grid(True, alpha=0.3)
    top.legend(loc="best", fontsize="small")
    side.plot(along, pos[:, 2], color="tab:blue", linewidth=1.5)
    side.set_xlabel("distance flown [m]")
    side.set_ylabel("z [m] (zones near the path shaded)")
    side.grid(True, alpha=0.3)


def _draw_zone(ax: Axes, zone: KeepOutZone, label: str) -> None:
    from matplotlib.patches import Circle, Patch, Polygon

    body: Patch
    rim: Patch
    if isinstance(zone, CylinderZone):
        body = Circle(zone.center_m, zone.radius_m, color="tab:red", alpha=0.35, label=label)
        rim = Circle(zone.center_m, zone.radius_m + zone.margin_m, fill=False, color="tab:red", linestyle="--")
    else:
        body = Polygon(np.asarray(zone.vertices_m), closed=True, color="tab:red", alpha=0.35, label=label)
        rim = Polygon(footprint_polygon(zone, zone.margin_m), closed=True, fill=False, color="tab:red", linestyle="--")
    ax.add_patch(body)
    ax.add_patch(rim)


def _near_samples(zone: KeepOutZone, pos: np.ndarray) -> np.ndarray:
    near: np.ndarray = horizontal_clearance_m(zone, pos[:, :2]) < zone.margin_m
    return near
