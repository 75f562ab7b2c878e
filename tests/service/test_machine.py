from __future__ import annotations

import pytest

from companion.service.machine import State, StateMachine, Transition, TransitionError


def test_the_landing_path_and_its_record() -> None:
    seen: list[Transition] = []
    clock = iter(range(100))
    sm = StateMachine(lambda: float(next(clock)), seen.append)
    # held offboard (ENGAGE) before the landing is planned
    for state in (State.DEGRADED, State.ENGAGE, State.PLAN, State.TRACK, State.TOUCHDOWN, State.DONE):
        sm.go(state, f"to {state.value}")
    assert [t.new for t in seen] == [
        State.DEGRADED, State.ENGAGE, State.PLAN, State.TRACK, State.TOUCHDOWN, State.DONE
    ]
    assert [t.t_s for t in seen] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    assert seen[1].reason == "to ENGAGE"


@pytest.mark.parametrize("start", [State.DEGRADED, State.ENGAGE, State.PLAN, State.TRACK, State.TOUCHDOWN])
def test_fallback_is_reachable_from_every_active_state(start: State) -> None:
    sm = StateMachine(lambda: 0.0)
    path = [State.DEGRADED, State.ENGAGE, State.PLAN, State.TRACK, State.TOUCHDOWN]
    for s in path[: path.index(start) + 1]:
        sm.go(s, "")
    sm.go(State.FALLBACK, "link lost")
    assert sm.state is State.FALLBACK and not sm.flying_offboard
    sm.go(State.DONE, "landed")
    with pytest.raises(TransitionError):
        sm.go(State.FALLBACK, "again")


def test_illegal_transitions_are_bugs() -> None:
    sm = StateMachine(lambda: 0.0)
    with pytest.raises(TransitionError, match="MONITOR -> TRACK"):
        sm.go(State.TRACK, "skipping ahead")
    sm.go(State.DEGRADED, "")
    sm.go(State.PLAN, "")
    sm.go(State.MONITOR, "dry run")  # the dry run returns to monitoring
    assert sm.state is State.MONITOR
    sm.go(State.DEGRADED, "")
    sm.go(State.ENGAGE, "")
    with pytest.raises(TransitionError, match="ENGAGE -> TRACK"):
        sm.go(State.TRACK, "a landing is planned before it is tracked")
