"""The project's exception hierarchy, in one place.

Every error the package raises on purpose derives from :class:`CompanionError`, so the CLI and the
service can turn any of them into a clear message (and an exit status or a fallback decision) without
catching unrelated bugs.

- :class:`ConfigError` -- a profile or configuration file is missing, unreadable or invalid. It names the
  file and the field; the CLI exits with status 2.
- :class:`InputError` -- a value given on the command line or through the API is out of range or
  inconsistent (an unknown motor number, a fault no vehicle could have, NaN in a request).
- :class:`InfeasibleError` -- physics says no: the vehicle cannot hover with these motors, or no plan meets
  the constraints before the deadline.
- :class:`LinkError` -- the MAVLink link to the autopilot failed (connection, timeouts, command rejected).
  Typed MAVSDK errors are converted into this at the link boundary.
"""

from __future__ import annotations


class CompanionError(Exception):
    """Base class of every error the package raises on purpose."""


class ConfigError(CompanionError):
    """A profile or configuration file is invalid; the message names the file and the field."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = problems
        if len(problems) == 1:
            super().__init__(f"{source}: {problems[0]}")
        else:
            joined = "\n  ".join(problems)
            super().__init__(f"{source}: {len(problems)} problems\n  {joined}")


class InputError(CompanionError, ValueError):
    """A request is out of range or inconsistent; the message names the offending value."""


class InfeasibleError(CompanionError):
    """The physics or the constraints admit no solution (e.g. the vehicle cannot hover)."""


class LinkError(CompanionError):
    """The link to the autopilot failed or a command was rejected."""
