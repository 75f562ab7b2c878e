"""The service against real PX4 SITL (SIH set to the S500 profile), judged on SIH's ground truth.

Each test starts its own PX4 instance, flies to 141 m from home at 20 m, holds, starts ``companion run`` as a
process (landing site at home), weakens motor 2 through the SIH degradation parameters, and checks the truth at
ground contact: vertical and horizontal speed within the profile's touchdown limit, within 2 m of the site
where the case requires it, the contact noticed within 0.5 s of SIH's ground stopping the vehicle and never in
the air, PX4's yaw gains restored. A SIH without those parameters (stock PX4) skips.
About 1.5 min each, real time.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from companion.profile import Vehicle, bundled_profile_path
from companion.sitl.cases import Case, CaseResult, case_named, run_case
from companion.sitl.process import Px4Build, system_id

pytestmark = pytest.mark.sitl
SITE_TOLERANCE_M = 2.0
CONTACT_NOTICE_S = 0.5  # the service says TOUCHDOWN within this of SIH's ground stopping the vehicle ...
ON_GROUND_HEIGHT_M = 0.1  # ... and never while the vehicle is higher than this (a touchdown seen in the air)
LANDING_CASES = ("cap 0.6", "cap 0.5", "cap 0.4", "scale 0.8", "outputs-only cap 0.6")


def _fly(case: Case, build: Px4Build, vehicle: Vehicle, instance: int, keep: Path | None) -> CaseResult:
    result = run_case(case, build, vehicle, bundled_profile_path("s500"), instance, keep)
    if result.skipped:
        pytest.skip(result.skipped)
    assert result.error is None, result.error
    return result


def _assert_landed(result: CaseResult, case: Case, vehicle: Vehicle) -> None:
    timeline = "\n".join([*result.states, f"result: {result.to_dict()}"])
    assert result.detected_s is not None, f"no detection:\n{timeline}"
    assert result.contact_s is not None, f"no ground contact in the truth:\n{timeline}"
    assert result.soft(vehicle.limits.touchdown_speed_mps), (
        f"touchdown {result.vertical_mps:.2f} m/s down, {result.horizontal_mps:.2f} m/s sideways "
        f"(limit {vehicle.limits.touchdown_speed_mps} m/s):\n{timeline}")
    if case.site_required:
        assert result.site_distance_m is not None and result.site_distance_m <= SITE_TOLERANCE_M, (
            f"landed {result.site_distance_m:.1f} m from the site:\n{timeline}")
    assert result.service_outcome is not None and result.service_outcome.startswith("landed"), result.service_outcome
    noticed = result.noticed_after_stop_s
    assert noticed is not None and noticed <= CONTACT_NOTICE_S, f"contact noticed {noticed} s after the stop"
    height = result.truth_height_at_service_touchdown_m
    assert height is not None and height <= ON_GROUND_HEIGHT_M, f"touchdown said {height} m up:\n{timeline}"
    assert result.yaw_params_restored, f"PX4 yaw gains not restored ({result.yaw_params_changed})"


def test_healthy_hover_is_left_alone(px4_build: Px4Build, s500: Vehicle, sitl_instance: int,
                                     keep_dir: Path | None) -> None:
    case = case_named("healthy")
    result = _fly(case, px4_build, s500, sitl_instance, keep_dir)
    assert result.states == [], f"the service acted on a healthy vehicle: {result.states}"
    assert result.false_alarm is False
    assert result.contact_s is None, "the vehicle came down while hovering"
    assert result.service_outcome is not None and result.service_outcome.startswith("idle")


@pytest.mark.parametrize("name", LANDING_CASES)
def test_weak_motor_is_landed_softly(name: str, px4_build: Px4Build, s500: Vehicle, sitl_instance: int,
                                     keep_dir: Path | None) -> None:
    case = case_named(name)
    _assert_landed(_fly(case, px4_build, s500, sitl_instance, keep_dir), case, s500)


def test_other_instance_and_system_id(px4_build: Px4Build, s500: Vehicle, sitl_instance: int,
                                      keep_dir: Path | None) -> None:
    """Another PX4 instance (other ports, MAV_SYS_ID instance + 1): the service takes the ids from discovery."""
    other = sitl_instance + 1
    case = dataclasses.replace(case_named("cap 0.6"), name=f"instance {other} cap 0.6", instance=other)
    result = _fly(case, px4_build, s500, sitl_instance, keep_dir)
    assert result.system_id == system_id(other)
    _assert_landed(result, case, s500)
