from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from companion.cli import app
from companion.envelope import compute_envelope
from companion.errors import ConfigError
from companion.profile import Vehicle
from companion.service.config import LandingSite, parse_config
from companion.service.sites import Site, cost_bound, landing_candidates, rank_sites, resolve_sites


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
