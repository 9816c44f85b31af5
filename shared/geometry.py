"""Small vectorised 2D helpers: poses, polygons, segments.

Polygons are (N, 2) arrays (or sequences of (x, y)), either winding; points are
(..., 2). Everything is numpy over points and edges, no Python loops over either, so
the sim can measure clearance and drive-wheel positions every physics step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from shared.types import Pose2D

# The optical frame (z forward, x right, y down; REP 103) in the sensor link frame
# (x forward, y left, z up).
LINK_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """ROS fixed-axis roll, pitch, yaw (radians): R = Rz(yaw) Ry(pitch) Rx(roll).

    Positive pitch tilts the x axis down (Ry maps x to (cos p, 0, -sin p)).
    """
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def mount_rotation(mount) -> np.ndarray:  # noqa: ANN001 - shared.config.Mount
    """Rotation body <- sensor link of a mount whose rpy_deg follows ROS."""
    return rotation_rpy(*(math.radians(a) for a in mount.rpy_deg))


ArrayLike2 = np.ndarray | Sequence[Sequence[float]] | Sequence[float]

_EPS = 1e-12


def as_points(pts: ArrayLike2) -> np.ndarray:
    """Points as a float64 array whose last axis has length 2."""
    a = np.asarray(pts, dtype=np.float64)
    if a.shape[-1:] != (2,):
        raise ValueError(f"expected points with a last axis of 2, got shape {a.shape}")
    return a


def rotate_points(pts: ArrayLike2, angle: float) -> np.ndarray:
    """Rotate points counter-clockwise by `angle` (rad) about the origin."""
    p = as_points(pts)
    c, s = math.cos(angle), math.sin(angle)
    return np.stack([c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1]], axis=-1)


def transform_points(pose: Pose2D, pts: ArrayLike2) -> np.ndarray:
    """Body frame of `pose` -> world frame: rotate by pose.yaw, then translate."""
    return rotate_points(pts, pose.yaw) + np.array([pose.x, pose.y])


def inverse_transform_points(pose: Pose2D, pts: ArrayLike2) -> np.ndarray:
    """World frame -> body frame of `pose` (the inverse of `transform_points`)."""
    return rotate_points(as_points(pts) - np.array([pose.x, pose.y]), -pose.yaw)


def wrap_angle(a: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def compose(a: Pose2D, b: Pose2D) -> Pose2D:
    """The pose `b` (given in the frame of `a`) in the frame `a` is given in."""
    ((x, y),) = transform_points(a, [(b.x, b.y)])
    return Pose2D(float(x), float(y), wrap_angle(a.yaw + b.yaw))


def inverse(p: Pose2D) -> Pose2D:
    """The pose whose composition with `p` is the identity."""
    ((x, y),) = rotate_points([(-p.x, -p.y)], -p.yaw)
    return Pose2D(float(x), float(y), wrap_angle(-p.yaw))


def polygon_area(poly: ArrayLike2) -> float:
    """Signed area (shoelace): > 0 for counter-clockwise winding."""
    p = as_points(poly)
    q = np.roll(p, -1, axis=0)
    return float(0.5 * np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]))


def polygon_edges(poly: ArrayLike2) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends), each (N, 2): edge i runs from vertex i to vertex i+1 (closing)."""
    p = as_points(poly)
    return p, np.roll(p, -1, axis=0)


def is_convex(poly: ArrayLike2) -> bool:
    """True when every turn has the same sign (collinear vertices allowed)."""
    p = as_points(poly)
    d0 = np.roll(p, -1, axis=0) - p
    d1 = np.roll(d0, -1, axis=0)
    cross = d0[:, 0] * d1[:, 1] - d0[:, 1] * d1[:, 0]
    return bool(np.all(cross >= -1e-12) or np.all(cross <= 1e-12))


def points_in_polygon(pts: ArrayLike2, poly: ArrayLike2) -> np.ndarray:
    """Boolean mask: which points lie inside the polygon (crossing number, any polygon).

    Points exactly on an edge may fall either way.
    """
    p = as_points(pts)
    a, b = polygon_edges(poly)
    px = p[..., 0, None]
    py = p[..., 1, None]
    straddles = (a[:, 1] > py) != (b[:, 1] > py)
    dy = b[:, 1] - a[:, 1]
    safe_dy = np.where(dy == 0.0, 1.0, dy)
    x_cross = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / safe_dy
    crossings = straddles & (px < x_cross)
    return (np.count_nonzero(crossings, axis=-1) % 2) == 1


def point_segment_distance(pts: ArrayLike2, a: ArrayLike2, b: ArrayLike2) -> np.ndarray:
    """Distances from every point (N, 2) to every segment a[j]-b[j] (M, 2): shape (N, M)."""
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 2)
    return segment_distance(p[:, 0, None], p[:, 1, None], a[:, 0], a[:, 1], b[:, 0], b[:, 1])


def segment_distance(
    px: np.ndarray, py: np.ndarray, ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray
) -> np.ndarray:
    """Distance from point (px, py) to segment (ax, ay)-(bx, by), element-wise (broadcast)."""
    abx = bx - ax
    aby = by - ay
    apx = px - ax
    apy = py - ay
    len2 = abx * abx + aby * aby
    t = (apx * abx + aby * apy) / np.where(len2 > _EPS, len2, 1.0)
    np.clip(t, 0.0, 1.0, out=t)
    dx = apx - t * abx
    dy = apy - t * aby
    return np.sqrt(dx * dx + dy * dy)


def points_to_polygon_edges(pts: ArrayLike2, poly: ArrayLike2) -> np.ndarray:
    """Unsigned distance from every point to the nearest edge of the polygon: shape (N,)."""
    a, b = polygon_edges(poly)
    return point_segment_distance(pts, a, b).min(axis=1)


def _orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Sign-carrying cross product (b - a) x (c - a)."""
    return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (
        c[..., 0] - a[..., 0]
    )


def segments_intersect(
    p1: ArrayLike2, p2: ArrayLike2, q1: ArrayLike2, q2: ArrayLike2
) -> np.ndarray:
    """Whether segment p1[i]-p2[i] (N) meets segment q1[j]-q2[j] (M), touching included: (N, M)."""
    p1 = as_points(p1).reshape(-1, 1, 2)
    p2 = as_points(p2).reshape(-1, 1, 2)
    q1 = as_points(q1).reshape(1, -1, 2)
    q2 = as_points(q2).reshape(1, -1, 2)
    d1 = _orient(q1, q2, p1)
    d2 = _orient(q1, q2, p2)
    d3 = _orient(p1, p2, q1)
    d4 = _orient(p1, p2, q2)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0)

    def on_seg(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
        # c collinear with a-b (d == 0) and inside its bounding box
        return (
            (np.abs(d) <= 1e-12)
            & (np.minimum(a[..., 0], b[..., 0]) - 1e-12 <= c[..., 0])
            & (c[..., 0] <= np.maximum(a[..., 0], b[..., 0]) + 1e-12)
            & (np.minimum(a[..., 1], b[..., 1]) - 1e-12 <= c[..., 1])
            & (c[..., 1] <= np.maximum(a[..., 1], b[..., 1]) + 1e-12)
        )

    touch = (
        on_seg(q1, q2, p1, d1)
        | on_seg(q1, q2, p2, d2)
        | on_seg(p1, p2, q1, d3)
        | on_seg(p1, p2, q2, d4)
    )
    return proper | touch


def segment_intersection(
    p1: ArrayLike2, p2: ArrayLike2, q1: ArrayLike2, q2: ArrayLike2
) -> tuple[np.ndarray, np.ndarray]:
    """Parameters (t, u), each (N, M), with p1 + t (p2 - p1) = q1 + u (q2 - q1).

    NaN where the segments are parallel. The segments meet at a point when both t
    and u lie in [0, 1]; the point is p1 + t (p2 - p1). A ray is the same with only
    t >= 0 asked for.
    """
    p1 = as_points(p1).reshape(-1, 1, 2)
    r = as_points(p2).reshape(-1, 1, 2) - p1
    q1 = as_points(q1).reshape(1, -1, 2)
    s = as_points(q2).reshape(1, -1, 2) - q1
    denom = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    qp = q1 - p1
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * s[..., 1] - qp[..., 1] * s[..., 0]) / denom
        u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / denom
    parallel = np.abs(denom) < _EPS
    return np.where(parallel, np.nan, t), np.where(parallel, np.nan, u)


def polygons_overlap(a: ArrayLike2, b: ArrayLike2) -> bool:
    """True when two simple polygons share any point (edges crossing or one inside the other)."""
    a = as_points(a)
    b = as_points(b)
    ea, fa = polygon_edges(a)
    eb, fb = polygon_edges(b)
    if segments_intersect(ea, fa, eb, fb).any():
        return True
    return bool(points_in_polygon(a[:1], b)[0] or points_in_polygon(b[:1], a)[0])


def polygon_distance(a: ArrayLike2, b: ArrayLike2) -> float:
    """Smallest distance between two simple polygons; 0 when they overlap.

    For disjoint polygons the nearest pair is always a vertex of one against an edge
    of the other, so vertex-to-edge distances both ways are enough.
    """
    if polygons_overlap(a, b):
        return 0.0
    ea, fa = polygon_edges(a)
    eb, fb = polygon_edges(b)
    d_ab = point_segment_distance(as_points(a), eb, fb).min()
    d_ba = point_segment_distance(as_points(b), ea, fa).min()
    return float(min(d_ab, d_ba))


def triangulate(poly: ArrayLike2) -> list[np.ndarray]:
    """Split a simple polygon into convex pieces: itself when convex, else ear-clipped triangles.

    Physics engines take convex shapes only (pymunk hulls whatever it is given).
    """
    p = as_points(poly)
    if polygon_area(p) < 0:
        p = p[::-1]
    if is_convex(p):
        return [p.copy()]
    idx = list(range(len(p)))
    tris: list[np.ndarray] = []
    guard = 0
    while len(idx) > 3 and guard < 10 * len(p) ** 2:
        guard += 1
        n = len(idx)
        for k in range(n):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % n]
            a, b, c = p[i0], p[i1], p[i2]
            if _orient(a, b, c) <= 1e-15:
                continue  # reflex or degenerate corner: not an ear
            others = [j for j in idx if j not in (i0, i1, i2)]
            if others and points_in_polygon(p[others], np.stack([a, b, c])).any():
                continue
            tris.append(np.stack([a, b, c]))
            idx.pop(k)
            break
        else:
            raise ValueError("polygon is not simple: no ear left to clip")
    tris.append(p[idx])
    return tris


__all__ = [
    "LINK_FROM_OPTICAL",
    "as_points",
    "compose",
    "inverse",
    "inverse_transform_points",
    "is_convex",
    "mount_rotation",
    "point_segment_distance",
    "points_in_polygon",
    "points_to_polygon_edges",
    "polygon_area",
    "polygon_distance",
    "polygon_edges",
    "polygons_overlap",
    "rotate_points",
    "rotation_rpy",
    "segment_intersection",
    "segments_intersect",
    "transform_points",
    "triangulate",
    "wrap_angle",
]
