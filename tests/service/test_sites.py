from __future__ import annotations

import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from companion.cli import app
from companion.envelope import compute_envelope
from companion.errors import ConfigError
from companion.planner.zones import CylinderZone, PrismZone, zones_from_config
from companion.profile import Vehicle
from companion.service.config import LandingSite, parse_config
from companion.service.sites import (
    Site,
    cost_bound,
    landing_candidates,
    path_length_m,
    rank_sites,
    resolve_sites,
    site_clear,
)


def test_resolve_local_and_geodetic_sites() -> None:
    sites = [
        LandingSite(name="pad", north_m=10.0, east_m=-5.0),
        LandingSite(name="field", lat_deg=47.001, lon_deg=8.0),
    ]
    resolved = resolve_sites(sites, (47.0, 8.0))
    assert resolved[0] == Site("pad", (10.0, -5.0, 0.0))
    assert resolved[1].position_ned_m[0] == pytest.approx(111.2, abs=0.1)
    # without home, geodetic sites are skipped, local ones kept
    assert [s.name for s in resolve_sites(sites, None)] == ["pad"]


def test_rank_by_cost(s500: Vehicle) -> None:
    env = compute_envelope(s500, (1, 0.6, 1, 1))
    here = (100.0, 100.0, -20.0)
    near = Site("near", (90.0, 100.0, 0.0))
    far = Site("far", (-200.0, 0.0, 0.0))
    assert [s.name for s in rank_sites([far, near], here, "min-time", env, s500)] == ["near", "far"]
    assert [s.name for s in rank_sites([far, near], here, "min-distance", env, s500)] == ["near", "far"]
    # min-distance bound is the straight line
    assert cost_bound(near, here, "min-distance", env, s500) == pytest.approx((10**2 + 20**2) ** 0.5)
    # a 141 m transit at 12 m/s cannot take less than 141/12 s
    home = Site("home", (0.0, 0.0, 0.0))
    assert cost_bound(home, here, "min-time", env, s500) > 141.4 / 12.0


def test_no_site_lands_below(s500: Vehicle) -> None:
    env = compute_envelope(s500, (1, 1, 1, 1))
    assert rank_sites([], (3.0, 4.0, -20.0), "min-time", env, s500) == [Site("below", (3.0, 4.0, 0.0))]


def test_candidates_end_with_the_spot_below(s500: Vehicle) -> None:
    env = compute_envelope(s500, (1, 0.6, 1, 1), "relaxed")
    here = (100.0, 100.0, -20.0)
    sites = [Site(f"s{k}", (10.0 * k, 0.0, 0.0)) for k in range(5)]
    names = [s.name for s in landing_candidates(sites, here, "min-distance", env, s500)]
    assert names == ["s4", "s3", "s2", "below"]  # the three nearest, then the last resort
    assert landing_candidates([], here, "min-time", env, s500) == [Site("below", (100.0, 100.0, 0.0))]


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ConfigError, match=r"landing_sites\[1\]: .*either north_m"):
        parse_config('[[landing_sites]]\nname = "x"\nnorth_m = 1.0\n', "svc.toml")
    with pytest.raises(ConfigError, match=r"svc.toml: planner.cost"):
        parse_config('[planner]\ncost = "fastest"\n', "svc.toml")
    with pytest.raises(ConfigError, match=r"setpoints.rate_hz"):
        parse_config("[setpoints]\nrate_hz = 1000\n", "svc.toml")
    cfg = parse_config('[[landing_sites]]\nnorth_m = 1.0\neast_m = 2.0\n', "svc.toml")
    assert cfg.landing_sites[0].north_m == 1.0 and cfg.planner.cost == "min-time"


def test_run_with_a_broken_config_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "companion.toml"
    bad.write_text("[planner]\ncost = \"fastest\"\n")
    res = CliRunner().invoke(app, ["run", "--config", str(bad)])
    assert res.exit_code == 2
    assert "planner.cost" in res.output


def _square(name: str, x0: float, y0: float, x1: float, y1: float, top: float) -> PrismZone:
    return PrismZone(name, ((x0, y0), (x1, y0), (x1, y1), (x0, y1)), 0.0, top)


def test_a_site_inside_a_zone_is_never_chosen(s500: Vehicle) -> None:
    env = compute_envelope(s500, (1, 0.8, 1, 1), "relaxed")
    here = (100.0, 100.0, -20.0)  # NED
    roof = _square("roof", -5.0, -5.0, 5.0, 5.0, 12.0)  # plan frame: x east, y north
    pad, field = Site("pad", (0.0, 0.0, 0.0)), Site("field", (0.0, 40.0, 0.0))
    beside = Site("beside", (0.0, 6.0, 0.0))  # 1 m from the roof, inside its 2 m margin
    names = [s.name for s in landing_candidates([pad, beside, field], here, "min-time", env, s500, keep_out=(roof,))]
    assert names == ["field", "below"]


def test_a_descent_column_through_a_raised_zone_is_rejected(s500: Vehicle) -> None:
    env = compute_envelope(s500, (1, 1, 1, 1))
    bridge = PrismZone("bridge", ((-10.0, -2.0), (10.0, -2.0), (10.0, 2.0), (-10.0, 2.0)), 6.0, 8.0)
    under = Site("under", (0.0, 0.0, 0.0))
    assert landing_candidates([under], (50.0, 0.0, -20.0), "min-time", env, s500, keep_out=(bridge,))[0].name == "below"
    # a vehicle already below the bridge deck (3 m up) descends through nothing
    assert landing_candidates([under], (50.0, 0.0, -3.0), "min-time", env, s500, keep_out=(bridge,))[0] == under


def test_ranking_accounts_for_the_detour(s500: Vehicle) -> None:
    env = compute_envelope(s500, (1, 1, 1, 1))
    here = (0.0, 0.0, -20.0)
    near = Site("near", (0.0, 60.0, 0.0))  # 60 m east, but behind a wide building
    far = Site("far", (-70.0, 0.0, 0.0))  # 70 m south, in the open
    wall = _square("wall", 20.0, -60.0, 30.0, 60.0, 40.0)
    assert [s.name for s in rank_sites([near, far], here, "min-time", env, s500)] == ["near", "far"]
    ranked = rank_sites([near, far], here, "min-time", env, s500, keep_out=(wall,))
    assert [s.name for s in ranked] == ["far", "near"]
    assert path_length_m(near, here, (wall,)) > 2 * 62.0
    # a low zone the vehicle overflies costs no detour
    low = _square("shed", 20.0, -60.0, 30.0, 60.0, 5.0)
    assert path_length_m(near, here, (low,)) == pytest.approx(60.0)


def test_the_spot_below_moves_out_of_a_zone(s500: Vehicle) -> None:
    env = compute_envelope(s500, (1, 0.6, 1, 1), "relaxed")
    roof = _square("roof", 90.0, 90.0, 110.0, 110.0, 15.0)
    here = (100.0, 100.0, -20.0)  # above the roof's middle
    (spot,) = landing_candidates([], here, "min-time", env, s500, keep_out=(roof,))
    assert spot.name.startswith("below")
    assert site_clear(spot, here, (roof,))
    assert math.dist(spot.position_ned_m[:2], here[:2]) <= 14.0  # the nearest ring that clears 10 m + 2 m margin


def test_keep_out_config_tables() -> None:
    cfg = parse_config(
        '[[keep_out]]\nname = "school"\nvertices_ne_m = [[0, 0], [0, 20], [20, 20]]\nceiling_m = 15\n'
        '[[keep_out]]\nshape = "cylinder"\ncenter_lat_lon_deg = [47.3978, 8.5457]\nradius_m = 5\nceiling_m = 30\n',
        "svc.toml",
    )
    school, mast = zones_from_config(cfg.keep_out, (47.3977, 8.5456))
    assert isinstance(school, PrismZone) and school.vertices_m[1] == (20.0, 0.0)  # north/east -> x east, y north
    assert isinstance(mast, CylinderZone) and mast.center_m[1] == pytest.approx(11.1, abs=0.1)
    with pytest.raises(ConfigError, match=r"keep_out\[1\]\.ceiling_m: missing field"):
        parse_config('[[keep_out]]\nvertices_ne_m = [[0, 0], [0, 20], [20, 20]]\n', "svc.toml")
    with pytest.raises(ConfigError, match=r"keep_out\[1\]: .*radius_m"):
        parse_config('[[keep_out]]\nshape = "cylinder"\ncenter_ne_m = [1, 2]\nceiling_m = 3\n', "svc.toml")
