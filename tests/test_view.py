"""`forcefield view`: the scene's geometry, its entities, and a short run read back from .rrd."""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from hypothesis import given, settings
from hypothesis import strategies as st

from services.arbiter.dlaff import arbitrate, inner_radius
from services.view import scene as sc
from shared import messages
from shared.config import load_chair
from shared.messages import Envelope
from shared.palette import remembered_colour
from shared.types import JoystickDemand, LayeredRanges, LayerRanges, Motion, Pose2D
from tests.procs import Stack

RERUN = Path(sys.executable).parent / "rerun"
CHAIR = load_chair(None)
BINS = 180
INC = 2 * math.pi / BINS
CHUNK = re.compile(r"with (\d+) rows .* - (/\S*) - data columns: \[(.*)\]")


def rrd_entities(path: Path) -> dict[str, dict[str, int]]:
    """{entity path (no leading /): {archetype: rows}} of a recording, via `rerun rrd print`."""
    out = subprocess.run(
        [str(RERUN), "rrd", "print", str(path)],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    ).stdout
    found: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for rows, entity, columns in CHUNK.findall(out):
        for arch in {c.split(":")[0] for c in columns.split()}:
            found[entity.lstrip("/")][arch] += int(rows)
    return found


# --- geometry, against values worked by hand --------------------------------------------


def test_ellipse_radius_of_the_legs_layer_by_hand() -> None:
    # legs: a = 0.53, l = 0.90 -> e = l/a - 1 = 0.698113 (eq 9)
    # r(0) = a(1+e) = l = 0.90; r(pi) = a(1-e) = 0.16;
    # r(pi/2) = a(1-e^2) = b^2/a, b^2 = 2al - l^2 = 0.954 - 0.81 = 0.144 -> 0.27170
    legs = CHAIR.layer("legs")
    r = sc.ellipse_radius(legs.a, legs.e, np.array([0.0, math.pi, math.pi / 2]))
    assert r == pytest.approx([0.90, 0.16, 0.144 / 0.53], abs=1e-9)
    # and it is the arbiter's inner ellipse
    t = np.linspace(-math.pi, math.pi, 37)
    assert sc.ellipse_radius(legs.a, legs.e, t) == pytest.approx(inner_radius(legs, t))


@settings(max_examples=200, deadline=None)
@given(
    a=st.floats(0.1, 3.0),
    e=st.floats(0.0, 0.95),
    n=st.integers(4, 100).map(lambda k: 2 * k),  # even: u = pi is on the outline
)
def test_every_outline_point_lies_at_r_of_its_bearing_from_f1(a: float, e: float, n: int) -> None:
    pts = sc.ellipse_points(a, e, n)
    assert pts.shape == (n + 1, 2)
    assert pts[0] == pytest.approx(pts[-1])  # closed
    d = np.hypot(pts[:, 0], pts[:, 1])
    t = np.arctan2(pts[:, 1], pts[:, 0])
    assert d == pytest.approx(sc.ellipse_radius(a, e, t), rel=1e-9, abs=1e-12)
    # the centre lies a*e ahead of f1: the extremes along x are a*e -+ a
    assert pts[:, 0].max() == pytest.approx(a * e + a)
    assert pts[:, 0].min() == pytest.approx(a * e - a, abs=1e-12)


def test_semi_minor_axis_by_hand() -> None:
    # a = 1, e = 0.6: b = sqrt(1 - 0.36) = 0.8, at x = centre = 0.6
    pts = sc.ellipse_points(1.0, 0.6, 4)  # u = 0, pi/2, pi, 3pi/2, 2pi
    assert pts[1] == pytest.approx([0.6, 0.8])
    assert pts[3] == pytest.approx([0.6, -0.8])


def test_cylinder_strips_are_two_rings_and_uprights_over_the_band() -> None:
    ring = sc.ellipse_points(0.5, 0.3, 16)
    strips = sc.cylinder_strips(ring, 0.45, 1.0, verticals=4)
    assert len(strips) == 2 + 4
    assert np.all(strips[0][:, 2] == 0.45) and np.all(strips[1][:, 2] == 1.0)
    assert strips[0][:, :2] == pytest.approx(ring)
    for s in strips[2:]:
        assert s.shape == (2, 3)
        assert s[:, 2].tolist() == [0.45, 1.0]
        assert s[0, :2] == pytest.approx(s[1, :2])
    assert len(sc.cylinder_strips(ring, 0.0, 1.0, verticals=0)) == 2


def test_polar_points_skip_free_and_unobserved_bins() -> None:
    r = np.array([2.0, np.inf, np.nan, 1.0])
    t = np.array([math.pi / 2, 0.0, 0.0, math.pi])
    pts = sc.polar_points(r, t, 0.7)
    assert pts == pytest.approx(np.array([[0.0, 2.0, 0.7], [-1.0, 0.0, 0.7]]), abs=1e-12)


def _rotate(q: tuple[float, float, float, float], v: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    u = np.array([x, y, z])
    return v + 2 * np.cross(u, np.cross(u, v) + w * v)


def test_mount_quaternion_follows_ros_rpy() -> None:
    # pitch +30 deg tilts the x axis down: x -> (cos 30, 0, -sin 30)
    q = sc.rpy_quaternion(0.0, math.radians(30), 0.0)
    assert _rotate(q, np.array([1.0, 0, 0])) == pytest.approx([math.sqrt(3) / 2, 0, -0.5])
    # yaw +90 deg: x -> y; roll +90 deg: y -> z
    assert _rotate(sc.rpy_quaternion(0, 0, math.pi / 2), np.array([1.0, 0, 0])) == pytest.approx(
        [0, 1, 0], abs=1e-12
    )
    assert _rotate(sc.rpy_quaternion(math.pi / 2, 0, 0), np.array([0, 1.0, 0])) == pytest.approx(
        [0, 0, 1], abs=1e-12
    )


def test_intrinsics_halved_with_the_image() -> None:
    # 640 wide, cx = 319.5 (pixel centres) -> 320 wide: cx = (319.5 + 0.5) / 2 - 0.5 = 159.5
    assert sc.scaled_intrinsics(600.0, 600.0, 319.5, 239.5, 0.5, 0.5) == pytest.approx(
        (300.0, 300.0, 159.5, 119.5)
    )


# --- the scene, in process --------------------------------------------------------------


def _layers(stamp: int, ahead: float = 1.0) -> LayeredRanges:
    out = []
    for lp in CHAIR.layers:
        r = np.full(BINS, np.inf, np.float32)
        r[88:92] = ahead  # bins around bearing 0 (angle_min = -pi)
        r[:10] = np.nan
        out.append(LayerRanges(lp.name, lp.z_min, lp.z_max, r))
    out.append(LayerRanges("scan", 0.2, 0.3, np.full(BINS, 3.0, np.float32)))
    return LayeredRanges(stamp, -math.pi, INC, tuple(out))


def _remembering(lr: LayeredRanges) -> LayeredRanges:
    """`lr` with the legs remembering an obstacle 1.5 m straight behind (bin 0, unseen)."""
    rem = np.full(BINS, np.nan, np.float32)
    rem[0] = 1.5
    legs = dataclasses.replace(lr.layers[0], remembered=rem)
    return dataclasses.replace(lr, layers=(legs, *lr.layers[1:]))


def _feed(scene: sc.Scene, topic: str, msg: object) -> None:
    scene.on(topic, messages.decode(topic, messages.encode(topic, msg)))


def test_scene_logs_every_entity_at_its_rate_and_clears_layers_that_go(tmp_path: Path) -> None:
    rec = rr.RecordingStream("forcefield-test", recording_id="scene-test")
    out = tmp_path / "scene.rrd"
    rec.save(out, default_blueprint=sc.blueprint())
    scene = sc.Scene(rec, CHAIR, scene_hz=10.0, depth_hz=5.0, depth_step=2)
    scene.setup()
    t0 = 1_700_000_000_000_000_000
    demand = JoystickDemand(0.5, 0.0)
    for k in range(20):  # 1 s of messages every 50 ms
        ts = t0 + k * 50_000_000
        lr = _layers(ts)
        res = arbitrate(demand, lr, None, CHAIR, "dlaff3d")
        field = messages.field_msg(ts, "dlaff3d", 5.5, 1.0, res.force, list(res.layers))
        _feed(scene, "perception/layers", messages.layers_msg(lr))
        _feed(scene, "arbiter/field", field)
        _feed(scene, "joystick", messages.joy(demand, ts))
        _feed(scene, "sim/truth", messages.odometry(ts, Pose2D(0.1 * k, 0.0, 0.0), Motion(0, 0)))
        _feed(scene, "sensors/depth", messages.depth_image_msg(ts, np.full((48, 64), 1500, "u2")))
    # the 2D method: one layer 'chair'; the three layers leave the scene
    ts = t0 + 20 * 50_000_000
    lr = _layers(ts)
    res = arbitrate(demand, lr, None, CHAIR, "dlaff2d")
    _feed(
        scene,
        "arbiter/field",
        messages.field_msg(ts, "dlaff2d", 5.5, 1.0, res.force, [*res.layers]),
    )
    _feed(
        scene,
        "sim/events",
        messages.sim_event_msg(ts, "collision", 1.0, "legs", "desk", "front", True, 2.0, 0.1),
    )
    # then the predictive mode, which has no field: the 2D layer goes too
    res = arbitrate(demand, lr, None, CHAIR, "predictive")
    command = messages.wheel_command_msg(
        ts + 1,
        "predictive",
        demand,
        res.demand.left,
        res.demand.right,
        res.wheels.left,
        res.wheels.right,
        res.force,
        res.reason,
    )
    _feed(scene, "arbiter/command", command)
    scene.flush()
    rec.flush()
    rec.disconnect()
    ents = rrd_entities(out)
    # 20 samples 50 ms apart (0..950 ms). Scene at 10 Hz: a 100 ms grid with 25 ms of slack
    # takes 0, 100, ..., 900 ms: 10. Depth at 5 Hz: 0, then the grid 200, 400, ... less 50 ms
    # of slack takes 150, 350, 550, 750, 950: 6 in all.
    assert ents[f"{sc.OBSTACLES}/legs"]["Points3D"] == 10
    assert ents[f"{sc.OBSTACLES}/scan"]["Points3D"] == 10
    assert ents[sc.CHAIR]["Transform3D"] == 10
    assert ents[sc.DEPTH]["DepthImage"] == 6
    assert ents[sc.CAMERA]["Pinhole"] == 1  # only when the intrinsics change
    assert ents[sc.JOYSTICK_SERIES]["Scalars"] == 20  # series at their own rate
    # the inner ellipse is logged once per layer (fixed), the outer on every field update
    for name in ("legs", "body", "head"):
        assert ents[f"{sc.FIELD}/{name}/inner"]["LineStrips3D"] == 1
        assert ents[f"{sc.FIELD}/{name}/outer"]["LineStrips3D"] >= 10
        assert ents[f"{sc.ACTING}/{name}"]["Points3D"] >= 10
        assert ents[f"{sc.ACTING}/{name}/crossings"]["Points3D"] >= 10
        assert ents[f"{sc.FOOTPRINT}/{name}"]["LineStrips3D"] == 1
    assert ents[f"{sc.FIELD}/chair/inner"]["LineStrips3D"] == 1
    for gone in ("legs", "body", "head"):
        assert ents[f"{sc.FIELD}/{gone}"]["Clear"] == 1
        assert ents[f"{sc.ACTING}/{gone}"]["Clear"] == 1
    assert ents[f"{sc.FIELD}/chair"]["Clear"] == 1  # by the predictive command
    assert ents[sc.COLLISIONS]["Points3D"] == 1
    assert ents[sc.EVENTS]["TextLog"] == 1


def test_acting_obstacle_and_its_crossings_lie_on_its_bearing() -> None:
    ts = 1_700_000_000_000_000_000
    res = arbitrate(JoystickDemand(0.5, 0.0), _layers(ts, ahead=1.0), None, CHAIR, "dlaff3d")
    field = messages.field_msg(ts, "dlaff3d", 5.5, 1.0, res.force, list(res.layers))
    lf = messages.decode("arbiter/field", messages.encode("arbiter/field", field)).layers[0]
    assert lf.name == "legs"
    act = sc.acting_points(lf)
    assert act.quadrants == ("FL", "FR")  # the obstacle ahead straddles FL and FR; RL, RR empty
    assert act.force[0] > 0.9  # 1 m ahead, just outside the legs' inner reach of 0.90 m
    d = {k: np.hypot(v[:, 0], v[:, 1]) for k, v in vars(act).items() if isinstance(v, np.ndarray)}
    assert d["obstacle"] == pytest.approx([1.0, 1.0], rel=1e-6)
    assert act.obstacle[:, 2] == pytest.approx([0.225, 0.225])  # middle of the legs band
    # every point on the obstacle's bearing
    t = np.arctan2(act.obstacle[:, 1], act.obstacle[:, 0])
    for pts in (act.inner, act.outer, act.far):
        assert np.arctan2(pts[:, 1], pts[:, 0]) == pytest.approx(t)
    # the inner crossing at bearing t is a(1-e^2)/(1-e cos t) from f1 (eq 8), about 0.90
    assert d["inner"] == pytest.approx(sc.ellipse_radius(lf.a, lf.e, t), rel=1e-5)
    assert d["inner"] == pytest.approx([0.8997, 0.8997], abs=1e-3)
    assert d["outer"] == pytest.approx([q.r_outer for q in lf.quadrants[:2]], rel=1e-6)
    assert np.all(d["far"] >= d["outer"]) and np.all(d["far"] >= d["obstacle"])


# --- the service as a process -----------------------------------------------------------


def _put(stack: Stack, topic: str, msg: object, seq: int) -> None:
    env = Envelope(seq, time.time_ns(), b"test-view-000000")
    stack.client().put(stack.key(topic), messages.encode(topic, msg), attachment=env.pack())


def test_a_short_run_reads_back_with_every_entity(stack: Stack, tmp_path: Path) -> None:
    out = tmp_path / "view.rrd"
    stack.start("router")
    stack.start("arbiter", "--set", "mode=dlaff3d")
    stack.start("view", "--out", str(out))
    stack.wait_alive("router", "arbiter", "view")
    time.sleep(0.3)
    demand = JoystickDemand(0.4, 0.1, source="test")
    depth = np.full((120, 160), 2000, np.uint16)
    for k in range(1, 31):  # 1.5 s at 20 Hz
        now = time.time_ns()
        _put(stack, "perception/layers", messages.layers_msg(_remembering(_layers(now))), k)
        _put(stack, "joystick", messages.joy(demand, now), k)
        _put(stack, "sim/truth", messages.odometry(now, Pose2D(0.02 * k, 0, 0), Motion(0.4, 0)), k)
        if k % 4 == 0:
            _put(stack, "sensors/depth", messages.depth_image_msg(now, depth), k // 4)
        time.sleep(0.05)
    _put(
        stack,
        "sim/events",
        messages.sim_event_msg(time.time_ns(), "collision", 1.5, "legs", "desk", "front", True),
        1,
    )
    time.sleep(0.3)
    assert stack.stop("view") == 0, stack.log("view")
    verify = subprocess.run(
        [str(RERUN), "rrd", "verify", str(out)], capture_output=True, text=True, timeout=30
    )
    assert verify.returncode == 0, verify.stderr
    ents = rrd_entities(out)
    assert ents[sc.WORLD]["ViewCoordinates"] == 1
    assert ents[sc.CHAIR]["Transform3D"] >= 5
    for name in ("legs", "body", "head"):
        assert ents[f"{sc.FOOTPRINT}/{name}"]["LineStrips3D"] == 1
        assert ents[f"{sc.FIELD}/{name}/inner"]["LineStrips3D"] >= 1
        assert ents[f"{sc.FIELD}/{name}/outer"]["LineStrips3D"] >= 1
        assert ents[f"{sc.OBSTACLES}/{name}"]["Points3D"] >= 1
        assert ents[f"{sc.ACTING}/{name}"]["Points3D"] >= 1
        assert ents[f"{sc.ACTING}/{name}/crossings"]["Points3D"] >= 1
    assert ents[f"{sc.REMEMBERED}/legs"]["Points3D"] >= 1
    assert ents[sc.DEPTH]["DepthImage"] >= 1
    assert ents[sc.CAMERA]["Pinhole"] >= 1
    assert ents[sc.JOYSTICK_SERIES]["Scalars"] >= 10
    assert ents[sc.WHEELS_SERIES]["Scalars"] >= 10
    assert ents[sc.FORCE_SERIES]["Scalars"] >= 10
    assert ents[sc.EVENTS]["TextLog"] == 1
    assert any(e.startswith("view/") for e in ents), "no blueprint in the recording"
    assert "showed" in stack.log("view")


def test_rate_limit_on_message_stamps_restarts_when_time_goes_back_or_skips() -> None:
    scene = sc.Scene(rr.RecordingStream("forcefield-test", recording_id="due-test"), CHAIR)
    ms = 1_000_000
    # period 100 ms, slack 25 ms: 0 yes, 50 no, 80 yes (>= 100 - 25), next due at 200
    assert [scene._due("x", t * ms, 100 * ms) for t in (0, 50, 80, 120, 180)] == [
        True,
        False,
        True,
        False,
        True,
    ]
    # a replay started again: time goes back, the grid restarts at once
    assert scene._due("x", 10 * ms, 100 * ms)
    assert not scene._due("x", 60 * ms, 100 * ms)
    # a gap of seconds: the next sample is shown and the grid follows it
    assert scene._due("x", 5000 * ms, 100 * ms)
    assert not scene._due("x", 5050 * ms, 100 * ms)
    assert scene._due("x", 5100 * ms, 100 * ms)


def test_remembered_only_keeps_bins_that_act_by_memory_alone() -> None:
    seen = np.array([np.inf, np.nan, 2.0, 2.0, 2.0, 1.0], np.float32)
    mem = np.array([1.5, 0.7, 2.0, 1.97, 1.2, np.nan], np.float32)
    got = sc.remembered_only(seen, mem)
    # free now / unseen now: the memory's; the same as seen now (or within the 5 cm cell):
    # not; 0.8 m nearer than seen now: the memory's; nothing remembered: not
    np.testing.assert_array_equal(np.isnan(got), [False, False, True, True, False, True])
    np.testing.assert_allclose(got[[0, 1, 4]], [1.5, 0.7, 1.2])


class _Rec:
    """A Rerun recording stream that keeps what is logged (the scene's one sink)."""

    def __init__(self) -> None:
        self.logged: list[tuple[str, object]] = []

    def log(self, path: str, *entity: object, static: bool = False) -> None:
        self.logged += [(path, e) for e in entity]

    def set_time(self, *args: object, **kwargs: object) -> None:
        pass


def test_remembered_points_are_drawn_in_their_own_style_and_cleared_without_memory(
    tmp_path: Path,
) -> None:
    # legs remember something 1.5 m straight behind (bin 0 is unseen now) and see the
    # obstacle ahead both now and in memory; a drop edge 1.2 m to the left is remembered
    lr = _remembering(_layers(1_000))
    legs = lr.layers[0]
    rem = legs.remembered.copy()
    rem[88:92] = 1.0  # what is seen now is remembered too: not drawn as memory
    rem_drop = np.full(BINS, np.nan, np.float32)
    rem_drop[135] = 1.2  # bearing 91 deg
    with_memory = dataclasses.replace(
        lr,
        layers=(
            dataclasses.replace(legs, remembered=rem, remembered_drop=rem_drop),
            *lr.layers[1:],
        ),
    )
    rec = _Rec()
    scene = sc.Scene(rec, CHAIR, scene_hz=10.0)  # type: ignore[arg-type]
    _feed(scene, "perception/layers", messages.layers_msg(with_memory))
    drawn = dict(rec.logged)
    pts = drawn[f"{sc.REMEMBERED}/legs"]
    (p,) = pts.positions.as_arrow_array().to_numpy(zero_copy_only=False).tolist()
    bearing = -math.pi + 0.5 * INC
    assert p == pytest.approx(
        [1.5 * math.cos(bearing), 1.5 * math.sin(bearing), 0.5 * (legs.z_min + legs.z_max)],
        abs=1e-5,
    )
    seen = drawn[f"{sc.OBSTACLES}/legs"]
    assert pts.colors != seen.colors and pts.radii != seen.radii  # its own style
    assert pts.colors.as_arrow_array().to_pylist() == [
        int.from_bytes(bytes((*remembered_colour("legs"), 255)), "big")
    ]
    assert pts.labels.as_arrow_array().to_pylist() == ["remembered legs"]
    drop = drawn[f"{sc.REMEMBERED}/drop"]
    (d,) = drop.positions.as_arrow_array().to_numpy(zero_copy_only=False).tolist()
    assert d[2] == 0.0 and math.hypot(d[0], d[1]) == pytest.approx(1.2, abs=1e-5) and d[1] > 1.19
    assert f"{sc.REMEMBERED}/body" not in drawn  # the layer carries no memory
    # the next frame without memory (no odometry): the remembered points are cleared
    rec.logged.clear()
    _feed(scene, "perception/layers", messages.layers_msg(_layers(1_000 + 200_000_000)))
    cleared = {path for path, e in rec.logged if isinstance(e, rr.Clear)}
    assert {f"{sc.REMEMBERED}/legs", f"{sc.REMEMBERED}/drop"} <= cleared
