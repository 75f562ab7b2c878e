"""The ``companion`` Typer app: every command registered, logging configured for the one invoked."""

from __future__ import annotations

import logging
import os
import sys
from typing import Annotated

import typer

from companion.cli import profile
from companion.cli.campaign import campaign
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
app.command("campaign")(campaign)


# Commands an operator watches: they say when they connect and when a client attaches.
INFO_COMMANDS = ("run", "sim")
# syslog priorities journald reads from a "<N>" line prefix (SyslogLevelPrefix=yes, its default)
_JOURNAL_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}


class _JournalFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return f"<{_JOURNAL_PRIORITY.get(record.levelno, 6)}>{super().format(record)}"


def configure_logging(command: str | None, verbose: int) -> None:
    """Root handler on stderr; level and format as described in the :mod:`companion.cli` docstring."""
    base = logging.INFO if command in INFO_COMMANDS else logging.WARNING
    level = max(logging.DEBUG, base - 10 * verbose)
    handler = logging.StreamHandler(sys.stderr)
    if os.environ.get("JOURNAL_STREAM"):
        handler.setFormatter(_JournalFormatter("%(name)s: %(message)s"))
    elif sys.stderr.isatty():
        handler.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(handlers=[handler])  # a no-op when a host (pytest) installed handlers of its own
    logging.getLogger().setLevel(level)


@app.callback()
def _root(
    ctx: typer.Context,
    verbose: Annotated[
        int,
        typer.Option(
            "--verbose", "-v", count=True, metavar="",
            help="One log level more per -v (run and sim show INFO by default, the others WARNING).",
        ),
    ] = 0,
) -> None:
    configure_logging(ctx.invoked_subcommand, verbose)


