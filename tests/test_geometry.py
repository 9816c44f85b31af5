"""shared/geometry.py: poses, point-in-polygon, distances, segment tests, triangulation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.geometry import (
    compose,
    inverse,
    inverse_transform_points,
    is_convex,
    point_segment_distance,
    points_in_polygon,
    points_to_polygon_edges,
    polygon_area,
    polygon_distance,
    polygons_overlap,
    segment_intersection,
    segments_intersect,
    transform_points,
    triangulate,
    wrap_angle,
)
from shared.types import Pose2D

FAST = settings(max_examples=150, deadline=None)

coord = st.floats(-5.0, 5.0, allow_nan=False, allow_infinity=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
poses = st.builds(Pose2D, coord, coord, angle)
points = st.lists(st.tuples(coord, coord), min_size=1, max_size=20)


@st.composite
def convex_polygons(draw: st.DrawFn) -> np.ndarray:
    """Vertices on an ellipse at sorted distinct angles, rotated and moved: always convex."""
    n = draw(st.integers(3, 8))
    gaps = np.array(draw(st.lists(st.floats(0.2, 1.0), min_size=n, max_size=n)))
    th = np.cumsum(gaps) / gaps.sum() * 2 * math.pi
    rx, ry = draw(st.floats(0.2, 2.0)), draw(st.floats(0.2, 2.0))
    local = np.stack([rx * np.cos(th), ry * np.sin(th)], axis=1)
    pose = draw(poses)
    return transform_points(pose, local)


def _inside_convex(pts: np.ndarray, poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Brute force for a ccw convex polygon: (strictly inside, clearly outside) masks."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    cross = (b[:, 0] - a[:, 0]) * (pts[:, None, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (
        pts[:, None, 0] - a[:, 0]
    )
    edge_len = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
    signed = cross / edge_len  # signed distance to each edge line, > 0 inside
    return np.all(signed > 1e-6, axis=1), np.any(signed < -1e-6, axis=1)


def _separated_sat(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating axis theorem for two convex polygons (an independent overlap check)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for e in edges:
            axis = np.array([-e[1], e[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() - 1e-9 or pb.max() < pa.min() - 1e-9:
                return True
    return False


@FAST
@given(poses, points)
def test_transform_then_inverse_is_identity(pose: Pose2D, pts: list) -> None:
    p = np.asarray(pts)
    back = inverse_transform_points(pose, transform_points(pose, p))
    assert np.allclose(back, p, atol=1e-9)


@FAST
@given(poses, points)
def test_transform_keeps_distances(pose: Pose2D, pts: list) -> None:
    p = np.asarray(pts)
    q = transform_points(pose, p)
    assert np.allclose(np.linalg.norm(q - q[0], axis=1), np.linalg.norm(p - p[0], axis=1))


@FAST
@given(poses, poses)
def test_compose_with_inverse_is_identity(a: Pose2D, b: Pose2D) -> None:
    ident = compose(a, inverse(a))
    assert abs(ident.x) < 1e-9 and abs(ident.y) < 1e-9 and abs(wrap_angle(ident.yaw)) < 1e-9
    # composing poses = transforming by one after the other
    ab = compose(a, b)
    p = np.array([[0.3, -0.7]])
    assert np.allclose(transform_points(ab, p), transform_points(a, transform_points(b, p)))


def test_transform_by_hand() -> None:
    # a point 1 m ahead of a chair at (2, 3) facing +y (yaw 90 deg) is at (2, 4)
    ((x, y),) = transform_points(Pose2D(2.0, 3.0, math.pi / 2), [(1.0, 0.0)])
    assert (x, y) == pytest.approx((2.0, 4.0))


@FAST
@given(convex_polygons(), st.lists(st.tuples(coord, coord), min_size=1, max_size=40))
def test_point_in_polygon_agrees_with_brute_force(poly: np.ndarray, pts: list) -> None:
    p = np.asarray(pts)
    if polygon_area(poly) < 0:
        poly = poly[::-1]
    inside, outside = _inside_convex(p, poly)
    got = points_in_polygon(p, poly)
    assert np.all(got[inside])
    assert not np.any(got[outside])
    # winding must not matter
    assert np.array_equal(got[inside | outside], points_in_polygon(p, poly[::-1])[inside | outside])


def test_point_in_nonconvex_polygon() -> None:
    u_shape = [(0, 0), (3, 0), (3, 3), (2, 3), (2, 1), (1, 1), (1, 3), (0, 3)]
    got = points_in_polygon([(0.5, 2.0), (1.5, 2.0), (2.5, 2.0), (1.5, 0.5), (4, 1)], u_shape)
    assert got.tolist() == [True, False, True, True, False]


@FAST
@given(convex_polygons(), convex_polygons())
def test_polygon_distance_symmetric_and_zero_iff_overlapping(a: np.ndarray, b: np.ndarray) -> None:
    d_ab = polygon_distance(a, b)
    d_ba = polygon_distance(b, a)
    assert d_ab == pytest.approx(d_ba, abs=1e-9)
    assert d_ab >= 0.0
    if _separated_sat(a, b):
        assert d_ab > 0.0
        assert not polygons_overlap(a, b)
    else:
        assert d_ab == 0.0


@FAST
@given(convex_polygons(), convex_polygons())
def test_polygon_distance_against_sampled_boundaries(a: np.ndarray, b: np.ndarray) -> None:
    d = polygon_distance(a, b)
    if d == 0.0:
        return

    def boundary(poly: np.ndarray, n: int = 60) -> np.ndarray:
        s = np.linspace(0, 1, n, endpoint=False)[:, None]
        nxt = np.roll(poly, -1, axis=0)
        return np.concatenate([p + s * (q - p) for p, q in zip(poly, nxt, strict=True)])

    pa, pb = boundary(a), boundary(b)
    sampled = np.min(np.linalg.norm(pa[:, None] - pb[None], axis=-1))
    assert d <= sampled + 1e-9  # never more than any pair of boundary points
    longest = max(np.max(np.linalg.norm(np.roll(p, -1, 0) - p, axis=1)) for p in (a, b))
    assert sampled - d <= longest / 60 + 1e-9  # and as close as the sampling allows


def test_distances_by_hand() -> None:
    # unit square, point (2, 0.5): 1 m from the right edge; point (2, 2): sqrt(2) from (1, 1)
    sq = [(0, 0), (1, 0), (1, 1), (0, 1)]
    assert points_to_polygon_edges([(2, 0.5), (2, 2), (0.5, 0.5)], sq) == pytest.approx(
        [1.0, math.sqrt(2), 0.5]
    )
    # two unit squares 0.8 apart along x (a doorway): distance 0.8
    other = [(1.8, 0), (2.8, 0), (2.8, 1), (1.8, 1)]
    assert polygon_distance(sq, other) == pytest.approx(0.8)
    # a small square inside a big one: overlapping, distance 0
    assert polygon_distance([(0.4, 0.4), (0.6, 0.4), (0.6, 0.6), (0.4, 0.6)], sq) == 0.0
    # degenerate (zero-length) segment is its point
    assert point_segment_distance([(3, 4)], [(0, 0)], [(0, 0)])[0, 0] == pytest.approx(5.0)


def _orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


small = st.integers(-4, 4)  # on a lattice, so touching and collinear cases come up often
lattice_seg = st.tuples(small, small, small, small)


@settings(max_examples=400, deadline=None)
@given(lattice_seg, lattice_seg)
def test_segments_intersect_agrees_with_brute_force(s: tuple, r: tuple) -> None:
    p1, p2 = np.array(s[:2], float), np.array(s[2:], float)
    q1, q2 = np.array(r[:2], float), np.array(r[2:], float)
    got = bool(segments_intersect(p1, p2, q1, q2)[0, 0])
    # brute force: sample both segments densely on the lattice's rational points
    ts = np.linspace(0, 1, 241)[:, None]
    a = p1 + ts * (p2 - p1)
    b = q1 + ts * (q2 - q1)
    sampled_meet = np.min(np.linalg.norm(a[:, None] - b[None], axis=-1)) < 1e-9
    d1, d2 = _orient(q1, q2, p1), _orient(q1, q2, p2)
    d3, d4 = _orient(p1, p2, q1), _orient(p1, p2, q2)
    if d1 * d2 < 0 and d3 * d4 < 0:
        assert got  # proper crossing
    if sampled_meet:
        assert got
    if got and not sampled_meet:
        # a meeting point the sampling missed: a crossing inside both segments, or (parallel)
        # an endpoint of one lying on the other
        t, u = segment_intersection(p1, p2, q1, q2)
        if np.isnan(t[0, 0]):
            ends_on = [_on_segment(e, q1, q2) for e in (p1, p2)] + [
                _on_segment(e, p1, p2) for e in (q1, q2)
            ]
            assert any(ends_on)
        else:
            assert 0 <= t[0, 0] <= 1 and 0 <= u[0, 0] <= 1


def _on_segment(c: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    if abs(_orient(a, b, c)) > 1e-12:
        return False
    return bool(np.all(np.minimum(a, b) <= c) and np.all(c <= np.maximum(a, b)))


def test_segment_intersection_point() -> None:
    t, u = segment_intersection([(0, 0)], [(2, 2)], [(0, 2), (5, 5)], [(2, 0), (6, 5)])
    assert t[0, 0] == pytest.approx(0.5) and u[0, 0] == pytest.approx(0.5)  # meet at (1, 1)
    assert not (0 <= t[0, 1] <= 1 and 0 <= u[0, 1] <= 1)  # second pair does not meet
    t, _ = segment_intersection([(0, 0)], [(1, 0)], [(0, 1)], [(1, 1)])
    assert np.isnan(t[0, 0])  # parallel


def test_triangulate_keeps_area() -> None:
    # the corridor scenario's outer block: a concave pentagon
    block = [(0.0, -3.0), (10.0, -3.0), (10.0, 2.293), (5.207, -2.5), (0.0, -2.5)]
    assert not is_convex(block)
    pieces = triangulate(block)
    assert len(pieces) == 3
    assert all(is_convex(p) and polygon_area(p) > 0 for p in pieces)
    assert sum(polygon_area(p) for p in pieces) == pytest.approx(abs(polygon_area(block)))
    # a convex polygon comes back whole, counter-clockwise
    sq = [(0, 0), (0, 1), (1, 1), (1, 0)]
    (only,) = triangulate(sq)
    assert polygon_area(only) == pytest.approx(1.0)


@FAST
@given(convex_polygons())
def test_convex_polygons_triangulate_to_themselves(poly: np.ndarray) -> None:
    assert is_convex(poly)
    assert len(triangulate(poly)) == 1
