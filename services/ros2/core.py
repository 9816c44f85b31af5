"""The ROS 2 bridge's core: the bus's messages as the standard types ROS tools show, and
`cmd_vel` in and `cmd_vel_safe` out for a ROS 2 base.

Pure: rosbags messages and CDR bytes in and out (the bytes a ROS 2 node publishes), no
rclpy, no bus, no clock; the shell (`__main__.py`) passes the time in.

- Bus topics of a standard ROS 2 type (Joy, Image, CameraInfo, LaserScan, Odometry, Clock)
  cross unchanged, as CDR bytes (`PASSTHROUGH`).
- `perception/layers` -> one `sensor_msgs/LaserScan` per layer: beam i at the centre of
  bin i, NaN (not observed) and +inf (observed and free) kept, the floor drop per bin (m)
  in `intensities` when perception measured it; and one per memory field a layer carries
  (`<layer>/remembered`, `<layer>/remembered_drop`: the nearest remembered obstacle or
  drop edge per bin, NaN none).
- `arbiter/field` -> `visualization_msgs/MarkerArray`: per layer the inner and the outer
  ellipse as transparent elliptical cylinders over the layer's z band (the paper's Fig. 7,
  its colours: shared/palette.py), the obstacle acting in each quadrant and the stretch of
  its bearing between the two ellipses; one text of the four quadrant forces.
- `arbiter/command` -> `geometry_msgs/TwistStamped`: the damped wheel demands as
  v = (v'_mr + v'_ml)/2, w = (v'_mr - v'_ml)/W (eqs 3-4 read backwards).
- `cmd_vel` (Twist or TwistStamped) -> a joystick demand, v/v_max and w/w_max (the inverse of
  the arbiter's joystick_to_body), through `CmdVelGate`; `SafeCommand` gives `cmd_vel_safe`
  and stops (zero twist) once the arbiter's command is older than the safety contract allows.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shared import contract, messages
from shared.config import ConfigError, DriveProfile, Params, contract_bounded, require
from shared.palette import layer_colour
from shared.types import QUADRANTS, JoystickDemand

PASSTHROUGH: tuple[str, ...] = tuple(
    t for t, ty in messages.TOPICS.items() if not ty.startswith(messages.PROJECT_PACKAGE + "/")
)
CONVERTED: dict[str, str] = {
    "perception/layers": "sensor_msgs/msg/LaserScan",
    "arbiter/field": "visualization_msgs/msg/MarkerArray",
    "arbiter/command": "geometry_msgs/msg/TwistStamped",
}
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
STALE_S = contract.JOYSTICK_TIMEOUT_S  # the safety contract: older input stops the chair
OVERSHOOT = 2.0  # a demand past the chair's limit is clipped; past this many times, refused
BODY_FRAME = "base_link"
MARKER_LIFETIME_S = 0.5  # markers of a field that stops coming vanish after this


class BadCommand(ValueError):
    """A cmd_vel that is no command: undecodable, not finite or far past the chair's limits."""


# --- bus -> ROS 2 ----------------------------------------------------------------------


def to_cdr(msg: Any) -> bytes:
    """The CDR bytes of a rosbags message, as a ROS 2 node would publish them."""
    return bytes(messages.typestore().serialize_cdr(msg, msg.__msgtype__))


def from_cdr(payload: bytes, typename: str) -> Any:
    return messages.typestore().deserialize_cdr(payload, typename)


REMEMBERED = ("remembered", "remembered_drop")  # a layer's memory fields, a scan each


def layer_scan_names(layers: Any) -> list[str]:
    """The scans `layer_scans` makes of perception/layers: each layer's name, and
    `<name>/remembered` (`<name>/remembered_drop`) where it carries what the memory holds."""
    out = []
    for lr in layers.layers:
        out.append(lr.name)
        n = len(lr.ranges)
        out += [f"{lr.name}/{f}" for f in REMEMBERED if len(getattr(lr, f)) == n]
    return out


def layer_scans(layers: Any, range_max: float) -> list[tuple[str, Any]]:
    """perception/layers -> (name, LaserScan) per `layer_scan_names`, in the Layers'
    header: what is seen now, and what the memory holds (the predictive mode's).

    Bin i covers [angle_min + i*inc, angle_min + (i+1)*inc): its beam is at the centre."""
    out = []
    inc = float(layers.angle_increment)
    angle_min = float(layers.angle_min) + 0.5 * inc

    def scan(ranges: Any, intensities: Any) -> Any:
        ranges = np.asarray(ranges, dtype=np.float32)
        return messages.new(
            "sensor_msgs/msg/LaserScan",
            header=layers.header,
            angle_min=angle_min,
            angle_max=angle_min + (len(ranges) - 1) * inc,
            angle_increment=inc,
            time_increment=0.0,
            scan_time=0.0,
            range_min=0.0,
            range_max=float(range_max),
            ranges=ranges,
            intensities=np.asarray(intensities, dtype=np.float32),
        )

    empty = np.zeros(0, np.float32)
    for lr in layers.layers:
        n = len(lr.ranges)
        drop = lr.floor_drop if len(lr.floor_drop) == n else empty
        out.append((lr.name, scan(lr.ranges, drop)))
        for f in REMEMBERED:
            if len(getattr(lr, f)) == n:
                out.append((f"{lr.name}/{f}", scan(getattr(lr, f), empty)))
    return out


def ros_token(name: str) -> str:
    """A layer's name as one ROS 2 name token ("upper-body" -> "upper_body", "2d" -> "_2d")."""
    token = re.sub(r"[^A-Za-z0-9_]", "_", name) or "_"
    return f"_{token}" if token[0].isdigit() else token


def _rgba(name: str, alpha: float) -> Any:
    r, g, b = layer_colour(name)
    return messages.new("std_msgs/msg/ColorRGBA", r=r / 255, g=g / 255, b=b / 255, a=alpha)


def _point(x: float, y: float, z: float) -> Any:
    return messages.new("geometry_msgs/msg/Point", x=float(x), y=float(y), z=float(z))


def _marker(header: Any, ns: str, mid: int, kind: int, **fields: Any) -> Any:
    t = messages.typestore().types
    m = t["visualization_msgs/msg/Marker"]
    pose = fields.pop("pose", None) or t["geometry_msgs/msg/Pose"](
        position=_point(0, 0, 0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    sec, nsec = divmod(int(MARKER_LIFETIME_S * 1e9), 1_000_000_000)
    values: dict[str, Any] = {
        "header": header,
        "ns": ns,
        "id": mid,
        "type": kind,
        "action": m.ADD,
        "pose": pose,
        "scale": t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
        "color": _rgba("", 0.0),
        "lifetime": t["builtin_interfaces/msg/Duration"](sec=sec, nanosec=nsec),
        "frame_locked": False,
        "points": [],
        "colors": [],
        "texture_resource": "",
        "texture": t["sensor_msgs/msg/CompressedImage"](
            header=messages.header(0), format="", data=np.zeros(0, np.uint8)
        ),
        "uv_coordinates": [],
        "text": "",
        "mesh_resource": "",
        "mesh_file": t["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
        "mesh_use_embedded_materials": False,
    }
    values.update(fields)
    return m(**values)


def _cylinder(header: Any, ns: str, mid: int, a: float, e: float, b: float, lf: Any, alpha: float):  # noqa: ANN202
    """An elliptical cylinder with its rear focus on f1: centre a*e ahead (eq 8)."""
    t = messages.typestore().types
    m = t["visualization_msgs/msg/Marker"]
    pose = t["geometry_msgs/msg/Pose"](
        position=_point(a * e, 0.0, 0.5 * (lf.z_min + lf.z_max)),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    return _marker(
        header,
        ns,
        mid,
        m.CYLINDER,
        pose=pose,
        scale=t["geometry_msgs/msg/Vector3"](
            x=2.0 * float(a), y=2.0 * float(b), z=float(lf.z_max - lf.z_min)
        ),
        color=_rgba(lf.name, alpha),
    )


INNER, OUTER, ACTING, CROSSING = 0, 1, 2, 3  # marker ids within a layer's namespace


def field_markers(field_msg: Any) -> Any:
    """arbiter/field -> MarkerArray: what the Rerun view draws of the field, for RViz."""
    t = messages.typestore().types
    m = t["visualization_msgs/msg/Marker"]
    vec = t["geometry_msgs/msg/Vector3"]
    h = field_msg.header
    markers = []
    for lf in field_msg.layers:
        markers.append(_cylinder(h, lf.name, INNER, lf.a, lf.e, lf.b, lf, 0.35))
        markers.append(_cylinder(h, lf.name, OUTER, lf.a_out, lf.e_out, lf.b_out, lf, 0.12))
        z = 0.5 * (lf.z_min + lf.z_max)
        acting, rays = [], []
        for q in lf.quadrants:
            vals = (q.range, q.bearing, q.r_inner, q.r_outer)
            if not all(math.isfinite(v) for v in vals):
                continue
            c, s = math.cos(q.bearing), math.sin(q.bearing)
            acting.append(_point(q.range * c, q.range * s, z))
            rays += [
                _point(q.r_inner * c, q.r_inner * s, z),
                _point(q.r_outer * c, q.r_outer * s, z),
            ]
        for mid, kind, pts, scale in (
            (ACTING, m.SPHERE_LIST, acting, vec(x=0.08, y=0.08, z=0.08)),
            (CROSSING, m.LINE_LIST, rays, vec(x=0.015, y=0.0, z=0.0)),
        ):
            markers.append(
                _marker(
                    h,
                    lf.name,
                    mid,
                    kind,
                    action=m.ADD if pts else m.DELETE,
                    scale=scale,
                    color=_rgba(lf.name, 1.0),
                    points=pts,
                )
            )
    top = max((lf.z_max for lf in field_msg.layers), default=1.5)
    text = f"{field_msg.mode}  F " + " ".join(
        f"{q} {float(f):.2f}" for q, f in zip(QUADRANTS, field_msg.force, strict=True)
    )
    markers.append(
        _marker(
            h,
            "force",
            0,
            m.TEXT_VIEW_FACING,
            pose=t["geometry_msgs/msg/Pose"](
                position=_point(0.0, 0.0, top + 0.2),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            scale=vec(x=0.0, y=0.0, z=0.12),
            color=messages.new("std_msgs/msg/ColorRGBA", r=1.0, g=1.0, b=1.0, a=1.0),
            text=text,
        )
    )
    return messages.new("visualization_msgs/msg/MarkerArray", markers=markers)


def wheels_to_twist(left: float, right: float, track: float) -> tuple[float, float]:
    """Damped wheel demands -> body v (m/s), w (rad/s): eqs 3-4 solved for v and w."""
    return 0.5 * (left + right), (right - left) / track


def twist_msg(v: float, w: float, stamp_ns: int | None = None, frame_id: str = BODY_FRAME) -> Any:
    """A Twist, or a TwistStamped when `stamp_ns` is given."""
    t = messages.typestore().types
    vec = t["geometry_msgs/msg/Vector3"]
    tw = t[TWIST](linear=vec(x=float(v), y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=float(w)))
    if stamp_ns is None:
        return tw
    return t[TWIST_STAMPED](header=messages.header(stamp_ns, frame_id), twist=tw)


def command_twist(cmd: Any, track: float) -> Any:
    """arbiter/command -> TwistStamped of the damped command, in its own stamp."""
    v, w = wheels_to_twist(cmd.left, cmd.right, track)
    return twist_msg(v, w, messages.stamp_ns(cmd))


# --- ROS 2 -> bus ----------------------------------------------------------------------


def decode_twist(payload: bytes, stamped: bool) -> tuple[float, float, int]:
    """cmd_vel bytes -> (v, w, stamp_ns; 0 for a Twist or an unset stamp). BadCommand if
    the bytes are no Twist (TwistStamped), or v or w is not finite."""
    typename = TWIST_STAMPED if stamped else TWIST
    try:
        msg = from_cdr(payload, typename)
    except Exception as exc:  # noqa: BLE001 - foreign bytes must not crash the bridge
        raise BadCommand(f"not a {typename}: {type(exc).__name__}: {exc}") from None
    tw = msg.twist if stamped else msg
    v, w = float(tw.linear.x), float(tw.angular.z)
    if not (math.isfinite(v) and math.isfinite(w)):
        raise BadCommand(f"not finite: linear.x {v}, angular.z {w}")
    return v, w, messages.stamp_ns(msg) if stamped else 0


def twist_to_demand(
    v: float, w: float, drive: DriveProfile, source: str
) -> tuple[JoystickDemand, bool]:
    """Body v, w -> the joystick demand the arbiter maps back to them (joystick_to_body:
    speed = v/v_max, turn = w/w_max), and whether it had to be clipped to the chair's
    limits. Past OVERSHOOT times a limit the command is refused (BadCommand)."""
    speed, turn = v / drive.max_speed, w / drive.max_turn
    if abs(speed) > OVERSHOOT or abs(turn) > OVERSHOOT:
        raise BadCommand(
            f"v {v:g} m/s, w {w:g} rad/s: more than {OVERSHOOT:g}x the chair's limits"
            f" ({drive.max_speed:g} m/s, {drive.max_turn:g} rad/s)"
        )
    clipped = abs(speed) > 1.0 or abs(turn) > 1.0
    speed, turn = min(1.0, max(-1.0, speed)), min(1.0, max(-1.0, turn))
    return JoystickDemand(speed=speed + 0.0, turn=turn + 0.0, source=source), clipped


@dataclass
class CmdVelGate:
    """cmd_vel -> joystick demands: one per cmd_vel as it arrives, stamped with its own
    stamp (a TwistStamped's) or its arrival; neutral, with the reason, once none has come
    for `timeout_s` (at most the contract's 150 ms). The arbiter zeroes a demand older
    than 150 ms by its stamp, so a late or held cmd_vel cannot drive on."""

    drive: DriveProfile
    source: str = "ros2:cmd_vel"
    timeout_s: float = STALE_S
    last_ns: int | None = None  # arrival of the last good cmd_vel
    counts: dict[str, int] = field(
        default_factory=lambda: {"accepted": 0, "clipped": 0, "rejected": 0, "neutral": 0}
    )
    last_error: str = ""

    def take(self, payload: bytes, stamped: bool, now_ns: int) -> tuple[JoystickDemand, int]:
        """A received cmd_vel -> (demand, stamp_ns) to publish; BadCommand is counted."""
        try:
            v, w, stamp = decode_twist(payload, stamped)
            demand, clipped = twist_to_demand(v, w, self.drive, self.source)
        except BadCommand as exc:
            self.counts["rejected"] += 1
            self.last_error = str(exc)
            raise
        self.counts["accepted"] += 1
        self.counts["clipped"] += int(clipped)
        self.last_ns = now_ns
        return demand, stamp or now_ns

    def idle(self, now_ns: int) -> JoystickDemand | None:
        """The neutral demand to publish now when cmd_vel is silent (None while it is not)."""
        if self.last_ns is not None and now_ns - self.last_ns < self.timeout_s * 1e9:
            return None
        self.counts["neutral"] += 1
        why = (
            "no cmd_vel yet"
            if self.last_ns is None
            else f"no cmd_vel for {round(self.timeout_s * 1000)} ms"
        )
        return JoystickDemand(0.0, 0.0, (), f"{self.source} neutral: {why}")


@dataclass
class SafeCommand:
    """arbiter/command -> cmd_vel_safe: the damped command while it is fresh (stamp not
    older than `timeout_s`, at most 150 ms, nor more than `future_s` ahead), else zero."""

    track: float
    timeout_s: float = STALE_S
    future_s: float = 0.05
    last_ns: int | None = None  # stamp of the last fresh command
    counts: dict[str, int] = field(default_factory=lambda: {"followed": 0, "stale": 0, "zero": 0})

    def take(self, cmd: Any, now_ns: int) -> tuple[float, float] | None:
        """A fresh command's (v, w); None (counted) for a stale or future one."""
        stamp = messages.stamp_ns(cmd)
        age = now_ns - stamp
        if age > self.timeout_s * 1e9 or age < -self.future_s * 1e9:
            self.counts["stale"] += 1
            return None
        self.counts["followed"] += 1
        self.last_ns = stamp
        return wheels_to_twist(cmd.left, cmd.right, self.track)

    def idle(self, now_ns: int) -> bool:
        """True when no fresh command has come for `timeout_s`: cmd_vel_safe must be zero."""
        stale = self.last_ns is None or now_ns - self.last_ns > self.timeout_s * 1e9
        self.counts["zero"] += int(stale)
        return stale


# --- settings and parameters --------------------------------------------------------------------------

# ROS 2 topic (a setting) -> the bus topic it replaces, and its type
INPUTS: dict[str, tuple[str, str]] = {
    "scan": ("sensors/scan", "sensor_msgs/msg/LaserScan"),
    "depth": ("sensors/depth", "sensor_msgs/msg/Image"),
    "camera_info": ("sensors/camera_info", "sensor_msgs/msg/CameraInfo"),
    "odom": ("motor/state", "nav_msgs/msg/Odometry"),
}
OPTIONS: dict[str, Any] = {
    "namespace": "",  # of the bridged topics; "" = /forcefield/<chair>
    "domain_id": -1,  # ROS_DOMAIN_ID; -1 = the environment's (else 0)
    "discovery": "localhost",  # ROS_AUTOMATIC_DISCOVERY_RANGE: localhost, subnet, off
    "to_ros": "all",  # bus topics shown on ROS 2: all, none or a comma-separated list
    **dict.fromkeys(INPUTS, ""),  # ROS 2 topics in place of the sim's or sensors' topics
    "cmd_vel": "",  # the collision monitor's input (a Twist topic); "" = off
    "cmd_vel_safe": "/cmd_vel_safe",  # its output, published while cmd_vel is on
    "stamped": False,  # cmd_vel and cmd_vel_safe as TwistStamped instead of Twist
}
DISCOVERY_RANGES = ("localhost", "subnet", "off", "system_default")
_NAME = r"[A-Za-z_][A-Za-z0-9_]*"


def _valid_topic(name: str) -> bool:
    return re.fullmatch(rf"/?{_NAME}(/{_NAME})*", name) is not None


@dataclass(frozen=True)
class BridgeSettings:
    """The bridge's options, validated once: each error names the file (or --set) and key."""

    namespace: str
    domain_id: int | None
    discovery: str
    to_ros: tuple[str, ...]
    inputs: dict[str, str]  # bus topic -> ROS 2 topic
    cmd_vel: str
    cmd_vel_safe: str
    stamped: bool

    @classmethod
    def parse(cls, options: dict[str, Any], chair_id: str, source: str) -> BridgeSettings:
        unknown = sorted(set(options) - set(OPTIONS))
        if unknown:
            raise ConfigError(
                f"{source}: unknown key(s) {', '.join(unknown)} (known: {', '.join(OPTIONS)})"
            )
        o = {**OPTIONS, **options}

        def fail(key: str, why: str) -> ConfigError:
            return ConfigError(f"{source}: {key}: {why}")

        for key in ("namespace", "discovery", "to_ros", "cmd_vel", "cmd_vel_safe", *INPUTS):
            if not isinstance(o[key], str):
                raise fail(key, f"expected a string, got {o[key]!r}")
        ns = o["namespace"] or f"/forcefield/{chair_id}"
        if not ns.startswith("/") or not _valid_topic(ns):
            raise fail(
                "namespace",
                f"{ns!r} is not an absolute ROS 2 name (letters, digits, _ and /; a chair id"
                " that is not one needs --set namespace=/...)",
            )
        dom = o["domain_id"]
        if isinstance(dom, bool) or not isinstance(dom, int) or not -1 <= dom <= 232:
            raise fail("domain_id", f"expected -1 (the environment's) or 0..232, got {dom!r}")
        if o["discovery"] not in DISCOVERY_RANGES:
            raise fail("discovery", f"expected one of {', '.join(DISCOVERY_RANGES)}")
        if not isinstance(o["stamped"], bool):
            raise fail("stamped", f"expected true or false, got {o['stamped']!r}")
        showable = (*PASSTHROUGH, *CONVERTED)
        spec = o["to_ros"].strip()
        to_ros = (
            showable
            if spec == "all"
            else ()
            if spec in ("none", "")
            else tuple(t.strip() for t in spec.split(","))
        )
        bad = [t for t in to_ros if t not in showable]
        if bad:
            raise fail("to_ros", f"not a bus topic shown on ROS 2: {bad} (known: {showable})")
        for key in (*INPUTS, "cmd_vel", "cmd_vel_safe"):
            if o[key] and not _valid_topic(o[key]):
                raise fail(key, f"{o[key]!r} is not a ROS 2 topic name")
        if o["cmd_vel"] and not o["cmd_vel_safe"]:
            raise fail("cmd_vel_safe", "the collision monitor needs an output topic")
        if o["cmd_vel"] and o["cmd_vel"] == o["cmd_vel_safe"]:
            raise fail("cmd_vel_safe", "must differ from cmd_vel (it would feed itself)")
        inputs = {INPUTS[k][0]: o[k] for k in INPUTS if o[k]}
        own = {*inputs, *(("joystick",) if o["cmd_vel"] else ())}
        return cls(
            namespace=ns,
            domain_id=None if dom == -1 else dom,
            discovery=o["discovery"],
            to_ros=tuple(t for t in to_ros if t not in own),  # never back what it publishes
            inputs=inputs,
            cmd_vel=o["cmd_vel"],
            cmd_vel_safe=o["cmd_vel_safe"] if o["cmd_vel"] else "",
            stamped=o["stamped"],
        )

    def bus_outputs(self) -> tuple[str, ...]:
        """The bus topics this bridge publishes (their owner while it runs)."""
        return (*self.inputs, *(("joystick",) if self.cmd_vel else ()))

    def bus_inputs(self) -> tuple[str, ...]:
        """The bus topics it subscribes to: what it shows on ROS 2, and the arbiter's
        command for cmd_vel_safe."""
        want = list(self.to_ros)
        if self.cmd_vel and "arbiter/command" not in want:
            want.append("arbiter/command")
        return tuple(want)


@dataclass
class Ros2Params(Params):
    """Run-time parameters; the timeouts may be set below the contract's 150 ms, never past it."""

    cmd_vel_timeout: float = contract_bounded(  # s without cmd_vel: the joystick goes neutral
        contract.JOYSTICK_TIMEOUT_S, "joystick timeout"
    )
    command_timeout: float = contract_bounded(  # s: an older arbiter/command -> cmd_vel_safe 0
        contract.COMMAND_TIMEOUT_S, "command timeout"
    )
    rate_hz: float = 50.0  # neutral joystick and zero cmd_vel_safe while idle

    def validate(self) -> None:
        require(
            10 <= self.rate_hz <= 1000, "rate_hz", f"must be in [10, 1000] Hz, got {self.rate_hz}"
        )
