"""Keep-out zones: vertical prisms and cylinders the landing path must stay clear of, and where they come from.

Zones are frozen values in the plan's own frame (x east, y north, z up; the same frame as
:class:`~companion.planner.request.PlanRequest`), with a clearance margin each (vehicle radius + tracking error).
They are built from the service configuration (``[[keep_out]]`` tables, :class:`KeepOutSpec`, local NED about
home or latitude/longitude), from a GeoJSON file (:func:`zones_from_geojson`, longitude/latitude as GeoJSON
says) or directly (``companion plan --keep-out-cylinder``).

Geometry is batched: :func:`clearance_m` gives the signed distance of many points to one zone (negative inside),
which the planner's constraints and the landing-site choice share.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from companion import frames
from companion.errors import ConfigError, InputError
from companion.fileformats import read_text, validation_problems

FloatArray = npt.NDArray[np.float64]

log = logging.getLogger(__name__)

DEFAULT_MARGIN_M = 2.0  # vehicle radius (~0.4 m with props) + tracking error (~1.5 m on the fake, gusts)
MAX_ZONE_EXTENT_M = 1e5  # a zone (or a coordinate of one) beyond 100 km is a units mistake, not a building
_CIRCLE_SIDES = 16  # circles become circumscribed 16-gons where a polygon is needed (detours)
_MIN_VERTICES = 3

Point2 = tuple[float, float]


@dataclass(frozen=True)
class PrismZone:
    """A vertical prism: a simple polygon (x east, y north) [m] between two heights z [m] (z up)."""

    name: str
    vertices_m: tuple[Point2, ...]
    bottom_z_m: float
    top_z_m: float
    margin_m: float = DEFAULT_MARGIN_M

    def validate(self) -> None:
        _check_common(self.name, self.bottom_z_m, self.top_z_m, self.margin_m)
        if len(self.vertices_m) < _MIN_VERTICES:
            raise InputError(f"keep-out zone {self.name!r}: a polygon needs at least 3 vertices")
        for v in self.vertices_m:
            _check_point(self.name, "vertex", v)
        if abs(_signed_area(np.asarray(self.vertices_m))) <= 0.0:
            raise InputError(f"keep-out zone {self.name!r}: the polygon has no area")


@dataclass(frozen=True)
class CylinderZone:
    """A vertical cylinder: centre (x east, y north) [m] and radius [m] between two heights z [m] (z up)."""

    name: str
    center_m: Point2
    radius_m: float
    bottom_z_m: float
    top_z_m: float
    margin_m: float = DEFAULT_MARGIN_M

    def validate(self) -> None:
        _check_common(self.name, self.bottom_z_m, self.top_z_m, self.margin_m)
        _check_point(self.name, "centre", self.center_m)
        if not (math.isfinite(self.radius_m) and 0.0 < self.radius_m <= MAX_ZONE_EXTENT_M):
            raise InputError(f"keep-out zone {self.name!r}: radius_m must be in (0, {MAX_ZONE_EXTENT_M:g}] m")


KeepOutZone = PrismZone | CylinderZone


def _check_common(name: str, bottom: float, top: float, margin: float) -> None:
    if not (math.isfinite(bottom) and math.isfinite(top) and abs(bottom) <= MAX_ZONE_EXTENT_M):
        raise InputError(f"keep-out zone {name!r}: heights must be finite, got bottom {bottom}, top {top}")
    if not top > bottom:
        raise InputError(f"keep-out zone {name!r}: top ({top} m) must be above bottom ({bottom} m)")
    if not (math.isfinite(margin) and 0.0 <= margin <= MAX_ZONE_EXTENT_M):
        raise InputError(f"keep-out zone {name!r}: margin_m must be a finite number >= 0, got {margin}")


def _check_point(name: str, what: str, p: Sequence[float]) -> None:
    if len(p) != 2 or not all(math.isfinite(c) and abs(c) <= MAX_ZONE_EXTENT_M for c in p):
        raise InputError(f"keep-out zone {name!r}: {what} {tuple(p)} must be two finite numbers within 100 km")


def validate_zones(zones: Sequence[KeepOutZone]) -> None:
    """Raise :class:`InputError` naming the first bad zone."""
    for z in zones:
        z.validate()


# ------------------------------------------------------------------------------------------------ geometry
def _signed_area(v: FloatArray) -> float:
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def horizontal_clearance_m(zone: KeepOutZone, xy_m: FloatArray) -> FloatArray:
    """Signed horizontal distance (...,) of points (..., 2) to the zone's footprint: negative inside."""
    if isinstance(zone, CylinderZone):
        d: FloatArray = np.hypot(xy_m[..., 0] - zone.center_m[0], xy_m[..., 1] - zone.center_m[1]) - zone.radius_m
        return d
    v = np.asarray(zone.vertices_m, dtype=np.float64)
    a, b = v, np.roll(v, -1, axis=0)  # edges a -> b, (E, 2)
    ab = b - a
    rel = xy_m[..., None, :] - a  # (..., E, 2)
    t = np.clip(np.sum(rel * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-300), 0.0, 1.0)
    dist = np.min(np.linalg.norm(rel - t[..., None] * ab, axis=-1), axis=-1)
    # even-odd rule: a horizontal ray to +x crosses the edges that straddle the point's y
    y = xy_m[..., None, 1]
    straddle = (a[:, 1] > y) != (b[:, 1] > y)
    x_cross = a[:, 0] + (y - a[:, 1]) * ab[:, 0] / np.where(ab[:, 1] == 0.0, 1.0, ab[:, 1])
    inside = np.sum(straddle & (xy_m[..., None, 0] < x_cross), axis=-1) % 2 == 1
    out: FloatArray = np.where(inside, -dist, dist)
    return out


def clearance_m(zone: KeepOutZone, points_m: FloatArray) -> FloatArray:
    """Signed distance (...,) of points (..., 3) to the zone (a prism or cylinder): negative inside."""
    d_h = horizontal_clearance_m(zone, points_m[..., :2])
    z = points_m[..., 2]
    d_v = np.maximum(zone.bottom_z_m - z, z - zone.top_z_m)
    outside = np.hypot(np.maximum(d_h, 0.0), np.maximum(d_v, 0.0))
    out: FloatArray = np.where((d_h < 0.0) & (d_v < 0.0), np.maximum(d_h, d_v), outside)
    return out


def column_clearance_m(zone: KeepOutZone, xy_m: Sequence[float], bottom_z_m: float, top_z_m: float) -> float:
    """Signed distance of a vertical segment (a final descent column) to the zone: negative when it crosses."""
    d_h = float(horizontal_clearance_m(zone, np.asarray(xy_m, dtype=np.float64)))
    gap = max(zone.bottom_z_m - top_z_m, bottom_z_m - zone.top_z_m)  # > 0: the heights do not overlap
    if d_h < 0.0 and gap < 0.0:
        return max(d_h, gap)
    return math.hypot(max(d_h, 0.0), max(gap, 0.0))


def footprint_polygon(zone: KeepOutZone, inflate_m: float = 0.0) -> FloatArray:
    """A convex polygon (K, 2), counter-clockwise, that contains the footprint grown by ``inflate_m``.

    Prisms: the convex hull of the vertices, each pushed out by ``inflate_m`` in eight directions (a superset of
    the grown footprint); cylinders: the circumscribed 16-gon of the grown circle. Used for detour lengths.
    """
    if isinstance(zone, CylinderZone):
        ang = np.arange(_CIRCLE_SIDES) * (2.0 * math.pi / _CIRCLE_SIDES)
        r = (zone.radius_m + inflate_m) / math.cos(math.pi / _CIRCLE_SIDES)
        return np.stack([zone.center_m[0] + r * np.cos(ang), zone.center_m[1] + r * np.sin(ang)], axis=-1)
    v = np.asarray(zone.vertices_m, dtype=np.float64)
    if inflate_m > 0.0:
        ang = np.arange(8) * (math.pi / 4.0)
        r = inflate_m / math.cos(math.pi / 8.0)
        ring = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=-1)
        v = (v[:, None, :] + ring[None]).reshape(-1, 2)
    return convex_hull(v)


def convex_hull(points: FloatArray) -> FloatArray:
    """Andrew's monotone chain: the hull (K, 2) counter-clockwise."""
    pts = sorted({(float(x), float(y)) for x, y in points})
    if len(pts) < _MIN_VERTICES:
        return np.asarray(pts, dtype=np.float64)

    def cross(o: Point2, a: Point2, b: Point2) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[Point2] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0.0:
            lower.pop()
        lower.append(p)
    upper: list[Point2] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0.0:
            upper.pop()
        upper.append(p)
    return np.asarray(lower[:-1] + upper[:-1], dtype=np.float64)


def _segment_hits_convex(a: FloatArray, b: FloatArray, poly: FloatArray) -> bool:
    """Whether the segment a-b passes through the interior of a convex counter-clockwise polygon (clipping)."""
    t0, t1 = 0.0, 1.0
    d = b - a
    for i in range(poly.shape[0]):
        p, q = poly[i], poly[(i + 1) % poly.shape[0]]
        normal = np.array([q[1] - p[1], p[0] - q[0]])  # outward for a counter-clockwise polygon
        num = float(normal @ (p - a))
        den = float(normal @ d)
        if abs(den) < 1e-12:
            if num < 0.0:
                return False
            continue
        t = num / den
        if den < 0.0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 >= t1:
            return False
    return t1 - t0 > 1e-9


def detour_length_m(a: Sequence[float], b: Sequence[float], poly: FloatArray) -> float:
    """Length of the shortest path from a to b (2-D) around one convex polygon (the straight line if clear).

    The path runs through tangent points of the hull: the hull of {a, b} and the polygon, split by a-b into two
    chains; the shorter chain is the detour (exact for one convex obstacle).
    """
    pa, pb = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    straight = float(np.linalg.norm(pb - pa))
    if poly.shape[0] < _MIN_VERTICES or not _segment_hits_convex(pa, pb, poly):
        return straight
    hull = convex_hull(np.concatenate([poly, pa[None], pb[None]]))
    idx = {(float(x), float(y)): i for i, (x, y) in enumerate(hull)}
    ia, ib = idx.get((float(pa[0]), float(pa[1]))), idx.get((float(pb[0]), float(pb[1])))
    if ia is None or ib is None:  # a or b inside the (grown) obstacle: no way around it from there
        return math.inf
    n = hull.shape[0]
    lengths = np.linalg.norm(np.roll(hull, -1, axis=0) - hull, axis=-1)
    forward = float(sum(lengths[(ia + k) % n] for k in range((ib - ia) % n)))
    return min(forward, float(np.sum(lengths)) - forward)


# ------------------------------------------------------------------------------------------------ sources
class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


Height = Annotated[float, Field(ge=-MAX_ZONE_EXTENT_M, le=MAX_ZONE_EXTENT_M)]
LatLon = tuple[Annotated[float, Field(ge=-90.0, le=90.0)], Annotated[float, Field(ge=-180.0, le=180.0)]]
NorthEast = tuple[Height, Height]


class KeepOutSpec(_Strict):
    """One ``[[keep_out]]`` table of the service configuration.

    A prism (``vertices_ne_m`` or ``vertices_lat_lon_deg``) or a cylinder (``center_ne_m`` or
    ``center_lat_lon_deg`` with ``radius_m``), local coordinates north/east about home; heights above home, up.
    """

    name: str = "zone"
    shape: Literal["prism", "cylinder"] = "prism"
    vertices_ne_m: list[NorthEast] | None = None
    vertices_lat_lon_deg: list[LatLon] | None = None
    center_ne_m: NorthEast | None = None
    center_lat_lon_deg: LatLon | None = None
    radius_m: Annotated[float, Field(gt=0.0, le=MAX_ZONE_EXTENT_M)] | None = None
    floor_m: Height = 0.0  # height above home of the zone's bottom
    ceiling_m: Height  # height above home of its top
    margin_m: Annotated[float, Field(ge=0.0, le=1000.0)] = DEFAULT_MARGIN_M

    @model_validator(mode="after")
    def _one_shape(self) -> KeepOutSpec:
        if self.ceiling_m <= self.floor_m:
            raise ValueError(f"ceiling_m ({self.ceiling_m}) must be above floor_m ({self.floor_m})")
        if self.shape == "prism":
            given = [v for v in (self.vertices_ne_m, self.vertices_lat_lon_deg) if v is not None]
            if len(given) != 1 or self.center_ne_m or self.center_lat_lon_deg or self.radius_m is not None:
                raise ValueError("a prism needs exactly one of vertices_ne_m, vertices_lat_lon_deg (and no centre)")
            if len(given[0]) < _MIN_VERTICES:
                raise ValueError("a prism needs at least 3 vertices")
        else:
            centres = [c for c in (self.center_ne_m, self.center_lat_lon_deg) if c is not None]
            if len(centres) != 1 or self.radius_m is None or self.vertices_ne_m or self.vertices_lat_lon_deg:
                raise ValueError("a cylinder needs radius_m and exactly one of center_ne_m, center_lat_lon_deg")
        return self

    @property
    def geodetic(self) -> bool:
        return self.vertices_lat_lon_deg is not None or self.center_lat_lon_deg is not None


def _to_plan_xy(ne: Sequence[float]) -> Point2:
    return float(ne[1]), float(ne[0])  # north/east -> x east, y north


def _geodetic_xy(lat_lon: Sequence[float], home: tuple[float, float]) -> Point2:
    ne = frames.geodetic_to_local_ned(lat_lon[0], lat_lon[1], home[0], home[1])
    return _to_plan_xy((float(ne[0]), float(ne[1])))


def zone_from_spec(spec: KeepOutSpec, home_lat_lon_deg: tuple[float, float] | None) -> KeepOutZone:
    """The zone of one configuration table in the plan's frame; geodetic tables need the home position."""
    if spec.geodetic and home_lat_lon_deg is None:
        raise InputError(f"keep-out zone {spec.name!r} is given as lat/lon but no home position is known")

    def xy(local: Sequence[float] | None, geodetic: Sequence[float] | None) -> Point2:
        if local is not None:
            return _to_plan_xy(local)
        assert geodetic is not None and home_lat_lon_deg is not None
        return _geodetic_xy(geodetic, home_lat_lon_deg)

    if spec.shape == "cylinder":
        assert spec.radius_m is not None
        zone: KeepOutZone = CylinderZone(
            spec.name, xy(spec.center_ne_m, spec.center_lat_lon_deg), spec.radius_m, spec.floor_m, spec.ceiling_m,
            spec.margin_m,
        )  # fmt: skip
    else:
        local = [xy(v, None) for v in spec.vertices_ne_m or ()]
        geodetic = [xy(None, v) for v in spec.vertices_lat_lon_deg or ()]
        zone = PrismZone(spec.name, tuple(local or geodetic), spec.floor_m, spec.ceiling_m, spec.margin_m)
    zone.validate()
    return zone


def zones_from_config(
    specs: Sequence[KeepOutSpec], home_lat_lon_deg: tuple[float, float] | None
) -> tuple[KeepOutZone, ...]:
    """Every configured zone in the plan's frame (the service passes these into ``PlanRequest.keep_out``)."""
    return tuple(zone_from_spec(s, home_lat_lon_deg) for s in specs)


class _GeoProperties(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True, allow_inf_nan=False)
    name: str | None = None
    floor_m: Height = 0.0
    ceiling_m: Height
    margin_m: Annotated[float, Field(ge=0.0, le=1000.0)] | None = None
    radius_m: Annotated[float, Field(gt=0.0, le=MAX_ZONE_EXTENT_M)] | None = None


def _lon_lat_ring(coords: Any, where: str) -> list[tuple[float, float]]:
    if not isinstance(coords, list) or not coords:
        raise InputError(f"{where}: coordinates must be a list of [lon, lat] positions")
    out = []
    for c in coords:
        if not (isinstance(c, list) and len(c) >= 2 and all(isinstance(v, int | float) for v in c[:2])):
            raise InputError(f"{where}: {c!r} is not a [lon, lat] position")
        lon, lat = float(c[0]), float(c[1])
        if not (math.isfinite(lon) and math.isfinite(lat) and -180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0):
            raise InputError(f"{where}: [{lon}, {lat}] is not a longitude/latitude")
        out.append((lat, lon))
    return out


def zones_from_geojson_text(
    text: str, source: str, home_lat_lon_deg: tuple[float, float], margin_m: float = DEFAULT_MARGIN_M
) -> tuple[KeepOutZone, ...]:
    """Zones from a GeoJSON FeatureCollection (RFC 7946: [longitude, latitude]).

    Polygon features (outer ring; holes are ignored, which only grows the zone) are prisms, Point features with a
    ``radius_m`` property are cylinders. Properties: ``ceiling_m`` (required), ``floor_m`` (0), ``margin_m``
    (default ``margin_m``), ``name``; heights above home.
    """
    try:
        doc = json.loads(text)
    except ValueError as e:
        raise InputError(f"{source}: not valid JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection" or not isinstance(doc.get("features"), list):
        raise InputError(f"{source}: expected a GeoJSON FeatureCollection")
    zones: list[KeepOutZone] = []
    for i, feature in enumerate(doc["features"], start=1):
        where = f"{source}: feature {i}"
        if not isinstance(feature, dict) or not isinstance(feature.get("geometry"), dict):
            raise InputError(f"{where}: not a GeoJSON feature with a geometry")
        try:
            props = _GeoProperties.model_validate(feature.get("properties") or {})
        except ValidationError as e:
            raise InputError(f"{where}: {'; '.join(validation_problems(e))}") from None
        name = props.name or f"feature {i}"
        margin = margin_m if props.margin_m is None else props.margin_m
        geom = feature["geometry"]
        kind, coords = geom.get("type"), geom.get("coordinates")
        if kind == "Polygon" and isinstance(coords, list) and coords:
            ring = _lon_lat_ring(coords[0], where)
            if len(ring) > _MIN_VERTICES and ring[0] == ring[-1]:
                ring = ring[:-1]  # GeoJSON rings repeat their first position
            verts = tuple(_geodetic_xy(p, home_lat_lon_deg) for p in ring)
            zone: KeepOutZone = PrismZone(name, verts, props.floor_m, props.ceiling_m, margin)
        elif kind == "Point" and props.radius_m is not None:
            (lat_lon,) = _lon_lat_ring([coords], where)
            centre = _geodetic_xy(lat_lon, home_lat_lon_deg)
            zone = CylinderZone(name, centre, props.radius_m, props.floor_m, props.ceiling_m, margin)
        else:
            raise InputError(f"{where}: expected a Polygon, or a Point with a radius_m property, got {kind!r}")
        zone.validate()
        zones.append(zone)
    return tuple(zones)


def zones_from_geojson(
    path: str | Path, home_lat_lon_deg: tuple[float, float], margin_m: float = DEFAULT_MARGIN_M
) -> tuple[KeepOutZone, ...]:
    """:func:`zones_from_geojson_text` of a file; unreadable files are an :class:`InputError` naming them."""
    try:
        text, source = read_text(path)
    except ConfigError as e:
        raise InputError(str(e)) from None
    return zones_from_geojson_text(text, source, home_lat_lon_deg, margin_m)


def load_keep_out(
    specs: Sequence[KeepOutSpec] = (),
    geojson_path: str | Path | None = None,
    home_lat_lon_deg: tuple[float, float] | None = None,
) -> tuple[KeepOutZone, ...]:
    """Configured zones plus those of a GeoJSON file, in the plan's frame about home."""
    zones = zones_from_config(specs, home_lat_lon_deg)
    if geojson_path is not None:
        if home_lat_lon_deg is None:
            raise InputError(f"keep-out file {geojson_path}: lat/lon zones need the home position")
        zones += zones_from_geojson(geojson_path, home_lat_lon_deg)
    return zones


def zone_to_dict(zone: KeepOutZone) -> dict[str, Any]:
    """The JSON form of a zone (the plan document's ``keep_out``)."""
    common = {"name": zone.name, "bottom_z_m": zone.bottom_z_m, "top_z_m": zone.top_z_m, "margin_m": zone.margin_m}
    if isinstance(zone, CylinderZone):
        return {"shape": "cylinder", "center_m": list(zone.center_m), "radius_m": zone.radius_m, **common}
    return {"shape": "prism", "vertices_m": [list(v) for v in zone.vertices_m], **common}
