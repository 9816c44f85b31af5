"""Perception core on synthetic frames whose geometry is worked out here, not by the core.

Depth frames are rendered by intersecting every pixel ray of the default camera with
planes (the ray is built in this file from the pinhole model and the ROS mount, with
optical z = 1 so that the ray parameter is the 16UC1 depth itself).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from services.perception.core import (
    CameraModel,
    Perception,
    ScanInput,
    depth_to_points,
    scan_to_points,
)
from services.sim.raycast import sensor_rig
from shared.config import DEPLOY_DIR, Mount, load_chair
from shared.scenario import parse_scenario
from shared.types import Pose2D
from tests.samples import HAND_CAMERA

CHAIR = load_chair(overrides=HAND_CAMERA)
CAM = CameraModel.from_profile(CHAIR.depth)
BINS = CHAIR.perception.bins
INC = 2.0 * math.pi / BINS
EDGES_LO = -math.pi + np.arange(BINS) * INC  # bin i covers [EDGES_LO[i], EDGES_LO[i] + INC)
CENTRES = EDGES_LO + INC / 2.0
NAMES = ("legs", "body", "head", "scan")
FRONT = np.flatnonzero(np.abs(CENTRES) < math.radians(20.0))  # inside both sensors' view
BEHIND = np.flatnonzero(np.abs(CENTRES) > math.radians(140.0))  # outside both


# ---------------------------------------------------------------------------- rendering
def _rot(rpy_deg: tuple[float, float, float]) -> np.ndarray:
    """ROS fixed-axis roll, pitch, yaw: Rz @ Ry @ Rx (pitch > 0 tilts +x down)."""
    r, p, y = np.radians(rpy_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def pixel_rays(cam: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """Camera origin and body-frame rays (3, H*W) with optical z = 1."""
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    xo = (u.ravel() - cam.cx) / cam.fx  # optical x right
    yo = (v.ravel() - cam.cy) / cam.fy  # optical y down
    link = np.stack([np.ones_like(xo), -xo, -yo])  # link frame: x fwd, y left, z up
    return np.asarray(cam.mount.xyz, dtype=float), _rot(cam.mount.rpy_deg) @ link


def render(cam: CameraModel, surfaces) -> np.ndarray:
    """Depth (m, optical z; inf where nothing) of the nearest accepted plane hit per pixel.

    A surface is (axis, value, accept): the plane p[axis] = value, and accept(p) says
    whether a hit point p (3, N) lies on the bounded part of it.
    """
    o, d = pixel_rays(cam)
    best = np.full(d.shape[1], np.inf)
    for axis, value, accept in surfaces:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (value - o[axis]) / d[axis]
        p = o[:, None] + t * d
        ok = (t > 0) & np.isfinite(t) & accept(p)
        best = np.where(ok & (t < best), t, best)
    return best.reshape(cam.height, cam.width)


def to_mm(depth_m: np.ndarray) -> np.ndarray:
    mm = np.where(np.isfinite(depth_m) & (depth_m < 65.0), np.rint(depth_m * 1000.0), 0.0)
    return mm.astype(np.uint16)


def everywhere(p: np.ndarray) -> np.ndarray:
    return np.ones(p.shape[1], dtype=bool)


FLOOR = (2, 0.0, everywhere)
WALL_2M = (0, 2.0, lambda p: p[2] >= 0.0)  # vertical wall x = 2 m, standing on the floor


def lidar_scan(wall_x: float | None) -> ScanInput:
    """The default LIDAR's scan of a wall at x = wall_x (None: nothing in range)."""
    lc = CHAIR.lidar
    a = np.radians(-lc.fov_deg / 2.0) + np.arange(lc.beams) * np.radians(lc.step_deg)
    ranges = np.full(a.shape, np.inf)
    if wall_x is not None:
        with np.errstate(divide="ignore"):
            r = (wall_x - lc.mount.xyz[0]) / np.cos(a)  # beam from the sensor to x = wall_x
        hit = (np.cos(a) > 0) & (r <= lc.range_max)
        ranges[hit] = r[hit]
    return ScanInput(
        ranges.astype(np.float32),
        float(a[0]),
        math.radians(lc.step_deg),
        lc.range_min,
        lc.range_max,
        lc.mount,
    )


def run(depth=None, scan=None, chair=CHAIR, cam=CAM, stamp=123):
    out = Perception(chair).process(depth, cam if depth is not None else None, scan, stamp)
    return {lr.name: lr for lr in out.layers}, out


def wall_bounds(ranges: np.ndarray, x: float) -> tuple[np.ndarray, np.ndarray]:
    """Nearest and farthest horizontal range of a wall x = const within each bin."""
    lo, hi = EDGES_LO, EDGES_LO + INC
    near = np.where((lo <= 0) & (hi > 0), 0.0, np.minimum(np.abs(lo), np.abs(hi)))
    far = np.maximum(np.abs(lo), np.abs(hi))
    return x / np.cos(near), x / np.cos(far)


# ---------------------------------------------------------------------------- tests
def test_principal_ray_lands_where_hand_geometry_says():
    # Camera 1.65 m up, pitched 30 deg down: its optical axis meets the floor at a ray
    # length 1.65/sin 30 = 3.30 m, i.e. 3.30*cos 30 = 2.858 m ahead of the camera:
    # x = -0.25 + 2.858 = 2.608 m, y = 0, z = 0. A pixel left of centre lies at y > 0.
    cam = CameraModel.from_k(
        5, 5, [100.0, 0, 2.0, 0, 100.0, 2.0, 0, 0, 1], 0.5, 4.0, CHAIR.depth.mount
    )
    depth = np.zeros((5, 5), dtype=np.uint16)
    depth[2, 2] = 3300
    depth[2, 0] = 3300
    pts = depth_to_points(depth, cam, despeckle=0, downsample=1)
    assert pts.shape == (2, 3) and pts.dtype == np.float32
    left, centre = pts  # row-major: (2, 0) comes before (2, 2)
    np.testing.assert_allclose(centre, [2.6079, 0.0, 0.0], atol=1e-3)
    assert left[1] > 0.05
    # From the profile, the same camera parameters come out as from CameraInfo.k.
    k = [CAM.fx, 0, CAM.cx, 0, CAM.fy, CAM.cy, 0, 0, 1]
    assert CameraModel.from_k(640, 480, k, 0.8, 4.0, CAM.mount) == CAM


def test_wall_at_2m_seen_by_camera_alone():
    layers, out = run(depth=to_mm(render(CAM, [FLOOR, WALL_2M])))
    assert [lr.name for lr in out.layers] == list(NAMES)
    assert out.stamp_ns == 123 and out.bins == BINS
    near, far = wall_bounds(layers["legs"].ranges, 2.0)
    for name in ("legs", "body", "head"):  # the wall is seen from z = 0 up to z ~ 1.31
        r = layers[name].ranges
        assert np.all(np.isfinite(r[FRONT])), name
        np.testing.assert_allclose(r[[89, 90]], 2.0, atol=0.01)  # bins either side of 0 deg
        seen = np.isfinite(r)
        assert np.all(r[seen] >= near[seen] - 0.01) and np.all(r[seen] <= far[seen] + 0.01)
    assert np.all(np.isnan(layers["scan"].ranges))  # no LIDAR, no scan layer


def test_wall_at_2m_seen_by_lidar_alone():
    layers, _ = run(scan=lidar_scan(2.0))
    near, far = wall_bounds(layers["legs"].ranges, 2.0)
    for name in ("legs", "scan"):
        r = layers[name].ranges
        np.testing.assert_allclose(r[[89, 90]], 2.0, atol=0.01)
        # Up to 60 deg the wall is within max_range (2/cos 60 = 4 m < 6 m).
        wide = np.flatnonzero(np.abs(CENTRES) < math.radians(60.0))
        assert np.all(np.isfinite(r[wide]))
        assert np.all(r[wide] >= near[wide] - 0.01) and np.all(r[wide] <= far[wide] + 0.01)
        # Beyond 2/cos(t) > 6 m (t > 70.5 deg) hits are ignored, and beyond 82 deg from the
        # sensor the beams are free; but the sensor sits 0.62 m ahead of f1, and the
        # chair's base (front face x = 0.55, |y| <= 0.31) stops every beam beyond
        # phi = atan2(0.31, -0.07) = 102.7 deg from its axis. Bearing t from f1 is then seen
        # only from where the last free beam crosses it, rho = 0.62 sin(phi) / sin(phi - t)
        # (law of sines), with the beams 1 deg apart (the last free one at 102 to 102.7
        # deg). The band next to the chair is not seen: NaN, and seen_from says from where.
        side = np.flatnonzero(
            (np.abs(CENTRES) > math.radians(75)) & (np.abs(CENTRES) < math.radians(125))
        )
        assert np.all(np.isnan(r[side]))
        t = np.abs(EDGES_LO[side, None] + np.linspace(0.0, INC, 50)[None, :])
        with np.errstate(divide="ignore", invalid="ignore"):
            lo, hi = (
                np.where(t < phi, 0.62 * np.sin(phi) / np.sin(phi - t), np.inf).min(axis=1)
                for phi in (math.radians(102.72), math.radians(102.0))
            )
        seen_from = layers[name].seen_from[side]
        close = hi <= 5.0  # within max_range (6 m) with room for the bin's width
        assert close.sum() >= 12
        assert np.all(seen_from[close] >= lo[close] - 0.02), (seen_from[close], lo[close])
        assert np.all(seen_from[close] <= hi[close] + 0.02), (seen_from[close], hi[close])
        assert np.all(np.isnan(seen_from[np.isinf(lo)]))  # past 102.7 deg: never seen
        assert np.all(np.isnan(r[BEHIND]))
        assert np.all(np.isnan(layers[name].seen_from[BEHIND]))
    for name in ("body", "head"):  # the LIDAR slice says nothing about the upper layers
        assert np.all(np.isnan(layers[name].ranges))


def test_desk_top_lands_in_body_layer_not_legs():
    # A slab 0.70-0.75 m high from x = 1.5 to 2.3, |y| <= 0.8, seen from above and
    # behind: its top and its front face at x = 1.5. The camera sees the floor under it.
    def on_desk(p):
        return (p[0] >= 1.5) & (p[0] <= 2.3) & (np.abs(p[1]) <= 0.8)

    def on_front(p):
        return (p[2] >= 0.70) & (p[2] <= 0.75) & (np.abs(p[1]) <= 0.8)

    desk = [FLOOR, (2, 0.75, on_desk), (0, 1.5, on_front)]
    layers, _ = run(depth=to_mm(render(CAM, desk)), scan=lidar_scan(None))
    near, far = wall_bounds(layers["body"].ranges, 1.5)
    body = layers["body"].ranges[FRONT]
    assert np.all(body >= near[FRONT] - 0.01) and np.all(body <= far[FRONT] + 0.01)
    np.testing.assert_allclose(layers["body"].ranges[[89, 90]], 1.5, atol=0.01)
    assert np.all(np.isposinf(layers["legs"].ranges[FRONT]))  # the legs pass under it
    # Nothing at head height, but the user's head hides the band next to it from the
    # camera (behind and above it), and the rays that clear the head meet nothing within
    # the camera's 4 m: not seen, not free.
    assert np.all(np.isnan(layers["head"].ranges[FRONT]))


def test_bins_behind_the_chair_are_not_observed():
    layers, _ = run(depth=to_mm(render(CAM, [FLOOR, WALL_2M])), scan=lidar_scan(2.0))
    for name in NAMES:
        assert np.all(np.isnan(layers[name].ranges[BEHIND])), name
    assert np.all(np.isnan(layers["legs"].floor_drop[BEHIND]))


@pytest.mark.parametrize(
    "depth",
    [
        np.zeros((480, 640), dtype=np.uint16),
        np.full((480, 640), np.nan, dtype=np.float32),
        np.full((480, 640), np.inf, dtype=np.float32),
        np.full((480, 640), 60000, dtype=np.uint16),  # all beyond range_max
    ],
    ids=["zeros", "nan", "inf", "far"],
)
def test_all_invalid_frame_gives_no_obstacles(depth):
    layers, _ = run(depth=depth, scan=lidar_scan(None))
    for name in NAMES:
        assert not np.any(np.isfinite(layers[name].ranges)), name
    for name in ("body", "head"):  # only the camera covers them, and it saw nothing
        assert np.all(np.isnan(layers[name].ranges))
    for name in ("legs", "scan"):  # the LIDAR's free beams still observe its field
        assert np.all(np.isposinf(layers[name].ranges[FRONT]))
    assert np.all(np.isnan(layers["legs"].floor_drop))


def test_32fc1_and_16uc1_give_the_same_result():
    mm = to_mm(render(CAM, [FLOOR, WALL_2M]))
    metres = np.where(mm > 0, mm.astype(np.float32) / np.float32(1000.0), np.nan)
    a, _ = run(depth=mm, scan=lidar_scan(2.0))
    b, _ = run(depth=metres.astype(np.float32), scan=lidar_scan(2.0))
    for name in NAMES:
        np.testing.assert_array_equal(a[name].ranges, b[name].ranges)
    np.testing.assert_array_equal(a["legs"].floor_drop, b["legs"].floor_drop)


def test_floor_is_not_an_obstacle():
    layers, _ = run(depth=to_mm(render(CAM, [FLOOR])))
    for name in ("legs", "body", "head"):
        r = layers[name].ranges
        assert not np.any(np.isfinite(r)), name
    np.testing.assert_array_equal(layers["legs"].floor_drop[FRONT], 0.0)


def test_floor_drop_shows_the_kerb_depth():
    # A pit 0.15 m deep where x > 2 and y > 0 (its walls face away from the camera).
    def pit(p):
        return (p[0] > 2.0) & (p[1] > 0.0)

    scene = [(2, 0.0, lambda p: ~pit(p)), (2, -0.15, pit)]
    layers, _ = run(depth=to_mm(render(CAM, scene)))
    drop = layers["legs"].floor_drop
    left = np.flatnonzero((math.radians(4) < CENTRES) & (math.radians(20) > CENTRES))
    right = np.flatnonzero((math.radians(-4) > CENTRES) & (math.radians(-20) < CENTRES))
    np.testing.assert_allclose(drop[left], 0.15, atol=0.01)
    np.testing.assert_array_equal(drop[right], 0.0)
    assert not np.any(np.isfinite(layers["legs"].ranges))  # a drop is not an obstacle
    assert layers["body"].floor_drop is None


def test_chair_own_footprint_is_not_an_obstacle():
    # A LIDAR return 0.1 m ahead of the sensor (x = 0.72, on the footrests) and a wall
    # return at 1 m: only the wall counts, and the footrest beam observes nothing.
    lc = CHAIR.lidar
    scan = ScanInput(
        np.array([0.1, 1.0], np.float32),
        0.0,
        math.radians(0.5),
        lc.range_min,
        lc.range_max,
        lc.mount,
    )
    layers, _ = run(scan=scan)
    r = layers["legs"].ranges
    assert np.count_nonzero(np.isfinite(r)) == 1
    # The 1.0 m beam at 0.5 deg ends at (0.62 + cos 0.5deg, sin 0.5deg) = (1.620, 0.0087).
    assert r[90] == pytest.approx(math.hypot(0.62 + 0.99996, 0.00873), abs=1e-3)
    alone = dataclasses.replace(scan, ranges=np.array([0.1], np.float32))
    layers, _ = run(scan=alone)
    assert np.all(np.isnan(layers["legs"].ranges))  # a beam the chair stopped saw nothing

    # A lap tray at z = 0.9 over x 0.30-0.52 lies inside the body footprint; the camera
    # sees it (44-54 deg below its horizon, 1.1 m away) but the body layer still holds
    # the wall at 2 m, not the tray at ~0.3-0.5 m.
    def on_tray(p):
        return (p[0] >= 0.30) & (p[0] <= 0.52) & (np.abs(p[1]) <= 0.25)

    mm = to_mm(render(CAM, [FLOOR, WALL_2M, (2, 0.9, on_tray)]))
    assert np.count_nonzero(np.abs(mm.astype(float) - 1100) < 200) > 100  # the tray is in view
    layers, _ = run(depth=mm)
    np.testing.assert_allclose(layers["body"].ranges[[89, 90]], 2.0, atol=0.01)


def test_scan_to_points_sorts_beams():
    # Beams at 0, 90, 180, 270 deg ... of a sensor at (1, 0, 0.25) yawed +90 deg.
    mount = Mount((1.0, 0.0, 0.25), (0.0, 0.0, 90.0))
    ranges = np.array([1.0, np.inf, 20.0, np.nan, -np.inf, 0.0, 0.01], np.float32)
    pts, free = scan_to_points(ranges, 0.0, math.pi / 2.0, 0.05, 10.0, mount)
    assert free.tolist() == [False, True, True]
    # Beam 0 points along the sensor's +x = body +y: (1, 1, 0.25). Beam 1 (90 deg) along
    # body -x, free to 10 m: (-9, 0). Beam 2 (180 deg) along body -y: (1, -10).
    np.testing.assert_allclose(pts, [[1, 1, 0.25], [-9, 0, 0.25], [1, -10, 0.25]], atol=1e-5)


def test_despeckle_removes_a_single_pixel_speckle():
    chair = dataclasses.replace(
        CHAIR, perception=dataclasses.replace(CHAIR.perception, despeckle=0, downsample=1)
    )
    mm = to_mm(render(CAM, [FLOOR, WALL_2M]))
    mm[240, 320] = 1500  # x ~ -0.25 + 1.5 cos 30 = 1.05 m, z ~ 1.65 - 0.75 = 0.90 m: body
    raw, _ = run(depth=mm, chair=chair)
    assert raw["body"].ranges[89:91].min() < 1.2
    chair = dataclasses.replace(
        chair, perception=dataclasses.replace(chair.perception, despeckle=3)
    )
    clean, _ = run(depth=mm, chair=chair)
    np.testing.assert_allclose(clean["body"].ranges[89:91], 2.0, atol=0.01)


SMALL = CameraModel.from_k(
    16, 12, [12.0, 0, 7.5, 0, 12.0, 5.5, 0, 0, 1], 0.3, 8.0, CHAIR.depth.mount
)
depth_values = st.one_of(st.just(0), st.integers(0, 5000), st.integers(0, 65535))
scan_values = st.one_of(
    st.floats(-1.0, 15.0, width=32), st.just(math.inf), st.just(-math.inf), st.just(math.nan)
)


@settings(max_examples=150, deadline=None)
@given(
    depth=arrays(np.uint16, (12, 16), elements=depth_values),
    scan=st.none() | arrays(np.float32, st.integers(0, 40), elements=scan_values),
    despeckle=st.sampled_from([0, 1, 3, 5]),
    downsample=st.integers(1, 4),
)
def test_fuzz_random_frames_give_only_valid_values(depth, scan, despeckle, downsample):
    chair = dataclasses.replace(
        CHAIR,
        perception=dataclasses.replace(
            CHAIR.perception, despeckle=despeckle, downsample=downsample
        ),
    )
    lc = CHAIR.lidar
    scan_in = None
    if scan is not None:
        scan_in = ScanInput(scan, -2.0, 0.1, lc.range_min, lc.range_max, lc.mount)
    out = Perception(chair).process(depth, SMALL, scan_in, 7)
    assert out.stamp_ns == 7
    max_range = CHAIR.perception.max_range
    for lr in out.layers:
        r = lr.ranges
        assert r.shape == (BINS,)
        ok = np.isnan(r) | np.isposinf(r) | ((r >= 0.0) & (r <= max_range))
        assert np.all(ok), lr.name
    drop = out.layers[0].floor_drop
    assert np.all(np.isnan(drop) | (drop >= 0.0))
    # float32 metres of the same frame agree with the millimetres.
    metres = depth.astype(np.float32) / np.float32(1000.0)
    again = Perception(chair).process(metres, SMALL, scan_in, 7)
    for a, b in zip(out.layers, again.layers, strict=True):
        np.testing.assert_array_equal(a.ranges, b.ranges)


# ------------------------------------------------------ the chair in its own sensors' view
ROOM = parse_scenario(
    {
        "world": {"size": [6.0, 6.0], "walls": True},  # inner faces 3 m from the centre
        "start": [3.0, 0.0, 0.0],
        "route": [[3.0, 0.0], [4.0, 0.0]],
        "goal": {"center": [4.0, 0.0], "radius": 0.3},
    },
    "room",
)
WIDE = DEPLOY_DIR / "chairs" / "wide-view.yaml"


def _room_frames(chair, yaw: float, seed: int = 3):  # noqa: ANN001, ANN202
    """Perception of sim frames (the chair rendered in them, noisy) in ROOM, and the sources."""
    rig = sensor_rig(ROOM, chair, scale=0.25)
    p = Perception(chair)
    rng = np.random.default_rng(seed)
    pose = Pose2D(3.0, 0.0, yaw)
    sources = []
    for r in rig:
        src = p.depth_source(CameraModel.from_profile(r.camera), r.camera.name)
        src.update(r.depth_mm(pose, rng), 1)
        sources.append(src)
    lc = chair.lidar
    a0, inc, _ = rig[0].scan_angles()
    scan = p.scan_source()
    ranges = rig[0].scan(pose, rng)
    scan.update(ScanInput(ranges, a0, inc, lc.range_min, lc.range_max, lc.mount), 1)
    return p.fuse([*sources, scan]), rig, ranges


@pytest.mark.parametrize("chair_file", [None, WIDE], ids=["default", "wide-view"])
def test_an_empty_room_with_the_chair_in_view_gives_only_its_walls(chair_file) -> None:  # noqa: ANN001
    # The sim renders the chair into every frame; the self-filter removes all of it: what
    # is left are the walls, no nearer than their nearest point in each bin (3 m / cos).
    chair = load_chair(chair_file)
    for yaw in (0.0, 0.7, 2.5):
        out, rig, scan = _room_frames(chair, yaw)
        # the chair really is in view: LIDAR returns off the base, camera pixels on it
        assert np.sum(np.isfinite(scan) & (scan < 0.35)) > 50
        b = EDGES_LO[:, None] + yaw + np.linspace(0.0, INC, 9)[None, :]  # world bearings
        with np.errstate(divide="ignore"):
            wall = np.minimum(3.0 / np.abs(np.cos(b)), 3.0 / np.abs(np.sin(b))).min(axis=1)
        for lr in out.layers:
            hit = np.isfinite(lr.ranges)
            # less the noise: the LIDAR's 1 cm sd, the camera's 1.5-2 mm at 1 m, times Z^2
            tol = 0.03 + 0.005 * wall[hit] ** 2
            assert np.all(lr.ranges[hit] >= wall[hit] - tol), (lr.name, yaw)
    # the LIDAR's returns off the base carry 1 cm of noise: none of 200 scans may leak one
    lc = chair.lidar
    a0, inc, _ = rig[0].scan_angles()
    p, rng = Perception(chair), np.random.default_rng(11)
    src = p.scan_source()
    for i in range(200):
        ranges = rig[0].scan(Pose2D(3.0, 0.0, 0.0), rng)
        src.update(ScanInput(ranges, a0, inc, lc.range_min, lc.range_max, lc.mount), i)
        out = p.fuse([src])
        near = [float(np.nanmin(lr.ranges)) for lr in (out.layer("legs"), out.layer("scan"))]
        assert min(near) > 2.9, (i, near)  # the walls are 3 m away or more
    wide = [r.self_inverse_depth for r in rig if r.self_inverse_depth is not None]
    if chair_file is not None:  # the wide view's head camera sees the user at 0.3-1 m
        z = 1.0 / wide[0][wide[0] > 0.0]
        assert np.mean((z >= 0.3) & (z <= 3.0)) > 0.9


def test_what_perception_sees_matches_the_coverage_oracle() -> None:
    # Degrees of bearing each layer is seen at 1 and 2 m (bins with seen_from <= R <=
    # seen_to), from sim frames in a walled room, beside `forcefield coverage`'s oracle
    # (shared/visibility.py): two computations of the same self-occlusion agree.
    from tools.coverage import coverage

    out, _, _ = _room_frames(CHAIR, 0.0)
    oracle = coverage(CHAIR)["layers"]
    print("\nfield of view left with the chair in view (deg, perception / oracle):")
    for lr in out.layers[:-1]:
        for r in (1.0, 2.0):
            seen = int(np.sum((lr.seen_from <= r) & (lr.seen_to >= r))) * 360 // BINS
            print(f"  {lr.name:5s} at {r:g} m: {seen:3d} / {oracle[lr.name][f'{r:.1f}']:.0f}")
            assert abs(seen - oracle[lr.name][f"{r:.1f}"]) <= 6, (lr.name, r)


def test_layer_ranges_fast_path_is_the_constructor() -> None:
    """`core._layer_ranges` builds what LayerRanges(...) builds: every field, nothing
    skipped (no __post_init__), equal and with the same repr and hash behaviour."""
    from services.perception.core import _layer_ranges
    from shared.types import LayerRanges

    assert not hasattr(LayerRanges, "__post_init__")
    r, a = np.arange(4, dtype=np.float32), np.ones(4, np.float32)
    args = ("legs", 0.1, 0.5, r, a, a, a, a, None, None, 7, np.zeros((2, 2)))
    fast = _layer_ranges(*args)
    names = [f.name for f in dataclasses.fields(LayerRanges)]
    want = LayerRanges(*args[:8], seen_whole=None, floor_level=None, source_ns=7, returns=args[11])
    assert list(vars(fast)) == names == list(vars(want))
    assert all(getattr(fast, k) is getattr(want, k) for k in names)
    assert repr(fast) == repr(want)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.name = "x"  # type: ignore[misc]
