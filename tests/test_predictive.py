"""The predictive arbiter core: stopping trajectories, swept footprints, the search.

Hand-worked cases from issue 14 (a pivot on one wheel beside a post, reversing toward a
wall, a post beside the path), the trajectory model against the motor chain it
predicts, and properties: a wheel demand is never raised nor reversed, and an
admissible demand passes unchanged.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.arbiter.dlaff import arbitrate
from services.arbiter.predictive import (
    PredictParams,
    outlines,
    points_from_ranges,
    predict,
    s_bends,
    stopping_trajectories,
)
from services.motor.core import MotorCore, MotorParams, ramp
from services.sim.physics import MotorModel
from shared.config import load_chair
from shared.geometry import inverse_transform_points, points_to_polygon_edges, transform_points
from shared.types import (
    DROP_LAYER,
    JoystickDemand,
    LayeredRanges,
    LayerRanges,
    Motion,
    Pose2D,
    WheelDemand,
)

CHAIR = load_chair()
DRIVE = CHAIR.drive
PARAMS = PredictParams()
LEGS = CHAIR.layer("legs")
BASE = np.asarray(LEGS.footprint[0])  # (-0.20, -0.31) .. (0.55, 0.31)
FAST = settings(max_examples=60, deadline=None)


def post(centre: tuple[float, float], radius: float = 0.03, n: int = 24) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], axis=1)


def wall(x: float, y0: float = -1.5, y1: float = 1.5, step: float = 0.02) -> np.ndarray:
    y = np.arange(y0, y1 + 1e-9, step)
    return np.stack([np.full_like(y, x), y], axis=1)


def chain(start: tuple[float, float], target: tuple[float, float], hold: float) -> Pose2D:
    """The motor chain the prediction models, integrated finely: the motor driver's
    ramp toward `target` for `hold` s and then to zero, the sim's motor (its own ramp
    and first-order lag), and eqs 1-4."""
    motor = MotorModel(DRIVE.accel, DRIVE.decel, DRIVE.motor_lag, *start, *start)
    out = list(start)
    x = y = yaw = 0.0
    h = 0.001
    for k in range(3000):
        goal = target if k * h < hold else (0.0, 0.0)
        out = [ramp(c, g, h, DRIVE.accel, DRIVE.decel) for c, g in zip(out, goal, strict=True)]
        left, right = motor.step(out[0], out[1], h)
        v, w = 0.5 * (left + right), (right - left) / DRIVE.track
        x += v * math.cos(yaw + 0.5 * w * h) * h
        y += v * math.sin(yaw + 0.5 * w * h) * h
        yaw += w * h
    return Pose2D(x, y, yaw)


@pytest.mark.parametrize(
    ("start", "target"),
    [
        ((0.0, 0.0), (0.5, 0.5)),  # from rest
        ((1.0, 1.0), (1.0, 1.0)),  # cruising
        ((-0.5, -0.5), (-0.5, -0.5)),  # reversing
        ((0.3, 0.6), (-0.4, 0.4)),  # arc into a spin
        ((0.0, 0.0), (-0.3, 0.0)),  # pivot on the right wheel
        ((1.2, 0.8), (0.0, 1.0)),  # a left wheel stopping hard
    ],
)
def test_the_stopping_trajectory_is_where_the_motor_chain_stops(start, target) -> None:  # noqa: ANN001
    traj = stopping_trajectories(start, np.array([target]), DRIVE, PARAMS)
    end = chain(start, target, PARAMS.reaction_time)
    assert traj.x[0, -1] == pytest.approx(end.x, abs=0.004)
    assert traj.y[0, -1] == pytest.approx(end.y, abs=0.004)
    assert traj.yaw[0, -1] == pytest.approx(end.yaw, abs=0.004)
    # and by hand, cruising at 1 m/s: 0.15 s of reaction, 0.25 m of braking at 2 m/s^2,
    # and the lag's 0.08 m (v * tau) on top
    if start == target == (1.0, 1.0):
        assert end.x == pytest.approx(0.15 + 1.0 / (2 * 2.0) + 0.08, abs=0.002)


def test_a_post_2_cm_off_the_right_rear_corner_stops_a_pivot_on_the_right_wheel() -> None:
    # right wheel still, left wheel backwards: the chair turns counter-clockwise about the
    # right wheel (0, -0.27) and the right rear corner (-0.20, -0.31) swings out to the
    # right, along (0.04, -0.20) (perpendicular to the arm from the pivot)
    corner = np.array([-0.20, -0.31])
    arm = corner - np.array([0.0, -DRIVE.track / 2])
    heading = np.array([-arm[1], arm[0]]) / np.linalg.norm(arm)  # z x arm: w > 0
    assert heading[1] < -0.95  # outward, to the right
    centre = corner + heading * (0.02 + 0.03)
    pts = post(tuple(centre))
    gap = points_to_polygon_edges(pts, BASE).min()
    assert gap == pytest.approx(0.02, abs=0.002)
    pivot = WheelDemand(left=-0.3, right=0.0)
    got = predict(pivot, WheelDemand(0.0, 0.0), {"legs": pts}, CHAIR)
    assert (got.wheels.left, got.wheels.right) == (0.0, 0.0)
    assert not got.admissible and got.layer == "legs"
    # DLAFF lets it go: the post is in RR, beyond the inner ellipse there (0.2 m)
    r = float(np.hypot(*centre))
    bearing = math.atan2(centre[1], centre[0])
    v, w = -0.15, 0.3 / DRIVE.track  # the pivot's body motion (eqs 3-4)
    res = arbitrate_one_bin(
        JoystickDemand(v / DRIVE.max_speed, w / DRIVE.max_turn), r - 0.03, bearing
    )
    assert res.demand.left == pytest.approx(-0.3) and res.demand.right == pytest.approx(0.0)
    assert abs(res.wheels.left) > 0.05
    # the same post on the far side of the chair does not stop it
    far = predict(pivot, WheelDemand(0.0, 0.0), {"legs": post((-0.19, 0.36))}, CHAIR)
    assert far.admissible and far.wheels == pivot


def arbitrate_one_bin(demand: JoystickDemand, rng: float, bearing: float):  # noqa: ANN201
    """dlaff3d with one obstacle at (range, bearing) in the legs layer, free elsewhere."""
    bins = 180
    inc = 2 * math.pi / bins
    legs = np.full(bins, np.inf, dtype=np.float32)
    legs[int((bearing + math.pi) / inc) % bins] = rng
    free = np.full(bins, np.inf, dtype=np.float32)
    layers = tuple(
        LayerRanges(lp.name, lp.z_min, lp.z_max, legs if lp.name == "legs" else free)
        for lp in CHAIR.layers
    )
    return arbitrate(demand, LayeredRanges(0, -math.pi, inc, layers), None, CHAIR, "dlaff3d")


def closed_loop(
    world_points: dict[str, np.ndarray],
    wheels: tuple[float, float],
    seconds: float,
    start_speed: tuple[float, float] = (0.0, 0.0),
    params: PredictParams | None = None,
) -> list[Pose2D]:
    """A constant wheel demand through predict at 50 Hz, the motor driver's core and the
    sim's motor model (1 ms steps), obstacles fixed in the world."""
    core = MotorCore(MotorParams.from_chair(CHAIR))
    motor = MotorModel(DRIVE.accel, DRIVE.decel, DRIVE.motor_lag, *start_speed, *start_speed)
    core._out = start_speed  # noqa: SLF001 - the driver was already at this speed
    pose = Pose2D(0.0, 0.0, 0.0)
    poses = [pose]
    h, seq = 0.001, 0
    measured = start_speed
    for k in range(int(seconds / h)):
        t_ns = k * 1_000_000
        if k % 20 == 0:
            body = {n: inverse_transform_points(pose, p) for n, p in world_points.items()}
            got = predict(WheelDemand(*wheels), WheelDemand(*measured), body, CHAIR, params)
            seq += 1
            core.command(t_ns, t_ns, seq, got.wheels.left, got.wheels.right)
        if k % 20 == 0:
            left, right, _ = core.update(t_ns)
        measured = motor.step(left, right, h)
        v, w = 0.5 * (measured[0] + measured[1]), (measured[1] - measured[0]) / DRIVE.track
        pose = Pose2D(
            pose.x + v * math.cos(pose.yaw + 0.5 * w * h) * h,
            pose.y + v * math.sin(pose.yaw + 0.5 * w * h) * h,
            pose.yaw + w * h,
        )
        poses.append(pose)
    return poses


def gap_to(points: np.ndarray, pose: Pose2D, poly: np.ndarray) -> float:
    return float(points_to_polygon_edges(points, transform_points(pose, poly)).min())


def test_a_wall_0_3_m_behind_stops_a_chair_reversing_at_0_5_m_s_short_of_it() -> None:
    behind = wall(BASE[:, 0].min() - 0.30)  # 0.30 m behind the base's rear edge
    poses = closed_loop(
        {"legs": behind, "body": behind, "head": behind}, (-0.5, -0.5), 3.0, (-0.5, -0.5)
    )
    gaps = [gap_to(behind, p, BASE) for p in poses[::10]]
    assert min(gaps) > 0.01  # never touches (and keeps most of the margin)
    assert gaps[-1] < 0.12  # it did reverse: it stopped near the wall, not at once
    assert abs(poses[-1].x - poses[-2].x) < 1e-6  # at rest
    # it reversed straight: the scales kept the wheels equal
    assert abs(poses[-1].yaw) < 1e-6 and abs(poses[-1].y) < 1e-6
    # from rest too
    poses = closed_loop({"legs": behind}, (-0.5, -0.5), 3.0)
    assert min(gap_to(behind, p, BASE) for p in poses[::10]) > 0.01
    assert gap_to(behind, poses[-1], BASE) < 0.12


def test_a_post_1_m_ahead_outside_the_swept_path_does_not_slow_it() -> None:
    side = post((1.0, 0.45))  # 0.11 m beyond the base's side (0.31) plus its radius
    full = WheelDemand(DRIVE.max_speed, DRIVE.max_speed)
    got = predict(full, full, {"legs": side, "body": side, "head": side}, CHAIR)
    assert got.admissible and got.wheels == full and got.scale == (1.0, 1.0)
    assert got.clearance > PARAMS.margin
    # and on the line, it does slow (or turn) the chair
    ahead = predict(full, full, {"legs": post((1.0, 0.0))}, CHAIR)
    assert not ahead.admissible and ahead.wheels != full


def test_a_driver_who_never_steers_is_deflected_round_a_post_on_the_line() -> None:
    # the demand stays straight ahead at 0.6 m/s; the chair must get past the post, not
    # stop in front of it for good
    obstacle = post((1.6, 0.05), 0.06)
    poses = closed_loop({"legs": obstacle, "body": obstacle}, (0.6, 0.6), 8.0)
    base = np.asarray(LEGS.footprint[0])
    assert min(gap_to(obstacle, p, base) for p in poses[::10]) > 0.005
    assert poses[-1].x > 2.4  # past it


def test_an_s_bend_shifts_the_chair_sideways_and_straightens_it() -> None:
    # (0.48, 0.36): v = 0.42 m/s, w = -0.12/0.54 = -0.2222 rad/s, k = w/v = -0.5291 /m.
    # Each arc is look_ahead/2 = 0.5 m (it would turn 0.8 rad only after 1.51 m) and
    # turns 0.2646 rad; the two shift it 2 (1 - cos 0.2646)/0.5291 = 0.1315 m to the
    # right and 2 sin(0.2646)/0.5291 = 0.9884 m ahead; nothing is left of the 1 m for
    # the straight; the stop adds 0.42^2/(2 x 2.0) + 0.42 x 0.08 = 0.0777 m.
    s = s_bends(np.array([[0.48, 0.36]]), DRIVE, PARAMS, 33)
    assert s.x[0, -1] == pytest.approx(0.9884 + 0.0777, abs=2e-4)
    assert s.y[0, -1] == pytest.approx(-0.1315, abs=2e-4)
    assert s.yaw[0, -1] == pytest.approx(0.0, abs=1e-12)
    assert -0.2647 <= s.yaw[0].min() <= -0.26  # the most it turns: 0.2646 rad, halfway
    assert s.path[0, -1] == pytest.approx(1.0 + 0.0777, abs=1e-9)
    assert s.turn[0, -1] == pytest.approx(2 * 0.2646, abs=4e-4)
    # a pivot has no path: its S goes nowhere, so it never leads round a block
    still = s_bends(np.array([[0.3, -0.3]]), DRIVE, PARAMS, 16)
    assert not np.any(still.x) and not np.any(still.y) and not np.any(still.path)


@FAST
@given(*[st.floats(-DRIVE.max_speed, DRIVE.max_speed, allow_nan=False)] * 2)
def test_an_s_bend_ends_straight_within_the_look_turn_and_backwards_mirrors_it(dl, dr) -> None:
    s = s_bends(np.array([[dl, dr], [-dr, -dl]]), DRIVE, PARAMS, 16)
    v = 0.5 * (dl + dr)
    if abs(v) <= 1e-9:
        return
    stop = v * v / (2.0 * DRIVE.decel) + abs(v) * DRIVE.motor_lag
    assert s.path[0, -1] == pytest.approx(PARAMS.look_ahead + stop, abs=1e-9)
    assert abs(s.yaw[0, -1]) <= 1e-9
    assert np.abs(s.yaw[0]).max() <= PARAMS.look_turn + 1e-9
    assert np.all(np.diff(s.path[0]) >= -1e-12)
    # (l, r) -> (-r, -l) is the same turn rate backwards: the same S through the origin
    np.testing.assert_allclose(s.x[1], -s.x[0], atol=1e-12)
    np.testing.assert_allclose(s.y[1], -s.y[0], atol=1e-12)
    np.testing.assert_allclose(s.yaw[1], s.yaw[0], atol=1e-12)


def shelf_over_a_counter(start: float) -> dict[str, np.ndarray]:
    """`overhang` in the body frame of a chair on its route: a head-height shelf from
    `start` ahead for 1.5 m, its edge 0.16 m inside the head's left side (y 0.05), a
    counter along the right (y -0.85, legs and body) and a wall on the left (y 1.05)."""
    along = np.arange(-1.0, 4.0, 0.025)
    xs = np.arange(start, start + 1.5, 0.025)
    ys = np.arange(0.05, 1.05, 0.025)
    edge = np.stack([xs, np.full_like(xs, 0.05)], axis=1)
    face = np.stack([np.full_like(ys, start), ys], axis=1)
    left = np.stack([along, np.full_like(along, 1.05)], axis=1)
    counter = np.stack([along, np.full_like(along, -0.85)], axis=1)
    low = np.concatenate([counter, left])
    return {"head": np.concatenate([edge, face, left]), "legs": low, "body": low}


def test_a_driver_who_never_steers_is_shifted_past_a_shelfs_end_by_an_s_bend() -> None:
    # There is room for the head right of the shelf (its left side at most 0.03 m from
    # the edge line), and the base beside the counter, 0.34 m of it. A held arc that
    # shifts the chair that far ends turned toward the counter; an S-bend does not.
    world = shelf_over_a_counter(1.5)
    head = np.asarray(CHAIR.layer("head").footprint[0])
    poses = closed_loop(world, (0.48, 0.48), 8.0, (0.48, 0.48))
    assert min(gap_to(world["head"], p, head) for p in poses[::10]) > 0.005
    assert min(gap_to(world["legs"], p, BASE) for p in poses[::10]) > 0.005
    assert poses[-1].x > 3.0  # past the shelf's far end
    held = closed_loop(world, (0.48, 0.48), 8.0, (0.48, 0.48), PredictParams(s_bend=False))
    assert held[-1].x < 1.5  # held arcs alone: in front of it for good


def test_a_zero_demand_while_moving_at_a_wall_too_near_to_stop_is_a_stop_not_a_crash() -> None:
    # Moving at 0.5 m/s with a wall 5 cm ahead: even the stop touches, so the demand (0, 0)
    # is not admissible, and there is nothing to scale. The answer is the stop itself (a
    # bin-turn run once raised here, from max() of no candidates).
    ahead = wall(max(float(np.asarray(f)[:, 0].max()) for f in LEGS.footprint) + 0.05)
    moving = WheelDemand(0.5, 0.5)
    got = predict(WheelDemand(0.0, 0.0), moving, {"legs": ahead}, CHAIR)
    assert got.wheels == WheelDemand(0.0, 0.0)
    assert not got.admissible and got.layer == "legs"


def test_no_obstacles_no_change_and_the_search_is_not_run() -> None:
    d = WheelDemand(0.7, -0.2)
    got = predict(d, WheelDemand(0.0, 0.0), {}, CHAIR)
    assert got.wheels == d and got.admissible and got.candidates == 1
    assert got.clearance == math.inf


def test_points_from_ranges_skip_free_and_unseen_bins() -> None:
    bearings = np.array([0.0, math.pi / 2, math.pi, -math.pi / 2])
    pts = points_from_ranges(np.array([1.0, np.inf, np.nan, 2.0]), bearings)
    assert pts == pytest.approx(np.array([[1.0, 0.0], [0.0, -2.0]]), abs=1e-12)


def test_the_outline_samples_lie_on_the_footprints_outline() -> None:
    for ol, lp in zip(outlines(CHAIR, PARAMS.spacing), CHAIR.layers, strict=True):
        assert ol.name == lp.name
        d = np.min([points_to_polygon_edges(ol.samples, p) for p in lp.footprint], axis=0)
        assert d.max() < 1e-9
        gaps = np.linalg.norm(np.diff(ol.samples, axis=0), axis=1)
        assert np.median(gaps) <= PARAMS.spacing + 1e-9
    legs = outlines(CHAIR, PARAMS.spacing)[0]
    # the footrests' join at x = 0.55, inside the union, is not sampled
    join = (np.abs(legs.samples[:, 0] - 0.55) < 1e-9) & (np.abs(legs.samples[:, 1]) < 0.24)
    assert not join.any()


# --- properties --------------------------------------------------------------------------

wheel = st.floats(-DRIVE.max_speed, DRIVE.max_speed, allow_nan=False)
coord = st.floats(-2.5, 2.5, allow_nan=False)
cloud = st.lists(st.tuples(coord, coord), max_size=40).map(
    lambda pts: np.asarray(pts, dtype=float).reshape(-1, 2)
)


@FAST
@given(wheel, wheel, wheel, wheel, cloud, cloud, cloud)
def test_the_scale_never_raises_a_wheel_demand_nor_flips_its_sign(dl, dr, sl, sr, a, b, c) -> None:
    d = WheelDemand(dl, dr)
    got = predict(d, WheelDemand(sl, sr), {"legs": a, "body": b, "head": c}, CHAIR)
    for dem, out, s in ((dl, got.wheels.left, got.scale[0]), (dr, got.wheels.right, got.scale[1])):
        assert 0.0 <= s <= 1.0
        assert abs(out) <= abs(dem) + 1e-12
        assert out * dem >= 0.0
    if got.admissible:
        assert got.wheels == d and got.scale == (1.0, 1.0)


near_coord = st.floats(-1.2, 1.2, allow_nan=False)
near_cloud = st.lists(st.tuples(near_coord, near_coord), max_size=60).map(
    lambda pts: np.asarray(pts, dtype=float).reshape(-1, 2)
)


@FAST
@given(wheel, wheel, wheel, wheel, near_cloud, cloud, near_cloud)
def test_the_demands_check_decides_the_same_on_the_ways_rounds_grid(
    dl, dr, sl, sr, a, b, c
) -> None:
    # eq P5's grids shared between the demand's check and the search (the demand's
    # region inside the search's) against every field on a grid of its own region
    import services.arbiter.predictive as pr

    obs = {"legs": a, "body": b, "head": c}
    shared = predict(WheelDemand(dl, dr), WheelDemand(sl, sr), obs, CHAIR)
    own = pr._give_grids

    def apart(fields, layers, p):  # noqa: ANN001, ANN202
        for f in fields:
            own([f], layers, p)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pr, "_give_grids", apart)
        alone = predict(WheelDemand(dl, dr), WheelDemand(sl, sr), obs, CHAIR)
    assert (shared.wheels, shared.scale, shared.admissible) == (
        alone.wheels,
        alone.scale,
        alone.admissible,
    )
    assert (shared.blocked, shared.layer, shared.candidates) == (
        alone.blocked,
        alone.layer,
        alone.candidates,
    )
    # the cells are f1's lattice's in every grid: a point on a cell's edge (hypothesis
    # finds them) falls in the same cell whichever region the grid covers
    assert shared.clearance == alone.clearance


@FAST
@given(wheel, wheel, cloud)
def test_an_admissible_demand_passes_unchanged(dl, dr, pts) -> None:
    # points further than any stopping trajectory can reach never change the demand
    d = WheelDemand(dl, dr)
    far = pts * 0.0 + np.array([6.0, 0.0]) + pts  # 3.5 to 8.5 m away
    got = predict(d, d, {"legs": far, "body": far, "head": far}, CHAIR)
    assert got.admissible and got.wheels == d


@FAST
@given(wheel, wheel, cloud)
def test_what_the_search_chooses_is_admissible_when_stopping_is(dl, dr, pts) -> None:
    # from rest, stopping (0, 0) keeps the chair where it is: something admissible exists,
    # and the choice must itself keep the margin when checked as a demand
    d = WheelDemand(dl, dr)
    obs = {"legs": pts}
    got = predict(d, WheelDemand(0.0, 0.0), obs, CHAIR)
    again = predict(got.wheels, WheelDemand(0.0, 0.0), obs, CHAIR)
    assert again.admissible or (got.wheels.left, got.wheels.right) == (0.0, 0.0)


def test_nonfinite_points_are_ignored_and_a_nonfinite_demand_is_refused() -> None:
    pts = np.array([[np.nan, 0.0], [np.inf, 1.0], [1.0, -np.inf]])
    d = WheelDemand(0.5, 0.5)
    assert predict(d, d, {"legs": pts}, CHAIR).wheels == d
    with pytest.raises(ValueError, match="finite"):
        predict(WheelDemand(math.nan, 0.0), d, {}, CHAIR)


def test_the_measured_motion_matters_a_fast_chair_must_slow_earlier() -> None:
    # (no look ahead: the stopping trajectory alone decides)
    ahead = post((1.3, 0.0))
    p = PredictParams(look_ahead=1e-6, look_turn=1e-6)
    slow = predict(WheelDemand(1.0, 1.0), WheelDemand(0.2, 0.2), {"legs": ahead}, CHAIR, p)
    fast = predict(WheelDemand(1.0, 1.0), WheelDemand(1.2, 1.2), {"legs": ahead}, CHAIR, p)
    assert slow.admissible and not fast.admissible


def test_a_drop_edge_acts_at_legs_level_through_the_arbiter() -> None:
    # remembered drop edges (the memory's "drop" layer) join the lowest layer: the legs
    # footprint, footrests (0.84 m) and all, stops short of an edge 1.2 m ahead
    inc = 2 * math.pi / 180
    free = np.full(180, np.inf, dtype=np.float32)
    layers = LayeredRanges(
        0,
        -math.pi,
        inc,
        tuple(LayerRanges(lp.name, lp.z_min, lp.z_max, free) for lp in CHAIR.layers),
    )
    y = np.arange(-1.0, 1.0, 0.05)
    edge = np.stack([np.full_like(y, 1.2), y], axis=1)
    full = JoystickDemand(1.0, 0.0)
    mv = Motion(DRIVE.max_speed, 0.0)
    clear = arbitrate(full, layers, mv, CHAIR, "predictive", False, {})
    assert clear.wheels == clear.demand  # nothing there
    near_edge = arbitrate(full, layers, mv, CHAIR, "predictive", False, {DROP_LAYER: edge})
    assert near_edge.wheels.left < clear.demand.left and near_edge.wheels.right < clear.demand.right
    # the same points as a head-height obstacle are above the legs: they do not stop it
    high = arbitrate(full, layers, mv, CHAIR, "predictive", False, {"head": edge + [0.9, 0]})
    assert high.wheels == high.demand
    # and perception's own drop_range (seen now) acts the same way as the memory's
    bearings = layers.bearings()
    dr = np.full(180, np.nan, dtype=np.float32)
    ahead = np.abs(bearings) < 0.6
    dr[ahead] = 1.2 / np.cos(bearings[ahead])
    seen = LayeredRanges(
        0,
        -math.pi,
        inc,
        tuple(
            LayerRanges(lp.name, lp.z_min, lp.z_max, free, drop_range=dr if i == 0 else None)
            for i, lp in enumerate(CHAIR.layers)
        ),
    )
    now = arbitrate(full, seen, mv, CHAIR, "predictive", False, None)
    assert now.wheels.left < now.demand.left


def test_the_arbiter_reads_the_memory_from_the_layers_remembered_ranges() -> None:
    # a wall 0.3 m behind the base that no sensor sees now (NaN behind) but perception
    # remembers: reversing at full speed is slowed by it, exactly as by the same wall
    # given as points at the bins' centres, and the remembered drop edge ahead (legs
    # layer's remembered_drop) slows a forward run as drop_range does
    inc = 2 * math.pi / 180
    bearings = -math.pi + (np.arange(180) + 0.5) * inc
    unseen = np.full(180, np.nan, dtype=np.float32)
    x_wall = BASE[:, 0].min() - 0.30
    rem = np.full(180, np.nan, dtype=np.float32)
    back = np.abs(bearings) > math.pi - 1.0
    rem[back] = x_wall / np.cos(bearings[back])
    rem_drop = np.full(180, np.nan, dtype=np.float32)
    ahead = np.abs(bearings) < 0.6
    rem_drop[ahead] = 1.2 / np.cos(bearings[ahead])

    def layers(with_memory: bool) -> LayeredRanges:
        return LayeredRanges(
            0,
            -math.pi,
            inc,
            tuple(
                LayerRanges(
                    lp.name,
                    lp.z_min,
                    lp.z_max,
                    unseen,
                    remembered=rem if with_memory else None,
                    remembered_drop=rem_drop if with_memory and i == 0 else None,
                )
                for i, lp in enumerate(CHAIR.layers)
            ),
        )

    rev, fwd = JoystickDemand(-1.0, 0.0), JoystickDemand(1.0, 0.0)
    back_mv, fwd_mv = Motion(-0.5, 0.0), Motion(DRIVE.max_speed, 0.0)
    blind = arbitrate(rev, layers(False), back_mv, CHAIR, "predictive", False)
    assert blind.wheels == blind.demand  # nothing seen, nothing remembered: unchanged
    mem = arbitrate(rev, layers(True), back_mv, CHAIR, "predictive", False)
    assert abs(mem.wheels.left) < abs(mem.demand.left) - 0.05
    pts = {lp.name: points_from_ranges(rem, bearings) for lp in CHAIR.layers}
    given_pts = arbitrate(rev, layers(False), back_mv, CHAIR, "predictive", False, pts)
    assert given_pts.wheels == mem.wheels
    drop = arbitrate(fwd, layers(True), fwd_mv, CHAIR, "predictive", False)
    assert drop.wheels.left < drop.demand.left and drop.wheels.right < drop.demand.right
    assert arbitrate(fwd, layers(False), fwd_mv, CHAIR, "predictive", False).wheels == drop.demand


WARM_UP_THEN_STEP = """
import json
from services.arbiter import kernels
from services.arbiter.dlaff import arbitrate
from services.arbiter.predictive import warm_up
from shared.config import load_chair
from shared.types import JoystickDemand, Motion
from tools.bench_arbiter import corridor_layers
from tools.bench_predictive import remembered_scene

def compiled():
    return {n: len(getattr(kernels, n).signatures) for n in kernels.__all__
            if hasattr(getattr(kernels, n), "signatures")}

chair = load_chair()
warm_up(chair)
before = compiled()
demand, motion = JoystickDemand(0.6, 0.05), Motion(0.7, 0.08)
for desk in (True, False):
    layers = corridor_layers(chair) if desk else corridor_layers(chair, desk=None)
    arbitrate(demand, layers, motion, chair, "predictive", False, remembered_scene(chair))
    arbitrate(demand, layers, None, chair, "predictive", False)  # the bus's binned memory
print(json.dumps([before, compiled()]))
"""


def test_warm_up_compiles_what_a_step_runs() -> None:
    """The arbiter service calls `warm_up` before its loop: in a fresh process, steps of
    the predictive mode after it (the bench's corridor, clear and blocked, with the
    memory's points given or binned) compile no kernel again, so that numba's compile
    (or its cache's load) is paid at start-up, not on the first joystick sample."""
    run = subprocess.run(
        [sys.executable, "-c", WARM_UP_THEN_STEP],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert run.returncode == 0, run.stderr
    before, after = json.loads(run.stdout)
    called = {"hold_ends", "stop_motion", "stop_poses", "field_setup", "rasterise"}
    called |= {"grid_clearance", "stop_clearance", "split_points"}
    assert {n for n, k in before.items() if k} >= called, before
    assert after == before
