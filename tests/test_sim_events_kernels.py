"""The run monitor's compiled and plain-float paths against the numpy code they replaced.

`numpy_nearest` is `_GaugePairs.nearest` of commit a8f7a8e, verbatim, kept as the
reference (issue 16): the clearance per layer must be bit-identical, pose by pose, on
every scenario. `_DropRegion.contains` must agree with `points_in_polygon` on every
point, those on and a rounding away from the outline included.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.sim.events import ClearanceGauge, _DropRegion
from shared.config import load_chair
from shared.geometry import points_in_polygon, segment_distance
from shared.scenario import list_scenarios, load_scenario
from shared.types import Pose2D

CHAIR = load_chair()


def numpy_nearest(pairs, placed: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> list[float]:  # noqa: ANN001
    best = np.full(pairs.layers, math.inf)
    if len(pairs._radii):
        starts = np.concatenate([s for _, s, _ in placed]).ravel()
        ends = np.concatenate([e for _, _, e in placed]).ravel()
        ix, iy = 2 * pairs._edge, 2 * pairs._edge + 1
        dist = segment_distance(
            pairs._pt_x,
            pairs._pt_y,
            starts.take(ix),
            starts.take(iy),
            ends.take(ix),
            ends.take(iy),
        )
        per_point = np.minimum.reduceat(dist, pairs._point_rows) - pairs._radii
        np.minimum.at(best, pairs._layer_of_point, per_point)
    if len(pairs._vert_rows):
        p = np.concatenate([v for v, _, _ in placed]).ravel()
        ix, iy = 2 * pairs._vert, 2 * pairs._vert + 1
        dist = segment_distance(p.take(ix), p.take(iy), *pairs._ab)
        np.minimum.at(best, pairs._layer_of_vert, np.minimum.reduceat(dist, pairs._vert_rows))
    return best.tolist()


def _placed(gauge: ClearanceGauge, pose: Pose2D) -> list[tuple[np.ndarray, ...]]:
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    rot = np.array([[c, s], [-s, c]])
    off = np.array([pose.x, pose.y])
    return [
        (d["verts"] @ rot + off, d["starts"] @ rot + off, d["ends"] @ rot + off)
        for _, d in gauge._layers
    ]


@pytest.mark.parametrize("name", list_scenarios())
def test_clearance_gauge_bit_identical(name: str) -> None:
    scn = load_scenario(name)
    gauge = ClearanceGauge(CHAIR, scn.obstacles)
    rng = np.random.default_rng(3)
    pts = np.array([p for o in scn.obstacles for p in np.asarray(o.polygon)] or [[0.0, 0.0]])
    lo, hi = pts.min(axis=0) - 1.0, pts.max(axis=0) + 1.0
    near = pts[rng.choice(len(pts), size=min(150, len(pts)), replace=False)]
    near = near + rng.uniform(-0.6, 0.6, near.shape)  # against walls and corners, inside
    for x, y in np.concatenate([rng.uniform(lo, hi, (200, 2)), near]):
        pose = Pose2D(float(x), float(y), float(rng.uniform(-math.pi, math.pi)))
        placed = _placed(gauge, pose)
        got = gauge._pairs.nearest(placed)
        want = numpy_nearest(gauge._pairs, placed)
        assert np.array_equal(np.array(got), np.array(want)), (name, pose)
        # the pairs too far to matter skipped (f1 at the pose): the same numbers
        culled = gauge._pairs.nearest(placed, center=(pose.x, pose.y))
        assert np.array_equal(np.array(culled), np.array(want)), (name, pose)


def _polygons() -> list[np.ndarray]:
    polys = [np.asarray(f.polygon, dtype=np.float64) for n in list_scenarios()
             for f in load_scenario(n).floor]  # fmt: skip
    concave = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [2.0, 1.0], [0.0, 3.0]])
    return polys + [concave, concave[::-1] + 0.3]


@pytest.mark.parametrize("poly", _polygons(), ids=lambda p: f"{len(p)}-gon")
def test_drop_region_matches_points_in_polygon(poly: np.ndarray) -> None:
    region = _DropRegion(poly)
    rng = np.random.default_rng(5)
    lo, hi = poly.min(axis=0) - 0.5, poly.max(axis=0) + 0.5
    pts = [rng.uniform(lo, hi, (2000, 2))]
    # on the outline, at its vertices and a rounding either side of them
    a, b = poly, np.roll(poly, -1, axis=0)
    f = rng.uniform(0.0, 1.0, (len(poly), 50, 1))
    on = (a[:, None, :] + f * (b - a)[:, None, :]).reshape(-1, 2)
    pts += [on, poly, np.nextafter(on, np.inf), np.nextafter(on, -np.inf)]
    pts = np.concatenate(pts)
    want = points_in_polygon(pts, poly)
    got = np.array([region.contains(float(x), float(y)) for x, y in pts])
    assert np.array_equal(got, want)
