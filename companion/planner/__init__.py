"""Emergency landing planner (issues 3, 15): M-GA / M-PSO over the whole descent (``horizon``) or the paper's
step-by-step algorithms (``stepwise``), to a soft touchdown within the degraded-rotor envelope, clear of
keep-out zones.

Entry point: :func:`plan_landing` (pure, synchronous, no asyncio; run it in a worker thread). See
``docs/planner.md``.
"""

from companion.planner.core import plan_cost, plan_landing
from companion.planner.plan import Feasibility, Plan, PlanStats, Trajectory
from companion.planner.plot import PlotUnavailableError, plot_plan
from companion.planner.request import (
    ALGORITHMS,
    COSTS,
    STRATEGIES,
    Algorithm,
    CostKind,
    GAParams,
    HorizonConfig,
    PlannerTuning,
    PlanRequest,
    PSOParams,
    StepwiseConfig,
    Strategy,
)
from companion.planner.serialize import CSV_COLUMNS, SCHEMA, plan_to_dict, plan_to_json, write_csv
from companion.planner.zones import CylinderZone, KeepOutSpec, KeepOutZone, PrismZone, load_keep_out

__all__ = [
    "ALGORITHMS",
    "COSTS",
    "CSV_COLUMNS",
    "SCHEMA",
    "STRATEGIES",
    "Algorithm",
    "CostKind",
    "CylinderZone",
    "Feasibility",
    "GAParams",
    "HorizonConfig",
    "KeepOutSpec",
    "KeepOutZone",
    "PSOParams",
    "Plan",
    "PlanRequest",
    "PlanStats",
    "PlannerTuning",
    "PlotUnavailableError",
    "PrismZone",
    "StepwiseConfig",
    "Strategy",
    "Trajectory",
    "load_keep_out",
    "plan_cost",
    "plan_landing",
    "plan_to_dict",
    "plan_to_json",
    "plot_plan",
    "write_csv",
]
