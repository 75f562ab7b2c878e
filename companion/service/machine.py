"""The decision state machine: named states, legal transitions, every transition logged and recorded.

MONITOR -> DEGRADED -> ENGAGE -> PLAN -> TRACK -> TOUCHDOWN -> DONE, with FALLBACK reachable from every state
(and ending in DONE, or in ENGAGE again when a link-loss fallback is resumed): the vehicle is held offboard
(ENGAGE) before the landing is planned, so the sink is arrested while the planner works. A dry run goes
DEGRADED -> PLAN -> MONITOR after logging the plan it would have flown. Replanning in flight is an event inside
TRACK: the setpoint stream never pauses for it.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Callable
from dataclasses import dataclass

from companion.errors import CompanionError

log = logging.getLogger(__name__)


class State(enum.Enum):
    MONITOR = "MONITOR"
    DEGRADED = "DEGRADED"
    PLAN = "PLAN"
    ENGAGE = "ENGAGE"
    TRACK = "TRACK"
    TOUCHDOWN = "TOUCHDOWN"
    DONE = "DONE"
    FALLBACK = "FALLBACK"


_ALLOWED: dict[State, frozenset[State]] = {
    State.MONITOR: frozenset({State.DEGRADED, State.DONE}),
    State.DEGRADED: frozenset({State.ENGAGE, State.PLAN, State.MONITOR}),
    State.PLAN: frozenset({State.TRACK, State.MONITOR}),
    State.ENGAGE: frozenset({State.PLAN}),
    State.TRACK: frozenset({State.TOUCHDOWN}),
    State.TOUCHDOWN: frozenset({State.DONE}),
    State.FALLBACK: frozenset({State.DONE, State.ENGAGE}),  # ENGAGE: resumed after a link-loss fallback
    State.DONE: frozenset(),
}


class TransitionError(CompanionError):
    """A transition the machine does not allow (a bug, never a vehicle condition)."""


@dataclass(frozen=True)
class Transition:
    t_s: float
    old: State
    new: State
    reason: str


class StateMachine:
    def __init__(self, clock: Callable[[], float], on_transition: Callable[[Transition], None] | None = None) -> None:
        self._clock = clock
        self._state = State.MONITOR
        self._on_transition = on_transition
        self.history: list[Transition] = []

    @property
    def state(self) -> State:
        return self._state

    @property
    def flying_offboard(self) -> bool:
        return self._state in (State.ENGAGE, State.TRACK, State.TOUCHDOWN)

    def go(self, new: State, reason: str) -> Transition:
        old = self._state
        if new is not State.FALLBACK and new not in _ALLOWED[old]:
            raise TransitionError(f"illegal transition {old.value} -> {new.value} ({reason})")
        if new is State.FALLBACK and old in (State.FALLBACK, State.DONE):
            raise TransitionError(f"already {old.value}; cannot fall back again ({reason})")
        tr = Transition(self._clock(), old, new, reason)
        self._state = new
        self.history.append(tr)
        level = logging.WARNING if new in (State.DEGRADED, State.FALLBACK) else logging.INFO
        log.log(level, "state %s -> %s: %s", old.value, new.value, reason)
        if self._on_transition is not None:
            self._on_transition(tr)
        return tr
