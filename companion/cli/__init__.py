"""The ``companion`` command line. Only this package configures logging handlers."""

from __future__ import annotations

import logging
from typing import Annotated

import typer

from companion.cli import profile
from companion.cli.demo import demo
from companion.cli.detect import detect
from companion.cli.plan import plan
from companion.cli.report import report
from companion.cli.run import run
from companion.cli.sim import sim

app = typer.Typer(
    help="Land a PX4 quadrotor with degraded motors in minimum time: plan, simulate, detect, fly.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
app.add_typer(profile.app, name="profile")
app.command("demo")(demo)
app.command("plan")(plan)
app.command("run")(run)
app.command("sim")(sim)
app.command("detect")(detect)
app.command("report")(report)


@app.callback()
def _root(
    verbose: Annotated[int, typer.Option("--verbose", "-v", count=True, help="More log output (-vv debug).")] = 0,
) -> None:
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def main() -> None:
    app()
