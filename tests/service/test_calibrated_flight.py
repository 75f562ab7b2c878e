"""End to end in simulated time: a vehicle that differs from the profile the service was given.

The fake flies the true vehicle (heavier, or with weaker propellers); the service gets the nominal S500 profile,
calibrates the vehicle in the healthy hover before the fault (motor 2 capped at 10 s) and lands it: at the site
when the true envelope allows the transit, below otherwise, and straight down under its own control when no
plan is feasible and PX4's LAND could not hold the vehicle either.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from test_e2e_simtime import CONTACT_LATENCY_S, START, SimFlight, fly_virtual, stop_after

from companion.model import S
from companion.profile import Vehicle, scaled_vehicle
from companion.report import read_flight_log
from companion.service.machine import State
from companion.sim import FakeAutopilot, FakeConfig
from companion.sim.config import ScheduledFault
from companion.sim.virtual_time import run_virtual

FAULT_AT_S = 10.0  # after a healthy hover long enough to calibrate
CALIBRATION_TOLERANCE = 0.05  # the bar: thrust-to-weight within 5 % before the fault


def cap(fraction: float) -> tuple[ScheduledFault, ...]:
    return (ScheduledFault(FAULT_AT_S, 2, fraction, "cap"),)


def thrust_to_weight(v: Vehicle) -> float:
    return v.max_thrust_n / v.weight_n


def assert_calibrated(f: SimFlight, true: Vehicle) -> None:
    c = f.result.calibration
    assert c is not None, "no calibration before the fault"
    assert c.t_s <= FAULT_AT_S  # made at the onset's instant at the latest: no sample the fault has changed
    assert c.thrust_to_weight == pytest.approx(thrust_to_weight(true), rel=CALIBRATION_TOLERANCE)
    lines = [r for r in f.records if r["type"] == "calibration"]
    assert lines and lines[0]["calibration"]["source"] == "rpm"
    assert f.record_path is not None  # companion report shows the estimate the landing was planned with
    shown = read_flight_log(f.record_path).summary()["calibration"]
    assert shown["thrust_to_weight"] == pytest.approx(c.thrust_to_weight, abs=1e-3)


def assert_soft(f: SimFlight, vehicle: Vehicle) -> None:
    assert f.result.outcome == "landed", (f.result.reason, f.states())
    assert f.fake.events_of("crash") == []
    first = f.fake.events_of("touchdown")[0]
    assert first.data["speed_mps"] <= vehicle.limits.touchdown_speed_mps
    assert f.touchdown_seen_s is not None
    assert 0.0 <= f.transition_s(State.TOUCHDOWN) - f.touchdown_seen_s <= CONTACT_LATENCY_S
    assert f.result.params_restored


def test_a_heavier_vehicle_is_measured_warned_about_and_landed(s500: Vehicle, tmp_path: Path) -> None:
    true = scaled_vehicle(s500, mass_scale=1.15)
    f = fly_virtual(s500, cap(0.6), flown=true, record_path=tmp_path / "flight.jsonl")
    assert_calibrated(f, true)
    warnings = [r for r in f.records if r["type"] == "event" and r["what"] == "calibration_warning"]
    assert len(warnings) == 1
    assert_soft(f, s500)
    # flown as the measured vehicle: its envelope (T/W ~1.07-1.10 with the cap) is too thin for the 141 m transit:
    # it comes down where it was, planned straight down or without a plan (the profile's envelope would have tried
    # the site)
    x = f.fake.state_enu
    assert math.hypot(x[S.X] - START[0], x[S.Y] - START[1]) <= 10.0


def test_weak_propellers_and_a_deep_cap_descend_straight_down_softly(s500: Vehicle, tmp_path: Path) -> None:
    # T/W 1.63 instead of 1.92, then motor 2 capped at 0.5: about 2 % of thrust beyond the weight is left, no
    # plan keeps the planner's margins, PX4's LAND could not hold it: the service brings it down itself
    true = scaled_vehicle(s500, thrust_scale=0.85)
    f = fly_virtual(s500, cap(0.5), flown=true, record_path=tmp_path / "flight.jsonl")
    assert_calibrated(f, true)
    assert [r["reason"] for r in f.records if r["type"] == "event" and r["what"] == "no_plan"]
    track = next(t for t in f.result.transitions if t.new is State.TRACK)
    assert "straight down" in track.reason
    assert_soft(f, s500)
    assert f.fake.commander.offboard is not None  # never handed to PX4


def px4_alone_touchdown_mps(true: Vehicle, faults: tuple[ScheduledFault, ...]) -> float:
    """PX4 alone with the fault (no companion): its touchdown speed."""

    async def fly() -> float:
        fake = FakeAutopilot(true, FakeConfig(spawn_enu_m=START, faults=faults, seed=3,
                                              params={"COM_OBL_RC_ACT": 4.0}))
        await fake.start(udp=False)
        try:
            await fake.wait_for_event("touchdown", 120.0)
        finally:
            await fake.stop()
        return float(fake.events_of("touchdown")[0].data["speed_mps"])

    return run_virtual(fly())


def test_a_vehicle_that_cannot_hover_hits_slower_than_with_px4_alone(s500: Vehicle) -> None:
    # heavier and weaker: T/W 1.42, with motor 2 capped at 0.6 at most 0.97 of the weight: nobody can land it
    # softly, but full thrust all the way down under the service beats PX4's LAND
    true = scaled_vehicle(s500, mass_scale=1.15, thrust_scale=0.85)
    f = fly_virtual(s500, cap(0.6), flown=true)
    assert f.result.outcome == "landed" and f.result.crash
    ours = float(f.fake.events_of("touchdown")[0].data["speed_mps"])
    alone = px4_alone_touchdown_mps(true, cap(0.6))
    assert ours < 0.6 * alone, (ours, alone)


def test_a_vehicle_as_profiled_is_not_warned_about(s500: Vehicle, tmp_path: Path) -> None:
    f = fly_virtual(s500, (), during=stop_after(8.0), record_path=tmp_path / "flight.jsonl")
    assert f.result.outcome == "idle"
    lines = [r["calibration"] for r in f.records if r["type"] == "calibration"]
    assert lines
    assert lines[-1]["thrust_to_weight"] == pytest.approx(thrust_to_weight(s500), rel=0.02)
    assert [r for r in f.records if r["type"] == "event" and r["what"] == "calibration_warning"] == []


def test_a_worn_propeller_is_found_and_flown_as_weaker(s500: Vehicle, tmp_path: Path) -> None:
    # motor 2's propeller gives 85 % of the profile's thrust, and motor 2 is the one that then fails: the moment
    # balance of the hover finds the prop, the landing plans with motor 2 weaker than its speed alone says
    props = (1.0, 0.85, 1.0, 1.0)
    f = fly_virtual(s500, cap(0.6), record_path=tmp_path / "flight.jsonl", prop_thrust_scales=props)
    c = f.result.calibration
    assert c is not None and c.motor_scales is not None
    assert c.thrust_to_weight == pytest.approx(thrust_to_weight(s500) * sum(props) / 4, rel=CALIBRATION_TOLERANCE)
    expected = [k / (sum(props) / 4) for k in props]
    assert c.motor_scales == pytest.approx(expected, abs=0.03)
    assert f.result.plan is not None
    planned = f.result.plan.request.motor_limits
    assert planned[1] < 0.6 * math.sqrt(expected[1]) + 0.02  # the cap, times the prop's share
    assert_soft(f, s500)


def test_a_new_fault_during_the_straight_descent_flies_on_without_a_plan(s500: Vehicle, tmp_path: Path) -> None:
    # too thin for a plan from the start; then motor 1 weakens too: no replan with reserves, the descent goes on
    # within the new limits
    true = scaled_vehicle(s500, thrust_scale=0.85)
    faults = (*cap(0.5), ScheduledFault(FAULT_AT_S + 6.0, 1, 0.8, "scale"))
    f = fly_virtual(s500, faults, flown=true, record_path=tmp_path / "flight.jsonl")
    assert [r for r in f.records if r["type"] == "event" and r["what"] == "no_plan"]
    reports_after = [r for r in f.records if r["type"] == "report" and r["t_s"] > FAULT_AT_S + 6.0]
    assert reports_after and 1 in reports_after[-1]["report"]["degraded_motors"]
    assert [r for r in f.records if r["type"] == "plan"] == []
    assert f.result.outcome == "landed"
