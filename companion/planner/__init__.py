"""Emergency landing planner (issue 3): M-GA / M-PSO over the whole descent (``horizon``) or the paper's
step-by-step algorithms (``stepwise``), to a soft touchdown within the degraded-rotor envelope.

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

__all__ = [
    "ALGORITHMS",
    "COSTS",
    "CSV_COLUMNS",
    "SCHEMA",
    "STRATEGIES",
    "Algorithm",
    "CostKind",
    "Feasibility",
    "GAParams",
    "HorizonConfig",
    "PSOParams",
    "Plan",
    "PlanRequest",
    "PlanStats",
    "PlannerTuning",
    "PlotUnavailableError",
    "StepwiseConfig",
    "Strategy",
    "Trajectory",
    "plan_cost",
    "plan_landing",
    "plan_to_dict",
    "plan_to_json",
    "plot_plan",
    "write_csv",
]
