"""Landing-site choice: resolve the configured sites to local NED and rank them by a cheap bound on the cost.

The service then plans to the best-ranked sites in order and keeps the best feasible plan (the planner is the
judge of reachability). With no site configured the vehicle lands below its current position, on the home
altitude (flat ground assumed).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

from companion import frames
from companion.envelope import Envelope
from companion.profile import Vehicle
from companion.service.config import LandingSite

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Site:
    name: str
    position_ned_m: tuple[float, float, float]


def resolve_sites(sites: Sequence[LandingSite], home_lat_lon_deg: tuple[float, float] | None) -> list[Site]:
    """Local NED positions of the configured sites; lat/lon sites need the home position."""
    out = []
    for s in sites:
        if s.north_m is not None and s.east_m is not None:
            out.append(Site(s.name, (s.north_m, s.east_m, s.down_m)))
        elif home_lat_lon_deg is None:
            log.warning("landing site %s is given as lat/lon but no home position is known: skipped", s.name)
        else:
            assert s.lat_deg is not None and s.lon_deg is not None
            ne = frames.geodetic_to_local_ned(s.lat_deg, s.lon_deg, *home_lat_lon_deg)
            out.append(Site(s.name, (float(ne[0]), float(ne[1]), s.down_m)))
    return out


def _axis_time_s(distance_m: float, speed_mps: float, accel_mps2: float) -> float:
    """Rest-to-rest bang-coast-bang time over ``distance_m``: a lower bound on any plan's time."""
    if distance_m <= 0.0:
        return 0.0
    if accel_mps2 <= 0.0 or speed_mps <= 0.0:
        return math.inf
    if distance_m < speed_mps**2 / accel_mps2:
        return 2.0 * math.sqrt(distance_m / accel_mps2)
    return distance_m / speed_mps + speed_mps / accel_mps2


def cost_bound(
    site: Site, position_ned_m: Sequence[float], cost: str, envelope: Envelope, vehicle: Vehicle
) -> float:
    """Lower bound on the landing cost: seconds for min-time, metres for min-distance."""
    dn = site.position_ned_m[0] - position_ned_m[0]
    de = site.position_ned_m[1] - position_ned_m[1]
    dd = site.position_ned_m[2] - position_ned_m[2]
    horizontal = math.hypot(dn, de)
    if cost == "min-distance":
        return math.sqrt(horizontal**2 + dd**2)
    lim = vehicle.limits
    a_h = vehicle.gravity_mps2 * math.tan(envelope.max_tilt_rad)
    t_h = _axis_time_s(horizontal, lim.max_horizontal_speed_mps, a_h)
    t_v = _axis_time_s(abs(dd), lim.max_descent_speed_mps, max(envelope.max_vertical_decel_mps2, 0.0))
    return max(t_h, t_v)


def rank_sites(
    sites: Sequence[Site], position_ned_m: Sequence[float], cost: str, envelope: Envelope, vehicle: Vehicle,
    ground_down_m: float = 0.0,
) -> list[Site]:
    """Sites ordered by their cost bound; the spot below the vehicle when none is configured."""
    if not sites:
        return [Site("below", (float(position_ned_m[0]), float(position_ned_m[1]), ground_down_m))]
    bounds = [(cost_bound(s, position_ned_m, cost, envelope, vehicle), i) for i, s in enumerate(sites)]
    return [sites[i] for b, i in sorted(bounds) if math.isfinite(b)]


def landing_candidates(
    sites: Sequence[Site], position_ned_m: Sequence[float], cost: str, envelope: Envelope, vehicle: Vehicle,
    max_sites: int = 3,
) -> list[Site]:
    """The best-ranked configured sites (at most ``max_sites``), then the spot below the vehicle.

    The spot below is the last resort: a vehicle that cannot reach any site (sinking, or weaker than first
    estimated) must still land under its own control, since PX4's LAND would not hold it up.
    """
    ranked = rank_sites(sites, position_ned_m, cost, envelope, vehicle)[:max_sites] if sites else []
    return [*ranked, *rank_sites([], position_ned_m, cost, envelope, vehicle)]
