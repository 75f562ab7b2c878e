"""Logging is configured by the CLI only: INFO for the commands an operator watches, a format for each sink."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import pytest

from companion.cli.commands import configure_logging


@pytest.fixture
def root() -> Iterator[logging.Logger]:
    """The root logger, its level and handlers restored after the test."""
    logger = logging.getLogger()
    saved_handlers, saved_level = logger.handlers[:], logger.level
    yield logger
    logger.handlers = saved_handlers
    logger.setLevel(saved_level)


def _configured_line(logger: logging.Logger, level: int, message: str) -> str:
    """How a message looks through the handler the CLI installs on a bare root logger."""
    logger.handlers = []  # pytest's capture handlers, added for each test's call, would keep basicConfig off
    configure_logging("run", 0)
    record = logger.makeRecord("companion.service.link", level, __file__, 1, message, (), None)
    return logger.handlers[0].format(record)


@pytest.mark.parametrize(
    ("command", "verbose", "level"),
    [("run", 0, logging.INFO), ("sim", 0, logging.INFO), ("report", 0, logging.WARNING), ("demo", 1, logging.INFO),
     ("run", 1, logging.DEBUG), ("detect", 5, logging.DEBUG)],
)
def test_default_levels(root: logging.Logger, command: str, verbose: int, level: int) -> None:
    configure_logging(command, verbose)
    assert root.level == level


def test_journal_lines_carry_the_priority_and_no_timestamp(
    root: logging.Logger, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("JOURNAL_STREAM", "8:12345")
    assert _configured_line(root, logging.INFO, "connected") == "<6>companion.service.link: connected"
    assert _configured_line(root, logging.WARNING, "slow").startswith("<4>")


def test_pipes_and_files_get_timestamps(root: logging.Logger, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    line = _configured_line(root, logging.INFO, "connected")  # pytest's stderr is not a terminal
    assert line.endswith(" INFO companion.service.link: connected") and line[:4].isdigit()
