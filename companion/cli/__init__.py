"""The ``companion`` command line. Only this package configures logging handlers.

Log output goes to stderr. ``run`` and ``sim`` show INFO by default (connecting, a client attaching, state
changes), the other commands WARNING; each ``-v`` shows one level more. The format suits where it goes: on a
terminal ``LEVEL message``; under systemd (``JOURNAL_STREAM`` set) ``<priority>logger: message``, which
journald turns into the entry's priority and stamps with its own time; anywhere else (a file, a pipe) with a
timestamp and the logger's name.
"""

from __future__ import annotations

import sys
from typing import Any

# Ctrl-C anywhere, even while the commands are still being imported: exit status 130, no traceback.
INTERRUPTED_STATUS = 130


def main() -> None:
    """The console entry point. The app is imported here, not at module level, so that an interrupt during the
    (slow) import of the commands exits cleanly too."""
    try:
        from companion.cli.commands import app

        app()
    except KeyboardInterrupt:
        # CPython (3.11-3.13) flags an interrupt that stopped an exec() of a string (dataclasses compile their
        # methods that way while being imported) as unhandled, and under ``python -m`` then ends the process
        # by SIGINT instead of with our status; a completed exec() of a string clears that flag.
        exec("pass")
        sys.exit(INTERRUPTED_STATUS)


def __getattr__(name: str) -> Any:
    """``from companion.cli import app`` (tests, embedding) still works, imported on first use."""
    if name == "app":
        from companion.cli.commands import app

        return app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
