"""Virtual drivers on an open-space route, closed through a unicycle model in the test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.joystick.virtual import (
    PROFILES,
    DriverProfile,
    VirtualDriver,
    _Route,
    profile_for,
)
from shared.scenario import list_scenarios, load_scenario
from shared.types import JoystickDemand, Pose2D

MAX_SPEED, MAX_TURN = 1.2, 1.6  # the default chair's full-joystick speed and turn rate
DT = 0.05
L_ROUTE = [(0.0, 0.0), (5.0, 0.0), (5.0, 4.0), (1.0, 4.0)]  # two 90 degree corners


def cross_track(route: list[tuple[float, float]], x: float, y: float) -> float:
    best = math.inf
    for (ax, ay), (bx, by) in zip(route[:-1], route[1:], strict=True):
        dx, dy = bx - ax, by - ay
        u = max(0.0, min(1.0, ((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy)))
        best = min(best, math.hypot(ax + u * dx - x, ay + u * dy - y))
    return best


def drive(
    driver: VirtualDriver, start: Pose2D, t_end: float = 60.0
) -> tuple[list[JoystickDemand], list[Pose2D]]:
    """Unicycle with accel limits: v' toward speed*v_max at 1 m/s^2, w' at 3 rad/s^2."""
    x, y, yaw, v, w = start.x, start.y, start.yaw, 0.0, 0.0
    demands, poses = [], []
    for k in range(int(t_end / DT)):
        pose = Pose2D(x, y, yaw)
        d = driver.step(k * DT, pose, None)
        demands.append(d)
        poses.append(pose)
        if driver.arrived:
            break
        v += max(-1.0 * DT, min(1.0 * DT, d.speed * MAX_SPEED - v))
        w += max(-3.0 * DT, min(3.0 * DT, d.turn * MAX_TURN - w))
        x, y, yaw = x + v * math.cos(yaw) * DT, y + v * math.sin(yaw) * DT, yaw + w * DT
    return demands, poses


def test_proficient_reaches_the_end_and_stops() -> None:
    driver = VirtualDriver(L_ROUTE, PROFILES["proficient"], seed=1)
    demands, poses = drive(driver, Pose2D(0.0, 0.0, 0.0))
    assert driver.arrived
    end = poses[-1]
    assert math.hypot(end.x - 1.0, end.y - 4.0) < 0.2
    assert (demands[-1].speed, demands[-1].turn) == (0.0, 0.0)
    # once arrived it stays neutral, wherever the chair rolls
    assert driver.step(100.0, Pose2D(3.0, 3.0, 0.0), None).speed == 0.0
    assert demands[0].source == "virtual:proficient"


def test_novice_deviates_more_than_proficient() -> None:
    def mean_error(name: str) -> float:
        errs = []
        for seed in range(3):
            driver = VirtualDriver(L_ROUTE, PROFILES[name], seed=seed)
            _, poses = drive(driver, Pose2D(0.0, 0.0, 0.0))
            assert driver.arrived, (name, seed)
            errs += [cross_track(L_ROUTE, p.x, p.y) for p in poses]
        return float(np.mean(errs))

    proficient, novice = mean_error("proficient"), mean_error("novice")
    assert novice > 1.5 * proficient, (novice, proficient)


def test_same_seed_same_output_different_seed_differs() -> None:
    def run(seed: int) -> list[tuple[float, float]]:
        driver = VirtualDriver(L_ROUTE, PROFILES["novice"], seed=seed)
        demands, _ = drive(driver, Pose2D(0.0, 0.0, 0.0), t_end=10.0)
        return [(d.speed, d.turn) for d in demands]

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_noise_depends_on_t_not_on_the_call_rate() -> None:
    a = VirtualDriver(L_ROUTE, PROFILES["novice"], seed=3)
    b = VirtualDriver(L_ROUTE, PROFILES["novice"], seed=3)
    fine = [a.noise(k * 0.01) for k in range(1000)]
    coarse = [b.noise(k * 0.05) for k in range(200)]
    assert fine[::5] == pytest.approx(coarse)
    # smooth (OU, correlation time 0.8 s), not white: neighbours 10 ms apart barely differ
    assert max(abs(p - q) for p, q in zip(fine, fine[1:], strict=False)) < 0.05
    assert 0.02 < float(np.std(fine)) < 0.3


def test_reaction_delay() -> None:
    p = PROFILES["proficient"]
    driver = VirtualDriver(L_ROUTE, p, seed=0)
    pose = Pose2D(0.0, 0.0, 0.0)
    for t in np.arange(0.0, p.reaction_time - 1e-9, 0.05):
        assert driver.step(float(t), pose, None).speed == 0.0  # not reacted yet
    assert driver.step(p.reaction_time, pose, None).speed > 0.5


def test_turns_on_the_spot_when_facing_away() -> None:
    driver = VirtualDriver(L_ROUTE, PROFILES["proficient"], seed=0)
    pose = Pose2D(0.0, 0.0, math.pi)  # the route runs behind the chair
    d = [driver.step(k * 0.05, pose, None) for k in range(20)][-1]
    assert d.speed == 0.0 and abs(d.turn) == PROFILES["proficient"].turn_in_place


def test_slows_for_a_sharp_turn_ahead() -> None:
    p = DriverProfile("t", reaction_time=0.0, noise_sigma=0.0, corner_preview=1.5)
    straight = VirtualDriver([(0.0, 0.0), (10.0, 0.0)], p, seed=0)
    corner = VirtualDriver([(0.0, 0.0), (1.0, 0.0), (1.0, 5.0)], p, seed=0)
    pose = Pose2D(0.0, 0.0, 0.0)
    v_straight = straight.step(0.0, pose, None).speed
    v_corner = corner.step(0.0, pose, None).speed
    assert v_straight == pytest.approx(p.preferred_speed)
    assert v_corner < 0.8 * v_straight


def test_stuck_driver_backs_up_with_a_turn_then_tries_again() -> None:
    p = PROFILES["proficient"]
    driver = VirtualDriver([(0.0, 0.0), (5.0, 0.0)], p, seed=4)
    wall = Pose2D(1.0, 0.05, 0.0)  # the chair is pinned: the pose never changes
    out = [(k * DT, driver.step(k * DT, wall, None)) for k in range(int(8.0 / DT))]
    back = [(t, d) for t, d in out if d.speed < 0.0]
    assert back, "never backed up"
    t_first = back[0][0]
    # forward from reaction_time; stuck 1.5 s later; the back-up shows after the delay
    assert t_first == pytest.approx(p.reaction_time + 1.5 + p.reaction_time, abs=2 * DT)
    assert all(d.turn != 0.0 for _, d in back)
    # the front swings toward the route (it lies to the right, y < 0.05): clockwise first
    assert back[0][1].turn < 0.0
    first_run = [t for t, _ in back if t < t_first + 1.5]
    assert 0.7 <= first_run[-1] - t_first <= 1.3  # about 1 s of backing up
    after = [d for t, d in out if first_run[-1] + 0.1 < t < first_run[-1] + 1.0]
    assert after and all(d.speed >= 0.0 for d in after)  # then it tries again
    assert driver.backups >= 2  # still pinned: it tried again, and backed up again
    second = [d for t, d in back if t > first_run[-1] + 0.5]
    assert second and second[0].turn > 0.0  # the other way this time


def test_moving_driver_is_not_stuck() -> None:
    driver = VirtualDriver([(0.0, 0.0), (50.0, 0.0)], PROFILES["cautious"], seed=0)
    drive(driver, Pose2D(0.0, 0.0, 0.0), t_end=20.0)
    assert driver.backups == 0


def test_profiles_and_validation() -> None:
    assert {"proficient", "novice", "cautious"} <= set(PROFILES)
    assert profile_for("virtual:novice") is PROFILES["novice"]
    assert profile_for("cautious") is PROFILES["cautious"]
    with pytest.raises(ValueError, match="known: cautious, novice, proficient"):
        profile_for("expert")
    with pytest.raises(ValueError, match="preferred_speed"):
        DriverProfile("bad", preferred_speed=1.5)
    with pytest.raises(ValueError, match="route"):
        VirtualDriver([], PROFILES["novice"], seed=0)


def test_a_reverse_leg_is_driven_backwards_looking_over_the_shoulder() -> None:
    # forward to (3, 0), then backwards out and round to (0.5, -1.2): the chair never turns
    # round, it backs along the route with its rear leading
    route = [(0.0, 0.0), (3.0, 0.0), (1.5, 0.0), (0.5, -1.2)]
    for name in ("proficient", "novice", "cautious"):
        driver = VirtualDriver(route, PROFILES[name], seed=2, directions=(1, -1, -1))
        demands, poses = drive(driver, Pose2D(0.0, 0.0, 0.0))
        assert driver.arrived, name
        assert math.hypot(poses[-1].x - 0.5, poses[-1].y + 1.2) < 0.2
        back = [i for i, d in enumerate(demands) if d.speed < -0.05]
        assert back and min(d.speed for d in demands) < -0.2, name
        # on the way back the heading stays within 90 degrees of east (the rear leads)
        assert all(math.cos(p.yaw) > 0.0 for p in poses[back[0] :]), name
        errs = [cross_track(route[1:], p.x, p.y) for p in poses[back[0] :]]
        assert max(errs) < 0.45, (name, max(errs))
        assert driver.backups == 0


def test_directions_must_match_the_route() -> None:
    with pytest.raises(ValueError, match="2 directions for 3 route segments"):
        VirtualDriver(L_ROUTE, PROFILES["novice"], seed=0, directions=(1, -1))
    with pytest.raises(ValueError, match=r"\+1 or -1"):
        VirtualDriver(L_ROUTE, PROFILES["novice"], seed=0, directions=(1, 0, 1))


def test_a_hostile_run_time_is_refused_not_computed() -> None:
    """The steering noise is made up to t; a stamp years ahead of the run's start (one
    hostile `sim/truth`) must not make the driver compute for ever: it is refused."""
    from services.joystick.virtual import MAX_DRIVE_S

    driver = VirtualDriver(L_ROUTE, profile_for("novice"), seed=1)
    driver.step(10.0, Pose2D(0.0, 0.0, 0.0), None)
    with pytest.raises(ValueError, match="past 7200 s"):
        driver.step(1e9, Pose2D(0.0, 0.0, 0.0), None)
    assert len(driver._noise) < 2 * 10.0 / 0.02 + 2048  # nothing was made past t = 10 s
    assert math.isfinite(driver.noise(MAX_DRIVE_S))  # the bound itself is a run


def test_the_gateway_starts_the_run_clock_at_a_fresh_pose() -> None:
    """A stale first `sim/truth` does not become the run's start (its age would be taken for
    driving time); the gateway says why it is neutral instead."""
    from services.joystick.__main__ import JoystickParams, VirtualSource
    from shared import messages
    from shared.config import load_chair
    from shared.types import Motion

    src = VirtualSource(load_chair(), JoystickParams(scenario="corridor"))
    now = 1_700_000_000_000_000_000
    src.take(messages.odometry(now - 3_600 * 10**9, Pose2D(1.0, 0.0, 0.0), Motion(0.0, 0.0)))
    d, why = src.demand(now)
    assert (d.speed, d.turn) == (0.0, 0.0) and "stale" in why and src.t0_ns is None
    src.take(messages.odometry(now, Pose2D(1.0, 0.0, 0.0), Motion(0.0, 0.0)))
    d, why = src.demand(now + 10**7)
    assert why is None and src.t0_ns == now
    src.take(messages.odometry(now + 10**18, Pose2D(1.0, 0.0, 0.0), Motion(0.0, 0.0)))
    d, why = src.demand(now + 10**18 + 10**7)
    assert (d.speed, d.turn) == (0.0, 0.0) and "past 7200 s" in why


def _numpy_project(r: _Route, x: float, y: float, s_min: float, s_max: float) -> tuple:
    """`_Route.project` of commit a8f7a8e, vectorised, verbatim: the reference (issue 16)."""
    a = r.pts[:-1]
    d = r.pts[1:] - a
    u = ((x - a[:, 0]) * d[:, 0] + (y - a[:, 1]) * d[:, 1]) / r.seg_len**2
    s = r.s0[:-1] + np.minimum(np.maximum(u, 0.0), 1.0) * r.seg_len
    s = np.minimum(np.maximum(s, s_min), s_max)
    seg = np.searchsorted(r.s0, s, side="right") - 1
    seg = np.minimum(np.maximum(seg, 0), len(r.seg_len) - 1)
    f = (s - r.s0[seg]) / r.seg_len[seg]
    p = r.pts[seg] + f[:, None] * (r.pts[seg + 1] - r.pts[seg])
    dist = np.hypot(p[:, 0] - x, p[:, 1] - y)
    k = int(np.argmin(dist))
    return float(s[k]), float(dist[k])


@pytest.mark.parametrize("name", list_scenarios())
def test_route_projection_bit_identical_to_numpy(name: str) -> None:
    r = _Route(load_scenario(name).route)
    rng = np.random.default_rng(2)
    lo, hi = r.pts.min(axis=0) - 2.0, r.pts.max(axis=0) + 2.0
    for _ in range(500):
        x, y = (float(v) for v in rng.uniform(lo, hi))
        s_min = float(rng.uniform(-1.0, r.length))
        s_max = s_min + float(rng.uniform(0.0, 4.0))
        assert r.project(x, y, s_min, s_max) == _numpy_project(r, x, y, s_min, s_max)
    for x, y in r.pts.tolist():  # on the vertices: ties between neighbouring segments
        assert r.project(x, y, 0.0, r.length) == _numpy_project(r, x, y, 0.0, r.length)


@pytest.mark.parametrize("name", list_scenarios())
def test_turn_ahead_bit_identical_to_numpy(name: str) -> None:
    r = _Route(load_scenario(name).route)
    rng = np.random.default_rng(3)
    for s in [0.0, r.length, *rng.uniform(0.0, r.length, 300)]:
        preview = float(rng.uniform(0.0, 5.0))
        if len(r.seg_len) < 2:
            assert r.turn_ahead(s, preview) == 0.0
            continue
        i0 = min(int(np.searchsorted(r.s0, s, side="right")) - 1, len(r.seg_len) - 1)
        i1 = min(int(np.searchsorted(r.s0, s + preview, side="right")) - 1, len(r.seg_len) - 1)
        h = r.heading[i0 : i1 + 1]
        want = float(np.abs((h - h[0] + np.pi) % (2 * np.pi) - np.pi).max())
        assert r.turn_ahead(float(s), preview) == want
