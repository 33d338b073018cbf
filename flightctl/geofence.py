"""The geofence: where the vehicle may be, as pure geometry (no I/O, no clock).

Frame: the paper frame around home (the take-off point): x forward (north-ish), y left, z up, metres.
A :class:`Geofence` is a horizontal distance limit from home, a ceiling above home, and the zones a
ground station uploaded (``flightctl.gcs.mission_protocol`` converts them from lat/lon):
:class:`CircleZone` and :class:`PolygonZone`, each an inclusion or an exclusion. The zones are
horizontal: they use (x, y) only. Semantics as in PX4 and QGroundControl: when there is one or more
inclusion zone, a position must be inside at least one of them (their union); it must be outside
every exclusion zone.

The boundary of a zone belongs to both sides: a point exactly on an edge is inside an inclusion zone
and outside an exclusion zone (within a tolerance of :data:`EPS`, which absorbs the rounding of a
projection onto a boundary). ``margin`` [m] asks for that much room to spare on every fence (a
negative margin is a tolerance past them).

- :meth:`Geofence.breach`: which fence a position breaks (None: none).
- :meth:`Geofence.limit`: the nearest position inside the fence, and which fence moved it.
- :meth:`Geofence.predicted_breach`: :meth:`~Geofence.breach` of the point where the vehicle would
  stop braking at a given deceleration.

Point-in-polygon is by ray casting (even-odd), distance to a polygon by projection onto each edge.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace

EPS = 1e-6  # [m] tolerance of the inside tests (the rounding of a projection onto a boundary)
ACTIONS = ("hold", "land")
_LIMIT_ITERATIONS = 8  # alternating projections before the boundary search (then home)
_CIRCLE_SAMPLES = 72  # boundary search: points on a circle
_EDGE_SAMPLES = 16  # boundary search: points along a polygon edge
_CORNER_SAMPLES = 12  # boundary search: points on the margin arc around a polygon vertex

Point2 = tuple[float, float]
Point3 = tuple[float, float, float]


# ---------------------------------------------------------------------------------------------------
# zones


@dataclass(frozen=True, slots=True)
class CircleZone:
    """A horizontal circle: centre (``x``, ``y``) [m, paper frame from home] and ``radius`` [m] > 0.

    ``inclusion``: the vehicle must be inside (else: outside). ``name`` is how a breach is reported,
    e.g. "exclusion circle 2"; when empty the :class:`Geofence` numbers it (see :func:`name_zones`).
    """

    x: float
    y: float
    radius: float
    inclusion: bool
    name: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.x) and math.isfinite(self.y)):
            raise ValueError(f"circle zone centre ({self.x}, {self.y}) not finite")
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"circle zone radius {self.radius} m: must be finite and > 0")
        object.__setattr__(self, "x", float(self.x))
        object.__setattr__(self, "y", float(self.y))
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "inclusion", bool(self.inclusion))


@dataclass(frozen=True, slots=True)
class PolygonZone:
    """A horizontal polygon: ``vertices`` (x, y) [m, paper frame from home], at least 3, in order
    (either winding; the last connects back to the first, do not repeat the first).

    ``inclusion``: the vehicle must be inside (else: outside). Degenerate polygons (repeated
    vertices, no area, self-crossing) are accepted and handled: inside is the even-odd rule.
    """

    vertices: tuple[tuple[float, float], ...]
    inclusion: bool
    name: str = ""

    def __post_init__(self) -> None:
        if any(len(v) != 2 for v in self.vertices):
            raise ValueError("polygon zone vertices must be (x, y) pairs")
        verts = tuple((float(v[0]), float(v[1])) for v in self.vertices)
        if len(verts) < 3:
            raise ValueError(f"polygon zone of {len(verts)} vertices: at least 3")
        if not all(math.isfinite(c) for v in verts for c in v):
            raise ValueError("polygon zone vertex not finite")
        object.__setattr__(self, "vertices", verts)
        object.__setattr__(self, "inclusion", bool(self.inclusion))


Zone = CircleZone | PolygonZone


def _kind(zone: Zone) -> str:
    return f"{'inclusion' if zone.inclusion else 'exclusion'} {'circle' if isinstance(zone, CircleZone) else 'polygon'}"


def _zone_name(zones: Sequence[Zone], i: int) -> str:
    zone = zones[i]
    if zone.name:
        return zone.name
    kind = _kind(zone)
    return f"{kind} {sum(1 for z in zones[:i + 1] if _kind(z) == kind)}"


def name_zones(zones: Iterable[Zone]) -> tuple[Zone, ...]:
    """The zones with every empty ``name`` filled in: "inclusion polygon 1", "exclusion circle 2", ...
    numbered per kind (inclusion/exclusion, circle/polygon) in order."""
    zs = tuple(zones)
    return tuple(z if z.name else replace(z, name=_zone_name(zs, i)) for i, z in enumerate(zs))


# ---------------------------------------------------------------------------------------------------
# geometry (plain floats: the polygons are small, numpy's overhead would dominate)


def _seg_nearest(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> tuple[float, float, float]:
    """The point of segment a-b nearest to p, and its squared distance."""
    dx, dy = bx - ax, by - ay
    l2 = dx * dx + dy * dy
    t = 0.0 if l2 <= 0.0 else min(1.0, max(0.0, ((px - ax) * dx + (py - ay) * dy) / l2))
    qx, qy = ax + t * dx, ay + t * dy
    return qx, qy, (px - qx) ** 2 + (py - qy) ** 2


def _in_polygon(px: float, py: float, verts: tuple[Point2, ...]) -> bool:
    """Ray casting (even-odd) towards +x. On an edge either answer may come: callers use the distance."""
    inside = False
    xj, yj = verts[-1]
    for xi, yi in verts:
        if (yi > py) != (yj > py) and px < xi + (py - yi) * (xj - xi) / (yj - yi):
            inside = not inside
        xj, yj = xi, yi
    return inside


def _polygon_depth(px: float, py: float, verts: tuple[Point2, ...]) -> float:
    """Signed distance [m] to the polygon's boundary: > 0 inside, < 0 outside."""
    d2 = math.inf
    xj, yj = verts[-1]
    for xi, yi in verts:
        d2 = min(d2, _seg_nearest(px, py, xj, yj, xi, yi)[2])
        xj, yj = xi, yi
    d = math.sqrt(d2)
    return d if _in_polygon(px, py, verts) else -d


def _depth(zone: Zone, px: float, py: float) -> float:
    """Signed distance [m] from the zone's boundary, > 0 inside the zone."""
    if isinstance(zone, CircleZone):
        return zone.radius - math.hypot(px - zone.x, py - zone.y)
    return _polygon_depth(px, py, zone.vertices)


def _zone_ok(zone: Zone, px: float, py: float, margin: float) -> bool:
    """Inside an inclusion / outside an exclusion zone with ``margin`` to spare (within EPS)."""
    d = _depth(zone, px, py)
    return d >= margin - EPS if zone.inclusion else d <= -margin + EPS


def _edges(verts: tuple[Point2, ...]) -> list[tuple[float, float, float, float, float, float]]:
    """The non-degenerate edges as (ax, ay, bx, by, nx, ny), n the unit left normal."""
    out = []
    n = len(verts)
    for i in range(n):
        ax, ay = verts[i]
        bx, by = verts[(i + 1) % n]
        dx, dy = bx - ax, by - ay
        length = math.hypot(dx, dy)
        if length > 1e-12:
            out.append((ax, ay, bx, by, -dy / length, dx / length))
    return out


def _polygon_candidates(zone: PolygonZone, px: float, py: float, off: float) -> list[Point2]:
    """Points of the boundary of the polygon grown/shrunk by ``off`` [m] >= 0 near p: p's projection
    onto each edge moved ``off`` to either side, onto the ``off`` arc around each vertex, and the
    corners where neighbouring moved edges meet. For a convex polygon the nearest valid one is the
    exact projection onto its offset."""
    edges = _edges(zone.vertices)
    cands: list[Point2] = []
    for ax, ay, bx, by, nx, ny in edges:
        for s in ((1.0, -1.0) if off > 0 else (0.0,)):
            ox, oy = s * off * nx, s * off * ny
            qx, qy, _ = _seg_nearest(px, py, ax + ox, ay + oy, bx + ox, by + oy)
            cands.append((qx, qy))
    if off > 0:
        for vx, vy in zone.vertices:
            d = math.hypot(px - vx, py - vy)
            if d > 1e-12:
                cands.append((vx + (px - vx) * off / d, vy + (py - vy) * off / d))
        # every pair of moved edge lines, not only neighbours: an edge shorter than the offset
        # vanishes from the offset polygon, whose corner is then where its neighbours' lines meet
        for i in range(len(edges)):
            a1x, a1y, _, _, n1x, n1y = edges[i]
            for j in range(i + 1, len(edges)):
                a2x, a2y, _, _, n2x, n2y = edges[j]
                det = n1x * n2y - n1y * n2x
                if abs(det) < 1e-9:
                    continue
                for s in (1.0, -1.0):
                    c1 = n1x * a1x + n1y * a1y + s * off
                    c2 = n2x * a2x + n2y * a2y + s * off
                    cands.append(((c1 * n2y - c2 * n1y) / det, (n1x * c2 - n2x * c1) / det))
    if not edges:  # no area and no length: the polygon is a point
        cands.extend(zone.vertices[:1])
    return cands


def _project_zone(zone: Zone, px: float, py: float, margin: float) -> Point2:
    """The (nearest, for a circle and a convex polygon) point that satisfies ``zone`` with ``margin``;
    best effort (the deepest candidate) where none can."""
    if isinstance(zone, CircleZone):
        dx, dy = px - zone.x, py - zone.y
        rho = math.hypot(dx, dy)
        if zone.inclusion:
            r = zone.radius - margin
            if r <= 0.0:
                return zone.x, zone.y
            if rho <= r:
                return px, py
            return zone.x + dx * r / rho, zone.y + dy * r / rho
        r = zone.radius + margin
        if r <= 0.0 or rho >= r:
            return px, py
        if rho <= 1e-12:  # at the centre: out towards home (any way if the centre is home)
            dx, dy = -zone.x, -zone.y
            rho = math.hypot(dx, dy)
            if rho <= 1e-12:
                dx, dy, rho = 1.0, 0.0, 1.0
        return zone.x + dx * r / rho, zone.y + dy * r / rho
    if _zone_ok(zone, px, py, margin):
        return px, py
    cands = _polygon_candidates(zone, px, py, abs(margin))
    if not cands:
        return px, py
    cands.sort(key=lambda c: (c[0] - px) ** 2 + (c[1] - py) ** 2)
    for c in cands:
        if _zone_ok(zone, c[0], c[1], margin):
            return c
    sign = 1.0 if zone.inclusion else -1.0
    return max(cands, key=lambda c: sign * _depth(zone, c[0], c[1]))


def _zone_samples(zone: Zone, margin: float) -> list[Point2]:
    """Points along the boundary of the zone's ``margin`` offset (the boundary search)."""
    out: list[Point2] = []
    if isinstance(zone, CircleZone):
        r = zone.radius - margin if zone.inclusion else zone.radius + margin
        if r > 0:
            for k in range(_CIRCLE_SAMPLES):
                a = 2 * math.pi * k / _CIRCLE_SAMPLES
                out.append((zone.x + r * math.cos(a), zone.y + r * math.sin(a)))
        return out
    off = abs(margin)
    if not _edges(zone.vertices):  # a point
        out.extend(zone.vertices[:1])
    for ax, ay, bx, by, nx, ny in _edges(zone.vertices):
        for s in ((1.0, -1.0) if off > 0 else (0.0,)):
            for k in range(_EDGE_SAMPLES + 1):
                t = k / _EDGE_SAMPLES
                out.append((ax + t * (bx - ax) + s * off * nx, ay + t * (by - ay) + s * off * ny))
    if off > 0:
        for vx, vy in zone.vertices:
            for k in range(_CORNER_SAMPLES):
                a = 2 * math.pi * k / _CORNER_SAMPLES
                out.append((vx + off * math.cos(a), vy + off * math.sin(a)))
    return out


def _fmt(v: float) -> str:
    return "none" if math.isinf(v) else f"{v:g} m"


# ---------------------------------------------------------------------------------------------------
# the fence


@dataclass(frozen=True, slots=True)
class Geofence:
    """Where the vehicle may be (paper frame, metres from home; see the module docstring).

    ``max_distance`` [m]: horizontal distance from home (inf: none). ``max_altitude`` [m] above home
    (inf: none). ``action``: what the runtime does on a breach, "hold" or "land". ``zones``: the
    uploaded inclusion and exclusion zones. ``enabled`` False: nothing is ever breached.
    """

    max_distance: float = math.inf
    max_altitude: float = math.inf
    action: str = "hold"
    zones: tuple[Zone, ...] = ()
    enabled: bool = True

    def __post_init__(self) -> None:
        if self.action not in ACTIONS:
            raise ValueError(f"geofence action {self.action!r}: one of {', '.join(ACTIONS)}")
        for name in ("max_distance", "max_altitude"):
            v = getattr(self, name)
            if math.isnan(v) or v <= 0:
                raise ValueError(f"geofence {name} {v} m: must be > 0 (inf: none)")
            object.__setattr__(self, name, float(v))
        zones = tuple(self.zones)
        for z in zones:
            if not isinstance(z, CircleZone | PolygonZone):
                raise ValueError(f"geofence zone {z!r}: a CircleZone or a PolygonZone")
        object.__setattr__(self, "zones", zones)

    def with_zones(self, zones: tuple[Zone, ...]) -> Geofence:
        """The same fence with ``zones`` instead of its zones (e.g. a ground station's upload)."""
        return replace(self, zones=tuple(zones))

    def describe(self) -> str:
        """One line for logs: "max_distance 10 m, max_altitude 3 m, action hold, 2 zones"."""
        n = len(self.zones)
        text = (f"max_distance {_fmt(self.max_distance)}, max_altitude {_fmt(self.max_altitude)}, "
                f"action {self.action}, {n} zone{'' if n == 1 else 's'}")
        return text if self.enabled else f"disabled ({text})"

    # ---- checks
    def breach(self, p: tuple[float, float, float], margin: float = 0.0) -> str | None:
        """None when p (x, y, z) [m, paper frame from home] is inside every fence with ``margin`` [m]
        to spare; else the name of the first fence it breaks, in words: "max_altitude 3.0 m",
        "max_distance 10.0 m", then the zones ("inclusion polygon 1": outside every inclusion zone,
        the nearest one named; "exclusion circle 2": inside that exclusion zone). Zones use (x, y)
        only. A non-finite p: "non-finite position". A disabled fence: always None."""
        if not self.enabled:
            return None
        x, y, z = float(p[0]), float(p[1]), float(p[2])
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return "non-finite position"
        if z > self.max_altitude - margin + EPS:
            return f"max_altitude {self.max_altitude:.1f} m"
        return self._breach_xy(x, y, margin)

    def _breach_xy(self, x: float, y: float, margin: float) -> str | None:
        if math.hypot(x, y) > self.max_distance - margin + EPS:
            return f"max_distance {self.max_distance:.1f} m"
        nearest, nearest_depth = -1, -math.inf
        for i, zone in enumerate(self.zones):
            if zone.inclusion:
                d = _depth(zone, x, y)
                if d >= margin - EPS:
                    break
                if d > nearest_depth:
                    nearest, nearest_depth = i, d
        else:
            if nearest >= 0:
                return _zone_name(self.zones, nearest)
        for i, zone in enumerate(self.zones):
            if not zone.inclusion and _depth(zone, x, y) > -margin + EPS:
                return _zone_name(self.zones, i)
        return None

    def predicted_breach(self, p: tuple[float, float, float], v: tuple[float, float, float], decel: float,
                         margin: float = 0.0) -> str | None:
        """:meth:`breach` of the stopping point p + v*|v|/(2*decel), per axis: p [m], v [m/s] (paper
        frame), ``decel`` [m/s^2] > 0 the braking deceleration on each axis."""
        if not decel > 0:
            raise ValueError(f"decel {decel} m/s^2: must be > 0")
        stop = tuple(float(p[k]) + float(v[k]) * abs(float(v[k])) / (2.0 * decel) for k in range(3))
        return self.breach((stop[0], stop[1], stop[2]), margin)

    # ---- the nearest point inside
    def limit(self, p: tuple[float, float, float], margin: float = 0.0) -> tuple[Point3, str | None]:
        """The nearest point to p [m, paper frame from home] that is inside the fence (with ``margin``
        [m] to spare where possible), and the name of the fence that moved it (what :meth:`breach`
        says of p), None when p was inside (then p is returned unchanged).

        z is clipped to max_altitude - margin (there is no floor). Horizontally p is projected into
        the max_distance circle, into the nearest inclusion zone and out of any exclusion zone to
        its nearest boundary point (pushed out by ``margin``); exact for one circle or convex
        polygon, alternating projections where fences interact, then a search along the fences'
        boundaries. When nothing is found the answer is home, (0, 0, min(z, max_altitude - margin)),
        and the name says so ("...; no point inside nearby: home"). A non-finite p comes back
        unchanged, named "non-finite position". A disabled fence returns p, None.
        """
        pt = (float(p[0]), float(p[1]), float(p[2]))
        if not self.enabled:
            return pt, None
        x, y, z = pt
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return pt, "non-finite position"
        if not math.isfinite(margin):
            raise ValueError(f"margin {margin} m not finite")
        why = self.breach(pt, margin)
        if why is None:
            return pt, None
        z = min(z, self.max_altitude - margin)
        if self._breach_xy(x, y, margin) is None:
            return (x, y, z), why
        q = self._limit_xy(x, y, margin)
        if q is None:
            return (0.0, 0.0, z), f"{why}; no point inside nearby: home"
        return (q[0], q[1], z), why

    def _limit_xy(self, x: float, y: float, margin: float) -> Point2 | None:
        inclusions: list[Zone | None] = [z for z in self.zones if z.inclusion]
        exclusions = [z for z in self.zones if not z.inclusion]
        r_max = self.max_distance - margin
        best: Point2 | None = None
        best_d2 = math.inf
        for target in inclusions or [None]:
            qx, qy = x, y
            for _ in range(_LIMIT_ITERATIONS):
                if math.hypot(qx, qy) > r_max + EPS:
                    rho = math.hypot(qx, qy)
                    qx, qy = (0.0, 0.0) if r_max <= 0 else (qx * r_max / rho, qy * r_max / rho)
                    continue
                if target is not None and not _zone_ok(target, qx, qy, margin):
                    qx, qy = _project_zone(target, qx, qy, margin)
                    continue
                bad = next((e for e in exclusions if not _zone_ok(e, qx, qy, margin)), None)
                if bad is None:
                    break
                qx, qy = _project_zone(bad, qx, qy, margin)
            d2 = (qx - x) ** 2 + (qy - y) ** 2
            if d2 < best_d2 and self._breach_xy(qx, qy, margin) is None:
                best, best_d2 = (qx, qy), d2
        if best is not None:
            return best
        return self._search_xy(x, y, margin)

    def _search_xy(self, x: float, y: float, margin: float) -> Point2 | None:
        """The nearest valid point along the boundaries of all the fences' offsets (the last resort)."""
        cands: list[Point2] = []
        r_max = self.max_distance - margin
        if math.isfinite(r_max) and r_max > 0:
            for k in range(_CIRCLE_SAMPLES):
                a = 2 * math.pi * k / _CIRCLE_SAMPLES
                cands.append((r_max * math.cos(a), r_max * math.sin(a)))
        for zone in self.zones:
            cands.extend(_zone_samples(zone, margin))
        cands.sort(key=lambda c: (c[0] - x) ** 2 + (c[1] - y) ** 2)
        for c in cands:
            if self._breach_xy(c[0], c[1], margin) is None:
                return c
        return None


__all__ = ["ACTIONS", "EPS", "CircleZone", "Geofence", "PolygonZone", "Zone", "name_zones"]
