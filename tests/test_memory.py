"""Obstacle memory: points stay where they are in the world, are forgotten by seeing
through them, by age, by distance and to keep the cap; drop edges are remembered."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.perception.core import CameraModel, Perception, ScanInput, edge_nearer
from services.perception.memory import (
    DROP,
    SCAN,
    LayerObservation,
    MemoryParams,
    Observation,
    ObstacleMemory,
    observation_from_layers,
    with_remembered,
)
from services.perception.wholeview import CELL, WholeView
from services.sim.raycast import Raycaster
from shared.config import DEFAULT_CHAIR, ChairProfile, load_chair
from shared.geometry import points_in_polygon, points_to_polygon_edges, transform_points
from shared.scenario import load_scenario
from shared.types import DROP_LAYER, LayeredRanges, LayerRanges, Pose2D
from tests.samples import HAND_CAMERA
from tools.lockstep import TrialSpec, run_trial

BINS = 180
WIDE = load_chair(DEFAULT_CHAIR.parent / "wide-view.yaml")
INC = 2.0 * math.pi / BINS
BEARINGS = -math.pi + (np.arange(BINS) + 0.5) * INC
S = 1_000_000_000  # ns per s
CHAIR = load_chair()


def frame(
    t_s: float,
    pose: Pose2D,
    seen: list[tuple[float, float]] = (),  # world points the layer sees now
    free: str = "unseen",  # "unseen": every other bin NaN; "free": seen free to 4 m
    drops: list[tuple[float, float]] = (),
    name: str = "body",
) -> Observation:
    """One layer's observation from `pose` of the world points `seen`."""
    ranges = np.full(BINS, np.nan if free == "unseen" else np.inf)
    drop = np.full(BINS, np.nan)
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    for target, points in ((ranges, seen), (drop, drops)):
        for wx, wy in points:
            dx, dy = wx - pose.x, wy - pose.y
            bx, by = c * dx + s * dy, c * dy - s * dx
            b = int((math.atan2(by, bx) + math.pi) / INC) % BINS
            target[b] = np.fmin(target[b], math.hypot(bx, by))
    lo = np.where(np.isnan(ranges), np.nan, 0.0)
    hi = np.where(np.isnan(ranges), np.nan, np.fmin(ranges, 4.0))
    layer = LayerObservation(name, ranges, lo, hi)
    return Observation(int(t_s * S), -math.pi, INC, (layer,), drop if drops else None)


def odom_points(mem: ObstacleMemory, name: str = "body") -> np.ndarray:
    return mem.points(Pose2D(0.0, 0.0, 0.0), frame="odom")[name]


AHEAD = float(BEARINGS[BINS // 2])  # the centre bearing of the bin just left of straight ahead


def along(r: float, x0: float = 0.0) -> tuple[float, float]:
    """The world point r ahead of (x0, 0) on a bin's centre bearing: no quantisation."""
    return (x0 + r * math.cos(AHEAD), r * math.sin(AHEAD))


def quantisation(r: float) -> float:
    """Bin centre vs the true bearing: at most half a bin's arc at range r."""
    return r * INC / 2 + 1e-9


def test_under_pure_rotation_a_remembered_point_stays_where_it_is_in_the_world() -> None:
    mem = ObstacleMemory(["body"])
    shelf = (1.5, 0.8)
    here = Pose2D(2.0, -1.0, 0.3)
    mem.update(here, frame(0.0, here, [shelf]))
    for k in range(1, 25):  # turning on the spot, the shelf now out of view
        pose = Pose2D(here.x, here.y, here.yaw + 0.25 * k)
        mem.update(pose, frame(0.1 * k, pose))
        (p,) = odom_points(mem)
        assert math.dist(p, shelf) <= quantisation(math.dist(shelf, (here.x, here.y)))
        # in the body frame it turns the other way
        (b,) = mem.points(pose)["body"]
        dx, dy = shelf[0] - pose.x, shelf[1] - pose.y
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        assert math.dist(b, (c * dx + s * dy, c * dy - s * dx)) <= quantisation(2.0)


def test_under_pure_translation_a_remembered_point_stays_where_it_is_in_the_world() -> None:
    mem = ObstacleMemory(["body"])
    post = (3.0, 0.7)
    mem.update(Pose2D(0.0, 0.0, 0.0), frame(0.0, Pose2D(0.0, 0.0, 0.0), [post]))
    err0 = quantisation(math.dist(post, (0.0, 0.0)))
    for k in range(1, 40):  # driving past it, it leaves the view
        pose = Pose2D(0.1 * k, 0.0, 0.0)
        mem.update(pose, frame(0.1 * k, pose))
        (p,) = odom_points(mem)
        assert math.dist(p, post) <= err0
    # beside and behind the chair now, where it is in the body frame
    (b,) = mem.points(Pose2D(3.9, 0.0, 0.0))["body"]
    assert b == pytest.approx((post[0] - 3.9, post[1]), abs=err0)


def test_odometry_error_carries_into_the_world_position_and_no_further() -> None:
    # the memory is as good as the odometry: a pose 3 cm off puts the point 3 cm off
    mem = ObstacleMemory(["body"])
    truth = Pose2D(1.0, 0.0, 0.0)
    drifted = Pose2D(1.03, 0.0, 0.0)
    mem.update(drifted, frame(0.0, truth, [along(1.0, 1.0)]))
    (p,) = odom_points(mem)
    assert math.dist(p, along(1.0, 1.03)) < 1e-9


def test_seeing_free_space_through_a_point_forgets_it() -> None:
    p = MemoryParams(free_tolerance=0.1)
    mem = ObstacleMemory(["body"], p)
    pose = Pose2D(0.0, 0.0, 0.0)
    mem.update(pose, frame(0.0, pose, [along(2.0)]))
    mem.update(pose, frame(0.1, pose))  # not seen (NaN): kept
    assert len(mem) == 1
    # seen, with the obstacle now further along the same bin: the old one was moved
    mem.update(pose, frame(0.2, pose, [along(3.0)], free="free"))
    assert [tuple(q) for q in odom_points(mem)] == [pytest.approx(along(3.0))]
    assert mem.cleared == 1
    # seen free, but only up to just short of the point: kept
    lo = np.zeros(BINS)
    hi = np.full(BINS, 2.95)
    seen_short = Observation(
        int(0.3 * S), -math.pi, INC, (LayerObservation("body", np.full(BINS, np.inf), lo, hi),)
    )
    mem.update(pose, seen_short)
    assert len(mem) == 1
    # seen free from 3.05 m on (too near for the sensor before): kept too
    seen_far = Observation(
        int(0.4 * S),
        -math.pi,
        INC,
        (LayerObservation("body", np.full(BINS, np.inf), np.full(BINS, 3.05), np.full(BINS, 6.0)),),
    )
    mem.update(pose, seen_far)
    assert len(mem) == 1
    # seen free right through it: gone
    mem.update(pose, frame(0.5, pose, free="free"))
    assert len(mem) == 0 and mem.cleared == 2


def test_a_point_not_seen_again_is_forgotten_after_the_horizon() -> None:
    mem = ObstacleMemory(["body"], MemoryParams(horizon=5.0))
    pose = Pose2D(0.0, 0.0, 0.0)
    mem.update(pose, frame(0.0, pose, [(1.0, 1.0), (2.0, -1.0)]))
    mem.update(pose, frame(3.0, pose, [(2.0, -1.0)]))  # the second one seen again
    mem.update(pose, frame(4.9, pose))
    assert len(mem) == 2
    mem.update(pose, frame(5.1, pose))
    assert [tuple(q) for q in odom_points(mem)] == [pytest.approx((2.0, -1.0), abs=0.03)]
    mem.update(pose, frame(8.1, pose))
    assert len(mem) == 0 and mem.expired == 2


def test_points_beyond_the_radius_are_forgotten() -> None:
    mem = ObstacleMemory(["body"], MemoryParams(radius=3.0))
    mem.update(Pose2D(0.0, 0.0, 0.0), frame(0.0, Pose2D(0.0, 0.0, 0.0), [(1.0, 0.5)]))
    mem.update(Pose2D(3.9, 0.0, 0.0), frame(0.1, Pose2D(3.9, 0.0, 0.0)))
    assert len(mem) == 1
    mem.update(Pose2D(4.1, 0.0, 0.0), frame(0.2, Pose2D(4.1, 0.0, 0.0)))
    assert len(mem) == 0


def test_the_cap_holds_and_the_oldest_go_first() -> None:
    cap = 50
    mem = ObstacleMemory(["legs", "body"], MemoryParams(cap=cap, cell=0.05))
    pose = Pose2D(0.0, 0.0, 0.0)
    seen: list[tuple[float, float]] = []
    for k in range(20):  # 5 new cells per frame and layer, in distinct bins
        pts = [
            (2.0 * math.cos(a), 2.0 * math.sin(a))
            for a in np.linspace(0, 2 * math.pi, 100, endpoint=False)[5 * k : 5 * k + 5]
        ]
        seen.append(pts)
        for name in ("legs", "body"):
            mem.update(pose, frame(float(k), pose, pts, name=name))
        assert len(mem) <= cap
    assert len(mem) == cap and mem.dropped == 2 * 5 * 20 - cap
    kept = np.concatenate([odom_points(mem, n) for n in ("legs", "body")])
    newest = np.array(seen[-5:]).reshape(-1, 2)  # the last 25 cells in each layer
    assert all(np.min(np.linalg.norm(kept - q, axis=1)) < 0.05 for q in newest)


def test_one_point_per_cell_the_newest_sighting() -> None:
    mem = ObstacleMemory(["body"], MemoryParams(cell=0.05))
    pose = Pose2D(0.0, 0.0, 0.0)
    mem.update(pose, frame(0.0, pose, [along(2.011)]))
    mem.update(pose, frame(0.1, pose, [along(2.029)]))  # the same 5 cm cell
    (p,) = odom_points(mem)
    assert p == pytest.approx(along(2.029), abs=1e-9)


def test_drop_edges_are_remembered_and_not_cleared_by_a_free_band() -> None:
    mem = ObstacleMemory(["legs"])
    pose = Pose2D(4.0, 0.0, 0.0)
    mem.update(pose, frame(0.0, pose, drops=[(6.0, 0.0), (6.0, 0.3)], name="legs"))
    assert len(mem.points(pose)[DROP]) == 2
    # the legs band seen free right across the edge (the LIDAR flies over a kerb)
    mem.update(pose, frame(0.1, pose, free="free", name="legs"))
    assert len(mem.points(pose)[DROP]) == 2
    assert DROP == DROP_LAYER  # the arbiter reads them under the shared name


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-3, 3),
    st.floats(-3, 3),
    st.floats(-math.pi, math.pi),
    st.lists(st.tuples(st.floats(-2.5, 2.5), st.floats(-2.5, 2.5)), min_size=1, max_size=20),
)
def test_remembered_points_are_where_they_were_seen_from_any_pose(x, y, yaw, pts) -> None:  # noqa: ANN001
    pose = Pose2D(x, y, yaw)
    world = [(x + px, y + py) for px, py in pts if math.hypot(px, py) > 0.2]
    mem = ObstacleMemory(["body"], MemoryParams(cell=0.001))
    mem.update(pose, frame(0.0, pose, world))
    got = odom_points(mem)
    for q in got:  # each remembered point is within a bin's width of a seen one
        assert min(math.dist(q, w) - quantisation(math.dist(w, (x, y))) for w in world) <= 1e-9


def _rendered_layers(scenario: str, pose: Pose2D, chair: ChairProfile = CHAIR) -> LayeredRanges:
    """Perception's layers of one frame and scan rendered at `pose` (no noise), stamp 7."""
    ray = Raycaster(load_scenario(scenario), chair, scale=0.25)  # the first camera
    per = Perception(chair)
    a_min, a_inc, _ = ray.scan_angles()
    lid = chair.lidar
    scan = ScanInput(ray.scan(pose, None), a_min, a_inc, lid.range_min, lid.range_max, lid.mount)
    return per.process(ray.depth_mm(pose, None), CameraModel.from_profile(ray.camera), scan, 7)


def _doorway_layers(chair: ChairProfile) -> LayeredRanges:
    return _rendered_layers("doorway", Pose2D(2.0, 0.0, 0.0), chair)


def test_a_camera_1_65_m_up_sees_no_band_whole_the_default_1_80_m_sees_them_from_0_9_m() -> None:
    # 1.65 m up behind the head: the user hides every ray steep enough to pass below a
    # band within its 4 m range (docs/perception.md), so nothing is cleared by seeing
    layers = _doorway_layers(load_chair(overrides=HAND_CAMERA))
    assert all(lr.seen_whole is not None for lr in layers.layers[:3])
    assert sum(int(lr.seen_whole.sum()) for lr in layers.layers[:3]) <= 2
    # 1.80 m up (the default since): rays pass over the head to the floor, and each band
    # is seen whole somewhere in the doorway room, none nearer than 0.9 m (the head, 1.0-1.5 m)
    # or 1.5 m (the legs and body, which the knees and the head hide nearer)
    layers = _doorway_layers(CHAIR)
    for lr, nearest in zip(layers.layers[:3], (1.5, 1.5, 0.9), strict=True):
        _, c = np.nonzero(lr.seen_whole)
        assert c.size > 10, lr.name
        assert (c * CELL).min() >= nearest - 1e-9, lr.name


def test_observation_clears_only_where_the_whole_band_was_seen() -> None:
    layers = _doorway_layers(WIDE)  # its head camera, on a mast above the user
    obs = observation_from_layers(layers, ["legs", "body", "head"])
    # the chair's layers, and the LIDAR's slice as its own (cleared where its beams went)
    assert [lo.name for lo in obs.layers] == ["legs", "body", "head", SCAN] and obs.stamp_ns == 7
    scan = obs.layers[3]
    assert scan.whole is None and np.isfinite(scan.free_to).any()
    centre = (np.arange(60) + 0.5) * CELL
    for lo in obs.layers[:3]:
        lr = layers.layer(lo.name)
        assert lo.whole is not None and lo.whole.shape == (BINS, 60)
        assert np.isnan(lo.free_from).all()  # the some-height hull clears nothing
        # seen whole only where the band was seen at all, beyond the chair, no farther
        # than the first obstacle in the bin (a cell's width of slack either way)
        b, c = np.nonzero(lo.whole)
        assert b.size, lo.name
        assert np.all(centre[c] >= lr.seen_from[b] - CELL)
        assert np.all(centre[c] <= lr.seen_to[b] + CELL)
        hit = np.isfinite(lr.ranges[b])
        assert np.all(centre[c][hit] <= lr.ranges[b][hit] + CELL)
        assert not lo.whole[0].any()  # no camera looks back


def test_whole_view_needs_a_ray_below_and_one_above_the_band() -> None:
    # a camera 1 m up at f1, two rays straight ahead (bearing 0): A falls 1 m per metre
    # (below the band [0.2, 0.5) beyond x = 0.8), B 0.25 m per metre (above it to x = 2)
    dirs = np.array([[1.0, 0.0, -1.0], [1.0, 0.0, -0.25]])
    outline = np.zeros((1, BINS))
    view = WholeView((0.0, 0.0, 1.0), dirs, 4.0, np.full(2, np.inf), [(0.2, 0.5)], outline, 6.0)
    ahead = BINS // 2
    whole = view.seen(np.array([1.0, 3.0]))[0]  # A meets the floor at x = 1
    assert sorted(np.flatnonzero(whole[ahead])) == [8, 9]  # x in (0.8, 1.0]
    assert whole.sum() == 2
    assert not view.seen(np.array([-1.0, 3.0])).any()  # A saw nothing: nothing below
    short = view.seen(np.array([1.0, 0.85]))[0]  # B stopped at x = 0.85
    assert sorted(np.flatnonzero(short[ahead])) == [8]


def test_a_desk_top_hidden_by_the_knees_is_not_forgotten() -> None:
    # the desk top (z 0.70-0.75) is seen from afar; near it the user's knees hide its
    # edge and the rays that see its far side pass over the edge: it must stay
    scn = load_scenario("desk-approach")
    res = run_trial(TrialSpec(scn, CHAIR, "novice", "predictive", 0))
    assert not res.outcome["collisions"], res.outcome["collisions"]
    assert res.outcome["completed"]


def test_a_drop_edge_is_pulled_back_by_one_samples_footprint_by_hand() -> None:
    # camera 1.8 m up at (0.1, 0.2); E 1.5 m from it along x: r^2 = 1.5^2 + 1.8^2 = 5.49,
    # footprint r^2 pitch / z_c = 5.49 * 0.01 / 1.8 = 0.0305 m, so E' at 1.5 - 0.0305
    ex, ey = edge_nearer(
        np.array([1.6, 0.1], np.float32), np.array([0.2, 0.2], np.float32), (0.1, 0.2, 1.8), 0.01
    )
    assert ex[0] == pytest.approx(0.1 + 1.5 - 0.0305, abs=1e-5) and ey[0] == pytest.approx(0.2)
    assert ex[1] == pytest.approx(0.1) and ey[1] == pytest.approx(0.2)  # at the camera: stays


@pytest.mark.parametrize("chair", [CHAIR, load_chair(overrides=HAND_CAMERA)], ids=["1.80", "1.65"])
@pytest.mark.parametrize(
    "pose", [Pose2D(4.6, 0.0, 0.3), Pose2D(4.4, 0.2, 0.0), Pose2D(4.0, -0.3, -0.4)], ids=str
)
def test_perception_finds_the_kerb_edge_never_beyond_it(chair: ChairProfile, pose: Pose2D) -> None:
    # the 0.15 m kerb at x = 6: the edge points lie on it or nearer, never beyond it by
    # more than the bins' quantisation (a point goes out at its bin's centre bearing: at
    # 1.5 m and 2 deg, 2.6 cm along an oblique edge), and no nearer than one depth sample's
    # footprint (4 cm at 160x120, downsample 2) and that quantisation. The geometry of the
    # edge, so without the chair in view.
    scn = load_scenario("kerb")
    ray = Raycaster(scn, chair, scale=0.25, self_render=False)
    per = Perception(chair)
    layers = per.process(ray.depth_mm(pose, None), CameraModel.from_profile(ray.camera), None, 0)
    dr = layers.layers[0].drop_range
    ok = np.isfinite(dr)
    assert ok.sum() > 10
    t = layers.bearings()[ok] + pose.yaw
    x = pose.x + dr[ok] * np.cos(t)
    assert np.all(x - 6.0 < 0.03)
    assert np.all(x - 6.0 > -0.09)


def test_a_point_not_seen_again_is_forgotten_after_the_travel_not_while_turning() -> None:
    # odometry drifts with motion: after `travel` metres (a turn counting TURN_RADIUS m
    # per radian) a point not seen again is dropped; standing still, even for long, not
    mem = ObstacleMemory(["body"], MemoryParams(travel=1.0, horizon=1000.0))
    mem.update(Pose2D(0.0, 0.0, 0.0), frame(0.0, Pose2D(0.0, 0.0, 0.0), [(0.0, 2.0)]))
    for k in range(1, 60):  # 59 s standing, then 3 rad turned on the spot: 0.6 m
        mem.update(Pose2D(0.0, 0.0, 0.0), frame(k, Pose2D(0.0, 0.0, 0.0)))
    for k in range(1, 31):
        pose = Pose2D(0.0, 0.0, 0.1 * k)
        mem.update(pose, frame(60 + k, pose))
    assert len(odom_points(mem)) == 1 and mem.odometer == pytest.approx(0.6)
    for k in range(1, 6):  # then 0.5 m: 1.1 m in all, past the travel
        pose = Pose2D(0.1 * k, 0.0, 3.0)
        mem.update(pose, frame(90 + k, pose))
    assert len(odom_points(mem)) == 0 and mem.expired == 1


def test_a_drop_edge_outlives_the_travel_that_forgets_an_obstacle() -> None:
    # the camera sees the floor only from 1.4 m ahead, so an edge beside the chair is never
    # seen again: working to and fro beside a kerb (5 m of odometer) must not forget it,
    # while an obstacle seen as long ago goes after `travel`; the edge goes after drop_travel
    mem = ObstacleMemory(["body"], MemoryParams(travel=4.0, drop_travel=12.0, horizon=1000.0))
    here = Pose2D(0.0, 0.0, 0.0)
    mem.update(here, frame(0.0, here, [(2.0, 0.5)], drops=[(2.0, -0.6)]))
    drops = lambda: mem.points(here, frame="odom")[DROP]  # noqa: E731
    assert len(odom_points(mem)) == 1 and len(drops()) == 1
    t = 1.0
    for leg in range(23):  # to and fro over 0.5 m: 11.5 m in all
        for k in range(1, 11):
            x = 0.05 * k if leg % 2 == 0 else 0.5 - 0.05 * k
            pose = Pose2D(x, 0.0, 0.0)
            mem.update(pose, frame(t, pose))
            t += 1.0
        if leg == 0:
            assert len(odom_points(mem)) == 1  # 0.5 m: both kept
        if leg == 8:  # 4.5 m: the obstacle is gone, the edge is not
            assert len(odom_points(mem)) == 0 and len(drops()) == 1
    assert mem.odometer == pytest.approx(11.5, abs=1e-9)
    assert len(drops()) == 1
    for k in range(1, 21):  # 1 m more: past drop_travel
        pose = Pose2D(0.5 + 0.05 * k, 0.0, 0.0)
        mem.update(pose, frame(t, pose))
        t += 1.0
    assert len(drops()) == 0


def test_the_lidar_slice_clears_what_it_alone_saw_and_not_what_the_camera_saw() -> None:
    # the lowest layer's nearest return in a bin is the LIDAR's: it goes to the SCAN
    # layer, which the LIDAR's beams clear; a nearer camera return stays in the layer
    mem = ObstacleMemory(["legs"])
    inc, n = INC, BINS
    ahead = n // 2

    def layers(legs: float, scan: float, scan_seen_to: float) -> LayeredRanges:
        lr = np.full(n, np.nan, np.float32)
        lr[ahead] = legs
        sr = np.full(n, np.nan, np.float32)
        sr[ahead] = scan
        seen_from = np.full(n, np.nan, np.float32)
        seen_from[ahead] = 0.3
        seen_to = np.full(n, np.nan, np.float32)
        seen_to[ahead] = scan_seen_to
        whole = np.zeros((n, 60), bool)
        return LayeredRanges(
            0,
            -math.pi,
            inc,
            (
                LayerRanges(
                    "legs", 0.0, 0.45, lr, seen_from=seen_from, seen_to=seen_to, seen_whole=whole
                ),
                LayerRanges(SCAN, 0.2, 0.3, sr, seen_from=seen_from, seen_to=seen_to),
            ),
        )

    pose = Pose2D(0.0, 0.0, 0.0)
    mem.update(pose, observation_from_layers(layers(1.5, 1.5, 1.5), ["legs"]))
    got = mem.points(pose)
    assert len(got["legs"]) == 0 and len(got[SCAN]) == 1  # the LIDAR's, in its own layer
    mem.update(pose, observation_from_layers(layers(np.inf, np.inf, 3.0), ["legs"]))
    assert len(mem.points(pose)[SCAN]) == 0 and mem.cleared == 1  # seen through: gone
    mem.update(pose, observation_from_layers(layers(1.0, 1.5, 1.5), ["legs"]))  # a low box
    mem.update(pose, observation_from_layers(layers(np.inf, np.inf, 3.0), ["legs"]))
    assert len(mem.points(pose)["legs"]) == 1  # the beams above it say nothing of it


def _layers_of(names: tuple[str, ...], bins: int = BINS) -> LayeredRanges:
    free = np.full(bins, np.inf, np.float32)
    return LayeredRanges(
        3, -math.pi, 2 * math.pi / bins, tuple(LayerRanges(n, 0.0, 1.0, free) for n in names)
    )


def test_with_remembered_bins_the_memory_by_bearing_as_worked_by_hand() -> None:
    # the chair at (2, 1) facing +y (yaw 90 deg): body (1, 0) is odometry (2, 2); body
    # (1.5, 0.01) lies in the same bin, farther; body (-1, -1) is odometry (3, 0), at
    # bearing -135 deg: bin (-3pi/4 + pi) / 2 deg = 22.5 -> 22, range sqrt(2); a drop edge
    # at body (0.02, -1.5) is odometry (3.5, 1.02), just left of -90 deg: bin 45, range 1.5
    pose = Pose2D(2.0, 1.0, math.pi / 2)
    mem = ObstacleMemory(["legs", "body"])
    mem.add("legs", np.array([[2.0, 2.0], [1.99, 2.5]]), 1)
    mem.add("body", np.array([[3.0, 0.0]]), 1)
    mem.add(DROP, np.array([[3.5, 1.02]]), 1)
    out = with_remembered(_layers_of(("legs", "body", "head", "scan")), mem, pose)
    legs, body, head, scan = out.layers
    # straight ahead is the edge between bins 89 [-2, 0) deg and 90 [0, 2) deg: bin 90
    assert legs.remembered.dtype == np.float32 and legs.remembered.shape == (BINS,)
    assert legs.remembered[90] == pytest.approx(1.0, abs=1e-6)
    assert np.isnan(np.delete(legs.remembered, 90)).all()
    assert body.remembered[22] == pytest.approx(math.sqrt(2), abs=1e-6)
    assert np.isnan(np.delete(body.remembered, 22)).all()
    assert legs.remembered_drop[45] == pytest.approx(1.5, abs=1e-3)
    assert np.isnan(np.delete(legs.remembered_drop, 45)).all()
    assert body.remembered_drop is None  # drop edges on the lowest layer only
    assert head.remembered is None  # no memory of that layer
    assert np.isnan(scan.remembered).all()  # the LIDAR's slice: kept, empty
    np.testing.assert_array_equal(legs.ranges, np.inf)  # what is seen now is unchanged
    # no pose (no odometry, or stale) or no memory: nothing remembered, not misplaced
    plain = _layers_of(("legs", "body"))
    assert (
        with_remembered(plain, mem, None) is plain and with_remembered(plain, None, pose) is plain
    )


def test_what_is_seen_now_is_remembered_in_its_own_bin_at_its_own_range() -> None:
    # a frame through the memory and back: every finite range comes back in its bin
    ranges = np.full(BINS, np.inf, np.float32)
    ranges[[10, 90, 135]] = (0.8, 1.0, 3.25)
    seen = np.zeros(BINS, np.float32), np.full(BINS, 4.0, np.float32)
    layers = LayeredRanges(5, -math.pi, INC, (LayerRanges("legs", 0.0, 0.45, ranges, None, *seen),))
    pose = Pose2D(-1.0, 0.5, 2.0)
    mem = ObstacleMemory(["legs"])
    mem.update(pose, observation_from_layers(layers))
    got = with_remembered(layers, mem, pose).layers[0].remembered
    np.testing.assert_allclose(got[[10, 90, 135]], ranges[[10, 90, 135]], atol=1e-5)
    assert np.isnan(np.delete(got, [10, 90, 135])).all()


def _level_frame(t_s: float, pose: Pose2D, level_cells: dict[int, list[int]]) -> Observation:
    """An observation of nothing but the floor: per bin the CELLs of range seen level."""
    grid = np.zeros((BINS, 61), dtype=bool)
    for b, cells in level_cells.items():
        grid[b, cells] = True
    return replace(frame(t_s, pose, name="legs"), floor_level=grid)


def test_a_drop_edge_is_forgotten_where_the_floor_is_seen_level_around_it() -> None:
    pose = Pose2D(0.0, 0.0, 0.0)
    b = BINS // 2  # along(r) lies in this bin
    r = 2.05  # in cell 20 of CELL = 0.1 m
    for level, kept in (
        ([19, 21], 1),  # its own cell not seen level (the edge is there): kept
        ([19, 20], 1),  # the cell beyond it not level (the drop beyond): kept
        ([20, 21], 1),  # free_tolerance (0.1 m) short of it not level: kept
        ([19, 20, 21], 0),  # level floor within 0.1 m either way: an edge that is not there
    ):
        mem = ObstacleMemory(["legs"])
        mem.update(pose, frame(0.0, pose, drops=[along(r)], name="legs"))
        assert len(mem.points(pose)[DROP]) == 1
        mem.update(pose, _level_frame(0.1, pose, {b: level}))
        assert len(mem.points(pose)[DROP]) == kept, level
        assert mem.cleared == 1 - kept


def test_a_drifted_kerb_edge_is_forgotten_and_the_true_one_kept_by_a_rendered_frame() -> None:
    # the kerb scenario's edge at x = 6, seen from 2.8 m (the floor shows over the head
    # from 2.5 m straight ahead): perception's own frame says where the floor is level,
    # and edges remembered 0.15 m short of the kerb (what odometry drift leaves of an
    # earlier sighting) go; the edge remembered where it is, and the one just seen, stay
    pose = Pose2D(3.2, 0.0, 0.0)
    layers = _rendered_layers("kerb", pose)
    level = layers.layers[0].floor_level
    assert level is not None and level.shape[0] == BINS and level.any()
    mem = ObstacleMemory(["legs", "body", "head"])
    drifted = [(5.85, y) for y in (-0.1, 0.0, 0.1)]
    true = [(5.99, -0.05), (5.99, 0.05)]
    for i, edge in enumerate(drifted + true):  # one frame each: a frame keeps one per bin
        mem.update(pose, frame(i * 0.01, pose, drops=[edge], name="legs"))
    assert len(mem.points(pose)[DROP]) == 5
    mem.update(pose, observation_from_layers(layers, mem.names))
    edges = mem.points(pose, frame="odom")[DROP]
    assert edges[:, 0].min() > 5.9  # the drifted ones are gone (the seen ones: edge_nearer)
    assert edges[:, 0].max() <= 6.0 + 0.03  # the kerb's own edges, where they are (bins)
    assert mem.cleared == 3  # the true ones were not (or the frame's own, in their cells)
    for q in true:
        assert min(math.dist(e, q) for e in edges) < 0.05


# --- the LIDAR's alignment ---------------------------------------------------------------


def _scan_frame(t_s: float, true: Pose2D, walls: list[tuple[str, float]]) -> Observation:
    """The LIDAR slice as seen from the true pose: per bin the range along its centre
    bearing to the nearest of the walls (("x", c): the line x = c; ("y", c): y = c),
    within 3.5 m; stamped as a fresh frame."""
    ranges = np.full(BINS, np.inf)
    for i, b in enumerate(BEARINGS):
        dx, dy = math.cos(true.yaw + b), math.sin(true.yaw + b)
        for axis, c in walls:
            d, o = (dx, true.x) if axis == "x" else (dy, true.y)
            if abs(d) > 1e-9 and (t := (c - o) / d) > 0:
                ranges[i] = min(ranges[i], t)
    ranges[ranges > 3.5] = np.inf
    seen = np.where(np.isfinite(ranges), ranges, 3.5)
    scan = LayerObservation(SCAN, ranges, np.zeros(BINS), seen, source_ns=int(t_s * S))
    return Observation(int(t_s * S), -math.pi, INC, (scan,))


def _drifted(true: Pose2D, dx: float, dy: float, dyaw: float) -> Pose2D:
    return Pose2D(true.x + dx, true.y + dy, true.yaw + dyaw)


CORNER = [("x", 2.0), ("y", 1.5), ("y", -1.2)]  # a wall ahead, one each side


def _body(world: tuple[float, float], pose: Pose2D) -> np.ndarray:
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    dx, dy = world[0] - pose.x, world[1] - pose.y
    return np.array([c * dx + s * dy, c * dy - s * dx])


@pytest.mark.parametrize("align", [True, False])
def test_the_lidar_slice_takes_odometry_drift_out_of_what_is_remembered(align: bool) -> None:
    # seen at the start, exactly; then, over ten LIDAR frames of motion (5 cm and 0.03
    # rad each), odometry drifts by 2 mm and 0.002 rad a frame (1.1 degrees and 3 cm in
    # all; the alignment takes out up to 0.05 per metre of motion): aligned, the kerb
    # edge beside the chair is where it is (within 5 mm); without it, where drift put it
    mem = ObstacleMemory(["legs"], MemoryParams(align=align))
    start = Pose2D(0.0, 0.0, 0.0)
    kerb = (0.8, -0.9)
    mem.update(start, _scan_frame(0.0, start, CORNER))
    mem.add(DROP, np.array([kerb]), 0)
    for k in range(1, 11):
        true = Pose2D(0.05 * k, 0.01 * k, 0.03 * k)
        odo = _drifted(true, 0.002 * k, -0.002 * k, 0.002 * k)
        mem.update(odo, _scan_frame(0.1 * k, true, CORNER))
    got = mem.points(odo)[DROP][0]
    err = float(np.linalg.norm(got - _body(kerb, true)))
    if align:
        assert mem.aligned >= 5 and mem.misaligned == 0
        assert err < 0.005
    else:
        assert mem.aligned == 0
        assert err > 0.02


def test_down_a_corridor_the_alignment_leaves_the_motion_along_it_to_odometry() -> None:
    # two parallel walls: a drift across the corridor is seen and taken out, one along it
    # is not seen (the walls look the same), and the memory is not moved along it
    corridor = [("y", 0.8), ("y", -0.8)]
    mem = ObstacleMemory(["legs"])
    start = Pose2D(0.0, 0.0, 0.0)
    mem.update(start, _scan_frame(0.0, start, corridor))
    mem.add(DROP, np.array([(1.0, -0.5)]), 0)
    for k in range(1, 6):  # 1 cm along and 6 mm across a frame
        true = Pose2D(0.1 * k, 0.0, 0.0)
        odo = _drifted(true, 0.01 * k, 0.006 * k, 0.0)
        mem.update(odo, _scan_frame(0.1 * k, true, corridor))
    got = mem.points(odo)[DROP][0]
    want = _body((1.0, -0.5), true)
    assert abs(got[1] - want[1]) < 0.005  # across: taken out
    assert abs(got[0] - (want[0] - 0.05)) < 0.005  # along: as odometry has it (5 cm on)


def test_an_alignment_far_beyond_a_frames_drift_is_refused() -> None:
    # odometry 0.2 rad off in one frame is no drift: another surface matched, or a jump;
    # the memory stays where it was
    mem = ObstacleMemory(["legs"])
    start = Pose2D(0.0, 0.0, 0.0)
    mem.update(start, _scan_frame(0.0, start, CORNER))
    mem.add(DROP, np.array([(0.8, -0.9)]), 0)
    mem.update(_drifted(start, 0.0, 0.0, 0.2), _scan_frame(0.1, start, CORNER))
    assert mem.misaligned == 1 and mem.aligned == 0
    assert np.allclose(mem.points(start, frame="odom")[DROP], [(0.8, -0.9)], atol=1e-12)


def test_a_frame_already_taken_is_not_taken_again_at_a_later_pose() -> None:
    # the cameras' rows unchanged while the LIDAR's next frame is fused: the memory does
    # not place the old frame again at the pose of the new one
    mem = ObstacleMemory(["body"], MemoryParams(align=False))
    pose = Pose2D(0.0, 0.0, 0.0)
    obs = frame(0.0, pose, [along(2.0)])
    body = replace(obs.layers[0], source_ns=5)
    mem.update(pose, replace(obs, layers=(body,)))
    moved = Pose2D(0.3, 0.0, 0.1)
    mem.update(moved, replace(obs, layers=(body,)))  # the same frame, 0.3 m on
    assert len(odom_points(mem)) == 1
    mem.update(moved, replace(obs, layers=(replace(body, source_ns=6),)))  # a new one
    assert len(odom_points(mem)) == 2


def test_perception_hands_the_memory_the_lidars_returns_where_they_were_measured() -> None:
    # the doorway room's LIDAR scan without noise: every return the slice carries lies on
    # an obstacle the slice cuts (within 5 mm: the beams' float32), none on the chair,
    # while its bins' centres are up to half a bin off (what the alignment would not take)
    scn = load_scenario("doorway")
    pose = Pose2D(2.0, 0.1, 0.2)
    sl = _rendered_layers("doorway", pose).layer(SCAN)
    assert sl.returns is not None and len(sl.returns) > 50
    world = transform_points(pose, sl.returns)
    z = CHAIR.lidar.mount.xyz[2]
    cut = [ob for ob in scn.obstacles if ob.z_min <= z < ob.z_max]
    gap = np.full(len(world), np.inf)
    for ob in cut:
        if ob.kind == "circle":
            d = np.abs(np.hypot(*(world - ob.center).T) - ob.radius)
        else:
            d = points_to_polygon_edges(world, ob.polygon)
        gap = np.minimum(gap, d)
    assert gap.max() < 0.005
    assert not points_in_polygon(sl.returns, CHAIR.layers[0].footprint[0]).any()
    assert sl.source_ns == 7


def test_a_chair_standing_still_is_not_aligned_and_gains_no_noise() -> None:
    # odometry does not drift while the wheels stand: the LIDAR's noise (here 1 cm and
    # 0.02 rad off, frame after frame) must not walk the memory away
    mem = ObstacleMemory(["legs"])
    pose = Pose2D(0.0, 0.0, 0.0)
    mem.update(pose, _scan_frame(0.0, pose, CORNER))
    mem.add(DROP, np.array([(0.8, -0.9)]), 0)
    for k in range(1, 20):
        off = Pose2D(0.01 * (-1) ** k, 0.0, 0.02 * (-1) ** k)
        mem.update(pose, _scan_frame(0.1 * k, off, CORNER))
    assert mem.aligned == 0
    assert np.allclose(mem.points(pose, frame="odom")[DROP], [(0.8, -0.9)], atol=1e-12)
