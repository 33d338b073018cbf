"""flightctl.geofence: breach, limit and predicted_breach, by example and by property."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from flightctl.geofence import EPS, CircleZone, Geofence, PolygonZone, Zone, name_zones

SQUARE = ((-5.0, -5.0), (5.0, -5.0), (5.0, 5.0), (-5.0, 5.0))
L_SHAPE = ((-2.0, -2.0), (6.0, -2.0), (6.0, 2.0), (2.0, 2.0), (2.0, 6.0), (-2.0, 6.0))  # concave at (2, 2)


def dist(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return math.hypot(*(x - y for x, y in zip(a, b, strict=True)))


# ---------------------------------------------------------------------------------------------------
# values


def test_validation() -> None:
    with pytest.raises(ValueError, match="action"):
        Geofence(action="rtl")
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError):
            Geofence(max_distance=bad)
        with pytest.raises(ValueError):
            Geofence(max_altitude=bad)
    with pytest.raises(ValueError):
        CircleZone(0, 0, 0.0, True)
    with pytest.raises(ValueError):
        CircleZone(0, 0, math.inf, True)
    with pytest.raises(ValueError):
        CircleZone(math.nan, 0, 1.0, True)
    with pytest.raises(ValueError, match="at least 3"):
        PolygonZone(((0, 0), (1, 0)), True)
    with pytest.raises(ValueError):
        PolygonZone(((0, 0), (1, 0), (math.inf, 1)), True)
    with pytest.raises(ValueError):
        Geofence(zones=("circle",))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="decel"):
        Geofence().predicted_breach((0, 0, 0), (1, 0, 0), 0.0)


def test_values_are_frozen_slotted_and_normalised() -> None:
    poly = PolygonZone([[0, 0], [1, 0], [0, 1]], True)  # type: ignore[arg-type]
    assert poly.vertices == ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)) and isinstance(poly.vertices, tuple)
    assert hash(poly) == hash(PolygonZone(((0, 0), (1, 0), (0, 1)), True))
    g = Geofence(zones=[poly])  # type: ignore[arg-type]
    assert g.zones == (poly,)
    with pytest.raises(AttributeError):
        g.action = "land"  # type: ignore[misc]
    assert not hasattr(g, "__dict__")
    g2 = g.with_zones((CircleZone(1, 1, 1, False),))
    assert g2.zones == (CircleZone(1, 1, 1, False),) and g.zones == (poly,) and g2.action == g.action


def test_describe() -> None:
    g = Geofence(10, 3, "hold", (CircleZone(0, 0, 5, True), CircleZone(1, 1, 0.5, False)))
    assert g.describe() == "max_distance 10 m, max_altitude 3 m, action hold, 2 zones"
    assert Geofence(max_altitude=2.5, action="land").describe() == \
        "max_distance none, max_altitude 2.5 m, action land, 0 zones"
    assert "1 zone" in Geofence(zones=(CircleZone(0, 0, 5, True),)).describe()
    assert Geofence(enabled=False).describe().startswith("disabled")


def test_zone_names_are_numbered_per_kind() -> None:
    zones: tuple[Zone, ...] = (PolygonZone(SQUARE, True), CircleZone(0, 0, 1, False), PolygonZone(SQUARE, True),
                               CircleZone(3, 0, 1, False), PolygonZone(SQUARE, False, "pond"))
    assert [z.name for z in name_zones(zones)] == ["inclusion polygon 1", "exclusion circle 1",
                                                   "inclusion polygon 2", "exclusion circle 2", "pond"]


# ---------------------------------------------------------------------------------------------------
# breach


def test_breach_names_the_first_fence() -> None:
    g = Geofence(10.0, 3.0, zones=(PolygonZone(SQUARE, True), CircleZone(2, 0, 1, False), CircleZone(-2, 0, 1, False)))
    assert g.breach((0, 0, 1)) is None
    assert g.breach((0, 0, 3.5)) == "max_altitude 3.0 m"
    assert g.breach((20, 0, 3.5)) == "max_altitude 3.0 m"  # the altitude first
    assert Geofence(10.0).breach((8, 7, 0)) == "max_distance 10.0 m"
    assert g.breach((6, 0, 1)) == "inclusion polygon 1"
    assert g.breach((2.5, 0, 1)) == "exclusion circle 1"
    assert g.breach((-2.5, 0, 1)) == "exclusion circle 2"
    assert g.breach((math.nan, 0, 1)) == "non-finite position"
    assert g.breach((0, 0, math.inf)) == "non-finite position"
    assert Geofence(10.0, 3.0, enabled=False).breach((100, 0, 100)) is None
    assert Geofence(10.0, enabled=False).breach((math.nan, 0, 0)) is None


def test_breach_with_margin() -> None:
    g = Geofence(10.0, 3.0, zones=(PolygonZone(SQUARE, True), CircleZone(2, 0, 1, False)))
    assert g.breach((0, 0, 2.6)) is None and g.breach((0, 0, 2.6), 0.5) == "max_altitude 3.0 m"
    assert g.breach((4.7, 0, 1)) is None and g.breach((4.7, -4, 1), 0.5) == "inclusion polygon 1"
    assert g.breach((3.2, 0, 1)) is None and g.breach((3.2, 0, 1), 0.5) == "exclusion circle 1"
    assert g.breach((5.2, 0, 1), -0.5) is None  # a negative margin: a tolerance past the fence


def test_the_boundary_is_inside_an_inclusion_and_outside_an_exclusion() -> None:
    inc = Geofence(zones=(PolygonZone(SQUARE, True),))
    exc = Geofence(zones=(PolygonZone(SQUARE, False),))
    for p in ((5.0, 0.0, 0.0), (5.0, 5.0, 0.0), (-5.0, 2.0, 0.0), (0.0, -5.0, 0.0)):  # edges and a vertex
        assert inc.breach(p) is None and exc.breach(p) is None
    assert inc.breach((5.0 + 1e-3, 0.0, 0.0)) == "inclusion polygon 1"
    assert exc.breach((5.0 - 1e-3, 0.0, 0.0)) == "exclusion polygon 1"


def test_inclusion_zones_are_a_union_and_the_nearest_is_named() -> None:
    g = Geofence(zones=(CircleZone(0, 0, 2, True), CircleZone(10, 0, 2, True, "far field")))
    assert g.breach((1, 0, 0)) is None and g.breach((11, 0, 0)) is None
    assert g.breach((3, 0, 0)) == "inclusion circle 1"
    assert g.breach((7, 0, 0)) == "far field"


def test_concave_and_self_crossing_polygons_use_even_odd() -> None:
    g = Geofence(zones=(PolygonZone(L_SHAPE, True),))
    assert g.breach((0, 0, 0)) is None and g.breach((4, 0, 0)) is None and g.breach((0, 4, 0)) is None
    assert g.breach((4, 4, 0)) == "inclusion polygon 1"  # the notch
    bowtie = Geofence(zones=(PolygonZone(((0, 0), (2, 2), (2, 0), (0, 2)), True),))
    assert bowtie.breach((0.3, 1.0, 0)) is None and bowtie.breach((1.0, 0.3, 0)) == "inclusion polygon 1"


def test_predicted_breach_uses_the_stopping_point() -> None:
    g = Geofence(10.0, 3.0)
    assert g.predicted_breach((8, 0, 1), (2, 0, 0), 2.0) is None  # stops at 9 m
    assert g.predicted_breach((8, 0, 1), (3, 0, 0), 2.0) == "max_distance 10.0 m"  # at 10.25 m
    assert g.predicted_breach((8, 0, 1), (-3, 0, 0), 2.0) is None  # moving away
    assert g.predicted_breach((0, 0, 2.5), (0, 0, 1.5), 2.0) == "max_altitude 3.0 m"  # 3.06 m
    assert g.predicted_breach((0, 0, 2.5), (0, 0, 1.5), 2.0, margin=-0.1) is None


# ---------------------------------------------------------------------------------------------------
# limit, by example


def test_limit_inside_is_unchanged() -> None:
    g = Geofence(10.0, 3.0, zones=(PolygonZone(SQUARE, True),))
    assert g.limit((1.0, 2.0, 1.0)) == ((1.0, 2.0, 1.0), None)
    assert Geofence(1.0, enabled=False).limit((5.0, 0.0, 9.0)) == ((5.0, 0.0, 9.0), None)


def test_limit_non_finite_is_returned_unchanged_and_named() -> None:
    (x, y, z), why = Geofence(10.0).limit((math.nan, 1.0, 2.0))
    assert math.isnan(x) and (y, z) == (1.0, 2.0) and why == "non-finite position"


def test_limit_altitude_and_distance() -> None:
    g = Geofence(10.0, 3.0)
    assert g.limit((0, 0, 4)) == ((0, 0, 3), "max_altitude 3.0 m")
    assert g.limit((0, 0, 4), 0.5) == ((0, 0, 2.5), "max_altitude 3.0 m")
    (x, y, z), why = g.limit((12, 16, 1), 1.0)
    assert (x, y, z) == (pytest.approx(5.4), pytest.approx(7.2), 1.0) and why == "max_distance 10.0 m"
    (x, y, z), why = g.limit((12, 16, 5))
    assert (x, y, z) == (pytest.approx(6), pytest.approx(8), 3.0) and why == "max_altitude 3.0 m"


def test_limit_projects_into_a_polygon_and_out_of_a_circle() -> None:
    g = Geofence(zones=(PolygonZone(SQUARE, True), CircleZone(2, 0, 1, False)))
    assert g.limit((7, 1, 1)) == ((5, 1, 1), "inclusion polygon 1")
    (x, y, _), _ = g.limit((7, 8, 1), 0.5)  # beyond a corner: the corner of the shrunk square
    assert (x, y) == (pytest.approx(4.5), pytest.approx(4.5))
    (x, y, _), why = g.limit((2.5, 0, 1), 0.5)
    assert (x, y) == (pytest.approx(3.5), pytest.approx(0.0)) and why == "exclusion circle 1"
    (x, y, _), _ = g.limit((2, 0, 1))  # the centre: out towards home
    assert (x, y) == (pytest.approx(1.0), pytest.approx(0.0))


def test_limit_into_a_concave_notch_and_the_nearest_inclusion() -> None:
    g = Geofence(zones=(PolygonZone(L_SHAPE, True),))
    (x, y, _), _ = g.limit((3.0, 4.0, 0.0))  # in the notch, nearer the vertical arm
    assert (x, y) == (pytest.approx(2.0), pytest.approx(4.0))
    two = Geofence(zones=(CircleZone(0, 0, 2, True), CircleZone(10, 0, 2, True)))
    assert two.limit((7, 0, 0))[0] == (pytest.approx(8.0), pytest.approx(0.0), 0.0)


def test_limit_on_an_edge_and_degenerate_polygons() -> None:
    g = Geofence(zones=(PolygonZone(SQUARE, True),))
    assert g.limit((5.0, 1.0, 0.0)) == ((5.0, 1.0, 0.0), None)
    (x, y, _), _ = g.limit((5.0, 1.0, 0.0), 0.5)
    assert (x, y) == (pytest.approx(4.5), pytest.approx(1.0))
    ex = Geofence(zones=(PolygonZone(SQUARE, False),))
    (x, y, _), _ = ex.limit((5.0, 1.0, 0.0), 0.5)
    assert (x, y) == (pytest.approx(5.5), pytest.approx(1.0))
    # repeated vertices and no area at all
    dup = Geofence(zones=(PolygonZone(((-1, -1), (-1, -1), (1, -1), (1, 1), (1, 1), (-1, 1)), True),))
    assert dup.limit((3, 0, 0))[0] == (pytest.approx(1.0), pytest.approx(0.0), 0.0)
    line = Geofence(zones=(PolygonZone(((0, 0), (2, 0), (4, 0)), False),))
    assert line.breach((1, 0, 0)) is None  # no inside to be in
    assert line.breach((1, 0.1, 0), 0.5) == "exclusion polygon 1"
    q, _ = line.limit((1, 0.1, 0), 0.5)
    assert line.breach(q, 0.5) is None and q[:2] == (pytest.approx(1.0), pytest.approx(0.5))
    point = Geofence(zones=(PolygonZone(((1, 1), (1, 1), (1, 1)), True),))
    q, why = point.limit((3, 1, 0))
    assert q == (pytest.approx(1.0), pytest.approx(1.0), 0.0) and point.breach(q) is None and why


def test_limit_between_touching_exclusions_and_the_home_fallback() -> None:
    # two overlapping exclusions: out of one into the other; the answer is outside both
    g = Geofence(zones=(CircleZone(2, 0, 1.0, False), CircleZone(3.5, 0, 1.0, False)))
    q, why = g.limit((2.6, 0.05, 1), 0.2)
    assert g.breach(q, 0.2) is None and why == "exclusion circle 1"
    assert dist(q, (2.6, 0.05, 1)) < 1.5
    # an exclusion that fills the inclusion but for a sliver around home: fall back to home
    walled = Geofence(5.0, 3.0, zones=(CircleZone(0, 0, 4, True), PolygonZone(
        ((-4, -4), (4, -4), (4, 4), (-4, 4), (-4, -0.5), (0.5, -0.5), (0.5, 0.5), (-4, 0.5)), False)))
    assert walled.breach((0, 0, 1)) is None
    q, why = walled.limit((3, 3, 4))
    assert walled.breach(q) is None
    # nothing inside at all (the margin leaves no room): home, said so
    g = Geofence(zones=(CircleZone(5, 0, 1, True),))
    q, why = g.limit((8, 0, 2), margin=1.5)
    assert q == (0.0, 0.0, 2.0) and why is not None and why.endswith("home")


# ---------------------------------------------------------------------------------------------------
# limit, by property

coord = st.floats(-30, 30, allow_nan=False, allow_infinity=False)
points = st.tuples(coord, coord, st.floats(-2, 8, allow_nan=False))
margins = st.sampled_from([0.0, 0.0, 0.1, 0.5, -0.2])


@st.composite
def star_polygon(draw: st.DrawFn, inclusion: bool, cx: float = 0.0, cy: float = 0.0) -> PolygonZone:
    """A polygon star-shaped about (cx, cy): convex or concave, either winding."""
    n = draw(st.integers(3, 9))
    angles = sorted(draw(st.lists(st.floats(0, 2 * math.pi, exclude_max=True), min_size=n, max_size=n,
                                  unique=True)))
    assume(all(b - a > 0.05 for a, b in zip(angles, angles[1:] + [angles[0] + 2 * math.pi], strict=True)))
    radii = draw(st.lists(st.floats(0.5, 12), min_size=n, max_size=n))
    verts = [(cx + r * math.cos(a), cy + r * math.sin(a)) for a, r in zip(angles, radii, strict=True)]
    if draw(st.booleans()):
        verts.reverse()
    return PolygonZone(tuple(verts), inclusion)


@st.composite
def circle(draw: st.DrawFn, inclusion: bool) -> CircleZone:
    return CircleZone(draw(st.floats(-15, 15)), draw(st.floats(-15, 15)), draw(st.floats(0.3, 6)), inclusion)


@st.composite
def fences(draw: st.DrawFn) -> Geofence:
    inclusions = draw(st.lists(st.one_of(star_polygon(True), circle(True)), max_size=2))
    exclusions = draw(st.lists(st.one_of(
        circle(False), star_polygon(False, draw(st.floats(-10, 10)), draw(st.floats(-10, 10)))), max_size=3))
    return Geofence(draw(st.sampled_from([math.inf, 6.0, 15.0])), draw(st.sampled_from([math.inf, 2.0, 5.0])),
                    zones=tuple(inclusions + exclusions))


@settings(max_examples=400, deadline=None)
@given(fences(), points, margins)
def test_limit_is_always_inside_where_home_is(fence: Geofence, p: tuple[float, float, float], margin: float) -> None:
    assume(fence.breach((0.0, 0.0, 0.0), margin) is None)  # home inside: there is somewhere to go
    q, why = fence.limit(p, margin)
    assert fence.breach(q, margin) is None, (q, why)
    if fence.breach(p, margin) is None:
        assert (q, why) == (p, None)
    else:
        assert why == fence.breach(p, margin) or (why or "").startswith(fence.breach(p, margin) or "")
        assert q[2] <= p[2]  # never climbs
        assert fence.limit(q, margin) == (q, None)  # idempotent


@settings(max_examples=300, deadline=None)
@given(star_polygon(True), points, st.sampled_from([0.0, 0.2, 0.5]))
def test_limit_into_one_polygon_never_falls_back(poly: PolygonZone, p: tuple[float, float, float],
                                                 margin: float) -> None:
    fence = Geofence(zones=(poly,))
    assume(fence.breach((0.0, 0.0, 0.0), margin) is None)
    q, why = fence.limit(p, margin)
    assert fence.breach(q, margin) is None and not (why or "").endswith("home")


@st.composite
def convex_polygon(draw: st.DrawFn) -> PolygonZone:
    n = draw(st.integers(3, 8))
    angles = sorted(draw(st.lists(st.floats(0, 2 * math.pi, exclude_max=True), min_size=n, max_size=n,
                                  unique=True)))
    assume(all(b - a > 0.1 for a, b in zip(angles, angles[1:] + [angles[0] + 2 * math.pi], strict=True)))
    assume(all(b - a < math.pi - 0.1 for a, b in zip(angles, angles[1:] + [angles[0] + 2 * math.pi], strict=True)))
    r = draw(st.floats(2, 10))
    return PolygonZone(tuple((r * math.cos(a), r * math.sin(a)) for a in angles), draw(st.booleans()))


@settings(max_examples=200, deadline=None)
@given(convex_polygon(), st.tuples(coord, coord), st.sampled_from([0.0, 0.3]))
def test_limit_is_the_nearest_point_for_a_convex_polygon(poly: PolygonZone, xy: tuple[float, float],
                                                         margin: float) -> None:
    """No point of a fine grid that is inside is nearer to p than limit(p) (inclusion or exclusion)."""
    fence = Geofence(zones=(poly,))
    p = (xy[0], xy[1], 0.0)
    q, _ = fence.limit(p, margin)
    assert fence.breach(q, margin) is None
    d = dist(q, p)
    step = 0.25
    for i in range(-48, 49):
        for j in range(-48, 49):
            s = (xy[0] + i * step * d / 12, xy[1] + j * step * d / 12, 0.0)
            if dist(s, p) < d - 1e-6:
                assert fence.breach(s, margin + 2 * EPS) is not None, (s, q)


@settings(max_examples=200, deadline=None)
@given(circle(True), circle(False), points)
def test_limit_for_circles_is_radial(inc: CircleZone, exc: CircleZone, p: tuple[float, float, float]) -> None:
    for zone in (inc, exc):
        fence = Geofence(zones=(zone,))
        q, why = fence.limit(p)
        rho = math.hypot(p[0] - zone.x, p[1] - zone.y)
        if fence.breach(p) is None:
            assert q == p
        elif rho > 1e-9:
            assert math.hypot(q[0] - zone.x, q[1] - zone.y) == pytest.approx(zone.radius)
            assert dist(q, p) == pytest.approx(abs(rho - zone.radius), abs=1e-9)
