"""Keep-out zones: geometry, loaders, and plans that keep every sample clear of every zone."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from companion.errors import InputError
from companion.planner import HorizonConfig, PlannerTuning, PlanRequest, plan_landing, plan_to_dict
from companion.planner.zones import (
    CylinderZone,
    KeepOutSpec,
    KeepOutZone,
    PrismZone,
    clearance_m,
    column_clearance_m,
    detour_length_m,
    footprint_polygon,
    load_keep_out,
    zones_from_geojson_text,
)
from companion.profile import Vehicle

HOME = (47.3977, 8.5456)
BUILDING = PrismZone("building", ((40.0, 40.0), (60.0, 40.0), (60.0, 60.0), (40.0, 60.0)), 0.0, 40.0)
HEADLINE = PlanRequest(start_m=(100.0, 100.0, 20.0), target_m=(0.0, 0.0, 0.0), seed=3)


def _sample_clearances(plan_positions: np.ndarray, zones: tuple[KeepOutZone, ...]) -> list[float]:
    """Closest approach per zone, computed here independently: brute force against a dense polygon/circle."""
    out = []
    for z in zones:
        xy = plan_positions[:, :2]
        if isinstance(z, CylinderZone):
            d_h = np.hypot(xy[:, 0] - z.center_m[0], xy[:, 1] - z.center_m[1]) - z.radius_m
        else:
            from matplotlib.path import Path as MplPath

            v = np.asarray(z.vertices_m)
            edges = np.concatenate([np.linspace(v[i], v[(i + 1) % len(v)], 400) for i in range(len(v))])
            dist = np.min(np.linalg.norm(xy[:, None, :] - edges[None], axis=-1), axis=1)
            d_h = np.where(MplPath(v).contains_points(xy), -dist, dist)
        zc = plan_positions[:, 2]
        d_v = np.maximum(z.bottom_z_m - zc, zc - z.top_z_m)
        d = np.where((d_h < 0) & (d_v < 0), np.maximum(d_h, d_v), np.hypot(np.maximum(d_h, 0), np.maximum(d_v, 0)))
        out.append(float(np.min(d)))
    return out


def test_clearance_is_signed_distance() -> None:
    square = PrismZone("sq", ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)), 0.0, 20.0)
    pts = np.array([[5.0, 5.0, 10.0], [15.0, 5.0, 10.0], [5.0, 5.0, 23.0], [13.0, 14.0, 10.0], [5.0, 9.0, 19.5]])
    np.testing.assert_allclose(clearance_m(square, pts), [-5.0, 5.0, 3.0, 5.0, -0.5], atol=1e-12)
    cyl = CylinderZone("c", (0.0, 0.0), 5.0, 0.0, 10.0)
    np.testing.assert_allclose(clearance_m(cyl, np.array([[8.0, 0.0, 5.0], [0.0, 0.0, 5.0], [8.0, 0.0, 14.0]])),
                               [3.0, -5.0, 5.0], atol=1e-12)  # fmt: skip
    # a descent column beside the footprint, and one through a raised zone (a bridge) from below
    assert column_clearance_m(cyl, (8.0, 0.0), 0.0, 30.0) == pytest.approx(3.0)
    bridge = CylinderZone("bridge", (0.0, 0.0), 5.0, 6.0, 8.0)
    assert column_clearance_m(bridge, (0.0, 0.0), 0.0, 30.0) < 0.0
    assert column_clearance_m(bridge, (0.0, 0.0), 0.0, 4.0) == pytest.approx(2.0)


def test_concave_polygon_inside_test() -> None:
    ell = PrismZone("L", ((0.0, 0.0), (10.0, 0.0), (10.0, 2.0), (2.0, 2.0), (2.0, 10.0), (0.0, 10.0)), 0.0, 5.0)
    pts = np.array([[1.0, 5.0, 1.0], [5.0, 5.0, 1.0], [5.0, 1.0, 1.0]])
    got = clearance_m(ell, pts)
    assert got[0] < 0.0 and got[1] == pytest.approx(3.0) and got[2] < 0.0


def test_detour_length_around_a_square() -> None:
    square = footprint_polygon(PrismZone("sq", ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)), 0.0, 5.0))
    assert detour_length_m((-3.0, 0.0), (3.0, 0.0), square) == pytest.approx(2 * math.hypot(2.0, 1.0) + 2.0)
    assert detour_length_m((-3.0, 5.0), (3.0, 5.0), square) == pytest.approx(6.0)  # clear: the straight line


def test_geojson_and_config_zones_land_in_the_plan_frame() -> None:
    doc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"name": "roof", "ceiling_m": 25.0},
                "geometry": {"type": "Polygon", "coordinates": [[[8.5456, 47.3977], [8.5460, 47.3977],
                                                                 [8.5460, 47.3980], [8.5456, 47.3977]]]},
            },
            {
                "type": "Feature",
                "properties": {"radius_m": 12.0, "ceiling_m": 8.0, "margin_m": 3.0},
                "geometry": {"type": "Point", "coordinates": [8.5456, 47.3986]},
            },
        ],
    }
    roof, crowd = zones_from_geojson_text(json.dumps(doc), "zones.geojson", HOME)
    assert isinstance(roof, PrismZone) and len(roof.vertices_m) == 3
    assert roof.vertices_m[1][0] == pytest.approx(30.1, abs=0.1) and roof.vertices_m[1][1] == pytest.approx(0.0)
    assert isinstance(crowd, CylinderZone) and crowd.center_m[1] == pytest.approx(100.1, abs=0.1)
    assert crowd.margin_m == 3.0 and crowd.name == "feature 2"
    spec = KeepOutSpec(name="mast", shape="cylinder", center_ne_m=(10.0, -5.0), radius_m=2.0, ceiling_m=30.0)
    (mast,) = load_keep_out([spec], None, None)
    assert isinstance(mast, CylinderZone) and mast.center_m == (-5.0, 10.0)  # north/east -> x east, y north


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"type": "Feature"}', "FeatureCollection"),
        ('{"type": "FeatureCollection", "features": [{"geometry": {"type": "Point", "coordinates": [8, 47]},'
         ' "properties": {"ceiling_m": 5}}]}', "radius_m"),
        ('{"type": "FeatureCollection", "features": [{"geometry": {"type": "Point", "coordinates": [8, 47]},'
         ' "properties": {"radius_m": 5}}]}', "ceiling_m"),
        ('{"type": "FeatureCollection", "features": [{"geometry": {"type": "Polygon", "coordinates": '
         '[[[8, 147], [8, 47], [9, 47]]]}, "properties": {"ceiling_m": 5}}]}', "longitude/latitude"),
        ("not json", "not valid JSON"),
    ],
)
def test_bad_geojson_names_the_problem(text: str, message: str) -> None:
    with pytest.raises(InputError, match=message):
        zones_from_geojson_text(text, "zones.geojson", HOME)


def test_geodetic_config_zone_needs_home() -> None:
    spec = KeepOutSpec(vertices_lat_lon_deg=[(47.0, 8.0), (47.001, 8.0), (47.0, 8.001)], ceiling_m=5.0)
    with pytest.raises(InputError, match="no home position"):
        load_keep_out([spec], None, None)


def test_the_headline_flies_around_a_building_in_the_way(s500: Vehicle) -> None:
    req = dataclasses.replace(HEADLINE, keep_out=(BUILDING,))
    plan = plan_landing(s500, req)
    assert plan.feasible, plan.report.violations
    (clear,) = plan.keep_out_clearance_m
    assert clear >= BUILDING.margin_m - 1e-9
    assert _sample_clearances(plan.trajectory.position_m, req.keep_out)[0] == pytest.approx(clear, abs=0.05)
    doc = plan_to_dict(plan)
    assert doc["keep_out"][0]["shape"] == "prism" and doc["keep_out_clearance_m"] == [clear]
    free = plan_landing(s500, HEADLINE)
    assert free.landing_time_s is not None and plan.landing_time_s is not None
    assert plan.landing_time_s > free.landing_time_s  # the detour costs time


@pytest.mark.parametrize(
    ("zone", "why"),
    [
        (CylinderZone("pad roof", (0.0, 0.0), 5.0, 0.0, 10.0), "keep_out(pad roof): the target"),
        (CylinderZone("near", (6.0, 0.0), 5.0, 0.0, 10.0), "needs 2 m"),  # the target within the margin
    ],
)
def test_a_target_in_a_zone_is_infeasible_with_the_reason(s500: Vehicle, zone: CylinderZone, why: str) -> None:
    plan = plan_landing(s500, dataclasses.replace(HEADLINE, keep_out=(zone,)))
    assert not plan.feasible and why in plan.report.violations[0]
    assert plan.stats.evaluations == 0


def test_an_impassable_layout_is_reported(s500: Vehicle) -> None:
    # a ring of walls around the target, taller than the start: no way in
    walls = tuple(
        PrismZone(f"wall {k}", ((x0, y0), (x1, y0), (x1, y1), (x0, y1)), 0.0, 60.0)
        for k, (x0, y0, x1, y1) in enumerate(
            [(-33.0, -33.0, 33.0, -30.0), (-33.0, 30.0, 33.0, 33.0), (-33.0, -33.0, -30.0, 33.0),
             (30.0, -33.0, 33.0, 33.0)]
        )
    )
    # while no member meets every bound the search does not stop on a stall: it spends its generations
    impatient = PlannerTuning(horizon=dataclasses.replace(HorizonConfig(), detour_stall_generations=1))
    plan = plan_landing(s500, dataclasses.replace(HEADLINE, keep_out=walls), impatient)
    assert not plan.feasible
    assert any("keep_out(wall" in v or v.startswith("search:") for v in plan.report.violations)
    assert plan.stats.generations == impatient.horizon.detour_generations


@pytest.mark.parametrize("strategy", ["horizon", "stepwise"])
def test_a_replan_that_starts_too_close_goes_no_closer(s500: Vehicle, strategy: str) -> None:
    # drifted to 1 m from a mast (margin 2 m), flying towards it: the plan may not get closer than it starts
    mast = CylinderZone("mast", (10.0, 0.0), 1.0, 0.0, 30.0)
    start = (8.0, 0.0, 6.0) if strategy == "stepwise" else (8.0, 0.0, 15.0)
    req = PlanRequest(start_m=start, target_m=(-20.0, 5.0, 0.0), start_velocity_mps=(1.0, 0.0, 0.0),
                      strategy=strategy, keep_out=(mast,), seed=2)  # fmt: skip
    plan = plan_landing(s500, req)
    (clear,) = plan.keep_out_clearance_m
    if plan.feasible:
        assert clear >= 1.0 - 1e-6
    else:
        assert plan.report.violations
    assert not any(v.startswith("keep_out(mast)") for v in plan.report.violations) or clear < 1.0


zone_xy = st.floats(-120.0, 120.0, allow_nan=False)


@st.composite
def zone_layouts(draw: st.DrawFn) -> tuple[KeepOutZone, ...]:
    zones: list[KeepOutZone] = []
    for k in range(draw(st.integers(1, 3))):
        x, y = draw(zone_xy), draw(zone_xy)
        top = draw(st.floats(5.0, 60.0))
        if draw(st.booleans()):
            zones.append(CylinderZone(f"c{k}", (x, y), draw(st.floats(2.0, 20.0)), 0.0, top))
        else:
            w, h = draw(st.floats(3.0, 30.0)), draw(st.floats(3.0, 30.0))
            zones.append(PrismZone(f"p{k}", ((x, y), (x + w, y), (x + w, y + h), (x, y + h)), 0.0, top))
    return tuple(zones)


@st.composite
def zone_requests(draw: st.DrawFn) -> PlanRequest:
    limits = [1.0, 1.0, 1.0, 1.0]
    if draw(st.booleans()):
        limits[draw(st.integers(0, 3))] = draw(st.floats(0.6, 1.0))
    return PlanRequest(
        start_m=(draw(st.floats(-120.0, 120.0)), draw(st.floats(-120.0, 120.0)), draw(st.floats(3.0, 40.0))),
        target_m=(draw(st.floats(-20.0, 20.0)), draw(st.floats(-20.0, 20.0)), 0.0),
        start_velocity_mps=(draw(st.floats(-5.0, 5.0)), draw(st.floats(-5.0, 5.0)), draw(st.floats(-2.0, 1.0))),
        cost=draw(st.sampled_from(["min-time", "min-distance"])),
        algorithm=draw(st.sampled_from(["mga", "mpso"])),
        motor_limits=(limits[0], limits[1], limits[2], limits[3]),
        seed=draw(st.integers(0, 2**31)),
        keep_out=draw(zone_layouts()),
    )


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(request_=zone_requests())
def test_every_sample_of_every_feasible_plan_clears_every_zone(
    s500: Vehicle, request_: PlanRequest, check_constraints: Callable[..., list[str]]
) -> None:
    plan = plan_landing(s500, request_)
    start = np.asarray(request_.start_m)[None]
    # a start already too close (or inside) may not get closer; otherwise the zone's margin holds
    need = [min(z.margin_m, float(clearance_m(z, start)[0])) for z in request_.keep_out]
    event("feasible" if plan.feasible else plan.report.violations[0].split(":")[0])
    got = _sample_clearances(plan.trajectory.position_m, request_.keep_out)
    if plan.feasible:
        assert all(c >= n - 0.02 for c, n in zip(got, need, strict=True)), (got, need)
        assert check_constraints(plan, s500) == []
    else:
        assert plan.report.violations  # an explicit reason, never a silent bad plan
    assert got == pytest.approx(list(plan.keep_out_clearance_m), abs=0.05)


def test_zone_validation_names_the_zone(s500: Vehicle, tmp_path: Path) -> None:
    bad = CylinderZone("mast", (0.0, 0.0), -1.0, 0.0, 10.0)
    with pytest.raises(InputError, match="mast"):
        plan_landing(s500, dataclasses.replace(HEADLINE, keep_out=(bad,)))
    flat = PrismZone("flat", ((0.0, 0.0), (1.0, 1.0), (2.0, 2.0)), 0.0, 5.0)
    with pytest.raises(InputError, match="no area"):
        plan_landing(s500, dataclasses.replace(HEADLINE, keep_out=(flat,)))
