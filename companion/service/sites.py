"""Landing-site choice: resolve the configured sites to local NED and rank them by a cheap bound on the cost.

The service then plans to the best-ranked sites in order and keeps the best feasible plan (the planner is the
judge of reachability). With no site configured the vehicle lands below its current position, on the home
altitude (flat ground assumed).

Keep-out zones (in the plan's frame: x east, y north, z up about home; see ``companion.planner.zones``) remove
every site inside a zone or whose final descent column, from the ground up to the vehicle's height, passes
within a zone's margin; the cost bound of the others follows the shortest way around the zones that stand in
the way (those at the vehicle's height). The spot below, the last resort, moves out of the zones to
the nearest clear spot.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion import frames
from companion.envelope import Envelope
from companion.errors import InfeasibleError
from companion.planner.zones import KeepOutZone, column_clearance_m, detour_length_m, footprint_polygon
from companion.profile import Vehicle
from companion.service.config import LandingSite

log = logging.getLogger(__name__)

_RING_STEP_M = 2.0  # the spot below moves out of a zone on rings this far apart ...
_RING_POINTS = 16  # ... of this many points each ...
_MAX_SHIFT_M = 500.0  # ... at most this far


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


def _plan_xy(ned: Sequence[float]) -> tuple[float, float]:
    return float(ned[1]), float(ned[0])  # north, east -> the plan's x east, y north


def site_clear(site: Site, position_ned_m: Sequence[float], keep_out: Sequence[KeepOutZone]) -> bool:
    """Whether the site's final descent column, from its ground up to the vehicle's height, clears every zone
    by the zone's margin (a site inside a zone fails too)."""
    ground_z = -site.position_ned_m[2]
    top_z = max(ground_z, -float(position_ned_m[2]))
    xy = _plan_xy(site.position_ned_m)
    return all(column_clearance_m(z, xy, ground_z, top_z) >= z.margin_m for z in keep_out)


def path_length_m(
    site: Site, position_ned_m: Sequence[float], keep_out: Sequence[KeepOutZone] = ()
) -> float:
    """Horizontal length of the shortest way to the site around the zones at the vehicle's height.

    Each such zone adds its own detour (the shortest way around its margin-grown footprint); zones the vehicle
    can overfly, or pass under, add nothing.
    """
    a, b = _plan_xy(position_ned_m), _plan_xy(site.position_ned_m)
    straight = math.dist(a, b)
    height = -float(position_ned_m[2])
    extra = 0.0
    for zone in keep_out:
        if not zone.bottom_z_m - zone.margin_m <= height <= zone.top_z_m + zone.margin_m:
            continue
        extra += detour_length_m(a, b, footprint_polygon(zone, zone.margin_m)) - straight
    return straight + extra


def cost_bound(
    site: Site, position_ned_m: Sequence[float], cost: str, envelope: Envelope, vehicle: Vehicle,
    keep_out: Sequence[KeepOutZone] = (),
) -> float:
    """Lower bound on the landing cost: seconds for min-time, metres for min-distance (around the zones)."""
    dd = site.position_ned_m[2] - position_ned_m[2]
    horizontal = path_length_m(site, position_ned_m, keep_out)
    if cost == "min-distance":
        return math.sqrt(horizontal**2 + dd**2)
    lim = vehicle.limits
    a_h = vehicle.gravity_mps2 * math.tan(envelope.max_tilt_rad)
    t_h = _axis_time_s(horizontal, lim.max_horizontal_speed_mps, a_h)
    t_v = _axis_time_s(abs(dd), lim.max_descent_speed_mps, max(envelope.max_vertical_decel_mps2, 0.0))
    return max(t_h, t_v)


def spot_below(
    position_ned_m: Sequence[float], keep_out: Sequence[KeepOutZone] = (), ground_down_m: float = 0.0
) -> Site:
    """The spot below the vehicle, or when that is in a zone the nearest clear spot around it (rings)."""
    below = Site("below", (float(position_ned_m[0]), float(position_ned_m[1]), ground_down_m))
    if site_clear(below, position_ned_m, keep_out):
        return below
    angles = np.arange(_RING_POINTS) * (2.0 * math.pi / _RING_POINTS)
    for radius in np.arange(_RING_STEP_M, _MAX_SHIFT_M + _RING_STEP_M, _RING_STEP_M):
        for a in angles:
            north = float(position_ned_m[0] + radius * math.cos(a))
            east = float(position_ned_m[1] + radius * math.sin(a))
            spot = Site("below (moved out of keep-out)", (north, east, ground_down_m))
            if site_clear(spot, position_ned_m, keep_out):
                log.info("the spot below is in a keep-out zone: landing %.0f m away instead", radius)
                return spot
    raise InfeasibleError(f"no spot clear of the keep-out zones within {_MAX_SHIFT_M:g} m of the vehicle")


def rank_sites(
    sites: Sequence[Site], position_ned_m: Sequence[float], cost: str, envelope: Envelope, vehicle: Vehicle,
    ground_down_m: float = 0.0, keep_out: Sequence[KeepOutZone] = (),
) -> list[Site]:
    """Sites clear of the zones ordered by their cost bound; the spot below the vehicle when none is configured."""
    if not sites:
        return [spot_below(position_ned_m, keep_out, ground_down_m)]
    clear = [s for s in sites if site_clear(s, position_ned_m, keep_out)]
    for s in sites:
        if s not in clear:
            log.warning("landing site %s is inside a keep-out zone or its descent crosses one: skipped", s.name)
    bounds = [(cost_bound(s, position_ned_m, cost, envelope, vehicle, keep_out), i) for i, s in enumerate(clear)]
    return [clear[i] for b, i in sorted(bounds) if math.isfinite(b)]


def landing_candidates(
    sites: Sequence[Site], position_ned_m: Sequence[float], cost: str, envelope: Envelope, vehicle: Vehicle,
    max_sites: int = 3, keep_out: Sequence[KeepOutZone] = (),
) -> list[Site]:
    """The best-ranked configured sites clear of the zones (at most ``max_sites``), then the spot below.

    The spot below is the last resort: a vehicle that cannot reach any site (sinking, or weaker than first
    estimated) must still land under its own control, since PX4's LAND would not hold it up. Inside a zone it
    moves to the nearest clear spot.
    """
    ranked = rank_sites(sites, position_ned_m, cost, envelope, vehicle, keep_out=keep_out)[:max_sites] if sites else []
    return [*ranked, *rank_sites([], position_ned_m, cost, envelope, vehicle, keep_out=keep_out)]
