"""Sensor renderer: depth Z and LIDAR ranges against analytic answers and a per-ray reference.

Default chair: depth camera at body (-0.25, 0, 1.65) pitched 30 deg down, range [0.8, 4.0];
LIDAR at body (0.62, 0, 0.25), 270 deg in 0.5 deg steps (541 beams), range [0.08, 10].
With the body at (1, 0, yaw 0) the camera sits at world (0.75, 0, 1.65) and the LIDAR at
(1.62, 0, 0.25). For pitch p, the pixel ray r = (xn, yn, 1) in the optical frame has the
world direction d = (cos p - yn sin p, -xn, -sin p - yn cos p) (optical x = -y_world,
optical y = down-and-back), so a point at depth Z is t + Z d.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from services.sim.kernels import NEAR
from services.sim.raycast import Raycaster
from shared.config import load_chair
from shared.scenario import Scenario, parse_scenario
from shared.types import Pose2D
from tests.samples import HAND_CAMERA as HAND
from tools.bench_raycast import cluttered_room

CHAIR = load_chair(overrides=HAND)
P = math.radians(30.0)
CP, SP = math.cos(P), math.sin(P)
CAM_X, CAM_Z = 0.75, 1.65  # camera in the world with the body at (1, 0, 0)
LIDAR_X = 1.62
AHEAD = 270  # beam index of angle 0: -135 deg + 270 * 0.5 deg


def scene(
    obstacles: list[dict],
    floor: list[dict] | None = None,
    walls: bool = False,
    size: tuple[float, float] = (10.0, 6.0),
) -> Scenario:
    return parse_scenario(
        {
            "world": {"size": list(size), "walls": walls},
            "obstacles": obstacles,
            "floor": floor or [],
            "start": [1.0, 0.0, 0.0],
            "route": [[1.0, 0.0], [2.0, 0.0]],
            "goal": {"center": [2.0, 0.0], "radius": 0.3},
        },
        "test",
    )


def rays(rc: Raycaster, margin: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """xn (H, W) and yn (H, W) of every pixel centre (and `margin` pixels around)."""
    cam = rc.camera
    u, v = np.meshgrid(
        np.arange(-margin, cam.width + margin), np.arange(-margin, cam.height + margin)
    )
    return (u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy


HOME = Pose2D(1.0, 0.0, 0.0)
WALL = {"name": "wall", "box": {"center": [3.1, 0.0], "size": [0.2, 4.0]}, "z": [0.0, 2.0]}


# ------------------------------------------------------------------------------ depth camera


def test_camera_pose_follows_ros_pitch_and_optical_axes() -> None:
    rc = Raycaster(scene([]), CHAIR, self_render=False)
    rot, t = rc.camera_pose(HOME)
    np.testing.assert_allclose(t, [CAM_X, 0.0, CAM_Z], atol=1e-12)
    np.testing.assert_allclose(rot[:, 2], [CP, 0.0, -SP], atol=1e-12)  # optical z: fwd, down
    np.testing.assert_allclose(rot[:, 0], [0.0, -1.0, 0.0], atol=1e-12)  # optical x: right
    np.testing.assert_allclose(rot[:, 1], [-SP, 0.0, -CP], atol=1e-12)  # optical y: down


def test_wall_depth_is_the_plane_intersection() -> None:
    # Wall face at x = 3.0: Z = (3.0 - 0.75) / (cos p - yn sin p). Centre pixel (yn = 0):
    # Z = 2.25 / 0.8660 = 2.598 m, hitting the wall at z = 1.65 - 2.598 * 0.5 = 0.351.
    rc = Raycaster(
        scene([WALL]), CHAIR, width=161, height=121, self_render=False
    )  # odd: a true centre pixel
    z = rc.depth(HOME)
    cy, cx = 60, 80
    assert rc.camera.cx == cx and rc.camera.cy == cy
    assert z[cy, cx] == pytest.approx(2.25 / CP, rel=1e-5)
    assert z[cy, cx] == pytest.approx(2.598, abs=1e-3)
    xn, yn = rays(rc)
    z_wall = 2.25 / (CP - yn * SP)
    z_floor = CAM_Z / (SP + yn * CP)  # floor z = 0
    col = z[:, cx]
    hz = CAM_Z - z_wall * (SP + yn * CP)  # height of the wall hit
    on_wall = (z_wall[:, cx] < z_floor[:, cx] - 0.02) & (hz[:, cx] < 1.98)
    assert on_wall.sum() > 40
    np.testing.assert_allclose(col[on_wall], z_wall[on_wall, cx], rtol=1e-5)
    # Below the wall foot the floor is nearer: the floor formula holds there.
    on_floor = z_floor[:, cx] < z_wall[:, cx] - 0.02
    np.testing.assert_allclose(col[on_floor], z_floor[on_floor, cx], rtol=1e-5)


def test_full_resolution_wall_every_column() -> None:
    # x = const plane: Z depends on yn only, so every column of a row agrees.
    rc = Raycaster(scene([WALL]), CHAIR, self_render=False)
    z = rc.depth(HOME)
    assert z.shape == (480, 640) and z.dtype == np.float32
    xn, yn = rays(rc)
    z_wall = 2.25 / (CP - yn * SP)
    wall_px = np.abs(-z_wall * xn) < 1.9  # hit y inside the 4 m wide wall
    hz = CAM_Z - z_wall * (SP + yn * CP)
    wall_px &= (hz > 0.02) & (hz < 1.98)
    assert wall_px.mean() > 0.3
    np.testing.assert_allclose(z[wall_px], z_wall[wall_px], rtol=1e-5)


def test_yawed_pose_sees_wall_on_its_left() -> None:
    # Body at (1, 0) facing +y (yaw 90 deg): camera at (1, -0.25, 1.65); wall face y = 2.0:
    # Z = 2.25 / (cos p - yn sin p) as in the straight case.
    wall = {"name": "w", "box": {"center": [1.0, 2.1], "size": [4.0, 0.2]}, "z": [0.0, 2.0]}
    rc = Raycaster(scene([wall]), CHAIR, width=161, height=121, self_render=False)
    z = rc.depth(Pose2D(1.0, 0.0, math.pi / 2))
    assert z[60, 80] == pytest.approx(2.25 / CP, rel=1e-5)


def test_cylinder_depth_is_exact() -> None:
    # Cylinder centre (3.5, 0), r 0.5: the centre column (xn = 0) hits its front x = 3.0 like
    # the wall: Z = 2.25 / 0.866 = 2.598. Off-centre, the ray at xn hits where
    # (0.75 + Z dx - 3.5)^2 + (Z xn)^2 = 0.25, the near root of a quadratic in Z.
    cyl = {"name": "c", "circle": {"center": [3.5, 0.0], "radius": 0.5}, "z": [0.0, 2.0]}
    rc = Raycaster(scene([cyl]), CHAIR, width=161, height=121, self_render=False)
    z = rc.depth(HOME)
    assert z[60, 80] == pytest.approx(2.25 / CP, rel=1e-5)
    xn, yn = rays(rc)
    dx, dy = CP - yn * SP, -xn
    ox = CAM_X - 3.5
    a, b, c = dx * dx + dy * dy, dx * ox, ox * ox - 0.25
    disc = b * b - a * c
    hit = disc > 0.01
    zq = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0))) / a, 0.0)
    hit &= CAM_Z - zq * (SP + yn * CP) > 0.02  # above the floor
    hit &= zq < CAM_Z / (SP + yn * CP)
    assert hit.sum() > 200
    np.testing.assert_allclose(z[hit], zq[hit], rtol=1e-4)


DESK = {"name": "desk", "box": {"center": [3.0, 0.0], "size": [0.8, 1.6]}, "z": [0.70, 0.75]}
BACK_WALL = {"name": "back", "box": {"center": [5.0, 0.0], "size": [0.2, 4.0]}, "z": [0.0, 2.0]}


def test_desk_top_seen_from_above() -> None:
    # Body at (1.5, 0): camera at (1.25, 0, 1.65). Top plane z = 0.75:
    # Z = (1.65 - 0.75) / (sin p + yn cos p); hit x = 1.25 + Z dx, y = -Z xn.
    # Centre ray: Z = 0.9 / 0.5 = 1.8, x = 1.25 + 1.8 * 0.866 = 2.81 (on the top, 2.6..3.4).
    rc = Raycaster(scene([DESK, BACK_WALL]), CHAIR, width=161, height=121, self_render=False)
    pose = Pose2D(1.5, 0.0, 0.0)
    z = rc.depth(pose)
    assert z[60, 80] == pytest.approx(1.8, rel=1e-5)
    xn, yn = rays(rc)
    z_top = 0.9 / (SP + yn * CP)
    hx, hy = 1.25 + z_top * (CP - yn * SP), -z_top * xn
    on_top = (np.abs(hx - 3.0) < 0.37) & (np.abs(hy) < 0.77)
    assert on_top.sum() > 500
    np.testing.assert_allclose(z[on_top], z_top[on_top], rtol=1e-5)


def test_slab_bottom_seen_from_below() -> None:
    # Camera pitched 20 deg UP (pitch -20): a shelf z [2.05, 2.10] over x 1.5..4.5 shows its
    # bottom. d = (cos 20 + yn sin 20, -xn, sin 20 - yn cos 20), so the bottom plane is at
    # Z = (2.05 - 1.65) / (sin 20 - yn cos 20). Centre ray: Z = 0.40 / 0.34202 = 1.1695 m,
    # hitting x = 0.75 + 1.1695 * 0.93969 = 1.849 (on the shelf).
    chair = load_chair(overrides={**HAND, "sensors.depth.mount.rpy_deg": [0.0, -20.0, 0.0]})
    shelf = {"name": "s", "box": {"center": [3.0, 0.0], "size": [3.0, 4.0]}, "z": [2.05, 2.10]}
    rc = Raycaster(scene([shelf]), chair, width=161, height=121, self_render=False)
    z = rc.depth(HOME)
    assert z[60, 80] == pytest.approx(0.40 / math.sin(math.radians(20)), rel=1e-5)
    assert z[60, 80] == pytest.approx(1.1695, abs=1e-4)
    xn, yn = rays(rc)
    s20, c20 = math.sin(math.radians(20)), math.cos(math.radians(20))
    dz = s20 - yn * c20
    up = dz > 0.01
    z_bot = np.where(up, 0.40 / np.where(up, dz, 1.0), np.inf)
    hx = CAM_X + np.where(up, z_bot, 0.0) * (c20 + yn * s20)
    ok = up & (hx > 1.55) & (hx < 4.45) & (np.abs(np.where(up, z_bot, 0.0) * xn) < 1.9)
    ok &= (z_bot > 0.85) & (z_bot < 3.9)
    assert ok.sum() > 300
    np.testing.assert_allclose(z[ok], z_bot[ok], rtol=1e-5)


def test_kerb_floor_is_deeper_than_the_nominal_floor() -> None:
    # Region x >= 3 at -0.15. Ray crosses z = 0 at X0 = 0.75 + 1.65 dx / (-dz); beyond
    # X0 > 3 it continues to z = -0.15: Z = 1.80 / (sin p + yn cos p), 1.80/1.65 = 1.09 times
    # the nominal floor's Z. Centre ray: X0 = 0.75 + 1.65 * 0.866 / 0.5 = 3.608 -> Z = 3.6.
    kerb = {"polygon": [[3.0, -3.0], [10.0, -3.0], [10.0, 3.0], [3.0, 3.0]], "height": -0.15}
    rc = Raycaster(scene([], [kerb]), CHAIR, width=161, height=121, self_render=False)
    z = rc.depth(HOME)
    assert z[60, 80] == pytest.approx(3.6, rel=1e-5)
    xn, yn = rays(rc)
    ddz = SP + yn * CP
    x0 = CAM_X + CAM_Z * (CP - yn * SP) / ddz
    nominal, lower = CAM_Z / ddz, 1.80 / ddz
    beyond = (x0 > 3.03) & (lower < 3.95)
    before = (x0 < 2.97) & (nominal > 0.85)
    assert beyond.sum() > 1000 and before.sum() > 1000
    np.testing.assert_allclose(z[beyond], lower[beyond], rtol=1e-5)
    assert (z[beyond] > nominal[beyond] + 0.05).all()
    np.testing.assert_allclose(z[before], nominal[before], rtol=1e-5)


def test_trench_far_step_wall_is_hit() -> None:
    # A 0.1 m trench x 3.0..3.1 at -0.15: a ray entering it at X0 in (3.0, 3.1) has to drop
    # 0.15 m, travelling 0.15 dx / (-dz) ~ 0.2 m forward, so it hits the far step wall x = 3.1:
    # Z = (3.1 - 0.75) / (cos p - yn sin p).
    trench = {"polygon": [[3.0, -3.0], [3.1, -3.0], [3.1, 3.0], [3.0, 3.0]], "height": -0.15}
    rc = Raycaster(scene([], [trench]), CHAIR, self_render=False)
    z = rc.depth(HOME)
    xn, yn = rays(rc)
    ddz = SP + yn * CP
    dx = CP - yn * SP
    x0 = CAM_X + CAM_Z * dx / ddz
    z_wall = 2.35 / dx
    inside = (x0 > 3.005) & (x0 < 3.095) & (CAM_X + 1.80 * dx / ddz > 3.105)
    assert inside.sum() > 100
    np.testing.assert_allclose(z[inside], z_wall[inside], rtol=1e-5)
    assert (z[inside] > CAM_Z / ddz[inside]).all()  # deeper than the nominal floor


def test_nothing_beyond_range_max() -> None:
    # Empty world: floor Z = 1.65 / (sin p + yn cos p); top row yn = -0.394 gives
    # Z = 1.65 / (0.5 - 0.341) = 10.4 m > 4 -> 0. A wall 6 m ahead is out of range too.
    far_wall = {"name": "far", "box": {"center": [7.0, 0.0], "size": [0.2, 4.0]}, "z": [0.0, 2.0]}
    rc = Raycaster(scene([far_wall]), CHAIR, self_render=False)
    z = rc.depth(HOME)
    xn, yn = rays(rc)
    z_floor = CAM_Z / (SP + yn * CP)
    assert z.max() <= rc.camera.range_max
    assert (z[z_floor > 4.05] == 0.0).all()
    seen = (z_floor < 3.95) & (z_floor > 0.85)
    np.testing.assert_allclose(z[seen], z_floor[seen], rtol=1e-5)
    assert (z[0] == 0.0).all()
    # Too close: a wall 0.5 m in front of the lens reads 0 (not the floor behind it).
    near_wall = {"name": "n", "box": {"center": [1.3, 0.0], "size": [0.2, 4.0]}, "z": [0.0, 2.0]}
    z2 = Raycaster(scene([near_wall]), CHAIR, self_render=False).depth(HOME)
    assert (z2[:, 320] == 0.0).all()


def test_depth_mm_is_millimetres() -> None:
    rc = Raycaster(scene([WALL]), CHAIR, scale=0.25, self_render=False)
    z = rc.depth(HOME)
    mm = rc.depth_mm(HOME)
    assert mm.dtype == np.uint16 and mm.shape == (120, 160)
    np.testing.assert_array_equal(mm, np.rint(z * 1000.0).astype(np.uint16))


def test_noise_is_seeded_zero_mean_and_scaled_with_z_squared() -> None:
    rc = Raycaster(scene([WALL]), CHAIR, self_render=False)
    clean = rc.depth(HOME)
    a = rc.depth(HOME, np.random.default_rng(7))
    b = rc.depth(HOME, np.random.default_rng(7))
    c = rc.depth(HOME, np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    valid = clean > 0
    kept = valid & (a > 0)
    # dropout 0.01 of the valid pixels: ~0.01 +- 0.0002 (binomial sd over ~2e5 pixels)
    assert (valid & (a == 0)).sum() / valid.sum() == pytest.approx(0.01, abs=0.0015)
    assert (a[~valid] == 0).all()
    err = (a[kept] - clean[kept]) / (CHAIR.depth.noise_sigma_at_1m * clean[kept] ** 2)
    assert abs(err.mean()) < 0.02  # standard error ~ 1 / sqrt(2e5) = 0.0022
    assert err.std() == pytest.approx(1.0, abs=0.03)


def test_small_resolution_keeps_the_field_of_view() -> None:
    rc = Raycaster(scene([WALL]), CHAIR, scale=0.25, self_render=False)
    assert (rc.camera.width, rc.camera.height) == (160, 120)
    assert rc.camera.fx == pytest.approx(CHAIR.depth.fx / 4.0)
    z = rc.depth(HOME)
    xn, yn = rays(rc)
    z_wall = 2.25 / (CP - yn * SP)
    hz = CAM_Z - z_wall * (SP + yn * CP)
    band = (hz > 0.05) & (hz < 1.95) & (np.abs(z_wall * xn) < 1.9)
    np.testing.assert_allclose(z[band], z_wall[band], rtol=1e-5)


# ------------------------------------------------------------------------------------ LIDAR


def test_scan_angles() -> None:
    rc = Raycaster(scene([]), CHAIR, self_render=False)
    amin, inc, n = rc.scan_angles()
    assert amin == pytest.approx(math.radians(-135.0))
    assert inc == pytest.approx(math.radians(0.5))
    assert n == 541 and amin + AHEAD * inc == pytest.approx(0.0)


def test_lidar_wall_straight_ahead() -> None:
    # LIDAR at x = 1.62, wall face x = 3.0: range 1.38; 10 deg off: 1.38 / cos 10 = 1.4013.
    rc = Raycaster(scene([WALL]), CHAIR, self_render=False)
    s = rc.scan(HOME)
    assert s.dtype == np.float32 and s.shape == (541,)
    assert s[AHEAD] == pytest.approx(1.38, abs=1e-5)
    assert s[AHEAD + 20] == pytest.approx(1.38 / math.cos(math.radians(10)), abs=1e-5)
    assert s[0] == np.inf  # -135 deg: nothing behind, walls off


def test_lidar_yawed_pose() -> None:
    # Body at (1, 0) facing +y: LIDAR at (1, 0.62); wall face y = 2.0 -> 1.38.
    wall = {"name": "w", "box": {"center": [1.0, 2.1], "size": [4.0, 0.2]}, "z": [0.0, 2.0]}
    s = Raycaster(scene([wall]), CHAIR, self_render=False).scan(Pose2D(1.0, 0.0, math.pi / 2))
    assert s[AHEAD] == pytest.approx(1.38, abs=1e-5)


def test_lidar_box_corner() -> None:
    # Unit box at (4, 0) turned 45 deg: its corner (3.2929, 0) points at the LIDAR at
    # (1.62, 0): range 1.6729. The face on the left is y = x - 3.2929, from the corner to
    # (4, 0.7071) at bearing atan(0.7071 / 2.38) = 16.5 deg; the beam at th meets it at
    # r = 1.6729 / (cos th - sin th): th = 5 deg -> 1.6729 / (0.99619 - 0.08716) = 1.8403.
    # The face on the right mirrors it. Past 16.5 deg the beam clears the box.
    box = {
        "name": "b",
        "box": {"center": [4.0, 0.0], "size": [1.0, 1.0], "yaw": math.pi / 4},
        "z": [0.0, 1.0],
    }
    s = Raycaster(scene([box]), CHAIR, self_render=False).scan(HOME)
    d = 4.0 - math.sqrt(0.5) - LIDAR_X
    assert s[AHEAD] == pytest.approx(d, abs=1e-5)
    for k in (2, 10, 20):
        th = math.radians(0.5 * k)
        want = d / (math.cos(th) - math.sin(th))
        assert s[AHEAD + k] == pytest.approx(want, abs=1e-5)
        assert s[AHEAD - k] == pytest.approx(want, abs=1e-5)
    assert s[AHEAD + 10] == pytest.approx(1.8403, abs=1e-4)
    assert s[AHEAD + 60] == np.inf


def test_lidar_circle_exact() -> None:
    # Circle centre (4, 0), r 0.5: straight ahead 4 - 0.5 - 1.62 = 1.88. At angle th the near
    # root of |o + r d - c|^2 = 0.25: r = D cos th - sqrt(0.25 - (D sin th)^2), D = 2.38.
    pole = {"name": "p", "circle": {"center": [4.0, 0.0], "radius": 0.5}, "z": [0.0, 1.0]}
    s = Raycaster(scene([pole]), CHAIR, self_render=False).scan(HOME)
    assert s[AHEAD] == pytest.approx(1.88, abs=1e-5)
    for k in (4, 12, 22):
        th = math.radians(0.5 * k)
        want = 2.38 * math.cos(th) - math.sqrt(0.25 - (2.38 * math.sin(th)) ** 2)
        assert s[AHEAD + k] == pytest.approx(want, abs=1e-5)
        assert s[AHEAD - k] == pytest.approx(want, abs=1e-5)


def test_lidar_passes_under_the_desk_and_sees_the_wall_behind() -> None:
    # Desk top band [0.70, 0.75] does not contain the LIDAR height 0.25; body at (1.5, 0):
    # LIDAR at 2.12, back wall face at 4.9 -> 2.78. The camera sees the top (test above).
    s = Raycaster(scene([DESK, BACK_WALL]), CHAIR, self_render=False).scan(Pose2D(1.5, 0.0, 0.0))
    assert s[AHEAD] == pytest.approx(2.78, abs=1e-5)
    legs = {"name": "leg", "box": {"center": [3.0, 0.0], "size": [0.1, 0.1]}, "z": [0.0, 0.7]}
    s2 = Raycaster(scene([DESK, BACK_WALL, legs]), CHAIR, self_render=False).scan(
        Pose2D(1.5, 0.0, 0.0)
    )
    assert s2[AHEAD] == pytest.approx(3.0 - 0.05 - 2.12, abs=1e-5)


def test_lidar_range_limits() -> None:
    # Beyond range_max 10 m: inf. Nearer than range_min 0.08: -inf (REP 117).
    far = {"name": "far", "box": {"center": [13.0, 0.0], "size": [0.2, 4.0]}, "z": [0.0, 2.0]}
    s = Raycaster(scene([far], size=(20.0, 6.0)), CHAIR, self_render=False).scan(HOME)
    assert s[AHEAD] == np.inf  # 11.28 m
    near = {"name": "near", "box": {"center": [1.70, 0.0], "size": [0.06, 0.5]}, "z": [0.0, 1.0]}
    s = Raycaster(scene([near]), CHAIR, self_render=False).scan(HOME)
    assert s[AHEAD] == -np.inf  # 0.05 m


def test_lidar_noise_and_dropout_are_seeded() -> None:
    chair = load_chair(overrides={**HAND, "sensors.lidar.noise.dropout": 0.2})
    rc = Raycaster(scene([], walls=True), chair, self_render=False)
    pose = Pose2D(5.0, 0.0, 0.3)
    clean = rc.scan(pose)
    a = rc.scan(pose, np.random.default_rng(3))
    np.testing.assert_array_equal(a, rc.scan(pose, np.random.default_rng(3)))
    assert np.isfinite(clean).all()  # closed room, everything in range
    dropped = ~np.isfinite(a)
    assert 0.12 < dropped.mean() < 0.28  # 541 beams at p = 0.2: sd 0.017
    err = (a[~dropped] - clean[~dropped]) / chair.lidar.noise_sigma
    assert abs(err.mean()) < 0.25 and 0.8 < err.std() < 1.2


# ------------------------------------------------------------------ reference per-ray renderer


def _inside(px: np.ndarray, py: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Crossing-number point in polygon."""
    out = np.zeros(px.shape, bool)
    for i in range(len(poly)):
        (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % len(poly)]
        cond = (y0 > py) != (y1 > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            xint = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
        out ^= cond & (px < xint)
    return out


def _edge_hits(t: np.ndarray, d: np.ndarray, poly: np.ndarray):
    """Per edge: Z where the ray's horizontal projection crosses the edge (inf if not)."""
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        e = b - a
        w = a - t[:2]
        den = d[:, 0] * e[1] - d[:, 1] * e[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            zz = (w[0] * e[1] - w[1] * e[0]) / den
            ss = (w[0] * d[:, 1] - w[1] * d[:, 0]) / den
        yield np.where((ss >= 0) & (ss <= 1) & (zz > 0), zz, np.inf)


def reference_depth(rc: Raycaster, sc: Scenario, pose: Pose2D) -> tuple[np.ndarray, np.ndarray]:
    """Slow, per-ray, float64: nearest of prism sides, caps, cylinders, floor and kerbs.

    Returns the depth image and the id of the surface each pixel sees (-1 = nothing), both
    with one pixel of margin around the image.
    """
    rot, t = rc.camera_pose(pose)
    xn, yn = rays(rc, margin=1)
    r = np.stack([xn, yn, np.ones_like(xn)], -1).reshape(-1, 3)
    d = r @ rot.T  # point at depth Z: t + Z d
    best = np.full(len(d), np.inf)
    ids = np.full(len(d), -1)

    def take(zz: np.ndarray, ok: np.ndarray, sid: int | np.ndarray) -> None:
        ok = ok & (zz > 0) & (zz < best)
        np.copyto(best, zz, where=ok)
        np.copyto(ids, sid, where=ok)

    def at(zz: np.ndarray) -> np.ndarray:
        return t + np.where(np.isfinite(zz), zz, 0)[:, None] * d

    with np.errstate(divide="ignore", invalid="ignore"):
        for i, ob in enumerate(sc.obstacles):
            caps = [(ob.z_max, 900)] + ([(ob.z_min, 901)] if ob.z_min > 0 else [])
            if ob.kind == "circle":
                o = t[:2] - np.asarray(ob.center)
                a = d[:, 0] ** 2 + d[:, 1] ** 2
                b = d[:, 0] * o[0] + d[:, 1] * o[1]
                c = o @ o - ob.radius**2
                zz = (-b - np.sqrt(b * b - a * c)) / a
                if c > 0:
                    hz = at(zz)[:, 2]
                    take(zz, (hz >= ob.z_min) & (hz <= ob.z_max), 1000 * i)
                for zc, k in caps:
                    zz = (zc - t[2]) / d[:, 2]
                    p = at(zz)
                    inside = np.hypot(p[:, 0] - ob.center[0], p[:, 1] - ob.center[1]) <= ob.radius
                    take(zz, inside, 1000 * i + k)
            else:
                poly = np.asarray(ob.polygon)
                for k, zz in enumerate(_edge_hits(t, d, poly)):
                    hz = at(zz)[:, 2]
                    take(zz, (hz >= ob.z_min) & (hz <= ob.z_max), 1000 * i + k)
                for zc, k in caps:
                    zz = (zc - t[2]) / d[:, 2]
                    p = at(zz)
                    take(zz, _inside(p[:, 0], p[:, 1], poly), 1000 * i + k)
        z0 = -t[2] / d[:, 2]
        floor = np.where(z0 > 0, z0, np.inf)
        fid = np.full(len(d), -2)
        p0 = at(z0)
        for j, fr in enumerate(sc.floor):
            poly = np.asarray(fr.polygon)
            inreg = (z0 > 0) & _inside(p0[:, 0], p0[:, 1], poly)
            zh = (fr.height - t[2]) / d[:, 2]
            ph = at(zh)
            okh = (zh > 0) & _inside(ph[:, 0], ph[:, 1], poly)
            cand = np.where(okh, zh, np.inf)
            cid = np.full(len(d), -100 * (j + 1))
            for k, zz in enumerate(_edge_hits(t, d, poly)):
                hz = at(zz)[:, 2]
                ok = (hz >= fr.height) & (hz <= 0) & (zz > z0) & (zz < cand)
                cand = np.where(ok, zz, cand)
                cid = np.where(ok, -100 * (j + 1) - 1 - k, cid)
            floor = np.where(inreg, cand, floor)
            fid = np.where(inreg, cid, fid)
        take(floor, np.isfinite(floor), fid)
    cam = rc.camera
    best = np.where((best > cam.range_min) & (best < cam.range_max), best, 0.0)
    shape = (cam.height + 2, cam.width + 2)
    return best.reshape(shape), ids.reshape(shape)


def _assert_matches_reference(
    z: np.ndarray, ref: tuple[np.ndarray, np.ndarray], range_limits: tuple[float, float]
) -> None:
    """Equal to 1e-4 relative except on pixels whose 3x3 neighbourhood sees two surfaces.

    (The polygon fill covers pixels up to about half a pixel outside a face, so silhouettes
    grow by that much; the reference intersects exactly.)
    """
    kernel = np.ones((3, 3), np.uint8)
    idf = ref[1].astype(np.float32)
    boundary = (cv2.dilate(idf, kernel) != cv2.erode(idf, kernel))[1:-1, 1:-1]
    zr = ref[0][1:-1, 1:-1]
    lo, hi = range_limits
    boundary |= (np.abs(zr - lo) < 1e-3) | (np.abs(zr - hi) < 1e-3)
    boundary |= (np.abs(z - lo) < 1e-3) | (np.abs(z - hi) < 1e-3)
    bad = np.abs(z - zr) > 1e-4 * np.maximum(zr, 1.0)
    assert (bad & ~boundary).sum() == 0, np.argwhere(bad & ~boundary)[:10]
    assert bad.mean() < 0.03


ROOM = cluttered_room()
ROOM_RC = Raycaster(ROOM, CHAIR, scale=0.25, self_render=False)
LIMITS = (CHAIR.depth.range_min, CHAIR.depth.range_max)


@pytest.mark.parametrize(
    "pose",
    [
        Pose2D(0.8, 0.0, 0.0),
        Pose2D(4.0, -0.3, 0.0),
        Pose2D(4.5, 0.5, 1.4),
        Pose2D(6.8, -0.4, 3.1),
        Pose2D(5.5, -0.7, -0.2),
    ],
)
def test_cluttered_room_matches_per_ray_reference(pose: Pose2D) -> None:
    z = ROOM_RC.depth(pose)
    ref = reference_depth(ROOM_RC, ROOM, pose)
    assert (ref[0] > 0).mean() > 0.3  # mostly in range
    _assert_matches_reference(z, ref, LIMITS)


@settings(max_examples=12, deadline=None)
@given(x=st.floats(0.4, 7.6), y=st.floats(-2.2, 2.2), yaw=st.floats(-math.pi, math.pi))
def test_random_poses_match_reference(x: float, y: float, yaw: float) -> None:
    pose = Pose2D(x, y, yaw)
    _, t = ROOM_RC.camera_pose(pose)
    # A camera inside a solid sees nothing in the reference and through it in the renderer;
    # so does one within the renderer's near plane (2 cm) of a solid's side (hypothesis
    # found (6.5625, 0.8125, -1.0): the camera 4 mm from pillar-b), which the chair's own
    # outline keeps every real camera from.
    assume(
        not any(
            o.z_min <= t[2] <= o.z_max
            and (
                _inside(np.array([t[0]]), np.array([t[1]]), np.asarray(o.polygon))[0]
                or _outline_distance(t[0], t[1], np.asarray(o.polygon)) < 2.0 * NEAR
            )
            for o in ROOM.obstacles
        )
    )
    ref = reference_depth(ROOM_RC, ROOM, pose)
    _assert_matches_reference(ROOM_RC.depth(pose), ref, LIMITS)


def _outline_distance(px: float, py: float, poly: np.ndarray) -> float:
    """Distance from (px, py) to the polygon's outline."""
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    f = np.clip(((px - a[:, 0]) * ab[:, 0] + (py - a[:, 1]) * ab[:, 1]) / (ab**2).sum(1), 0, 1)
    return float(np.hypot(a[:, 0] + f * ab[:, 0] - px, a[:, 1] + f * ab[:, 1] - py).min())


def _camera_inside_solid(rc: Raycaster, sc: Scenario, pose: Pose2D) -> bool:
    _, t = rc.camera_pose(pose)
    return any(
        o.z_min <= t[2] <= o.z_max
        and _inside(np.array([t[0]]), np.array([t[1]]), np.asarray(o.polygon))[0]
        for o in sc.obstacles
    )


def reference_scan(rc: Raycaster, sc: Scenario, pose: Pose2D) -> np.ndarray:
    """Min over all 2D hits of every edge and circle whose band holds the LIDAR height."""
    amin, inc, n = rc.scan_angles()
    mx, my, mz = rc.lidar.mount.xyz
    c, s_ = math.cos(pose.yaw), math.sin(pose.yaw)
    o = np.array([pose.x + c * mx - s_ * my, pose.y + s_ * mx + c * my, 0.0])
    th = pose.yaw + amin + inc * np.arange(n)
    d = np.column_stack([np.cos(th), np.sin(th)])
    best = np.full(n, np.inf)
    for ob in sc.obstacles:
        if not ob.z_min <= mz <= ob.z_max:
            continue
        if ob.kind == "circle":
            oc = o[:2] - np.asarray(ob.center)
            b = d @ oc
            with np.errstate(invalid="ignore"):
                zz = -b - np.sqrt(b * b - (oc @ oc - ob.radius**2))
            best = np.where((zz > 0) & (zz < best), zz, best)
        else:
            for zz in _edge_hits(o, d, np.asarray(ob.polygon)):
                best = np.minimum(best, zz)
    best[best > rc.lidar.range_max] = np.inf
    best[best < rc.lidar.range_min] = -np.inf
    return best


def test_reference_scan_in_room() -> None:
    rc = Raycaster(ROOM, CHAIR, self_render=False)
    s = rc.scan(Pose2D(3.0, 0.2, -0.3))
    best = reference_scan(rc, ROOM, Pose2D(3.0, 0.2, -0.3))
    assert np.isfinite(best).all()  # a closed room
    np.testing.assert_allclose(s, best, rtol=1e-5)


@settings(max_examples=25, deadline=None)
@given(x=st.floats(0.3, 7.7), y=st.floats(-2.3, 2.3), yaw=st.floats(-math.pi, math.pi))
@example(x=4.0, y=0.0, yaw=0.0)  # two beams tangent to the desk's legs
def test_random_scans_match_reference(x: float, y: float, yaw: float) -> None:
    rc = ROOM_SCAN_RC
    pose = Pose2D(x, y, yaw)
    mx = rc.lidar.mount.xyz[0]
    lidar = (x + mx * math.cos(yaw), y + mx * math.sin(yaw))
    assume(
        not any(
            o.z_min <= 0.25 <= o.z_max
            and _inside(np.array([lidar[0]]), np.array([lidar[1]]), np.asarray(o.polygon))[0]
            for o in ROOM.obstacles
        )
    )
    got, want = rc.scan(pose), reference_scan(rc, ROOM, pose)
    keep = ~_grazing(rc, ROOM, pose)  # a beam along a tangent or through a corner: either
    np.testing.assert_allclose(got[keep], want[keep], rtol=1e-5)


def _grazing(rc: Raycaster, scn: Scenario, pose: Pose2D, tol: float = 1e-7) -> np.ndarray:
    """The beams that touch an obstacle in the LIDAR's slice only in a point: tangent to a
    circle or through a polygon's vertex (hit or miss are both right there; hypothesis
    found x = 4.0, where the +-90 degree beams are tangent to the desk's legs)."""
    a_min, a_inc, n = rc.scan_angles()
    mx = rc.lidar.mount.xyz[0]
    ox, oy = pose.x + mx * math.cos(pose.yaw), pose.y + mx * math.sin(pose.yaw)
    t = pose.yaw + a_min + a_inc * np.arange(n)
    dx, dy = np.cos(t)[:, None], np.sin(t)[:, None]
    out = np.zeros(n, dtype=bool)
    for o in scn.obstacles:
        if not o.z_min <= rc.lidar.mount.xyz[2] <= o.z_max:
            continue
        if o.kind == "circle":
            cx, cy = np.array([[o.center[0] - ox]]), np.array([[o.center[1] - oy]])
            off = np.abs(dx * cy - dy * cx)
            out |= ((np.abs(off - o.radius) < tol) & (dx * cx + dy * cy > 0)).any(axis=1)
        else:
            v = np.asarray(o.polygon, dtype=float)
            vx, vy = (v[:, 0] - ox)[None, :], (v[:, 1] - oy)[None, :]
            out |= ((np.abs(dx * vy - dy * vx) < tol) & (dx * vx + dy * vy > 0)).any(axis=1)
    return out


def test_full_turn_scan_wraps_around() -> None:
    # 360 deg in 0.5 deg: 721 beams, the first and the last both point backwards.
    chair = load_chair(overrides={**HAND, "sensors.lidar.fov_deg": 360.0})
    rc = Raycaster(ROOM, chair, self_render=False)
    for pose in (Pose2D(3.0, 0.2, -0.3), Pose2D(5.0, 1.0, 2.0), Pose2D(1.0, -1.0, 3.1)):
        s = rc.scan(pose)
        assert len(s) == 721 and s[0] == s[-1]
        np.testing.assert_allclose(s, reference_scan(rc, ROOM, pose), rtol=1e-5)


ROOM_SCAN_RC = Raycaster(ROOM, CHAIR, self_render=False)

# An L-shaped kerb, a notched (non-convex) block, a round table and a camera mount with
# roll and yaw: the general paths (ear-clipped caps and regions, a floor not constant
# along rows, a cylinder seen from inside its footprint).
ODD = scene(
    [
        {
            "name": "notch",
            "polygon": [[3.0, -1.0], [4.0, -1.0], [4.0, 0.0], [3.5, -0.5], [3.0, 0.0]],
            "z": [0.0, 0.9],
        },
        {"name": "table", "circle": {"center": [2.6, 1.2], "radius": 0.7}, "z": [0.72, 0.76]},
        {"name": "stool", "circle": {"center": [3.3, 0.6], "radius": 0.2}, "z": [0.0, 0.5]},
        {
            "name": "shelf",
            "box": {"center": [3.0, 2.0], "size": [1.5, 0.3], "yaw": 0.3},
            "z": [0.3, 1.9],
        },
    ],
    [
        {
            "polygon": [[3.2, 0.3], [5.0, 0.3], [5.0, 2.5], [4.3, 2.5], [4.3, 1.2], [3.2, 1.2]],
            "height": -0.2,
        }
    ],
    walls=True,
    size=(6.0, 5.0),
)
ODD_CHAIR = load_chair(overrides={**HAND, "sensors.depth.mount.rpy_deg": [4.0, 27.0, 8.0]})
ODD_RC = Raycaster(ODD, ODD_CHAIR, scale=0.25, self_render=False)


@pytest.mark.parametrize(
    "pose",
    [
        Pose2D(1.0, 0.3, 0.2),
        Pose2D(2.2, 1.0, 0.3),
        Pose2D(1.5, -1.5, 0.9),
        Pose2D(5.5, 0.0, 2.6),
        Pose2D(2.6, 1.4, 0.0),
    ],
)
def test_odd_shapes_match_reference(pose: Pose2D) -> None:
    assert not _camera_inside_solid(ODD_RC, ODD, pose)
    ref = reference_depth(ODD_RC, ODD, pose)
    assert (ref[0] > 0).mean() > 0.3
    _assert_matches_reference(ODD_RC.depth(pose), ref, LIMITS)


def test_round_table_top_seen_from_inside_its_footprint() -> None:
    # Table top z [0.72, 0.76], centre (1.55, 0), r 1.0: the camera at (0.75, 0, 1.65) is
    # above it, 0.8 m from the centre. Centre ray: Z = (1.65 - 0.76) / sin 30 = 1.78,
    # hitting x = 0.75 + 1.78 * 0.866 = 2.29, 0.74 m from the centre: on the top.
    table = {"name": "t", "circle": {"center": [1.55, 0.0], "radius": 1.0}, "z": [0.72, 0.76]}
    rc = Raycaster(scene([table]), CHAIR, width=161, height=121, self_render=False)
    z = rc.depth(HOME)
    assert z[60, 80] == pytest.approx(1.78, rel=1e-5)
    xn, yn = rays(rc)
    z_top = 0.89 / (SP + yn * CP)
    hx, hy = CAM_X + z_top * (CP - yn * SP), -z_top * xn
    on = np.hypot(hx - 1.55, hy) < 0.97
    assert on.sum() > 1000
    np.testing.assert_allclose(z[on], z_top[on], rtol=1e-4)


@given(st.floats(-1e4, 1e4, allow_nan=False) | st.sampled_from([0.0, -0.0, math.pi, -math.pi]))
@example(math.pi / 2)
@example(-math.pi / 2)
@settings(max_examples=400, deadline=None)
def test_yaw_rotation_is_rotation_rpy(yaw: float) -> None:
    """raycast._yaw_rotation is rotation_rpy(0, 0, yaw) byte for byte (signs of zero too)."""
    from services.sim.raycast import _yaw_rotation
    from shared.geometry import rotation_rpy

    assert _yaw_rotation(yaw).tobytes() == rotation_rpy(0.0, 0.0, yaw).tobytes()
