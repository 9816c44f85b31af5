"""`forcefield ros2`: the conversions (always), and with the ROS 2 extra a real rclpy node in
its own process (tests/ros2_peer.py) on either side of the bridge.

Without the extra the ROS 2 tests skip with the reason; `.ci/run` installs it.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from services.arbiter.dlaff import joystick_to_body, kinematics
from services.ros2 import rosnode
from services.ros2.core import (
    OPTIONS,
    PASSTHROUGH,
    STALE_S,
    TWIST_STAMPED,
    BadCommand,
    BridgeSettings,
    CmdVelGate,
    Ros2Params,
    SafeCommand,
    command_twist,
    field_markers,
    from_cdr,
    layer_scan_names,
    layer_scans,
    to_cdr,
    twist_msg,
    twist_to_demand,
    wheels_to_twist,
)
from shared import messages
from shared.config import ConfigError, load_chair
from shared.types import JoystickDemand, LayeredRanges, LayerRanges
from tests.procs import REPO, Stack, free_port
from tests.samples import legs_field

CHAIR = load_chair()
DRIVE = CHAIR.drive
BINS = 180
INC = 2 * math.pi / BINS
MS = 1_000_000
ROS_MISSING = rosnode.missing()
# CI (.ci/run) installs the extra and sets this: there the ROS 2 tests run, or fail
REQUIRED = os.environ.get("FORCEFIELD_REQUIRE_ROS2") == "1"
needs_ros = pytest.mark.skipif(ROS_MISSING is not None and not REQUIRED, reason=str(ROS_MISSING))


def sample_layers(stamp: int = 10**18) -> LayeredRanges:
    legs = np.full(BINS, np.inf, np.float32)
    legs[0], legs[90], legs[91] = np.nan, 2.0, 1.5
    drop = np.zeros(BINS, np.float32)
    drop[45] = 0.15
    body = np.full(BINS, np.nan, np.float32)
    body[90] = 3.25
    return LayeredRanges(
        stamp,
        -math.pi,
        INC,
        (
            LayerRanges("legs", 0.0, 0.45, legs, drop),
            LayerRanges("body", 0.45, 1.0, body),
            LayerRanges("head", 1.0, 1.5, np.full(BINS, np.inf, np.float32)),
        ),
    )


def sample_field(stamp: int = 10**18) -> Any:
    return messages.field_msg(stamp, "dlaff3d", 5.5, 1.0, (0.5, 0.25, 0.0, 0.0), legs_field())


def command_msg(stamp: int, left: float, right: float) -> Any:
    return messages.wheel_command_msg(
        stamp, "dlaff3d", JoystickDemand(0.5, 0.0), 0.6, 0.6, left, right, (0, 0, 0, 0), ""
    )


# --- bus -> ROS 2 conversions, against values worked by hand ----------------------------


def test_each_layer_is_a_laserscan_with_its_beams_at_the_bin_centres() -> None:
    msg = messages.layers_msg(sample_layers())
    scans = dict(layer_scans(msg, CHAIR.perception.max_range))
    assert list(scans) == ["legs", "body", "head"]
    legs = from_cdr(to_cdr(scans["legs"]), "sensor_msgs/msg/LaserScan")  # as ROS 2 gets it
    # bin i covers [-pi + i*2deg, -pi + (i+1)*2deg): its beam is at -179 deg + i*2 deg
    assert legs.angle_min == pytest.approx(math.radians(-179.0), abs=1e-6)
    assert legs.angle_max == pytest.approx(math.radians(179.0), abs=1e-6)
    assert legs.angle_increment == pytest.approx(math.radians(2.0), abs=1e-7)
    assert legs.angle_min + 90 * legs.angle_increment == pytest.approx(math.radians(1.0), abs=1e-6)
    assert math.isnan(legs.ranges[0]) and legs.ranges[1] == np.inf  # not observed, free
    assert legs.ranges[90] == 2.0 and legs.ranges[91] == 1.5
    assert legs.range_min == 0.0 and legs.range_max == CHAIR.perception.max_range
    assert legs.intensities[45] == pytest.approx(0.15) and len(legs.intensities) == BINS
    assert len(scans["body"].intensities) == 0  # no floor drop measured there
    assert np.isnan(scans["body"].ranges).sum() == BINS - 1
    assert (legs.header.stamp.sec, legs.header.frame_id) == (10**9, "base_link")


def test_what_the_memory_holds_is_a_laserscan_of_its_own_per_layer() -> None:
    # the predictive mode's memory, as perception publishes it: legs with remembered
    # obstacles and drop edges, body with remembered obstacles, head without
    base = sample_layers()
    legs_rem = np.full(BINS, np.nan, np.float32)
    legs_rem[10] = 0.6
    drop_rem = np.full(BINS, np.nan, np.float32)
    drop_rem[170] = 1.25
    body_rem = np.full(BINS, np.nan, np.float32)
    body_rem[95] = 0.4
    legs, body, head = base.layers
    layers = replace(
        base,
        layers=(
            replace(legs, remembered=legs_rem, remembered_drop=drop_rem),
            replace(body, remembered=body_rem),
            head,
        ),
    )
    msg = messages.layers_msg(layers)
    names = layer_scan_names(msg)
    assert names == [
        "legs",
        "legs/remembered",
        "legs/remembered_drop",
        "body",
        "body/remembered",
        "head",
    ]
    scans = dict(layer_scans(msg, CHAIR.perception.max_range))
    assert list(scans) == names
    got = from_cdr(to_cdr(scans["legs/remembered_drop"]), "sensor_msgs/msg/LaserScan")
    assert got.ranges[170] == 1.25 and np.isnan(got.ranges).sum() == BINS - 1
    assert got.angle_min == pytest.approx(math.radians(-179.0), abs=1e-6)
    assert len(got.intensities) == 0
    assert scans["legs/remembered"].ranges[10] == pytest.approx(0.6)
    assert scans["body/remembered"].ranges[95] == pytest.approx(0.4)
    assert scans["legs"].ranges[90] == 2.0  # what is seen now, unchanged


def test_layer_names_become_ros_name_tokens() -> None:
    from services.ros2.core import ros_token

    assert [ros_token(n) for n in ("legs", "upper-body", "2d", "")] == [
        "legs", "upper_body", "_2d", "_"
    ]  # fmt: skip


def test_field_markers_are_the_ellipses_as_cylinders_in_the_papers_colours() -> None:
    # legs_field: a 0.5, b 0.4, e 0.6, a_out 1.0, b_out 0.5, e_out 0.8, z [0, 0.45];
    # each quadrant: F 0.5, obstacle at 1.0 m, bearing 0.1 rad, r_in 0.8, r_out 1.4
    arr = from_cdr(to_cdr(field_markers(sample_field())), "visualization_msgs/msg/MarkerArray")
    by = {(m.ns, m.id): m for m in arr.markers}
    inner, outer = by["legs", 0], by["legs", 1]
    assert inner.type == outer.type == 3  # CYLINDER
    # rear focus on f1: the centre a*e ahead of it, 2a long, 2b wide, over the band
    assert (inner.pose.position.x, inner.pose.position.z) == pytest.approx((0.3, 0.225))
    assert (inner.scale.x, inner.scale.y, inner.scale.z) == pytest.approx((1.0, 0.8, 0.45))
    assert outer.pose.position.x == pytest.approx(0.8)
    assert (outer.scale.x, outer.scale.y) == pytest.approx((2.0, 1.0))
    assert (inner.color.r, inner.color.g, inner.color.b) == pytest.approx(
        (230 / 255, 30 / 255, 30 / 255)
    )
    assert inner.color.a > outer.color.a > 0  # both transparent, the outer more so
    acting, rays = by["legs", 2], by["legs", 3]
    assert acting.type == 7 and len(acting.points) == 4  # SPHERE_LIST, one per quadrant
    p = acting.points[0]
    assert (p.x, p.y, p.z) == pytest.approx((math.cos(0.1), math.sin(0.1), 0.225))
    assert rays.type == 5 and len(rays.points) == 8  # LINE_LIST: r_in -> r_out per bearing
    assert (rays.points[0].x, rays.points[1].x) == pytest.approx(
        (0.8 * math.cos(0.1), 1.4 * math.cos(0.1))
    )
    text = by["force", 0]
    assert text.text == "dlaff3d  F FL 0.50 FR 0.25 RL 0.00 RR 0.00"
    assert all(m.header.frame_id == "base_link" and m.lifetime.nanosec > 0 for m in arr.markers)


def test_a_layer_without_an_acting_obstacle_deletes_its_points() -> None:
    from services.arbiter.dlaff import LayerField, QuadrantObstacle

    nan = float("nan")
    free = tuple(QuadrantObstacle(q, 0.0, nan, nan, nan, nan) for q in ("FL", "FR", "RL", "RR"))
    lf = LayerField("head", 1.0, 1.5, 0.25, 0.2, 0.2, 0.5, 0.3, 0.8, free)
    arr = field_markers(messages.field_msg(1, "dlaff3d", 1.0, 1.0, (0, 0, 0, 0), [lf]))
    by = {(m.ns, m.id): m for m in arr.markers}
    assert by["head", 2].action == by["head", 3].action == 2  # DELETE
    assert by["head", 0].action == 0 and by["head", 0].color.b == pytest.approx(1.0)


def test_the_damped_command_as_a_twist_by_hand() -> None:
    # left 0.30, right 0.57 m/s, track 0.54: v = 0.435 m/s, w = 0.27/0.54 = 0.5 rad/s
    assert wheels_to_twist(0.30, 0.57, 0.54) == pytest.approx((0.435, 0.5))
    ts = command_twist(command_msg(123 * MS, 0.30, 0.57), DRIVE.track)
    assert ts.__msgtype__ == TWIST_STAMPED and messages.stamp_ns(ts) == 123 * MS
    assert (ts.twist.linear.x, ts.twist.angular.z) == pytest.approx((0.435, 0.5), abs=1e-6)


@given(st.floats(-1.2, 1.2), st.floats(-1.6, 1.6))
def test_wheels_to_twist_inverts_the_kinematics(v: float, w: float) -> None:
    wd = kinematics(v, w, DRIVE.track)  # eqs 3-4
    assert wheels_to_twist(wd.left, wd.right, DRIVE.track) == pytest.approx((v, w), abs=1e-9)


# --- ROS 2 -> bus: cmd_vel as a joystick -------------------------------------------------


@given(st.floats(-1.2, 1.2), st.floats(-1.6, 1.6))
def test_a_twist_within_the_limits_is_the_demand_the_arbiter_maps_back(v: float, w: float) -> None:
    demand, clipped = twist_to_demand(v, w, DRIVE, "ros2:/cmd_vel")
    assert not clipped and demand.source == "ros2:/cmd_vel"
    assert joystick_to_body(demand, DRIVE) == pytest.approx((v, w), abs=1e-9)


@given(st.floats(-4.0, 4.0), st.floats(-5.0, 5.0))
def test_a_twist_past_the_limits_is_clipped_and_far_past_them_refused(v: float, w: float) -> None:
    far = abs(v) > 2 * DRIVE.max_speed or abs(w) > 2 * DRIVE.max_turn
    if far:
        with pytest.raises(BadCommand, match="limits"):
            twist_to_demand(v, w, DRIVE, "x")
        return
    demand, clipped = twist_to_demand(v, w, DRIVE, "x")
    assert clipped == (abs(v) > DRIVE.max_speed or abs(w) > DRIVE.max_turn)
    bv, bw = joystick_to_body(demand, DRIVE)
    assert abs(bv) <= DRIVE.max_speed and abs(bw) <= DRIVE.max_turn
    assert bv == pytest.approx(max(-1.2, min(1.2, v))) and bw == pytest.approx(
        max(-1.6, min(1.6, w))
    )


def test_the_cmd_vel_gate_stamps_goes_neutral_when_silent_and_counts_bad_input() -> None:
    gate = CmdVelGate(DRIVE, "ros2:/cmd_vel")
    t0 = 5_000 * MS
    first = gate.idle(t0)
    assert first is not None and first.speed == 0 and "no cmd_vel yet" in first.source
    demand, stamp = gate.take(to_cdr(twist_msg(0.6, -0.8)), False, t0)
    assert (demand.speed, demand.turn, stamp) == (0.5, -0.5, t0)  # a Twist: its arrival
    assert gate.idle(t0 + 149 * MS) is None  # fresh: the demand went out on arrival
    late = gate.idle(t0 + 150 * MS)
    assert late is not None and (late.speed, late.turn) == (0.0, 0.0)
    assert late.source == "ros2:/cmd_vel neutral: no cmd_vel for 150 ms"
    # a TwistStamped keeps its own stamp (the arbiter judges its age by it); 0 = unset
    ts = to_cdr(twist_msg(1.2, 0.0, t0 - 40 * MS))
    assert gate.take(ts, True, t0)[1] == t0 - 40 * MS
    assert gate.take(to_cdr(twist_msg(0.3, 0.0, 0)), True, t0)[1] == t0
    # bad input is counted and refused, never acted on
    for bad in (b"\x00\x01\x00\x00garbage", to_cdr(twist_msg(float("nan"), 0.0)),
                to_cdr(twist_msg(float("inf"), 0.0)), to_cdr(twist_msg(0.0, 1e30))):  # fmt: skip
        with pytest.raises(BadCommand):
            gate.take(bad, False, t0)
    with pytest.raises(BadCommand, match="not a geometry_msgs/msg/TwistStamped"):
        gate.take(to_cdr(twist_msg(0.1, 0.0)), True, t0)  # a Twist where a TwistStamped is due
    assert gate.counts == {"accepted": 3, "clipped": 0, "rejected": 5, "neutral": 2}


def test_cmd_vel_safe_follows_fresh_commands_only_and_is_zero_when_they_stop() -> None:
    safe = SafeCommand(DRIVE.track)
    t0 = 9_000 * MS
    assert safe.idle(t0)  # nothing yet: zero
    assert safe.take(command_msg(t0, 0.30, 0.57), t0 + 10 * MS) == pytest.approx((0.435, 0.5))
    assert not safe.idle(t0 + 150 * MS)
    assert safe.idle(t0 + 151 * MS)
    assert safe.take(command_msg(t0, 0.3, 0.3), t0 + 151 * MS) is None  # stale on arrival
    assert safe.take(command_msg(t0 + 60 * MS, 0.3, 0.3), t0) is None  # from the future
    assert safe.counts == {"followed": 1, "stale": 2, "zero": 2}


# --- settings ------------------------------------------------------------------------------


def test_settings_default_to_the_chairs_namespace_and_show_everything() -> None:
    s = BridgeSettings.parse({}, "chair0", "--set")
    assert s.namespace == "/forcefield/chair0" and s.domain_id is None
    assert s.discovery == "localhost" and s.inputs == {} and not s.cmd_vel
    assert set(s.to_ros) == {*PASSTHROUGH, "perception/layers", "arbiter/field", "arbiter/command"}
    assert s.bus_outputs() == ()
    m = BridgeSettings.parse({"cmd_vel": "/cmd_vel", "scan": "/scan"}, "c1", "x.yaml")
    assert m.bus_outputs() == ("sensors/scan", "joystick") and m.cmd_vel_safe == "/cmd_vel_safe"
    # what it publishes it does not also subscribe to (no loop), and it reads the command
    assert "joystick" not in m.bus_inputs() and "sensors/scan" not in m.bus_inputs()
    assert (
        "arbiter/command"
        in BridgeSettings.parse({"cmd_vel": "/c", "to_ros": "none"}, "c", "x").bus_inputs()
    )


@pytest.mark.parametrize(
    "options, words",
    [
        ({"scna": "/scan"}, ["x.yaml", "scna", "unknown"]),
        ({"namespace": "forcefield"}, ["namespace", "absolute"]),
        ({"domain_id": 300}, ["domain_id", "0..232"]),
        ({"discovery": "everywhere"}, ["discovery", "localhost"]),
        ({"to_ros": "sensors/scan,arbiter/cmd"}, ["to_ros", "arbiter/cmd"]),
        ({"cmd_vel": "/cmd vel"}, ["cmd_vel", "not a ROS 2 topic"]),
        ({"cmd_vel": "/a", "cmd_vel_safe": "/a"}, ["cmd_vel_safe", "feed itself"]),
        ({"stamped": "yes"}, ["stamped", "true or false"]),
    ],
)
def test_bad_settings_name_the_file_and_the_key(options: dict, words: list[str]) -> None:
    with pytest.raises(ConfigError) as exc:
        BridgeSettings.parse(options, "chair0", "x.yaml")
    assert all(w in str(exc.value) for w in words), str(exc.value)


@pytest.mark.parametrize("profile", ["ros2-sensors", "ros2-base", "ros2-sim"])
def test_the_ros2_stack_profiles_give_the_bridge_valid_settings_and_one_owner_per_topic(
    profile: str,
) -> None:
    from shared.config import load_yaml, parse_sets
    from tools.up import load_stack

    values = dict.fromkeys(("scenario", "driver", "assist", "record", "view_flag", "file"), "")
    specs = {s.name: s.args for s in load_stack(profile, values)}
    args = list(specs["ros2"])
    options: dict[str, Any] = {}
    if "--config" in args:
        options.update(load_yaml(REPO / args[args.index("--config") + 1]))
    options.update(parse_sets([a for i, a in enumerate(args) if i and args[i - 1] == "--set"]))
    s = BridgeSettings.parse(options, "chair0", profile)
    # what the bridge publishes on the bus, no other service of the profile publishes
    others = {"joystick": {"joystick"}, "sensors/scan": {"sim", "sensors"}, "motor/state": {"sim"}}
    for t in s.bus_outputs():
        assert not others.get(t, set()) & set(specs), (profile, t)
    if profile == "ros2-sensors":  # realsense2_camera's and rplidar_ros's default topics
        assert s.inputs == {
            "sensors/scan": "/scan",
            "sensors/depth": "/camera/camera/depth/image_rect_raw",
            "sensors/camera_info": "/camera/camera/depth/camera_info",
        }
        assert "sensors" not in specs and not s.cmd_vel
    else:
        assert (s.cmd_vel, s.cmd_vel_safe) == ("/cmd_vel", "/cmd_vel_safe")
        assert "joystick" not in specs
    if profile == "ros2-base":
        assert s.inputs["motor/state"] == "/odom" and not {"sim", "motor"} & set(specs)


def test_a_chair_id_that_is_no_ros_name_asks_for_a_namespace() -> None:
    with pytest.raises(ConfigError, match="namespace"):
        BridgeSettings.parse({}, "chair-1", "x")
    assert BridgeSettings.parse({"namespace": "/chair_1"}, "chair-1", "x").namespace == "/chair_1"


def test_timeouts_may_go_below_the_contract_never_past_it() -> None:
    p = Ros2Params()
    p.update({"cmd_vel_timeout": 0.1, "command_timeout": 0.05})
    for key in ("cmd_vel_timeout", "command_timeout"):
        with pytest.raises(ConfigError, match=key):
            p.update({key: STALE_S + 0.01})
    assert (p.cmd_vel_timeout, p.command_timeout) == (0.1, 0.05)


def test_without_the_extra_forcefield_ros2_says_how_to_install_it(tmp_path: Path) -> None:
    """rclpy made unimportable (as in a venv without the extra): exit 3 and the way out."""
    shadow = tmp_path / "rclpy"
    shadow.mkdir()
    (shadow / "__init__.py").write_text("raise ModuleNotFoundError(\"No module named 'rclpy'\")\n")
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "ros2"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert r.returncode == 3, r.stderr
    assert "pip install -e '.[ros2]'" in r.stderr and "make setup-ros2" in r.stderr
    # the rest of the project does not need it
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "ros2", "--help"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert r.returncode == 0 and "cmd_vel" in r.stdout
    assert set(OPTIONS) >= {"scan", "depth", "camera_info", "odom", "cmd_vel", "cmd_vel_safe"}


# --- real processes: a ROS 2 node on either side of the bridge ------------------------------

DEADLINE_S = 20.0  # generous: the tests wait for behaviour, they do not time it
LASERSCAN = "sensor_msgs/msg/LaserScan"


@pytest.fixture
def domain() -> int:
    """A ROS 2 domain of this test's own (topics carry the test's chair id as well)."""
    return 10 + (os.getpid() * 7 + free_port()) % 90


@pytest.fixture
def peer(tmp_path: Path, domain: int) -> Iterator[Any]:
    from tests.ros2_peer import Peer

    p = Peer(domain, tmp_path / "peer.log")
    try:
        yield p
    finally:
        p.close()


class Heard:
    """What the peer received, per ROS 2 topic, read from its event queue."""

    def __init__(self, peer: Any) -> None:
        self.peer = peer
        self.by_topic: dict[str, list[dict[str, Any]]] = {}

    def drain(self, timeout: float = 0.05) -> None:
        while (ev := self.peer.next(lambda e: e["ev"] == "msg", timeout)) is not None:
            self.by_topic.setdefault(ev["topic"], []).append(ev)
            timeout = 0.0

    def wait(
        self, cond: Callable[[], bool], what: str, stack: Stack, timeout: float = DEADLINE_S
    ) -> None:
        end = time.monotonic() + timeout
        while not cond():
            self.drain()
            for n, p in stack.procs.items():
                assert p.poll() is None, f"{n} exited with {p.returncode}:\n{stack.log(n)}"
            assert time.monotonic() < end, f"{what}: not within {timeout} s\n{stack.log('ros2')}"

    def last(self, topic: str) -> dict[str, Any] | None:
        got = self.by_topic.get(topic)
        return got[-1]["msg"] if got else None


class BusTap:
    """Decoded samples of some bus topics, each with its envelope."""

    def __init__(self, stack: Stack, topics: list[str]) -> None:
        self.lock = threading.Lock()
        self.got: dict[str, list[tuple[Any, messages.Envelope]]] = {t: [] for t in topics}
        self._subs = [stack.client().declare_subscriber(stack.key(t), self._on(t)) for t in topics]

    def _on(self, topic: str) -> Callable[[Any], None]:
        def cb(sample: Any) -> None:
            env = messages.Envelope.unpack(topic, sample.attachment.to_bytes())
            msg = messages.decode(topic, sample.payload.to_bytes())
            with self.lock:
                self.got[topic].append((msg, env))

        return cb

    def all(self, topic: str) -> list[tuple[Any, messages.Envelope]]:
        with self.lock:
            return list(self.got[topic])


def _stats(stack: Stack, service: str) -> dict[str, Any]:
    replies = list(stack.client().get(stack.key(f"stats/{service}"), timeout=2.0))
    assert replies and replies[0].ok is not None
    return json.loads(replies[0].ok.payload.to_bytes())


class BusFeed:
    """Puts samples on the bus every `period` s from a thread, as a service would."""

    def __init__(self, stack: Stack, make: dict[str, Callable[[int], Any]], period: float = 0.02):
        self.stack, self.make, self.period = stack, make, period
        self.sent: dict[str, list[int]] = {t: [] for t in make}
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self._src = os.urandom(16)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        s = self.stack.client()
        seq = 0
        while not self.stop.is_set():
            seq += 1
            now = time.time_ns()
            for topic, make in self.make.items():
                payload = messages.encode(topic, make(now))
                s.put(
                    self.stack.key(topic),
                    payload,
                    attachment=messages.Envelope(seq, now, self._src).pack(),
                )
                with self.lock:
                    self.sent[topic].append(now)
            self.stop.wait(self.period)

    def halt(self, topic: str) -> int:
        """Stops putting `topic`; returns the stamp of its last sample."""
        with self.lock:
            self.make = {t: m for t, m in self.make.items() if t != topic}
            return self.sent[topic][-1]

    def close(self) -> None:
        self.stop.set()
        self._thread.join(2.0)


def _stamp(msg: dict[str, Any]) -> int:
    s = msg["header"]["stamp"]
    return s["sec"] * 1_000_000_000 + s["nanosec"]


@needs_ros
@pytest.mark.slow
def test_ros2_sees_the_layers_markers_and_command_and_cmd_vel_is_guarded(
    stack: Stack, peer: Any, domain: int
) -> None:
    c = stack.chair_id
    ns = f"/forcefield/{c}"
    cmd_vel, safe = f"/{c}/cmd_vel", f"/{c}/cmd_vel_safe"
    stack.start("router")
    stack.start(
        "ros2", "--set", f"domain_id={domain}", "--set", f"cmd_vel={cmd_vel}",
        "--set", f"cmd_vel_safe={safe}", "--set", "stamped=true",
    )  # fmt: skip
    stack.wait_alive("ros2")
    tap = BusTap(stack, ["joystick"])
    topics = {
        f"{ns}/layers/legs": LASERSCAN,
        f"{ns}/layers/body": LASERSCAN,
        f"{ns}/layers/head": LASERSCAN,
        f"{ns}/field": "visualization_msgs/msg/MarkerArray",
        f"{ns}/command": TWIST_STAMPED,
        f"{ns}/motor/state": "nav_msgs/msg/Odometry",
        safe: TWIST_STAMPED,
    }
    for t, ty in topics.items():
        peer.sub(t, ty)
    heard = Heard(peer)
    from shared.types import Motion, Pose2D

    feed = BusFeed(
        stack,
        {
            "perception/layers": lambda now: messages.layers_msg(sample_layers(now)),
            "arbiter/field": sample_field,
            "arbiter/command": lambda now: command_msg(now, 0.30, 0.57),
            "motor/state": lambda now: messages.odometry(
                now, Pose2D(1.5, -2.0, 0.3), Motion(0.4, 0.1)
            ),
        },
    )
    try:
        heard.wait(lambda: all(heard.last(t) for t in topics), "every topic on ROS 2", stack)
        # the values ROS 2 sees are the bus's, NaN and +inf kept
        legs, body = heard.last(f"{ns}/layers/legs"), heard.last(f"{ns}/layers/body")
        assert math.isnan(legs["ranges"][0]) and legs["ranges"][1] == math.inf
        assert legs["ranges"][90] == 2.0 and legs["ranges"][91] == 1.5
        assert legs["angle_min"] == pytest.approx(math.radians(-179.0), abs=1e-6)
        assert body["ranges"][90] == 3.25 and legs["header"]["frame_id"] == "base_link"
        assert _stamp(legs) in feed.sent["perception/layers"]
        markers = {(m["ns"], m["id"]): m for m in heard.last(f"{ns}/field")["markers"]}
        assert markers["legs", 0]["scale"]["x"] == pytest.approx(1.0)
        assert markers["legs", 1]["pose"]["position"]["x"] == pytest.approx(0.8)
        assert len(markers["legs", 2]["points"]) == 4
        command = heard.last(f"{ns}/command")
        assert command["twist"]["linear"]["x"] == pytest.approx(0.435, abs=1e-6)
        assert command["twist"]["angular"]["z"] == pytest.approx(0.5, abs=1e-6)
        assert _stamp(command) in feed.sent["arbiter/command"]
        odom = heard.last(f"{ns}/motor/state")  # passed through unchanged
        assert (
            odom["pose"]["pose"]["position"]["x"] == 1.5
            and odom["twist"]["twist"]["linear"]["x"] == 0.4
        )
        # cmd_vel_safe: zero until the first command came, then the damped command
        heard.wait(lambda: heard.last(safe)["twist"]["linear"]["x"] != 0.0, "cmd_vel_safe", stack)
        assert heard.last(safe)["twist"]["linear"]["x"] == pytest.approx(0.435, abs=1e-6)
        assert heard.last(safe)["twist"]["angular"]["z"] == pytest.approx(0.5, abs=1e-6)

        # the arbiter stops: cmd_vel_safe goes to zero, never a command older than 150 ms
        last_cmd = feed.halt("arbiter/command")
        t_halt = time.time_ns()
        heard.wait(
            lambda: (
                sum(1 for e in heard.by_topic[safe] if _stamp(e["msg"]) > t_halt + 200 * MS) >= 5
            ),
            "zero cmd_vel_safe",
            stack,
        )
        for e in heard.by_topic[safe]:
            m = e["msg"]
            if _stamp(m) - last_cmd > STALE_S * 1e9:
                assert m["twist"]["linear"]["x"] == 0.0 and m["twist"]["angular"]["z"] == 0.0
        assert any(_stamp(e["msg"]) > last_cmd + 150 * MS for e in heard.by_topic[safe])

        # cmd_vel (TwistStamped) in: the joystick the arbiter maps back to v, w
        peer.pub("cmd", cmd_vel, TWIST_STAMPED, to_cdr(twist_msg(0.6, -0.8, 1)), 20, stamp=True)
        ours = f"ros2:{cmd_vel}"

        def driving() -> list[tuple[Any, messages.Envelope]]:
            return [(m, e) for m, e in tap.all("joystick") if m.header.frame_id == ours]

        heard.wait(lambda: len(driving()) >= 10, "joystick from cmd_vel", stack)
        for m, env in driving():
            assert list(m.axes) == pytest.approx([-0.5, 0.5])  # turn -0.8/1.6, speed 0.6/1.2
            stamp = messages.stamp_ns(m)
            assert stamp <= env.sent_ns  # the cmd_vel's own stamp, never a fresher one
        # hostile values: counted and ignored; the last good one ages out to neutral
        peer.set("cmd", to_cdr(twist_msg(float("nan"), 0.0, 1)))
        neutral = f"{ours} neutral: no cmd_vel for 150 ms"
        heard.wait(
            lambda: any(m.header.frame_id == neutral for m, _ in tap.all("joystick")),
            "neutral after the last good cmd_vel",
            stack,
        )
        stats = _stats(stack, "ros2")
        assert stats["cmd_vel"]["rejected"] > 0 and "not finite" in stats["cmd_vel_error"]
        assert stats["cmd_vel"]["accepted"] >= 10
        seq = [m.header.frame_id for m, _ in tap.all("joystick")]
        first_neutral = seq.index(neutral)
        assert all(f == neutral for f in seq[first_neutral:])  # nothing drove after it
        assert stack.procs["ros2"].poll() is None
    finally:
        feed.close()
    assert stack.stop("ros2") == 0


@needs_ros
@pytest.mark.slow
def test_a_second_joystick_source_is_refused(stack: Stack, domain: int) -> None:
    stack.start("router")
    stack.wait_alive("router")
    token = stack.client().liveliness().declare_token(stack.key("alive/joystick"))
    try:
        proc = stack.start("ros2", "--set", f"domain_id={domain}", "--set", "cmd_vel=/x/cmd_vel")
        assert proc.wait(DEADLINE_S) == 2
        log = stack.log("ros2")
        assert "joystick: already published" in log and "by joystick" in log
    finally:
        token.undeclare()


@needs_ros
@pytest.mark.slow
def test_ros2_sensor_drivers_feed_perception(stack: Stack, peer: Any, domain: int) -> None:
    """A LIDAR's LaserScan and a depth camera's Image + CameraInfo, published by a ROS 2
    node as rplidar_ros and realsense2_camera do, are the stack's sensors: perception sees
    the box room's wall 2.0 m ahead of f1 in the legs layer (depth camera) and the scan
    layer (LIDAR), and the bus carries the bytes the ROS 2 node sent."""
    from services.sim.raycast import Raycaster
    from tests.samples import POSE, box_room

    c = stack.chair_id
    ray = Raycaster(box_room(), CHAIR, scale=0.25)  # 160x120
    cam = ray.camera
    a_min, a_inc, _ = ray.scan_angles()
    lid = CHAIR.lidar
    ranges = ray.scan(POSE)
    depth = ray.depth_mm(POSE)
    topics = {
        "scan": f"/{c}/scan",
        "depth": f"/{c}/camera/camera/depth/image_rect_raw",
        "camera_info": f"/{c}/camera/camera/depth/camera_info",
    }
    stack.start("router")
    stack.start("ros2", "--set", f"domain_id={domain}", "--set", "to_ros=none",
                *[a for k, t in topics.items() for a in ("--set", f"{k}={t}")])  # fmt: skip
    stack.start("perception")
    tap = BusTap(stack, ["sensors/scan", "sensors/depth", "perception/layers"])
    stack.wait_alive("ros2", "perception")
    optical = "camera_depth_optical_frame"
    peer.pub("scan", topics["scan"], LASERSCAN, to_cdr(messages.scan_msg(
        1, ranges, a_min, a_inc, lid.range_min, lid.range_max, 1 / lid.rate_hz)), 20, stamp=True)  # fmt: skip
    peer.pub("depth", topics["depth"], "sensor_msgs/msg/Image",
             to_cdr(messages.depth_image_msg(1, depth, optical)), 15, stamp=True)  # fmt: skip
    peer.pub("info", topics["camera_info"], "sensor_msgs/msg/CameraInfo", to_cdr(
        messages.camera_info_msg(1, cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, optical)),
        15, stamp=True)  # fmt: skip

    def wall_ahead() -> bool:
        got = tap.all("perception/layers")
        if not got:
            return False
        lr = messages.layered_ranges(got[-1][0])
        ahead = int(round((0.0 - lr.angle_min) / lr.angle_increment))
        legs, scan = lr.layer("legs").ranges[ahead], lr.layer("scan").ranges[ahead]
        return bool(np.allclose([legs, scan], 2.0, atol=0.05))

    peer.sub(topics["scan"], LASERSCAN, limit=200)  # what the driver sends, as ROS 2 sees it
    heard = Heard(peer)
    heard.wait(wall_ahead, "perception sees the wall through ROS 2", stack)
    scan_msg, env = tap.all("sensors/scan")[-1]
    assert np.array_equal(scan_msg.ranges, ranges) and scan_msg.header.frame_id == "laser"
    # the driver's own stamps, not restamped: the scans on ROS 2 and on the bus are the same
    heard.drain()
    on_ros = {_stamp(e["msg"]) for e in heard.by_topic.get(topics["scan"], [])}
    on_bus = {messages.stamp_ns(m) for m, _ in tap.all("sensors/scan")}
    assert on_ros & on_bus, (sorted(on_ros)[-3:], sorted(on_bus)[-3:])
    img, _ = tap.all("sensors/depth")[-1]
    assert img.header.frame_id == optical and np.array_equal(messages.depth_array(img), depth)
    stats = _stats(stack, "ros2")
    assert all(stats["from_ros"][t] > 0 for t in topics.values())
    assert stats["topics"]["sensors/scan"]["published"] > 0


WALL_AHEAD = """\
name: wall-ahead
description: A walled 5 m x 4 m room; the chair 2 m from the east wall, facing it.
world: {size: [5.0, 4.0], walls: true}
obstacles: []
start: [3.0, 0.0, 0.0]
route: [[3.0, 0.0], [4.9, 0.0]]
goal: {center: [4.5, 0.0], radius: 0.2}
time_limit: 600
"""
WALL_X = 5.0  # the east wall's inner face


@needs_ros
@pytest.mark.slow
def test_cmd_vel_toward_a_wall_stops_before_contact_in_the_sim(
    stack: Stack, peer: Any, domain: int, tmp_path: Path
) -> None:
    """`forcefield up --profile ros2-sim`: a ROS 2 node drives /cmd_vel at 0.6 m/s toward
    a wall; cmd_vel_safe falls to zero and the simulated chair stops short of the wall,
    with no collision, while cmd_vel still asks for 0.6 m/s."""
    scenario = tmp_path / "wall-ahead.yaml"
    scenario.write_text(WALL_AHEAD)
    c = stack.chair_id
    cmd_vel, safe = f"/{c}/cmd_vel", f"/{c}/cmd_vel_safe"
    log = open(tmp_path / "up.log", "ab")  # noqa: SIM115 - closed below
    stack.procs["up"] = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "up", "--profile", "ros2-sim", "--chair-id", c,
         "--endpoint", stack.endpoint, "--record", "off", "--view", "off",
         "--scenario", str(scenario), "--assist", "dlaff3d", "--set", "sim.depth_scale=0.25",
         "--set", f"ros2.cmd_vel={cmd_vel}", "--set", f"ros2.cmd_vel_safe={safe}",
         "--duration", "120"],
        cwd=REPO, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
        env=dict(os.environ, ROS_DOMAIN_ID=str(domain)),
    )  # fmt: skip
    try:
        stack.wait_alive("sim", "perception", "arbiter", "motor", "ros2", timeout=60)
        tap = BusTap(stack, ["sim/events", "sim/truth"])
        peer.sub(safe, "geometry_msgs/msg/Twist")
        peer.pub("cmd", cmd_vel, "geometry_msgs/msg/Twist", to_cdr(twist_msg(0.6, 0.0)), 20)
        heard = Heard(peer)

        def v_safe(since_s: float = 0.0) -> list[float]:
            t = time.time_ns() - int(since_s * 1e9)
            return [
                e["msg"]["linear"]["x"]
                for e in heard.by_topic.get(safe, [])
                if not since_s or e["recv_ns"] >= t
            ]

        def truth(since_s: float) -> list[Any]:
            t = time.time_ns() - int(since_s * 1e9)
            return [m for m, _ in tap.all("sim/truth") if messages.stamp_ns(m) >= t]

        heard.wait(lambda: max(v_safe(), default=0.0) > 0.2, "the chair drives on", stack, 40)

        def stopped() -> bool:
            last = truth(1.0)
            recent = v_safe(0.5)
            return (
                len(last) > 20
                and max(abs(m.twist.twist.linear.x) for m in last) < 0.005
                and len(recent) > 5
                and max(abs(v) for v in recent) < 0.01
            )

        heard.wait(stopped, "cmd_vel_safe at zero and the chair at rest", stack, 60)
        x = tap.all("sim/truth")[-1][0].pose.pose.position.x
        front = max(p[0] for lp in CHAIR.layers for poly in lp.footprint for p in poly)
        collisions = [m for m, _ in tap.all("sim/events") if m.kind == "collision"]
        assert not collisions, [(m.layer, m.obstacle, m.where) for m in collisions]
        assert x + front < WALL_X, f"the front at {x + front:.3f} m, the wall at {WALL_X}"
        print(
            f"\nros2-sim: cmd_vel 0.6 m/s toward the wall; stopped {WALL_X - x - front:.3f} m short"
        )
    finally:
        peer.stop("cmd")
        log.close()
    assert stack.stop("up", timeout=20) == 0


@pytest.mark.slow
def test_the_ros2_identity_puts_what_it_takes_over_and_no_wheel_command(tmp_path: Path) -> None:
    """The two-host router's access control (deploy/zenoh/secure): `ros2` may put the
    joystick, the sensors and motor/state, never a wheel command nor the layers."""
    import zenoh

    from shared.bus import topic_of
    from tests.faults import secure

    files = secure.provision(tmp_path / "zenoh")
    stack = Stack(tmp_path)
    sessions: list[Any] = []
    try:
        stack.start("router", "--zenoh", str(files["router-chair"]))
        users = files["users-chair"]
        monitor = zenoh.open(
            secure.session_config(stack.endpoint, "monitor", secure.password(users, "monitor"))
        )
        sessions.append(monitor)
        got: set[str] = set()
        lock = threading.Lock()

        def on(s: Any) -> None:
            with lock:
                got.add(topic_of(stack.chair_id, str(s.key_expr)))

        sub = monitor.declare_subscriber(stack.key("**"), on)
        ros2 = zenoh.open(
            secure.session_config(stack.endpoint, "ros2", secure.password(users, "ros2"))
        )
        sessions.append(ros2)
        topics = ("joystick", "sensors/scan", "sensors/depth", "motor/state",
                  "arbiter/command", "motor/command", "perception/layers")  # fmt: skip
        deadline = time.monotonic() + DEADLINE_S
        while time.monotonic() < deadline and "joystick" not in got:
            for t in topics:
                ros2.put(stack.key(t), b"\0")
            time.sleep(0.05)
        time.sleep(0.3)
        sub.undeclare()
        assert got == {"joystick", "sensors/scan", "sensors/depth", "motor/state"}
    finally:
        for s in sessions:
            s.close()
        stack.close()


@pytest.mark.slow
def test_bench_puts_ros2_p99_beside_the_bus_p99_of_the_same_run() -> None:
    from tests.procs import forcefield

    r = forcefield("bench", "--json", "--only", "ros2", "--samples", "40", timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["bus_samples"] >= 36 and out["bus_p99_ms"] > 0  # the baseline ran too
    if ROS_MISSING is not None and not REQUIRED:
        assert "pip install -e '.[ros2]'" in out["ros2_skipped"] and "ros2_p99_ms" not in out
        return
    assert out["ros2_samples"] >= 36, out  # nearly every cmd_vel answered on cmd_vel_safe
    assert 0 < out["ros2_p50_ms"] <= out["ros2_p99_ms"]
    assert out["ros2_over_bus_p99"] == pytest.approx(
        out["ros2_p99_ms"] / out["bus_p99_ms"], abs=0.01
    )
    assert out["ros2_rmw"] == "rmw_fastrtps_cpp"
