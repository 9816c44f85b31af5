"""The one module that owns message types, encoding and decoding.

Messages are ROS 2 interface types encoded as CDR by rosbags' type store: standard types
where they exist (Joy, Image, CameraInfo, LaserScan, Odometry) and project types from
the `.msg` files beside this module (package `forcefield_msgs`). The bytes on the bus
are what a ROS 2 node would publish, so the recorder writes them unchanged with
`ros2msg` schemas and a bridge over rmw_zenoh needs no re-encoding.

Every sample also carries a small attachment, modelled on rmw_zenoh's: a sequence
number, the publisher's send time and a 16-byte source id. A payload or attachment that
does not decode, or decodes to values no consumer may act on, raises DecodeError.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from shared.types import (
    QUADRANTS,
    JoystickDemand,
    LayeredRanges,
    LayerRanges,
    Motion,
    Pose2D,
)

MSG_DIR = Path(__file__).parent / "msg"
PROJECT_PACKAGE = "forcefield_msgs"

TOPICS: dict[str, str] = {
    "joystick": "sensor_msgs/msg/Joy",
    "sensors/depth": "sensor_msgs/msg/Image",
    "sensors/camera_info": "sensor_msgs/msg/CameraInfo",
    "sensors/scan": "sensor_msgs/msg/LaserScan",
    "motor/state": "nav_msgs/msg/Odometry",
    "motor/command": f"{PROJECT_PACKAGE}/msg/WheelDemand",
    "sim/truth": "nav_msgs/msg/Odometry",
    "sim/events": f"{PROJECT_PACKAGE}/msg/SimEvent",
    "perception/layers": f"{PROJECT_PACKAGE}/msg/Layers",
    "arbiter/command": f"{PROJECT_PACKAGE}/msg/WheelCommand",
    "arbiter/field": f"{PROJECT_PACKAGE}/msg/Field",
    "clock": "rosgraph_msgs/msg/Clock",
}

# Further depth cameras of a chair (shared/config.py: sensors.depth as a list): the first
# camera keeps sensors/depth and sensors/camera_info, camera <name> after it publishes on
# sensors/depth/<name> and sensors/camera_info/<name> (`depth_topics`).
CAMERA_TOPIC_PREFIXES: dict[str, str] = {
    "sensors/depth/": "sensor_msgs/msg/Image",
    "sensors/camera_info/": "sensor_msgs/msg/CameraInfo",
}

ATTACHMENT = struct.Struct("<Qq16s")
MAX_IMAGE_BYTES = 16 * 2**20  # 2048 x 2048 32FC1, 1920 x 1080 at either depth encoding
MAX_BEAMS = 100_000
MAX_BINS = 3_600
MAX_LAYERS = 16

KIB, MIB = 2**10, 2**20
# The largest payload of each topic (bytes, the CDR of the largest message that passes
# validation, with room for its strings): the router drops bigger ones (low_pass_filter in
# deploy/zenoh/*router*.json5) and the bus layer drops and counts what still arrives, before
# copying it (`Bus`, stats `oversized`). Keys that are no topic get MAX_OTHER_PAYLOAD.
MAX_PAYLOAD: dict[str, int] = {
    "joystick": 4 * KIB,
    "sensors/depth": MAX_IMAGE_BYTES + 4 * KIB,
    "sensors/camera_info": 64 * KIB,
    "sensors/scan": 2 * 4 * MAX_BEAMS + 4 * KIB,
    "motor/state": 4 * KIB,
    "motor/command": 4 * KIB,
    "sim/truth": 4 * KIB,
    "sim/events": 4 * KIB,
    # ranges and seven optional arrays per bin (LayerRanges.msg), float32
    "perception/layers": MAX_LAYERS * 8 * 4 * MAX_BINS + 64 * KIB,
    "arbiter/command": 4 * KIB,
    "arbiter/field": 64 * KIB,
    "clock": 4 * KIB,
}
MAX_QUERY_PAYLOAD = 64 * KIB  # a parameter change
MAX_REPLY_PAYLOAD = 1 * MIB  # parameters, stats
MAX_OTHER_PAYLOAD = 1 * MIB  # anything else under forcefield/** (what the recorder takes)
MAX_ATTACHMENT = 64  # the envelope is ATTACHMENT.size (32) bytes


def max_payload(topic: str) -> int:
    """A further camera's topics (sensors/depth/<name>) have the first camera's limits."""
    if topic not in MAX_PAYLOAD and known_topic(topic):
        topic = topic[: topic.rindex("/")]
    return MAX_PAYLOAD.get(topic, MAX_OTHER_PAYLOAD)


class DecodeError(ValueError):
    """A payload on `topic` could not be decoded or failed validation."""

    def __init__(self, topic: str, reason: str) -> None:
        super().__init__(f"{topic}: {reason}")
        self.topic = topic
        self.reason = reason


class UnknownTopic(KeyError):
    pass


@dataclass(frozen=True)
class Envelope:
    """The attachment of every sample: who sent it, in what order, when."""

    seq: int
    sent_ns: int
    source: bytes = b"\0" * 16

    def pack(self) -> bytes:
        return ATTACHMENT.pack(self.seq, self.sent_ns, self.source.ljust(16, b"\0")[:16])

    @classmethod
    def unpack(cls, topic: str, raw: bytes | None) -> Envelope:
        if raw is None:
            raise DecodeError(topic, "no attachment (sequence number and stamp)")
        if len(raw) != ATTACHMENT.size:
            raise DecodeError(topic, f"attachment is {len(raw)} bytes, expected {ATTACHMENT.size}")
        seq, sent, src = ATTACHMENT.unpack(raw)
        return cls(seq, sent, src)


# Earlier layouts of perception/layers, newest first, so that recordings made before a
# field was added still decode (the missing fields as empty arrays): CDR has no field
# names on the wire, so bytes of an older layout fail to decode as the current one (or
# fail its checks) and are tried against these. Never published, never in a schema.
_LAYER_FIELDS_BEFORE = {
    # before drop_range, remembered and remembered_drop (issue 14)
    "LayerRangesSeen": "float32[] floor_drop\nfloat32[] seen_from\nfloat32[] seen_to\n",
    # before seen_from and seen_to (issue 13)
    "LayerRangesFloor": "float32[] floor_drop\n",
}
LEGACY_LAYERS = tuple(
    f"{PROJECT_PACKAGE}/msg/Layers{n[len('LayerRanges') :]}" for n in _LAYER_FIELDS_BEFORE
)
_LAYER_ARRAYS = (
    "floor_drop", "seen_from", "seen_to", "drop_range", "remembered", "remembered_drop"
)  # fmt: skip
_RANGES = ("seen_from", "seen_to", "drop_range", "remembered", "remembered_drop")
_POINT_RANGES = ("drop_range", "remembered", "remembered_drop")  # +inf means nothing here


@cache
def typestore():
    """The ROS 2 (Jazzy) type store with the project's types registered (and the earlier
    layouts of perception/layers, `LEGACY_LAYERS`)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for path in sorted(MSG_DIR.glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{PROJECT_PACKAGE}/msg/{path.stem}"))
    for name, arrays in _LAYER_FIELDS_BEFORE.items():
        layer = f"{PROJECT_PACKAGE}/msg/{name}"
        head = "string name\nfloat32 z_min\nfloat32 z_max\nfloat32[] ranges\n"
        types.update(get_types_from_msg(head + arrays, layer))
        types.update(
            get_types_from_msg(
                "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_increment\n"
                f"{name}[] layers\n",
                f"{PROJECT_PACKAGE}/msg/Layers{name[len('LayerRanges') :]}",
            )
        )
    store.register(types)
    return store


def msg_type(topic: str) -> str:
    try:
        return TOPICS[topic]
    except KeyError:
        for prefix, typename in CAMERA_TOPIC_PREFIXES.items():
            name = topic[len(prefix) :]
            if topic.startswith(prefix) and name and "/" not in name:
                return typename
        raise UnknownTopic(
            f"{topic}: not a forcefield topic (known: {', '.join(TOPICS)},"
            " sensors/depth/<camera>, sensors/camera_info/<camera>)"
        ) from None


def known_topic(topic: str) -> bool:
    try:
        msg_type(topic)
    except UnknownTopic:
        return False
    return True


def depth_topics(index: int, name: str) -> tuple[str, str]:
    """(image topic, camera_info topic) of the chair's `index`-th depth camera `name`."""
    if index == 0:
        return "sensors/depth", "sensors/camera_info"
    return f"sensors/depth/{name}", f"sensors/camera_info/{name}"


def new(typename: str, **fields: Any) -> Any:
    """Build a message of `typename` (e.g. 'sensor_msgs/msg/Joy') from its fields."""
    return typestore().types[typename](**fields)


def encode(topic: str, msg: Any) -> bytes:
    typename = msg_type(topic)
    if msg.__msgtype__ != typename:
        raise TypeError(f"{topic}: expected {typename}, got {msg.__msgtype__}")
    return bytes(typestore().serialize_cdr(msg, typename))


def decode(topic: str, payload: bytes | memoryview) -> Any:
    """Decode and validate; any failure is a DecodeError naming the topic."""
    typename = msg_type(topic)
    try:
        return _decode_as(topic, typename, payload)
    except DecodeError:
        if typename != TOPICS["perception/layers"]:
            raise
        for legacy in LEGACY_LAYERS:
            try:
                return _upgrade_layers(_decode_as(topic, legacy, payload, typename))
            except DecodeError:
                continue
        raise


def _decode_as(
    topic: str, typename: str, payload: bytes | memoryview, checked_as: str | None = None
) -> Any:
    try:
        msg = typestore().deserialize_cdr(payload, typename)
    except Exception as exc:  # noqa: BLE001 - a decoder of foreign bytes must not crash
        raise DecodeError(topic, f"not a valid {typename}: {type(exc).__name__}: {exc}") from None
    _validate(topic, checked_as or typename, msg)
    return msg


def _upgrade_layers(msg: Any) -> Any:
    """A perception/layers message of an earlier layout as the current type, the fields
    it did not have empty."""
    empty = np.zeros(0, np.float32)
    types = typestore().types
    return new(
        TOPICS["perception/layers"],
        header=msg.header,
        angle_min=msg.angle_min,
        angle_increment=msg.angle_increment,
        layers=[
            types[f"{PROJECT_PACKAGE}/msg/LayerRanges"](
                name=lr.name,
                z_min=lr.z_min,
                z_max=lr.z_max,
                ranges=lr.ranges,
                **{a: getattr(lr, a, empty) for a in _LAYER_ARRAYS},
            )
            for lr in msg.layers
        ],
    )


def schema(typename: str) -> tuple[str, str]:
    """(`ros2msg` schema text with its dependencies, RIHS01 type hash)."""
    store = typestore()
    text, _ = store.generate_msgdef(typename, ros_version=2)
    return text, store.hash_rihs01(typename)


# --- validation: values that no consumer may act on are rejected at the bus ------------
#
# Every field a service uses is checked here, once, for every subscriber: NaN and inf
# where a number is needed, zero and negative sizes, counts that disagree, and values no
# wheelchair, sensor or clock can produce (PLAUSIBLE). What depends on a service's own
# configuration (the chair's wheel limit, the camera a depth image must match) is checked
# by that service, and counted there too.

PLAUSIBLE_SPEED = 50.0  # m/s: no wheel, body or measured speed of a wheelchair is faster
PLAUSIBLE_TURN = 50.0  # rad/s
PLAUSIBLE_POSITION = 1e6  # m from the odometry origin or the world's
PLAUSIBLE_RANGE = 1000.0  # m: no LIDAR's range_max is longer
MAX_IMAGE_SIDE = 16384  # pixels


def _finite(topic: str, name: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise DecodeError(topic, f"{name} is not finite ({v})")


def _within(topic: str, name: str, limit: float, *values: float) -> None:
    _finite(topic, name, *values)
    for v in values:
        if abs(v) > limit:
            raise DecodeError(topic, f"{name} {v:g} is beyond any wheelchair's (|x| <= {limit:g})")


def _stamp(topic: str, msg: Any) -> None:
    header = getattr(msg, "header", None)
    if header is not None and not 0 <= header.stamp.nanosec < 1_000_000_000:
        raise DecodeError(topic, f"stamp nanosec {header.stamp.nanosec} is not below 1e9")


def _validate(topic: str, typename: str, msg: Any) -> None:
    _stamp(topic, msg)
    if typename == "sensor_msgs/msg/Joy":
        if len(msg.axes) < 2:
            raise DecodeError(topic, f"Joy needs 2 axes (turn, speed), got {len(msg.axes)}")
        _finite(topic, "axes", *msg.axes[:2])
        if np.any(np.abs(msg.axes[:2]) > 1.0 + 1e-6):
            raise DecodeError(topic, f"axes outside [-1, 1]: {list(msg.axes[:2])}")
    elif typename == "sensor_msgs/msg/Image":
        bpp = {"16UC1": 2, "mono16": 2, "32FC1": 4}.get(msg.encoding)
        if bpp is None:
            raise DecodeError(topic, f"depth encoding {msg.encoding!r} (expected 16UC1 or 32FC1)")
        if not (0 < msg.width <= MAX_IMAGE_SIDE and 0 < msg.height <= MAX_IMAGE_SIDE):
            raise DecodeError(topic, f"image size {msg.width}x{msg.height} (1 to {MAX_IMAGE_SIDE})")
        if msg.is_bigendian not in (0, 1):
            raise DecodeError(topic, f"is_bigendian {msg.is_bigendian} (0 or 1)")
        if msg.step < msg.width * bpp or msg.height * msg.step > MAX_IMAGE_BYTES:
            raise DecodeError(topic, f"step {msg.step} does not fit width {msg.width}")
        if len(msg.data) != msg.height * msg.step:
            raise DecodeError(
                topic,
                f"data is {len(msg.data)} bytes, expected height*step = {msg.height * msg.step}",
            )
    elif typename == "sensor_msgs/msg/CameraInfo":
        _camera_info(topic, msg)
    elif typename == "sensor_msgs/msg/LaserScan":
        _finite(
            topic, "scan angles", msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max
        )
        n = len(msg.ranges)
        if msg.angle_increment == 0 or n == 0:
            raise DecodeError(topic, "scan has no beams or zero angle_increment")
        if n > MAX_BEAMS:
            raise DecodeError(topic, f"{n} beams (at most {MAX_BEAMS})")
        turn = 2 * math.pi + 1e-3  # float32 steps of a 360 deg scan add up to a little more
        if abs(msg.angle_min) > turn or (n - 1) * abs(msg.angle_increment) > turn:
            raise DecodeError(
                topic,
                f"scan angles: {n} beams of {msg.angle_increment:g} rad from"
                f" {msg.angle_min:g} rad are more than one turn",
            )
        if not 0.0 <= msg.range_min < msg.range_max <= PLAUSIBLE_RANGE:
            raise DecodeError(
                topic,
                f"range_min {msg.range_min:g}, range_max {msg.range_max:g}: need"
                f" 0 <= min < max <= {PLAUSIBLE_RANGE:g} m",
            )
    elif typename == "nav_msgs/msg/Odometry":
        t = msg.twist.twist
        p = msg.pose.pose
        q = p.orientation
        _within(topic, "odometry speed", PLAUSIBLE_SPEED, t.linear.x)
        _within(topic, "odometry turn rate", PLAUSIBLE_TURN, t.angular.z)
        _within(topic, "odometry position", PLAUSIBLE_POSITION, p.position.x, p.position.y)
        _finite(topic, "odometry orientation", q.z, q.w)
        if not 0.5 < math.hypot(q.x, q.y, q.z, q.w) < 1.5:
            raise DecodeError(topic, f"odometry orientation is not a unit quaternion: {q}")
    elif typename.endswith("/WheelCommand") or typename.endswith("/WheelDemand"):
        _within(topic, "wheel demand", PLAUSIBLE_SPEED, msg.left, msg.right)
    elif typename.endswith("/Layers"):
        _finite(topic, "bins", msg.angle_min, msg.angle_increment)
        if not msg.layers or len(msg.layers) > MAX_LAYERS:
            raise DecodeError(topic, f"{len(msg.layers)} layers (1 to {MAX_LAYERS})")
        if abs(msg.angle_min) > 2 * math.pi:
            raise DecodeError(topic, f"angle_min {msg.angle_min:g} rad is more than one turn")
        n = len(msg.layers[0].ranges)
        if n == 0 or n > MAX_BINS or abs(n * msg.angle_increment - 2 * math.pi) > 1e-3:
            raise DecodeError(topic, f"{n} bins of {msg.angle_increment} rad do not cover 360 deg")
        for lr in msg.layers:
            arrays = [getattr(lr, a) for a in _LAYER_ARRAYS if hasattr(lr, a)]
            if len(lr.ranges) != n or any(len(a) not in (0, n) for a in arrays):
                raise DecodeError(topic, f"layer {lr.name!r}: bin count differs from {n}")
            _finite(topic, f"layer {lr.name!r} z band", lr.z_min, lr.z_max)
            # -inf too; NaN (not observed) and +inf (free) stay
            if np.any(lr.ranges < 0) or any(
                np.any(getattr(lr, a) < 0) for a in _RANGES if hasattr(lr, a)
            ):
                raise DecodeError(topic, f"layer {lr.name!r}: negative range")
            if np.any(np.isinf(lr.floor_drop)):
                raise DecodeError(topic, f"layer {lr.name!r}: infinite floor drop")
            # a drop edge or a remembered point is somewhere: a range or NaN (none)
            for a in _POINT_RANGES:
                if hasattr(lr, a) and np.any(np.isinf(getattr(lr, a))):
                    raise DecodeError(topic, f"layer {lr.name!r}: infinite {a}")


def _camera_info(topic: str, msg: Any) -> None:
    """The pinhole intrinsics perception projects with: a focal length and a principal
    point that a real camera of this size can have (the point inside the image, a field
    of view between 1 and 179 degrees)."""
    w, h = int(msg.width), int(msg.height)
    if not (0 < w <= MAX_IMAGE_SIDE and 0 < h <= MAX_IMAGE_SIDE):
        raise DecodeError(topic, f"camera size {w}x{h} (1 to {MAX_IMAGE_SIDE})")
    if len(msg.k) != 9:
        raise DecodeError(topic, f"k has {len(msg.k)} numbers, expected 9")
    fx, cx, fy, cy = (float(msg.k[i]) for i in (0, 2, 4, 5))
    _finite(topic, "camera intrinsics k", fx, fy, cx, cy)
    for name, f, side in (("fx", fx, w), ("fy", fy, h)):
        if not f > 0 or not 1.0 < math.degrees(2 * math.atan(side / (2 * f))) < 179.0:
            raise DecodeError(topic, f"{name} {f:g} gives no field of view of 1 to 179 deg")
    for name, c, side in (("cx", cx, w), ("cy", cy, h)):
        if not -0.5 <= c <= side - 0.5:
            raise DecodeError(topic, f"{name} {c:g} is outside the {w}x{h} image")


# --- stamps and conversions between messages and the cores' value types ---------------


def header(stamp_ns: int, frame_id: str = "") -> Any:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    store = typestore().types
    return store["std_msgs/msg/Header"](
        stamp=store["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id
    )


def stamp_ns(msg: Any) -> int:
    """The stamp of any message with a header, in nanoseconds."""
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def joy(d: JoystickDemand, stamp: int) -> Any:
    return new(
        "sensor_msgs/msg/Joy",
        header=header(stamp, d.source),
        axes=np.array([d.turn, d.speed], dtype=np.float32),
        buttons=np.array(d.buttons, dtype=np.int32),
    )


def joystick_demand(msg: Any) -> JoystickDemand:
    return JoystickDemand(
        speed=float(msg.axes[1]),
        turn=float(msg.axes[0]),
        buttons=tuple(int(b) for b in msg.buttons),
        source=msg.header.frame_id,
    )


def _bins_or_empty(a: np.ndarray | None) -> np.ndarray:
    return np.asarray(a, dtype=np.float32) if a is not None else np.zeros(0, np.float32)


def layers_msg(lr: LayeredRanges) -> Any:
    types = typestore().types
    return new(
        f"{PROJECT_PACKAGE}/msg/Layers",
        header=header(lr.stamp_ns, "base_link"),
        angle_min=float(lr.angle_min),
        angle_increment=float(lr.angle_increment),
        layers=[
            types[f"{PROJECT_PACKAGE}/msg/LayerRanges"](
                name=layer.name,
                z_min=float(layer.z_min),
                z_max=float(layer.z_max),
                ranges=np.asarray(layer.ranges, dtype=np.float32),
                floor_drop=_bins_or_empty(layer.floor_drop),
                seen_from=_bins_or_empty(layer.seen_from),
                seen_to=_bins_or_empty(layer.seen_to),
                drop_range=_bins_or_empty(layer.drop_range),
                remembered=_bins_or_empty(layer.remembered),
                remembered_drop=_bins_or_empty(layer.remembered_drop),
            )
            for layer in lr.layers
        ],
    )


def layered_ranges(msg: Any) -> LayeredRanges:
    return LayeredRanges(
        stamp_ns=stamp_ns(msg),
        angle_min=float(msg.angle_min),
        angle_increment=float(msg.angle_increment),
        layers=tuple(
            LayerRanges(
                lr.name,
                float(lr.z_min),
                float(lr.z_max),
                lr.ranges,
                lr.floor_drop if len(lr.floor_drop) else None,
                lr.seen_from if len(lr.seen_from) else None,
                lr.seen_to if len(lr.seen_to) else None,
                lr.drop_range if len(lr.drop_range) else None,
                lr.remembered if len(lr.remembered) else None,
                lr.remembered_drop if len(lr.remembered_drop) else None,
            )
            for lr in msg.layers
        ),
    )


def odometry(stamp: int, pose: Pose2D, motion: Motion, frame_id: str = "odom") -> Any:
    t = typestore().types
    vec = t["geometry_msgs/msg/Vector3"]
    cov = np.zeros(36, dtype=np.float64)
    return new(
        "nav_msgs/msg/Odometry",
        header=header(stamp, frame_id),
        child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=pose.x, y=pose.y, z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](
                    x=0.0, y=0.0, z=math.sin(pose.yaw / 2), w=math.cos(pose.yaw / 2)
                ),
            ),
            covariance=cov,
        ),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](
                linear=vec(x=motion.v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=motion.w)
            ),
            covariance=cov.copy(),
        ),
    )


def odometry_pose(msg: Any) -> Pose2D:
    p = msg.pose.pose
    return Pose2D(p.position.x, p.position.y, 2.0 * math.atan2(p.orientation.z, p.orientation.w))


def odometry_motion(msg: Any) -> Motion:
    return Motion(msg.twist.twist.linear.x, msg.twist.twist.angular.z)


def wheel_demand_msg(stamp: int, left: float, right: float, state: str) -> Any:
    return new(
        f"{PROJECT_PACKAGE}/msg/WheelDemand",
        header=header(stamp, "base_link"),
        left=float(left),
        right=float(right),
        state=state,
    )


def wheel_command_msg(
    stamp: int,
    mode: str,
    demand: JoystickDemand,
    demand_left: float,
    demand_right: float,
    left: float,
    right: float,
    force: tuple[float, float, float, float],
    reason: str,
) -> Any:
    return new(
        f"{PROJECT_PACKAGE}/msg/WheelCommand",
        header=header(stamp, "base_link"),
        mode=mode,
        speed=float(demand.speed),
        turn=float(demand.turn),
        demand_left=float(demand_left),
        demand_right=float(demand_right),
        left=float(left),
        right=float(right),
        force=np.asarray(force, dtype=np.float32),
        reason=reason,
    )


def field_msg(
    stamp: int,
    mode: str,
    speed_actual: float,
    turn_actual: float,
    force: tuple[float, float, float, float],
    layers: list[Any],
) -> Any:
    """arbiter/field from the arbiter's LayerField values (duck-typed: name, a, b, ...)."""
    t = typestore().types
    qo = t[f"{PROJECT_PACKAGE}/msg/QuadrantObstacle"]
    lf = t[f"{PROJECT_PACKAGE}/msg/LayerField"]
    return new(
        f"{PROJECT_PACKAGE}/msg/Field",
        header=header(stamp, "base_link"),
        mode=mode,
        speed_actual=float(speed_actual),
        turn_actual=float(turn_actual),
        force=np.asarray(force, dtype=np.float32),
        layers=[
            lf(
                name=f.name,
                z_min=float(f.z_min),
                z_max=float(f.z_max),
                a=float(f.a),
                b=float(f.b),
                e=float(f.e),
                a_out=float(f.a_out),
                b_out=float(f.b_out),
                e_out=float(f.e_out),
                quadrants=[
                    qo(
                        force=float(q.F),
                        range=float(q.range),
                        bearing=float(q.bearing),
                        r_inner=float(q.r_in),
                        r_outer=float(q.r_out),
                    )
                    for q in f.quadrants
                ],
            )
            for f in layers
        ],
    )


def depth_image_msg(stamp: int, depth: np.ndarray, frame_id: str = "depth_optical") -> Any:
    """16UC1 (uint16 millimetres) or 32FC1 (float32 metres) depth image."""
    if depth.dtype == np.uint16:
        enc, bpp = "16UC1", 2
    elif depth.dtype == np.float32:
        enc, bpp = "32FC1", 4
    else:
        raise TypeError(f"depth must be uint16 mm or float32 m, got {depth.dtype}")
    h, w = depth.shape
    return new(
        "sensor_msgs/msg/Image",
        header=header(stamp, frame_id),
        height=h,
        width=w,
        encoding=enc,
        is_bigendian=0,
        step=w * bpp,
        data=np.ascontiguousarray(depth).view(np.uint8).reshape(-1),
    )


def depth_array(msg: Any) -> np.ndarray:
    """The depth image as a (height, width) uint16 or float32 view of the message data."""
    dtype = np.dtype(np.uint16 if msg.encoding in ("16UC1", "mono16") else np.float32)
    if msg.is_bigendian:
        dtype = dtype.newbyteorder(">")
    rows = np.frombuffer(msg.data, dtype=np.uint8).reshape(msg.height, msg.step)
    img = rows[:, : msg.width * dtype.itemsize].view(dtype)
    return img.astype(dtype.newbyteorder("=")) if msg.is_bigendian else img


def camera_info_msg(
    stamp: int,
    width: int,
    height: int,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    frame_id: str = "depth_optical",
) -> Any:
    t = typestore().types
    return new(
        "sensor_msgs/msg/CameraInfo",
        header=header(stamp, frame_id),
        height=height,
        width=width,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=np.array([fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]),
        r=np.eye(3).ravel(),
        p=np.array([fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
        binning_x=0,
        binning_y=0,
        roi=t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )


def scan_msg(
    stamp: int,
    ranges: np.ndarray,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    scan_time: float,
    frame_id: str = "laser",
) -> Any:
    n = len(ranges)
    return new(
        "sensor_msgs/msg/LaserScan",
        header=header(stamp, frame_id),
        angle_min=angle_min,
        angle_max=angle_min + (n - 1) * angle_increment,
        angle_increment=angle_increment,
        time_increment=0.0,
        scan_time=scan_time,
        range_min=range_min,
        range_max=range_max,
        ranges=np.asarray(ranges, dtype=np.float32),
        intensities=np.zeros(0, np.float32),
    )


def sim_event_msg(
    stamp: int,
    kind: str,
    t: float,
    layer: str = "",
    obstacle: str = "",
    where: str = "",
    in_view: bool = False,
    x: float = 0.0,
    y: float = 0.0,
) -> Any:
    return new(
        f"{PROJECT_PACKAGE}/msg/SimEvent",
        header=header(stamp, "world"),
        kind=kind,
        layer=layer,
        obstacle=obstacle,
        where=where,
        in_view=bool(in_view),
        x=float(x),
        y=float(y),
        t=float(t),
    )


__all__ = [
    "ATTACHMENT",
    "QUADRANTS",
    "TOPICS",
    "DecodeError",
    "Envelope",
    "decode",
    "depth_topics",
    "encode",
    "known_topic",
    "header",
    "new",
    "schema",
    "stamp_ns",
    "typestore",
]
