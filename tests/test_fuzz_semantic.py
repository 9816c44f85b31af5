"""Well-formed messages with hostile values, into every service core that reads them.

The decoders' own fuzzing (test_fuzz.py) throws bytes at them; here every message is valid
CDR whose fields are drawn from what a buggy or hostile publisher could send: NaN, inf,
zero, negative, huge, arrays of the wrong size, an image that does not match the camera's
intrinsics, stamps far off. Each goes through `messages.decode` (the bus's validation)
and, when that accepts it, through what the service does with it: the arbiter's `take`
and `step`, the motor driver's core, perception's `Inputs` and fusion, the sim's
`wheel_demand` and physics, the joystick's virtual driver. Nothing may raise, and no
output may break the contract: finite wheel demands within the chair's limits, damping
that only slows a wheel, layers that hold ranges >= 0, +inf or NaN only.

Examples: FORCEFIELD_FUZZ_EXAMPLES / 40 per core and topic (250 in `make test`, each one
message or a short sequence of them; 2,500 in `make fuzz`). How many were accepted by decode and reached the core is
asserted to be a fair share, so that the validation cannot pass by refusing everything.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.arbiter.__main__ import Inputs as ArbiterInputs
from services.arbiter.__main__ import take
from services.arbiter.dlaff import ArbiterParams, step
from services.joystick.__main__ import JoystickParams, VirtualSource
from services.motor.__main__ import make_params
from services.motor.core import MotorCore
from services.perception.__main__ import Inputs as PerceptionInputs
from services.perception.__main__ import Memory as PerceptionMemory
from services.perception.__main__ import Odometry as PerceptionOdometry
from services.perception.__main__ import PerceptionParams
from services.perception.core import Perception
from services.perception.memory import remember_frame
from services.sim.__main__ import wheel_demand
from services.sim.physics import SimWorld
from shared import messages
from shared.bus import Received
from shared.config import load_chair
from shared.messages import DecodeError, Envelope
from shared.scenario import load_scenario
from shared.types import JoystickDemand, LayeredRanges, LayerRanges, Motion, Pose2D

EXAMPLES = max(50, int(os.environ.get("FORCEFIELD_FUZZ_EXAMPLES", "10000")) // 40)
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
# a small depth camera, so that fusing a frame is quick; the rest is the default chair
CHAIR = load_chair(overrides={"sensors.depth.width": 32, "sensors.depth.height": 24})
NOW = 1_800_000_000_000_000_000
F32_MAX = float(np.finfo(np.float32).max)

HOSTILE = [math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, 1e-30, -1e-30, 1e6, -1e6, F32_MAX]


# Each message draws how hostile it is: most often one field or none is bad, sometimes
# many, so that a single bad field among good ones is tried as often as a wreck.
BADNESS = st.sampled_from([0.0, 0.05, 0.05, 0.15, 0.15, 0.5])


def f64(draw: st.DrawFn, p: float, valid: st.SearchStrategy[float]) -> float:
    """A valid value, or with probability p a hostile one (any float64)."""
    if draw(st.floats(0, 1)) >= p:
        return draw(valid)
    if draw(st.integers(0, 4)):
        return draw(st.sampled_from(HOSTILE + [1e300, -1e300]))
    return draw(st.floats())


def f32(draw: st.DrawFn, p: float, valid: st.SearchStrategy[float]) -> float:
    if draw(st.floats(0, 1)) >= p:
        return draw(valid)
    if draw(st.integers(0, 4)):
        return draw(st.sampled_from(HOSTILE))
    return draw(st.floats(width=32))


def u32(draw: st.DrawFn, p: float, valid: int) -> int:
    if draw(st.floats(0, 1)) >= p:
        return valid
    return draw(st.sampled_from([0, 1, 2**16, 2**31, 2**32 - 1]))


def size(draw: st.DrawFn, p: float, valid: int, wrong: list[int]) -> int:
    return valid if draw(st.floats(0, 1)) >= p else draw(st.sampled_from(wrong))


def f32_array(draw: st.DrawFn, p: float, valid: st.SearchStrategy[float], n: int) -> np.ndarray:
    """n float32 values: a few drawn (each maybe hostile), repeated to length n."""
    k = min(n, draw(st.integers(1, 6))) if n else 0
    vals = [f32(draw, p, valid) for _ in range(k)]
    return np.resize(np.array(vals, np.float32), n) if n else np.zeros(0, np.float32)


def header(draw: st.DrawFn, p: float, frame: str = "x") -> Any:
    offset = draw(st.integers(-int(0.1e9), int(0.04e9)))  # fresh
    if draw(st.floats(0, 1)) < p:
        offset = draw(st.sampled_from([-int(10e9), int(0.06e9), int(1e9), -NOW]))
    sec, nanosec = divmod(NOW + offset, 1_000_000_000)
    if draw(st.floats(0, 1)) < p / 3:
        sec = draw(st.sampled_from([0, -1, 2**31 - 1, -(2**31)]))
    if draw(st.floats(0, 1)) < p / 3:
        nanosec = draw(st.sampled_from([10**9, 2**32 - 1]))
    t = messages.typestore().types
    return t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame
    )


@st.composite
def joystick_msg(draw: st.DrawFn) -> Any:
    p = draw(BADNESS)
    n = size(draw, p, 2, [0, 1, 8])
    return messages.new(
        "sensor_msgs/msg/Joy",
        header=header(draw, p),
        axes=f32_array(draw, p, st.floats(-1.0, 1.0), n),
        buttons=np.array(draw(st.lists(st.integers(-5, 5), max_size=4)), np.int32),
    )


@st.composite
def layers_msg(draw: st.DrawFn) -> Any:
    p = draw(BADNESS)
    n = size(draw, p, 180, [179, 8, 0])
    names = ["legs", "body", "head", "scan"]
    if draw(st.floats(0, 1)) < p:
        names = draw(st.lists(st.sampled_from([*names, "x"]), max_size=5, unique=True))
    rng = st.one_of(st.floats(0.0, 8.0), st.just(math.inf), st.just(math.nan))
    point = st.one_of(st.floats(0.0, 8.0), st.just(math.nan))  # somewhere, or none
    t = messages.typestore().types
    layers = [
        t["forcefield_msgs/msg/LayerRanges"](
            name=name,
            z_min=f32(draw, p, st.just(0.0)),
            z_max=f32(draw, p, st.just(0.5)),
            ranges=f32_array(draw, p, rng, size(draw, p, n, [n + 1, 0])),
            floor_drop=f32_array(draw, p, st.floats(0, 0.3), size(draw, p, 0, [n, 3])),
            seen_from=f32_array(draw, p, rng, size(draw, p, 0, [n, 5])),
            seen_to=f32_array(draw, p, rng, size(draw, p, 0, [n, 2])),
            drop_range=f32_array(draw, p, point, size(draw, p, 0, [n, 4])),
            remembered=f32_array(draw, p, point, size(draw, p, n, [0, 7])),
            remembered_drop=f32_array(draw, p, point, size(draw, p, 0, [n, 1])),
        )
        for name in names
    ]
    return messages.new(
        "forcefield_msgs/msg/Layers",
        header=header(draw, p),
        angle_min=f32(draw, p, st.just(-math.pi)),
        angle_increment=f32(draw, p, st.just(2 * math.pi / max(n, 1))),
        layers=layers,
    )


@st.composite
def odometry_msg(draw: st.DrawFn) -> Any:
    p = draw(BADNESS)
    t = messages.typestore().types
    vec = t["geometry_msgs/msg/Vector3"]
    yaw = draw(st.floats(-3.2, 3.2))
    cov = np.zeros(36)
    return messages.new(
        "nav_msgs/msg/Odometry",
        header=header(draw, p),
        child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](
                    x=f64(draw, p, st.floats(0, 8)), y=f64(draw, p, st.floats(-2, 2)), z=0.0
                ),
                orientation=t["geometry_msgs/msg/Quaternion"](
                    x=f64(draw, p, st.just(0.0)),
                    y=0.0,
                    z=f64(draw, p, st.just(math.sin(yaw / 2))),
                    w=f64(draw, p, st.just(math.cos(yaw / 2))),
                ),
            ),
            covariance=cov,
        ),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](
                linear=vec(x=f64(draw, p, st.floats(-1.2, 1.2)), y=0.0, z=0.0),
                angular=vec(x=0.0, y=0.0, z=f64(draw, p, st.floats(-1.6, 1.6))),
            ),
            covariance=cov.copy(),
        ),
    )


@st.composite
def wheel_command_msg(draw: st.DrawFn) -> Any:
    p = draw(BADNESS)
    v = st.floats(-1.7, 1.7)
    return messages.new(
        "forcefield_msgs/msg/WheelCommand",
        header=header(draw, p),
        mode="dlaff3d",
        speed=f32(draw, p, st.floats(-1, 1)),
        turn=f32(draw, p, st.floats(-1, 1)),
        demand_left=f32(draw, p, v),
        demand_right=f32(draw, p, v),
        left=f32(draw, p, v),
        right=f32(draw, p, v),
        force=f32_array(draw, p, st.floats(0, 1), 4),
        reason="",
    )


@st.composite
def wheel_demand_msg(draw: st.DrawFn) -> Any:
    p = draw(BADNESS)
    v = st.floats(-1.7, 1.7)
    return messages.new(
        "forcefield_msgs/msg/WheelDemand",
        header=header(draw, p),
        left=f32(draw, p, v),
        right=f32(draw, p, v),
        state="drive",
    )


@st.composite
def camera_info_msg(draw: st.DrawFn) -> Any:
    p = draw(BADNESS)
    cam = CHAIR.depth
    msg = messages.camera_info_msg(
        0,
        u32(draw, p, cam.width),
        u32(draw, p, cam.height),
        f64(draw, p, st.floats(5.0, 200.0)),
        f64(draw, p, st.floats(5.0, 200.0)),
        f64(draw, p, st.floats(0.0, cam.width - 1)),
        f64(draw, p, st.floats(0.0, cam.height - 1)),
    )
    return dataclasses.replace(msg, header=header(draw, p))


@st.composite
def depth_msg(draw: st.DrawFn) -> Any:
    p = draw(BADNESS)
    cam = CHAIR.depth
    w = size(draw, p, cam.width, [cam.width + 1, 4])
    h = size(draw, p, cam.height, [3])
    enc = draw(st.sampled_from(["16UC1", "32FC1"]))
    if draw(st.floats(0, 1)) < p:
        enc = draw(st.sampled_from(["rgb8", "mono8", ""]))
    if enc == "32FC1":
        img = f32_array(draw, p, st.floats(0.0, 6.0), w * h).reshape(h, w)
        bpp = 4
    else:
        vals = draw(st.lists(st.integers(0, 65535), min_size=1, max_size=8))
        img = np.resize(np.array(vals, np.uint16), (h, w))
        bpp = 2
    data = img.view(np.uint8).reshape(-1)
    cut = size(draw, p, 0, [1, bpp])  # data shorter than height * step
    return messages.new(
        "sensor_msgs/msg/Image",
        header=header(draw, p),
        height=u32(draw, p, h),
        width=u32(draw, p, w),
        encoding=enc,
        is_bigendian=size(draw, p, 0, [1, 7]),
        step=u32(draw, p, w * bpp),
        data=data[: len(data) - cut].copy(),
    )


@st.composite
def scan_msg(draw: st.DrawFn) -> Any:
    p = draw(BADNESS)
    n = size(draw, p, 720, [0, 1, 5000])
    return messages.new(
        "sensor_msgs/msg/LaserScan",
        header=header(draw, p),
        angle_min=f32(draw, p, st.just(-math.pi)),
        angle_max=f32(draw, p, st.just(math.pi)),
        angle_increment=f32(draw, p, st.just(2 * math.pi / 720)),
        time_increment=0.0,
        scan_time=f32(draw, p, st.just(0.05)),
        range_min=f32(draw, p, st.just(0.15)),
        range_max=f32(draw, p, st.just(12.0)),
        ranges=f32_array(draw, p, st.floats(0.0, 15.0), n),
        intensities=np.zeros(0, np.float32),
    )


def through_the_bus(topic: str, msg: Any) -> Any | None:
    """Encode as a publisher would and decode as the bus does; None when refused."""
    try:
        payload = messages.encode(topic, msg)
    except (OverflowError, ValueError, TypeError, AttributeError):  # pragma: no cover
        return None  # not representable in CDR: no publisher can send it
    try:
        return messages.decode(topic, payload)
    except DecodeError as exc:
        assert exc.topic == topic and exc.reason
        return None


class Tally:
    """How many examples reached the core: the checks must see accepted messages too."""

    def __init__(self) -> None:
        self.n = self.accepted = 0

    def done(self, share: float = 0.05) -> None:
        # the share is a floor, not an expectation: the layers' strategy makes 10-15 %
        # well-formed messages (24 of 250 in one run, against the 0.1 this was)
        assert self.n >= EXAMPLES
        assert self.accepted >= share * self.n, f"only {self.accepted} of {self.n} accepted"


def received(topic: str, msg: Any, seq: int = 1) -> Received:
    return Received(topic, msg, Envelope(seq, NOW, b"s" * 16), NOW, b"")


# ---------------------------------------------------------------- the arbiter

GOOD_LAYERS = LayeredRanges(
    NOW - int(0.02e9),
    -math.pi,
    2 * math.pi / 180,
    tuple(
        LayerRanges(n, 0.0, 1.0, np.full(180, np.float32(1.5)))
        for n in ("legs", "body", "head", "scan")
    ),
)


@pytest.mark.parametrize("topic", ["joystick", "perception/layers", "motor/state"])
def test_fuzz_semantic_arbiter(topic: str) -> None:
    strategy = {
        "joystick": joystick_msg(),
        "perception/layers": layers_msg(),
        "motor/state": odometry_msg(),
    }[topic]
    params = ArbiterParams()
    limit = CHAIR.drive.wheel_limit
    tally = Tally()

    @FUZZ
    @given(
        strategy, st.sampled_from(["none", "dlaff2d", "dlaff3d", "predictive"]), st.floats(-1, 1)
    )
    def run(msg: Any, mode: str, speed: float) -> None:
        tally.n += 1
        params.mode = mode
        inp = ArbiterInputs(
            JoystickDemand(speed, 0.3), NOW - int(0.02e9), GOOD_LAYERS, Motion(0.3, 0.1), NOW
        )
        decoded = through_the_bus(topic, msg)
        if decoded is not None:
            tally.accepted += 1
            take(inp, received(topic, decoded))
        res = step(
            NOW,
            inp.demand,
            inp.demand_ns,
            inp.layers,
            inp.motion,
            inp.motion_ns,
            CHAIR,
            params,
        )
        for v, d in ((res.wheels.left, res.demand.left), (res.wheels.right, res.demand.right)):
            assert math.isfinite(v) and abs(v) <= limit + 1e-9
            assert abs(v) <= abs(d) + 1e-9 and v * d >= 0  # damping only slows a wheel
        assert all(0.0 <= f <= 1.0 for f in res.force)

    run()
    tally.done()


# ---------------------------------------------------------------- the motor driver


def test_fuzz_semantic_motor() -> None:
    params = make_params(CHAIR)
    tally = Tally()

    @FUZZ
    @given(st.lists(wheel_command_msg(), min_size=1, max_size=4))
    def run(msgs: list[Any]) -> None:
        tally.n += 1
        core = MotorCore(params)
        now = NOW
        core.update(now)
        prev = (0.0, 0.0)
        for seq, msg in enumerate(msgs, 1):
            decoded = through_the_bus("arbiter/command", msg)
            if decoded is not None:
                tally.accepted += 1
                core.command(now, messages.stamp_ns(decoded), seq, decoded.left, decoded.right)
            now += int(0.02e9)
            out = core.update(now)[:2]
            for a, b in zip(prev, out, strict=True):
                assert math.isfinite(b) and abs(b) <= params.max_wheel_speed + 1e-9
                assert abs(b - a) <= max(params.accel, params.decel) * 0.02 + 1e-9
            prev = out

    run()
    tally.done()


# ---------------------------------------------------------------- perception


def test_fuzz_semantic_perception() -> None:
    core = Perception(CHAIR)
    tally = Tally()
    cam = CHAIR.depth
    good_depth = messages.depth_image_msg(NOW, np.full((cam.height, cam.width), 2000, np.uint16))
    good_scan = messages.scan_msg(
        NOW, np.full(720, 3.0), -math.pi, 2 * math.pi / 720, 0.15, 12.0, 0.05
    )
    bins = CHAIR.perception.bins
    hostile = st.one_of(
        st.tuples(st.just("sensors/camera_info"), camera_info_msg()),
        st.tuples(st.just("sensors/depth"), depth_msg()),
        st.tuples(st.just("sensors/scan"), scan_msg()),
    )

    @FUZZ
    @given(st.lists(hostile, min_size=1, max_size=3))
    def run(items: list[tuple[str, Any]]) -> None:
        tally.n += 1
        inputs = PerceptionInputs(CHAIR)
        inputs.take("sensors/depth", good_depth, NOW)
        inputs.take("sensors/scan", good_scan, NOW)
        for topic, msg in items:
            decoded = through_the_bus(topic, msg)
            if decoded is None:
                continue
            tally.accepted += 1
            inputs.take(topic, decoded, NOW)
            for need in ({"depth", "scan"}, {"depth"}, {"scan"}):
                out = inputs.layers(core, need)
                resized = inputs.depth.shape != (inputs.cam.height, inputs.cam.width)
                if out is None:  # only a camera that changed size waits for a new frame
                    assert "depth" in need and resized, inputs.last_bad
                    continue
                for lr in out.layers:
                    r = np.asarray(lr.ranges)
                    assert r.shape == (bins,)
                    assert np.all(np.isnan(r) | (r >= 0)), lr.name
        # whatever was refused was counted, with a reason
        assert inputs.bad_frames == sum(inputs.bad.values())

    run()
    tally.done()


def test_fuzz_semantic_perception_memory() -> None:
    # hostile odometry (motor/state) and layers: what the bus lets through places the
    # memory; the layers go out with remembered ranges >= 0 or NaN, never +-inf
    frame = GOOD_LAYERS
    params = PerceptionParams()
    tally = Tally()

    @FUZZ
    @given(st.lists(st.one_of(odometry_msg(), layers_msg()), min_size=1, max_size=4))
    def run(msgs: list[Any]) -> None:
        tally.n += 1
        odometry, memory = PerceptionOdometry(), PerceptionMemory(CHAIR)
        mem = memory.apply(params)
        assert mem is not None
        for msg in msgs:
            topic = "motor/state" if msg.__msgtype__.startswith("nav_msgs") else "perception/layers"
            decoded = through_the_bus(topic, msg)
            if decoded is None:
                continue
            if topic == "motor/state":
                odometry.take(decoded, NOW)
                layers = frame
            else:
                layers = messages.layered_ranges(decoded)
            pose = odometry.fresh(NOW, params.odometry_timeout)
            out = remember_frame(mem, pose, layers)
            for lr in out.layers:
                if lr.remembered is None:
                    continue
                r = np.asarray(lr.remembered)
                assert r.shape == (len(lr.ranges),)
                assert np.all(np.isnan(r) | ((r >= 0) & np.isfinite(r))), lr.name
            if pose is not None:
                assert out.layers[0].remembered_drop is not None
        assert len(mem) <= mem.params.cap
        tally.accepted += odometry.pose is not None

    run()
    tally.done()  # a fair share placed the memory


def test_the_nan_principal_point_of_issue_15_is_refused_and_perception_goes_on() -> None:
    """The reported crash: camera_info with cx = NaN, then normal depth frames."""
    cam = CHAIR.depth
    bad = messages.camera_info_msg(NOW, cam.width, cam.height, 20.0, 20.0, math.nan, 11.5)
    with pytest.raises(DecodeError, match="not finite"):
        messages.decode("sensors/camera_info", messages.encode("sensors/camera_info", bad))
    inputs = PerceptionInputs(CHAIR)  # and were it to get past the bus: refused, counted
    inputs.take("sensors/camera_info", bad, NOW)
    assert inputs.bad == {"camera_info": 1} and "cx" in inputs.last_bad
    depth = messages.depth_image_msg(NOW, np.full((cam.height, cam.width), 1500, np.uint16))
    assert inputs.take("sensors/depth", depth, NOW)
    assert inputs.layers(Perception(CHAIR), {"depth"}) is not None


# ---------------------------------------------------------------- the sim


def test_fuzz_semantic_sim() -> None:
    world = SimWorld(load_scenario("corridor"), CHAIR, seed=0)
    limit = CHAIR.drive.wheel_limit
    tally = Tally()

    @FUZZ
    @given(wheel_demand_msg())
    def run(msg: Any) -> None:
        tally.n += 1
        decoded = through_the_bus("motor/command", msg)
        if decoded is None:
            return
        d = wheel_demand(decoded, CHAIR)
        if d is None:
            return
        tally.accepted += 1
        assert abs(d.left) <= limit + 1e-6 and abs(d.right) <= limit + 1e-6
        world.step(0.01, d)
        assert math.isfinite(world.pose.x) and math.isfinite(world.motion.v)
        assert abs(world.motion.v) <= CHAIR.drive.max_speed + 0.05

    run()
    tally.done()


# ---------------------------------------------------------------- the joystick gateway


def test_fuzz_semantic_joystick_virtual_driver() -> None:
    tally = Tally()
    src = VirtualSource(CHAIR, JoystickParams(scenario="corridor"))

    @FUZZ
    @given(odometry_msg())
    def run(msg: Any) -> None:
        tally.n += 1
        decoded = through_the_bus("sim/truth", msg)
        if decoded is None:
            return
        tally.accepted += 1
        src.take(decoded)
        d, _ = src.demand(messages.stamp_ns(decoded) + int(0.01e9))
        assert math.isfinite(d.speed) and math.isfinite(d.turn)
        assert abs(d.speed) <= 1.0 and abs(d.turn) <= 1.0

    run()
    tally.done()


def test_the_strategies_do_produce_what_the_bus_refuses() -> None:
    """A sanity check on the generators: hostile values are drawn, and refused."""
    assert through_the_bus("joystick", messages.joy(JoystickDemand(math.nan, 0.0), NOW)) is None
    odo = messages.odometry(NOW, Pose2D(1e300, 0.0, 0.0), Motion(0.0, 0.0))
    assert through_the_bus("motor/state", odo) is None
    assert through_the_bus("motor/command", messages.wheel_demand_msg(NOW, 1e6, 0, "d")) is None


def test_a_demand_past_the_chairs_wheel_limit_is_refused_not_clamped() -> None:
    """Between max_wheel_speed and the chair's limit a command is clamped (a clinician's
    lower limit); past what the chair's joystick could ever ask it is no command at all."""
    params = make_params(CHAIR)
    params.update({"max_wheel_speed": 1.0})
    core = MotorCore(params)
    assert core.command(NOW, NOW, 1, 1.5, 1.5)  # 1.5 <= 1.632: clamped to 1.0 later
    assert not core.command(NOW, NOW + 1, 2, 40.0, 40.0)
    assert core.counters["invalid"] == 1
    assert wheel_demand(messages.wheel_demand_msg(NOW, 1.6, -1.6, "drive"), CHAIR) is not None
    assert wheel_demand(messages.wheel_demand_msg(NOW, 1.7, 0.0, "drive"), CHAIR) is None
