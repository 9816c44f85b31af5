"""services/sim/physics.py and events.py: drive model, contacts, collisions, run outcome."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.sim.events import (
    ClearanceGauge,
    RunEvent,
    RunMonitor,
    bands_overlap,
    classify_where,
)
from services.sim.physics import Encoders, MotorModel, SimWorld, ramp_toward
from shared.config import OdometryProfile, load_chair
from shared.geometry import polygon_distance, transform_points
from shared.scenario import Goal, load_scenario, parse_scenario
from shared.types import CollisionEvent, Pose2D, WheelDemand
from shared.visibility import OCCLUDED, OUTSIDE, SEEN, Sight
from tests.samples import HAND_CAMERA

CHAIR = load_chair(overrides=HAND_CAMERA)  # track W = 0.54, accel 1.0, decel 2.0, motor_lag 0.08
EXACT = dataclasses.replace(CHAIR, odometry=OdometryProfile())  # encoders without error
FAR_GOAL = Goal((0.5, 1.5), 0.1)


def open_world(
    size: tuple[float, float] = (12.0, 6.0), start: tuple = (1.0, 0.0, 0.0), **extra: object
) -> object:
    data = {
        "name": "test",
        "world": {"size": list(size), "walls": True},
        "start": list(start),
        "route": [list(start[:2]), [size[0] - 1.0, 0.0]],
        "goal": {"center": [0.5, size[1] / 2 - 0.5], "radius": 0.1},
    }
    data.update(extra)
    return parse_scenario(data, "<test>")


def drive(world: SimWorld, seconds: float, left: float, right: float, dt: float = 0.01) -> list:
    events = []
    for _ in range(round(seconds / dt)):
        events.extend(world.step(dt, WheelDemand(left, right)))
    return events


def collisions(events: list) -> list[CollisionEvent]:
    return [e for e in events if isinstance(e, CollisionEvent)]


# ------------------------------------------------------------------ motor model
def test_ramp_uses_accel_up_decel_down_and_stops_before_reversing() -> None:
    assert ramp_toward(0.0, 1.0, 1.0, 2.0, 0.1) == pytest.approx(0.1)  # speeding up: accel
    assert ramp_toward(1.0, 0.0, 1.0, 2.0, 0.1) == pytest.approx(0.8)  # slowing: decel
    assert ramp_toward(-1.0, 0.0, 1.0, 2.0, 0.1) == pytest.approx(-0.8)
    assert ramp_toward(0.1, -1.0, 1.0, 2.0, 0.1) == 0.0  # reversing: stop at zero first
    assert ramp_toward(0.0, -1.0, 1.0, 2.0, 0.1) == pytest.approx(-0.1)
    assert ramp_toward(0.5, 0.55, 1.0, 2.0, 0.1) == pytest.approx(0.55)  # no overshoot


def test_motor_lag_behind_a_ramp_by_hand() -> None:
    # ramp input u = a t (a = 1 m/s^2) through a first-order lag tau = 0.08 s:
    # y(t) = a (t - tau (1 - exp(-t / tau))); at t = 0.5: 0.5 - 0.08 (1 - e^-6.25) = 0.42016
    m = MotorModel(accel=1.0, decel=2.0, lag=0.08)
    for _ in range(500):
        m.step(2.0, 2.0, 0.001)
    assert m.left == pytest.approx(0.5 - 0.08 * (1 - math.exp(-6.25)), abs=1e-3)
    assert m.ramp_left == pytest.approx(0.5)


# ------------------------------------------------------------------ kinematics
def test_straight_drive_distance_by_hand() -> None:
    # both wheels demand 1.0 m/s for 3 s. Ramp at accel 1.0: reaches 1.0 at t = 1 s, having
    # covered 0.5 m, then 2 s at 1.0 m/s: 2.0 m; 2.5 m for the ramped demand. The lag
    # (tau dy/dt = u - y) gives integral(y) = integral(u) - tau (y(T) - y(0)) = 2.5 - 0.08.
    # So f1 moves 2.42 m; the speed has settled to 1.0.
    w = SimWorld(open_world(), EXACT)
    drive(w, 3.0, 1.0, 1.0)
    assert w.pose.x - 1.0 == pytest.approx(2.42, abs=0.005)
    assert w.pose.y == pytest.approx(0.0, abs=1e-9) and w.pose.yaw == pytest.approx(0.0)
    assert w.motion.v == pytest.approx(1.0, abs=1e-3)
    assert w.wheel_speeds.left == pytest.approx(1.0, abs=1e-3)
    assert w.odometry.x == pytest.approx(w.pose.x, abs=1e-9)  # zero drift: exact odometry
    assert w.odometry_motion.v == pytest.approx(w.motion.v, abs=1e-9)
    # stopping: decel 2.0 from 1.0 takes 0.5 s and 0.25 m, the lag adds tau * 1.0 = 0.08 m
    x0 = w.pose.x
    drive(w, 2.0, 0.0, 0.0)
    assert w.pose.x - x0 == pytest.approx(0.33, abs=0.005)
    assert abs(w.motion.v) < 1e-6


# ------------------------------------------------------------------ odometry
def test_wheel_radius_errors_scale_the_odometry_by_hand() -> None:
    # Only a radius error per wheel: read = (1 + k) * rolling. Driving straight at v, the
    # odometry's speed is v (2 + k_l + k_r) / 2 and its turn rate v (k_r - k_l) / W (eqs
    # 1-4), with k drawn once per run from the seed.
    odo = OdometryProfile(scale_sigma=0.01)
    w = SimWorld(open_world(), dataclasses.replace(CHAIR, odometry=odo), seed=4)
    e = w.encoders
    assert e is not None and e.scale_left != e.scale_right
    drive(w, 3.0, 1.0, 1.0)
    v, track = w.motion.v, CHAIR.drive.track
    assert w.odometry_motion.v == pytest.approx(v * (e.scale_left + e.scale_right) / 2, rel=1e-9)
    assert w.odometry_motion.w == pytest.approx(
        v * (e.scale_right - e.scale_left) / track, rel=1e-6
    )
    assert w.pose.yaw == pytest.approx(0.0, abs=1e-9)  # the truth goes straight
    assert w.odometry.yaw != pytest.approx(0.0, abs=1e-4)  # the odometry thinks it turned
    same = SimWorld(open_world(), dataclasses.replace(CHAIR, odometry=odo), seed=4)
    assert same.encoders.scale_left == e.scale_left  # seeded


def test_wheel_speed_noise_is_seeded_correlated_and_of_the_stated_size() -> None:
    # A first-order Gauss-Markov noise: stationary sd = noise_sigma, lag-one correlation
    # exp(-h / tau) whatever the step h.
    prof = OdometryProfile(noise_sigma=0.05, noise_tau=0.2)
    one = WheelDemand(1.0, 1.0)
    for h in (0.005, 0.02):
        enc = Encoders(prof, np.random.default_rng(9))
        reads = np.array([enc.read(one, one, h)[0] for _ in range(int(600 / h**0.5))])
        n = reads - 1.0
        assert np.std(n) == pytest.approx(0.05, rel=0.2)
        assert np.corrcoef(n[:-1], n[1:])[0, 1] == pytest.approx(math.exp(-h / 0.2), abs=0.03)
    a = Encoders(prof, np.random.default_rng(1)).read(one, one, 0.005)
    b = Encoders(prof, np.random.default_rng(1)).read(one, one, 0.005)
    assert a == b


def test_a_wheel_spinning_against_a_wall_drifts_the_odometry_not_the_truth() -> None:
    # Pinned against the east wall (face x = 6) the chair stops; the motors keep turning at
    # the demand, and with slip 0.5 the encoders read half of it: the odometry runs on at
    # about 0.5 m/s. The truth, sim/truth and the scoring, stays at the wall.
    odo = OdometryProfile(slip=0.5)
    w = SimWorld(
        open_world(size=(6.0, 4.0), start=(4.7, 0.0, 0.0)), dataclasses.replace(CHAIR, odometry=odo)
    )
    drive(w, 2.0, 1.0, 1.0)
    x_true, x_odo = w.pose.x, w.odometry.x
    drive(w, 2.0, 1.0, 1.0)
    assert w.pose.x - x_true == pytest.approx(0.0, abs=0.005)
    assert w.odometry.x - x_odo == pytest.approx(2.0 * 0.5 * w.motor_speeds.left, rel=0.1)
    assert w.odometry_motion.v == pytest.approx(0.5, rel=0.1) and abs(w.motion.v) < 0.01


def test_turn_on_the_spot_rate_is_wheel_difference_over_track() -> None:
    # v_r = +0.27, v_l = -0.27: w = (v_r - v_l) / W = 0.54 / 0.54 = 1.0 rad/s, v = 0
    w = SimWorld(open_world(start=(6.0, 0.0, 0.0)), EXACT)
    drive(w, 1.0, -0.27, 0.27)  # ramp 0.27 s, then the lag settles
    assert w.motion.w == pytest.approx(1.0, abs=1e-3)
    assert abs(w.motion.v) < 1e-6
    yaw0 = w.odometry.yaw
    drive(w, 1.0, -0.27, 0.27)
    assert w.odometry.yaw - yaw0 == pytest.approx(1.0, abs=2e-3)
    assert math.hypot(w.pose.x - 6.0, w.pose.y) < 1e-3  # f1 stays on the spot


def test_arc_radius_follows_wheel_speeds() -> None:
    # v_l = 0.4, v_r = 0.6: v = 0.5, w = 0.2 / 0.54 = 0.370 rad/s, radius v / w = 1.35 m
    w = SimWorld(open_world(size=(10.0, 10.0), start=(5.0, -1.35, 0.0)), CHAIR)
    drive(w, 1.0, 0.4, 0.6)
    assert w.motion.v == pytest.approx(0.5, abs=1e-3)
    assert w.motion.w == pytest.approx(0.2 / 0.54, abs=1e-3)
    drive(w, 4.0, 0.4, 0.6)
    # on a circle of radius 1.35 about (5 + small offset, 0): check the distance to the centre
    # after the ramp transient, through three points of the path
    pts = []
    for _ in range(3):
        drive(w, 1.5, 0.4, 0.6)
        pts.append((w.pose.x, w.pose.y))
    (ax, ay), (bx, by), (cx, cy) = pts
    d = 2 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    ux = (ax**2 + ay**2) * (by - cy) + (bx**2 + by**2) * (cy - ay) + (cx**2 + cy**2) * (ay - by)
    uy = (ax**2 + ay**2) * (cx - bx) + (bx**2 + by**2) * (ax - cx) + (cx**2 + cy**2) * (bx - ax)
    assert math.hypot(ax - ux / d, ay - uy / d) == pytest.approx(0.5 / (0.2 / 0.54), abs=0.01)


# ------------------------------------------------------------------ contacts
@pytest.mark.parametrize("yaw", [0.0, 0.5])
def test_full_speed_into_a_wall_never_penetrates(yaw: float) -> None:
    # east wall face at x = 6.0; the chair reaches it in ~1.5 s and pushes for 5 s more
    w = SimWorld(open_world(size=(6.0, 4.0), start=(4.0, 0.0, yaw)), CHAIR)
    worst = -math.inf
    events = []
    for _ in range(650):
        events.extend(w.step(0.01, WheelDemand(1.2, 1.2)))
        front = max(float(p[:, 0].max()) for lp in CHAIR.layers for p in w.footprint_world(lp.name))
        worst = max(worst, front - 6.0)
    assert -0.001 < worst < 0.005  # it reached the wall and stayed out of it (< 5 mm)
    assert w.max_penetration < 0.005
    cols = collisions(events)
    assert [c.obstacle for c in cols] == ["wall-east"]
    assert cols[0].layer == "legs" and cols[0].where == "front"
    assert cols[0].in_view  # the footrest tip is 0.26 m ahead of the LIDAR


def test_legs_pass_under_the_desk_top_the_body_meets_its_edge() -> None:
    # desk top x 4.6..5.4 at z 0.70-0.75: in the body band (0.45-1.0), above the legs band.
    # The body's front (x = +0.52) meets the edge at f1 = 4.08; the footrests (x = +0.88)
    # are then 0.36 m under the top, between its legs at y = +-0.75.
    scn = dataclasses.replace(load_scenario("desk-approach"), goal=FAR_GOAL)
    w = SimWorld(scn, CHAIR)
    events = drive(w, 8.0, 0.5, 0.5)
    cols = collisions(events)
    assert [(c.layer, c.obstacle, c.where) for c in cols] == [("body", "desk-top", "front")]
    assert w.pose.x == pytest.approx(4.6 - 0.52, abs=0.003)
    assert w.pose.x + 0.88 > 4.6 + 0.3  # the legs layer is under the desk top
    out = w.outcome()
    assert out.min_clearance["body"] == 0.0 and out.min_clearance["legs"] > 0.3


def test_obstacle_filters_follow_z_bands() -> None:
    w = SimWorld(load_scenario("desk-approach"), CHAIR)
    masks = {w._shape_obstacle[s]: s.filter.mask for s in w._shape_obstacle}
    legs, body, head = 1, 2, 4  # one category bit per layer, lowest first
    assert masks["desk-top"] == body
    assert masks["desk-leg-left-front"] == legs | body  # 0.0-0.70 spans legs and body
    assert masks["wall-north"] == legs | body | head
    assert bands_overlap(0.0, 0.45, 0.45, 0.7) is False  # touching bands do not overlap


def test_a_wheel_over_the_kerb_is_a_drop_and_ends_the_run() -> None:
    # kerb edge at x = 6; start beside the goal's line so that the goal is never reached.
    # The drive wheels are on the axle (x = 0), so the drop comes when f1 crosses x = 6.
    scn = dataclasses.replace(load_scenario("kerb"), start=(4.0, -0.8, 0.0))
    w = SimWorld(scn, CHAIR)
    events = drive(w, 6.0, 0.6, 0.6)
    drops = [e for e in events if isinstance(e, RunEvent) and e.kind == "drop"]
    assert len(drops) == 1 and drops[0].point[0] == pytest.approx(6.0, abs=0.01)
    out = w.outcome()
    assert out.ended and not out.completed and out.reason == "drop"
    assert out.time_s == pytest.approx(drops[0].t)
    x = w.pose.x
    drive(w, 1.0, 0.6, 0.6)
    assert w.halted and w.pose.x == pytest.approx(x, abs=1e-6)  # the chair is down


def test_contacts_within_one_second_merge() -> None:
    m = RunMonitor(open_world(), CHAIR)
    pose = Pose2D(10.1, 0.0, 0.0)
    p = (10.98, 0.0)
    assert m.contact_begin(0.0, "legs", "wall-east", p, pose) is not None
    m.contact_end(0.2, "legs", "wall-east")
    assert m.contact_begin(1.1, "legs", "wall-east", p, pose) is None  # 0.9 s after: same one
    assert m.contact_begin(1.2, "body", "wall-east", p, pose) is None  # still touching
    m.contact_end(1.3, "legs", "wall-east")
    m.contact_end(1.4, "body", "wall-east")
    assert m.contact_begin(2.6, "legs", "wall-east", p, pose) is not None  # 1.2 s gap: new
    assert m.contact_begin(2.6, "legs", "wall-north", (10.5, 2.9), pose) is not None
    assert [c.obstacle for c in m.outcome().collisions] == ["wall-east", "wall-east", "wall-north"]


def test_bumping_twice_quickly_is_one_collision_slowly_two() -> None:
    w = SimWorld(open_world(size=(6.0, 4.0), start=(4.9, 0.0, 0.0)), CHAIR)
    events = drive(w, 1.0, 0.3, 0.3)  # front at 5.78 -> touches the wall at 6.0
    events += drive(w, 0.4, -0.3, -0.3)  # back off (about 4 cm), then straight in again
    events += drive(w, 0.8, 0.3, 0.3)
    assert len(collisions(events)) == 1
    events += drive(w, 1.0, -0.3, -0.3)
    events += drive(w, 1.5, 0.0, 0.0)  # wait well over a second off the wall
    events += drive(w, 2.0, 0.3, 0.3)
    assert len(collisions(events)) == 2


def test_where_and_in_view_of_a_rear_collision() -> None:
    # reversing into the west wall: the contact is at the rear, behind both sensors' views
    w = SimWorld(open_world(size=(6.0, 4.0), start=(0.6, 0.0, 0.0)), CHAIR)
    cols = collisions(drive(w, 2.0, -0.5, -0.5))
    assert [(c.layer, c.obstacle, c.where, c.in_view) for c in cols][:1] == [
        ("legs", "wall-west", "rear", False)
    ]


def test_in_view_needs_a_clear_line_of_sight() -> None:
    # The chair at (1, 0) facing +x. A contact at the base's side, body (0.45, 0.31): in
    # the LIDAR's fov (118.7 deg off its axis, 0.35 m away), but the beam to it crosses the
    # base's front face x = 0.55 at y = 0.31 * 0.07 / 0.17 = 0.128: the chair hides it; the
    # camera's frustum does not reach that low there (57 deg down, > 51.5). Out of view.
    # Ahead of the base, at (0.70, 0.20), the beam is clear: in view.
    posts = [
        {"name": "side", "circle": {"center": [1.45, 0.36], "radius": 0.05}, "z": [0.0, 1.0]},
        {"name": "ahead", "circle": {"center": [1.70, 0.25], "radius": 0.05}, "z": [0.0, 1.0]},
    ]
    mon = RunMonitor(open_world(obstacles=posts), CHAIR)
    pose = Pose2D(1.0, 0.0, 0.0)
    side = mon.contact_begin(1.0, "legs", "side", (1.45, 0.31), pose)
    ahead = mon.contact_begin(1.0, "legs", "ahead", (1.70, 0.20), pose)
    assert (side.where, side.in_view) == ("side", False)
    assert ahead.in_view
    # and a third post between the LIDAR and the second contact hides it from the world
    posts.append(
        {"name": "screen", "box": {"center": [1.66, 0.10], "size": [0.02, 0.05]}, "z": [0.0, 1.0]}
    )
    hidden = RunMonitor(open_world(obstacles=posts), CHAIR)
    assert not hidden.contact_begin(1.0, "legs", "ahead", (1.70, 0.20), pose).in_view


def test_goal_completes_the_run_once_the_chair_rests_in_it() -> None:
    w = SimWorld(load_scenario("desk-approach"), CHAIR)
    # 0.6 m/s for 5 s from x = 1.0: through the goal circle (3.95 +- 0.3) and stopped
    # (0.09 m to stop at 2 m/s^2, plus lag) short of the desk edge at f1 = 4.08
    events = drive(w, 5.0, 0.6, 0.6)
    events += drive(w, 2.0, 0.0, 0.0)
    goals = [e for e in events if isinstance(e, RunEvent) and e.kind == "goal"]
    assert len(goals) == 1
    out = w.outcome()
    assert out.completed and out.reason == "goal" and out.collisions == []
    assert 3.65 <= goals[0].point[0] <= 4.08
    # the run's time is when it came to rest: after 5 s of driving, before the 0.5 s settle
    assert 5.0 < out.time_s < 5.6
    assert out.as_dict()["completed"] is True


def test_passing_through_the_goal_without_stopping_does_not_complete() -> None:
    w = SimWorld(load_scenario("doorway"), CHAIR)
    drive(w, 9.0, 0.8, 0.8)  # from x 1.0 through the goal (6.0 +- 0.4) on to the east wall
    assert not any(isinstance(e, RunEvent) and e.kind == "goal" for e in w.events)


def test_no_progress_for_ten_seconds_ends_the_run() -> None:
    # turning on the spot moves f1 nowhere: the run ends at t = 10 s
    w = SimWorld(open_world(start=(6.0, 0.0, 0.0)), CHAIR)
    events = drive(w, 12.0, -0.3, 0.3, dt=0.05)
    ends = [e for e in events if isinstance(e, RunEvent)]
    assert [e.kind for e in ends] == ["no_progress"]
    assert ends[0].t == pytest.approx(10.0, abs=0.06)
    assert w.outcome().reason == "no_progress" and not w.outcome().completed


def test_time_limit_ends_the_run() -> None:
    w = SimWorld(open_world(time_limit=3.0), CHAIR)
    drive(w, 4.0, 0.5, 0.5, dt=0.05)
    out = w.outcome()
    assert (
        out.reason == "time_limit"
        and not out.completed
        and out.time_s == pytest.approx(3.0, abs=0.01)
    )


def test_min_clearance_at_the_start_by_hand() -> None:
    # chair at (3, 0) in a 6 x 4 room: its sides (y = +-0.31) are 1.69 m from the walls at
    # y = +-2, closer than its front (3.88 -> 2.12) and rear (2.8); the head's sides (+-0.21)
    # are 1.79 m away
    w = SimWorld(open_world(size=(6.0, 4.0), start=(3.0, 0.0, 0.0)), CHAIR)
    mc = w.outcome().min_clearance
    assert mc["legs"] == pytest.approx(1.69) and mc["body"] == pytest.approx(1.69)
    assert mc["head"] == pytest.approx(1.79)


@settings(max_examples=40, deadline=None)
@given(st.floats(0.5, 7.5), st.floats(-2.0, 2.0), st.floats(-math.pi, math.pi))
def test_clearance_gauge_matches_polygon_distance(x: float, y: float, yaw: float) -> None:
    scn = load_scenario("clutter")
    gauge = ClearanceGauge(CHAIR, scn.obstacles)
    pose = Pose2D(x, y, yaw)
    got = gauge.measure(pose)
    for lp in CHAIR.layers:
        best = math.inf
        for o in scn.obstacles:
            if not bands_overlap(lp.z_min, lp.z_max, o.z_min, o.z_max):
                continue
            for poly in lp.footprint:
                fp = transform_points(pose, poly)
                if o.kind == "circle":  # exact circle: centre distance less the radius
                    d = polygon_distance(fp, np.asarray(o.polygon))
                    d = 0.0 if d == 0.0 else _circle_distance(fp, o.center, o.radius)
                else:
                    d = polygon_distance(fp, o.polygon)
                best = min(best, d)
        assert got[lp.name] == pytest.approx(best, abs=1e-9)


def _circle_distance(poly: np.ndarray, center: tuple[float, float], r: float) -> float:
    from shared.geometry import points_in_polygon, points_to_polygon_edges

    if points_in_polygon([center], poly)[0]:
        return 0.0
    return max(0.0, float(points_to_polygon_edges([center], poly)[0]) - r)


def test_deterministic_for_a_seed() -> None:
    def run() -> tuple[list, list]:
        scn = dataclasses.replace(load_scenario("paper-course"), goal=FAR_GOAL)
        w = SimWorld(scn, CHAIR, seed=7)
        poses, events = [], []
        for k in range(400):
            left = 1.0 if k < 250 else -0.4
            right = 1.2 if k < 250 else 0.4
            events.extend(w.step(0.02, WheelDemand(left, right)))
            poses.append((w.pose.x, w.pose.y, w.pose.yaw))
        return poses, events

    a, b = run(), run()
    assert a == b
    assert collisions(a[1])  # the scripted drive does hit something, so contacts are covered


def test_bad_step_arguments_are_refused() -> None:
    w = SimWorld(open_world(), CHAIR)
    with pytest.raises(ValueError, match="dt"):
        w.step(0.0, WheelDemand(0.0, 0.0))
    with pytest.raises(ValueError, match="finite"):
        w.step(0.01, WheelDemand(float("nan"), 0.0))


def test_sensor_views_by_hand() -> None:
    # Depth camera at (-0.25, 0, 1.65) pitched 30 deg down, vfov 43: it looks 8.5 to 51.5 deg
    # below its horizon. Its axis meets the floor at x = 2.608 (depth 3.3 m), in view, but
    # passes z = 1.5 (the head's top) at x = -0.25 + 0.15 / tan 30 = 0.01, inside the
    # head's outline: the user's head hides it. So does it (2.608, 1.5, 0), crossing z = 1.5
    # at (0.01, 0.14). (3.0, 0, 1.0) is 11.3 deg down, depth 3.25 cos 30 + 0.65 sin 30 =
    # 3.14 m, and passes over the head (z >= 1.55 above its outline): seen. (0.2, 0, 0)
    # is below the frustum.
    sight = Sight(CHAIR)
    pts = np.array([[2.608, 0.0, 0.0], [2.608, 1.5, 0.0], [3.0, 0.0, 1.0], [0.2, 0.0, 0.0]])
    in_view, seen = sight.views(pts)
    assert in_view[:, 0].tolist() == [True, True, True, False]
    assert seen[:, 0].tolist() == [False, False, True, False]
    assert sight.classify(pts).tolist() == [OCCLUDED, OCCLUDED, SEEN, OUTSIDE]
    # LIDAR at (0.62, 0, 0.25), 270 deg fov, range from 0.08: (0.62, 1.0) straight left and
    # (3, -0.5) are seen; (0, 0) is behind it, (0.63, 0) too close; (0.2, 0.9) is 115 deg
    # left, in its field of view, but the beam crosses the base's front face x = 0.55 at
    # y = 0.9 * 0.07 / 0.42 = 0.15 (|y| <= 0.31): the chair hides it.
    lz = 0.25
    pts = np.array(
        [[0.62, 1.0, lz], [0.0, 0.0, lz], [3.0, -0.5, lz], [0.63, 0.0, lz], [0.2, 0.9, lz]]
    )
    in_view, seen = sight.views(pts)
    assert in_view[:, -1].tolist() == [True, False, True, False, True]
    assert seen[:, -1].tolist() == [True, False, True, False, False]
    assert not sight.views(pts + [0.0, 0.0, 0.3])[0][:, -1].any()  # off its plane
    # With the chair at (1, 0) facing +x, a wall at x = 3.5, y -0.7..0.3 stands between the
    # LIDAR (world (1.62, 0)) and (3, -0.5) (world (4, -0.5)): the beam crosses x = 3.5 at
    # y = -0.5 * 1.88 / 2.38 = -0.39. Hidden by the world, seen without it.
    wall = {"name": "w", "box": {"center": [3.5, -0.2], "size": [0.1, 1.0]}, "z": [0.0, 1.0]}
    world = open_world(size=(6.0, 4.0), obstacles=[wall])
    block = Sight(CHAIR, world.obstacles)
    assert not block.sees(pts[2:3], Pose2D(1.0, 0.0, 0.0))[0]
    assert block.sees(pts[2:3])[0] and block.sees(pts[2:3], Pose2D(1.0, 1.0, 0.0))[0]
    # where: the body footprint spans x -0.20..0.52
    body = CHAIR.layer("body")
    assert [classify_where(body, x) for x in (0.5, 0.1, -0.15)] == ["front", "side", "rear"]


@pytest.mark.parametrize(
    "obstacles",
    [[], [{"name": "post", "circle": {"center": [3.0, 0.0], "radius": 0.1}, "z": [0.0, 1.0]}]],
)
def test_a_room_without_walls_or_without_corners_measures_its_clearance(obstacles: list) -> None:
    # no obstacle with a vertex (none at all, or only circles): nothing to measure at the
    # vertices, which must not be a crash (the fault tests' open rooms hit it once)
    data = {
        "name": "open",
        "world": {"size": [12.0, 6.0], "walls": False},
        "obstacles": obstacles,
        "start": [1.0, 0.0, 0.0],
        "route": [[1.0, 0.0], [5.0, 0.0]],
        "goal": {"center": [5.0, 0.0], "radius": 0.3},
    }
    world = SimWorld(parse_scenario(data, "<test>"), EXACT, seed=0)
    for _ in range(20):
        world.step(0.005, WheelDemand(0.5, 0.5))
    clear = world.outcome().as_dict()["min_clearance"]
    if obstacles:  # the footrests' tip (0.84 ahead of f1) to the post's face, by hand
        assert clear["legs"] == pytest.approx(3.0 - 0.1 - (world.pose.x + 0.84), abs=0.01)
        assert clear["head"] is None  # the post (z 0-1) is below the head's band
    else:
        assert all(c is None for c in clear.values()), clear
