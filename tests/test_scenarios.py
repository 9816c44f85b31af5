"""The scenario library: every file loads, its route is drivable, bad files are refused clearly."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from services.sim.events import bands_overlap
from services.sim.physics import SimWorld
from shared.config import ConfigError, load_chair
from shared.geometry import (
    points_in_polygon,
    points_to_polygon_edges,
    polygon_distance,
    transform_points,
)
from shared.scenario import Scenario, list_scenarios, load_scenario
from shared.types import CollisionEvent, Pose2D, WheelDemand

CHAIR = load_chair()
LEGS = CHAIR.layers[0]
HALF_WIDTH = 0.31  # the chair's base is 0.62 m wide
SCENARIOS = list_scenarios()
EXPECTED = {"paper-course", "desk-approach", "doorway", "corridor", "overhang", "clutter", "kerb"}
# the courses of the predictive mode (docs/assist.md), and two built in the spirit of the
# courses outside the library on which dlaff3d was found wanting
EXPECTED |= {"shelf-turn", "dead-end", "posts-pivot", "pavement-kerb", "pillar-hall", "bin-turn"}


def pure_pursuit(
    route: np.ndarray, pose: Pose2D, lookahead: float = 0.7, speed: float = 0.7, sign: int = 1
) -> WheelDemand:
    """A tiny route follower: steer for the point `lookahead` along the route, slow in turns;
    `sign` -1 drives it backwards, steering the rear (the same law in the rear's frame)."""
    p = np.array([pose.x, pose.y])
    if float(np.linalg.norm(route[-1] - p)) < 0.1:
        return WheelDemand(0.0, 0.0)  # arrived: stop, do not spin toward a point behind
    if sign < 0:
        fwd = pure_pursuit(route, Pose2D(pose.x, pose.y, pose.yaw + math.pi), lookahead, speed)
        return WheelDemand(-fwd.right, -fwd.left)  # v -> -v, w unchanged (eqs 3-4)
    a, b = route[:-1], route[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
    i = int(np.argmin(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))
    pos, left = a[i] + t[i] * ab[i], lookahead
    while True:
        seg = route[i + 1] - pos
        n = float(np.linalg.norm(seg))
        if n >= left or i == len(route) - 2:
            target = pos + seg * min(1.0, left / max(n, 1e-12))
            break
        left -= n
        pos, i = route[i + 1], i + 1
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    dx, dy = target - p
    xb, yb = c * dx + s * dy, -s * dx + c * dy
    if xb < 0.05:  # the target is beside or behind: turn on the spot toward it
        v, w = 0.0, math.copysign(0.8, yb)
    else:
        kappa = 2.0 * yb / (xb * xb + yb * yb)  # pure pursuit curvature
        v = min(speed / (1.0 + 1.5 * abs(kappa)), float(np.linalg.norm(route[-1] - p)))
        w = max(-1.6, min(1.6, v * kappa))
    half = CHAIR.drive.track * w / 2.0
    return WheelDemand(v - half, v + half)  # eqs 3-4


def legs(scn: Scenario) -> list[tuple[np.ndarray, int]]:
    """The route cut where its direction changes: (points, +1 forward or -1 reverse)."""
    dirs = scn.directions or (1,) * (len(scn.route) - 1)
    out, start = [], 0
    for i in range(1, len(dirs) + 1):
        if i == len(dirs) or dirs[i] != dirs[start]:
            out.append((np.asarray(scn.route[start : i + 1]), dirs[start]))
            start = i
    return out


def follow(scn: Scenario, seconds: float) -> SimWorld:
    """Drive each leg of the route to its end (stopping at a cusp), then the next."""
    world = SimWorld(scn, CHAIR)
    todo = legs(scn)
    while not world.ended and world.t < seconds - 1e-9:
        route, sign = todo[0]
        p = np.array([world.pose.x, world.pose.y])
        if len(todo) > 1 and float(np.linalg.norm(route[-1] - p)) < 0.1:
            todo.pop(0)
            continue
        world.step(0.05, pure_pursuit(route, world.pose, sign=sign))
    return world


def floor_obstacles(scn: Scenario) -> list:
    """Obstacles reaching down into the legs band: what a route must keep clear of."""
    return [o for o in scn.obstacles if bands_overlap(LEGS.z_min, LEGS.z_max, o.z_min, o.z_max)]


def test_the_library_is_complete() -> None:
    assert set(SCENARIOS) >= EXPECTED


@pytest.mark.parametrize("name", SCENARIOS)
def test_route_is_in_the_world_and_clear_of_floor_obstacles(name: str) -> None:
    scn = load_scenario(name)
    route = np.asarray(scn.route)
    x0, y0, x1, y1 = scn.bounds
    assert np.all((route[:, 0] > x0) & (route[:, 0] < x1) & (route[:, 1] > y0) & (route[:, 1] < y1))
    # sample the route every 5 cm: never inside an obstacle that reaches the legs band and
    # at least the chair's half width from it
    pts = np.concatenate(
        [
            a + np.linspace(0, 1, max(2, int(math.dist(a, b) / 0.05)))[:, None] * (b - a)
            for a, b in zip(route[:-1], route[1:], strict=True)
        ]
    )
    for o in floor_obstacles(scn):
        poly = np.asarray(o.polygon)
        assert not points_in_polygon(pts, poly).any(), f"{name}: route inside {o.name}"
        clearance = points_to_polygon_edges(pts, poly).min()
        assert clearance > HALF_WIDTH, f"{name}: route {clearance:.2f} m from {o.name}"
    # the drive wheels stay on the floor: the route keeps half the chair's width from a drop
    for region in scn.floor:
        poly = np.asarray(region.polygon)
        assert not points_in_polygon(pts, poly).any(), f"{name}: route over a drop"
        assert points_to_polygon_edges(pts, poly).min() > HALF_WIDTH, f"{name}: route near a drop"
    # the start and the goal are on the route's ends, and the chair starts free of everything
    assert math.dist(scn.start[:2], scn.route[0]) < 1e-9
    start = Pose2D(*scn.start)
    for lp in CHAIR.layers:
        for o in scn.obstacles:
            if bands_overlap(lp.z_min, lp.z_max, o.z_min, o.z_max):
                for fp in lp.footprint:
                    assert polygon_distance(transform_points(start, fp), o.polygon) > 0.05


@pytest.mark.parametrize("name", SCENARIOS)
def test_a_scripted_follower_drives_the_route(name: str) -> None:
    scn = load_scenario(name)
    world = follow(scn, 20.0)
    assert world.max_penetration < 0.005
    assert world.t >= 20.0 - 1e-9 or world.ended
    assert all(math.isfinite(v) for v in (world.pose.x, world.pose.y, world.pose.yaw))


APPROACHES = {"overhang", "desk-approach", "kerb"}  # the route leads an inattentive driver on


@pytest.mark.parametrize("name", sorted(set(SCENARIOS) - APPROACHES))
def test_the_follower_completes_without_a_collision(name: str) -> None:
    # the routes have room for the chair: a follower that keeps to them never touches anything
    scn = load_scenario(name)
    world = follow(scn, scn.time_limit)
    out = world.outcome()
    assert out.completed, f"{name}: {out.reason} at {out.time_s:.1f} s"
    assert out.collisions == []
    assert min(out.min_clearance.values()) > 0.03


def test_unassisted_desk_approach_completes_with_the_body_on_the_desk_edge() -> None:
    # the route leads on under the desk; the body (knees at x 0.52) meets its edge at
    # f1 = 4.6 - 0.52 = 4.08, inside the goal (3.95 +- 0.3): completed, with a collision
    out = follow(load_scenario("desk-approach"), 60.0).outcome()
    assert out.completed
    assert [(c.layer, c.obstacle, c.where) for c in out.collisions] == [
        ("body", "desk-top", "front")
    ]


def run_on(scn: Scenario, to: tuple[float, float]) -> Scenario:
    """The scenario with its route carried on to `to`: a driver who does not stop."""
    import dataclasses

    return dataclasses.replace(scn, route=(*scn.route, to))


def test_the_kerb_is_completed_by_stopping_and_a_drop_for_rolling_on() -> None:
    scn = load_scenario("kerb")
    out = follow(scn, 60.0).outcome()
    assert out.completed and out.collisions == []
    out = follow(run_on(scn, (7.0, 0.0)), 60.0).outcome()
    assert not out.completed and out.reason == "drop"


def test_overhang_hits_the_head_only() -> None:
    # legs and body pass under the shelf; the head (z 1.0-1.5) meets its end. The LIDAR at
    # z 0.25 cannot see it, so only a method with a head layer can avoid it.
    scn = load_scenario("overhang")
    shelf = next(o for o in scn.obstacles if o.name == "shelf")
    bands = {lp.name: (lp.z_min, lp.z_max) for lp in CHAIR.layers}
    overlaps = {n: bands_overlap(*b, shelf.z_min, shelf.z_max) for n, b in bands.items()}
    assert overlaps == {"legs": False, "body": False, "head": True}
    assert not shelf.z_min <= CHAIR.lidar.mount.xyz[2] <= shelf.z_max
    world = follow(scn, 20.0)
    cols = world.outcome().collisions
    assert [(c.layer, c.obstacle, c.where) for c in cols][:1] == [("head", "shelf", "front")]
    # and there is room to pass it with the head clear: the shelf's edge is more than the
    # head's half width (0.21) from the free side of the passage
    counter = next(o for o in scn.obstacles if o.name == "counter")
    free = min(y for _, y in shelf.polygon) - max(y for _, y in counter.polygon)
    assert free > 2 * HALF_WIDTH + 0.1


def test_geometry_of_the_named_scenarios() -> None:
    door = load_scenario("doorway")
    jambs = [o for o in door.obstacles if o.name.startswith("wall-door")]
    assert polygon_distance(jambs[0].polygon, jambs[1].polygon) == pytest.approx(0.80)
    corridor = load_scenario("corridor")
    inner, outer = (o for o in corridor.obstacles if o.name.startswith("block"))
    assert polygon_distance(inner.polygon, outer.polygon) == pytest.approx(1.0, abs=1e-3)
    kerb = load_scenario("kerb")
    (region,) = kerb.floor
    edge = min(x for x, _ in region.polygon)
    assert region.height == pytest.approx(-0.15)
    end = kerb.route[-1]
    assert math.dist(end, kerb.goal.center) < kerb.goal.radius  # the route stops at the goal
    assert points_in_polygon([(end[0] + 1.5, end[1])], region.polygon)[0]  # the edge ahead
    assert kerb.goal.center[0] + kerb.goal.radius + 0.88 < edge  # footrests short of it
    course = load_scenario("paper-course")
    length = sum(math.dist(a, b) for a, b in zip(course.route[:-1], course.route[1:], strict=True))
    assert 20.0 <= length <= 26.0 and course.size == (10.0, 8.0)
    clutter = load_scenario("clutter")
    assert len([o for o in clutter.obstacles if not o.name.startswith("wall-")]) >= 25
    desk = load_scenario("desk-approach")
    top = next(o for o in desk.obstacles if o.name == "desk-top")
    assert (top.z_min, top.z_max) == (0.70, 0.75)


def test_the_kerb_is_a_drop_for_the_follower_that_misses_the_goal() -> None:
    import dataclasses

    from shared.scenario import Goal

    scn = dataclasses.replace(load_scenario("kerb"), goal=Goal((1.0, 1.5), 0.2))
    out = follow(run_on(scn, (7.0, 0.0)), 20.0).outcome()
    assert out.reason == "drop" and not out.completed


# ------------------------------------------------------------------ bad files
BASE = """\
name: bad
world: {size: [6.0, 4.0], walls: true}
obstacles:
  - {name: crate, box: {center: [3.0, 0.0], size: [0.5, 0.5]}, z: [0.0, 0.6]}
  - OBSTACLE
start: [1.0, 0.0, 0.0]
route: [[1.0, 0.0], [5.0, 0.0]]
goal: {center: [4.5, 0.0], radius: 0.3}
"""


@pytest.mark.parametrize(
    ("obstacle", "expected"),
    [
        (
            "{name: bin, circle: {center: [2, 1], radius: -0.2}, z: [0.0, 0.6]}",
            ["obstacles[1] (bin).circle.radius", "must be > 0"],
        ),
        (
            "{name: shelf, box: {center: [2, 1], size: [1, 0.3]}, z: [1.4, 1.05]}",
            ["obstacles[1] (shelf).z", "bottom < top"],
        ),
        (
            "{name: table, box: {center: [2, 1]}, z: [0.7, 0.75]}",
            ["obstacles[1] (table).box.size", "[x, y]"],
        ),
        (
            "{name: post, polygon: [[0, 0], [1, 1]], z: [0, 1]}",
            ["obstacles[1] (post).polygon", "at least 3"],
        ),
        (
            "{name: crate, circle: {center: [2, 1], radius: 0.2}, z: [0, 1]}",
            ["obstacles", "duplicate", "crate"],
        ),
    ],
)
def test_bad_obstacles_name_file_obstacle_and_field(
    tmp_path: Path, obstacle: str, expected: list[str]
) -> None:
    f = tmp_path / "bad-obstacle.yaml"
    f.write_text(BASE.replace("OBSTACLE", obstacle))
    with pytest.raises(ConfigError) as exc:
        load_scenario(f)
    msg = str(exc.value)
    assert str(f) in msg
    for part in expected:
        assert part in msg


def test_bad_route_and_unknown_names(tmp_path: Path) -> None:
    f = tmp_path / "bad-route.yaml"
    f.write_text(BASE.replace("  - OBSTACLE\n", "").replace("[5.0, 0.0]]", "[7.5, 0.0]]"))
    with pytest.raises(ConfigError, match=r"bad-route\.yaml:6: route\[1\]: .*outside the world"):
        load_scenario(f)
    with pytest.raises(ConfigError, match="known: .*desk-approach"):
        load_scenario("no-such-scenario")


def test_typos_are_refused_with_the_line_and_the_nearest_name(tmp_path: Path) -> None:
    f = tmp_path / "typo.yaml"
    text = BASE.replace("  - OBSTACLE\n", "").replace("obstacles:", "obstacels:")
    f.write_text(text.replace("radius: 0.3", "radus: 0.3"))
    with pytest.raises(ConfigError) as exc:
        load_scenario(f)
    lines = str(exc.value).splitlines()
    # every problem, each with the file, its line and the key; the nearest valid name
    assert f"{f}:3: obstacels: unknown key (did you mean 'obstacles'?)" in lines[0]
    assert any(
        line.startswith(f"{f}:7: goal.radus: unknown key (did you mean 'radius'?)")
        for line in lines
    ), lines
    assert any(line.startswith(f"{f}:7: goal.radius: missing") for line in lines), lines


def test_a_value_of_the_wrong_kind_names_its_line_and_what_was_expected(tmp_path: Path) -> None:
    f = tmp_path / "kind.yaml"
    f.write_text(
        BASE.replace("OBSTACLE", "{name: bin, circle: {center: [2, 1], radius: 0.2}, z: [0, 1]}")
        .replace("walls: true", "walls: yes please")
        .replace("[1.0, 0.0, 0.0]", "[1.0, zero, 0.0]")
    )
    with pytest.raises(ConfigError) as exc:
        load_scenario(f)
    msg = str(exc.value)
    assert f"{f}:2: world.walls: expected true or false, got 'yes please'" in msg
    assert f"{f}:6: start[1]: expected a finite number, got 'zero'" in msg


def test_collision_events_are_the_shared_type() -> None:
    # a follower driving the desk route past its goal meets the desk with the body only
    import dataclasses

    from shared.scenario import Goal

    scn = dataclasses.replace(load_scenario("desk-approach"), goal=Goal((1.0, 2.0), 0.1))
    world = follow(scn, 15.0)
    cols = world.outcome().collisions
    assert cols and all(isinstance(c, CollisionEvent) for c in cols)
    assert {c.layer for c in cols} == {"body"}


def test_a_route_may_reverse(tmp_path: Path) -> None:
    scn = load_scenario("dead-end")
    assert scn.directions == (1, -1, -1) and len(scn.route) == 4
    assert load_scenario("doorway").directions == ()  # all forward
    f = tmp_path / "bad-direction.yaml"
    f.write_text(BASE.replace("  - OBSTACLE\n", "").replace("[5.0, 0.0]]", "[5.0, 0.0, sideways]]"))
    with pytest.raises(
        ConfigError, match=r"bad-direction\.yaml:\d+: route\[1\].*reverse. or .forward"
    ):
        load_scenario(f)
