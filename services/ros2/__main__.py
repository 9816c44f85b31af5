"""`forcefield ros2`: this chair's bus on ROS 2, ROS 2 sensor drivers into the stack, and a
collision monitor for a ROS 2 base's cmd_vel (docs/ros2.md). Needs the ROS 2 extra:
pip install -e '.[ros2]' (make setup-ros2).

To ROS 2, under the namespace (default /forcefield/<chair>), each while someone listens:
the bus's standard-type topics unchanged as CDR bytes (joystick, sensors/scan,
sensors/depth, sensors/camera_info, motor/state, sim/truth, clock); layers/<name> (a
LaserScan per perception layer), field (MarkerArray of the ellipses), command (the damped
command as a TwistStamped).
From ROS 2, each a setting naming a ROS 2 topic: scan, depth, camera_info -> sensors/*,
odom -> motor/state, passed through unchanged; cmd_vel (Twist, or TwistStamped with
stamped=true) -> joystick, and the damped command back on cmd_vel_safe. cmd_vel silent for
150 ms gives a neutral joystick; an arbiter/command older than 150 ms gives a zero
cmd_vel_safe. A bus topic this service would publish is refused while another service
that publishes it (the joystick gateway, the sim, the sensors service) is alive.

Threads: ROS 2 callbacks (the executor's thread) put ROS 2 input on the bus; this thread
takes the bus's samples (`Bus.poll`) and publishes them on ROS 2.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from typing import Any

from services.ros2 import rosnode
from services.ros2.core import (
    CONVERTED,
    OPTIONS,
    PASSTHROUGH,
    TWIST,
    TWIST_STAMPED,
    BadCommand,
    BridgeSettings,
    CmdVelGate,
    Ros2Params,
    SafeCommand,
    command_twist,
    field_markers,
    layer_scan_names,
    layer_scans,
    ros_token,
    to_cdr,
    twist_msg,
)
from shared import messages
from shared.bus import Bus, Received, key
from shared.config import ConfigError
from shared.freshness import SequenceGuard
from shared.service import ServiceContext, run_service

NODE_NAME = "bridge"
LOG_EVERY_S = 5.0
# the services that publish a bus topic the bridge can take over from ROS 2
OWNERS: dict[str, tuple[str, ...]] = {
    "joystick": ("joystick", "replay"),
    "sensors/scan": ("sim", "sensors", "replay"),
    "sensors/depth": ("sim", "sensors", "replay"),
    "sensors/camera_info": ("sim", "sensors", "replay"),
    "motor/state": ("sim", "motor", "replay"),
}
KEEP_LATEST = {"sensors/depth", "sensors/scan", "perception/layers", "arbiter/field"}


def refuse_second_owner(bus: Bus, topics: tuple[str, ...]) -> None:
    """One owner per topic: refuse to publish what a live service already publishes."""
    if not topics:
        return
    assert bus.session is not None
    alive = {
        str(r.ok.key_expr).rsplit("/", 1)[-1]
        for r in bus.session.liveliness().get(key(bus.config.chair_id, "alive/*"), timeout=1.0)
        if r.ok is not None
    }
    for t in topics:
        others = sorted(alive & set(OWNERS.get(t, ())))
        if others:
            raise ConfigError(
                f"{t}: already published on chair {bus.config.chair_id} by {', '.join(others)};"
                " one owner per topic (run a stack profile without it, docs/ros2.md)"
            )


class RateLimitedLog:
    def __init__(self, log: Any) -> None:
        self.log = log
        self._at: dict[str, float] = {}
        self._unlogged: dict[str, int] = {}

    def warning(self, what: str, msg: str) -> None:
        now = time.monotonic()
        self._unlogged[what] = self._unlogged.get(what, 0) + 1
        if now - self._at.get(what, -1e9) >= LOG_EVERY_S:
            self.log.warning("%s (%d in the last %.0f s)", msg, self._unlogged[what], LOG_EVERY_S)
            self._at[what] = now
            self._unlogged[what] = 0


class ToRos:
    """Bus samples -> ROS 2 topics (this thread only). Conversions run only while the ROS
    2 topic has a subscriber; cmd_vel_safe is published whatever the graph says."""

    def __init__(self, ros: rosnode.RosNode, settings: BridgeSettings, ctx: ServiceContext) -> None:
        self.ros = ros
        self.track = ctx.chair.drive.track
        self.range_max = ctx.chair.perception.max_range
        self.pubs: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        for t in settings.to_ros:
            if t in PASSTHROUGH:
                self._pub(t, messages.TOPICS[t])
        if "arbiter/field" in settings.to_ros:
            self._pub("field", CONVERTED["arbiter/field"])
        if "arbiter/command" in settings.to_ros:
            self._pub("command", CONVERTED["arbiter/command"])
        self.show_layers = "perception/layers" in settings.to_ros
        self.show_command = "arbiter/command" in settings.to_ros
        self.stamped = settings.stamped
        self.safe: SafeCommand | None = None
        self.safe_pub = None
        if settings.cmd_vel_safe:
            self.safe = SafeCommand(self.track)
            self.safe_pub = ros.publisher(
                TWIST_STAMPED if settings.stamped else TWIST, settings.cmd_vel_safe
            )
            self.counts[settings.cmd_vel_safe] = 0
            self.safe_name = settings.cmd_vel_safe

    def _pub(self, name: str, typename: str) -> Any:
        self.pubs[name] = self.ros.publisher(typename, name)
        self.counts[name] = 0
        return self.pubs[name]

    def _send(self, name: str, make: Callable[[], bytes]) -> None:
        pub = self.pubs[name]
        if pub.get_subscription_count() > 0:
            pub.publish(make())
            self.counts[name] += 1

    def take(self, r: Received, now_ns: int) -> None:
        t = r.topic
        if t in PASSTHROUGH and t in self.pubs:
            self._send(t, lambda: r.payload)
        elif t == "perception/layers" and self.show_layers:
            scans = None
            for scan_name in layer_scan_names(r.msg):
                name = "layers/" + "/".join(ros_token(p) for p in scan_name.split("/"))
                if name not in self.pubs:
                    self._pub(name, CONVERTED["perception/layers"])
                if self.pubs[name].get_subscription_count() > 0:
                    scans = scans or dict(layer_scans(r.msg, self.range_max))
                    self.pubs[name].publish(to_cdr(scans[scan_name]))
                    self.counts[name] += 1
        elif t == "arbiter/field" and "field" in self.pubs:
            self._send("field", lambda: to_cdr(field_markers(r.msg)))
        elif t == "arbiter/command":
            if self.show_command:
                self._send("command", lambda: to_cdr(command_twist(r.msg, self.track)))
            if self.safe is not None:
                vw = self.safe.take(r.msg, now_ns)
                self.publish_safe(*(vw or (0.0, 0.0)), now_ns)

    def publish_safe(self, v: float, w: float, now_ns: int) -> None:
        msg = twist_msg(v, w, now_ns if self.stamped else None)
        self.safe_pub.publish(to_cdr(msg))
        self.counts[self.safe_name] += 1

    def idle(self, now_ns: int) -> None:
        if self.safe is not None and self.safe.idle(now_ns):
            self.publish_safe(0.0, 0.0, now_ns)


class FromRos:
    """ROS 2 input -> bus topics (the executor's thread only)."""

    def __init__(
        self,
        ros: rosnode.RosNode,
        settings: BridgeSettings,
        ctx: ServiceContext,
        params: Ros2Params,
    ) -> None:
        bus = ctx.bus
        self.params = params
        self.log = RateLimitedLog(ctx.log)
        self.pubs = {t: bus.publisher(t) for t in settings.bus_outputs()}
        for t in self.pubs:
            bus.stats(t)  # made here: the other thread then only counts
        self.received: dict[str, int] = dict.fromkeys(settings.inputs.values(), 0)
        for bus_topic, ros_topic in settings.inputs.items():
            ros.subscribe_raw(
                messages.TOPICS[bus_topic], ros_topic, self._forward(bus_topic, ros_topic)
            )
        self.gate: CmdVelGate | None = None
        if settings.cmd_vel:
            self.stamped = settings.stamped
            self.gate = CmdVelGate(ctx.chair.drive, f"ros2:{ros.resolve(settings.cmd_vel)}")
            self.received[settings.cmd_vel] = 0
            self.cmd_vel = settings.cmd_vel
            ros.subscribe_raw(
                TWIST_STAMPED if settings.stamped else TWIST, settings.cmd_vel, self._on_cmd_vel
            )
            ros.timer(1.0 / params.rate_hz, self._idle)

    def _forward(self, bus_topic: str, ros_topic: str) -> Callable[[bytes], None]:
        pub = self.pubs[bus_topic]

        def on_message(data: bytes) -> None:
            self.received[ros_topic] += 1
            pub.put_raw(data)

        return on_message

    def _on_cmd_vel(self, data: bytes) -> None:
        assert self.gate is not None
        self.received[self.cmd_vel] += 1
        now = time.time_ns()
        self.gate.timeout_s = self.params.cmd_vel_timeout
        try:
            demand, stamp = self.gate.take(data, self.stamped, now)
        except BadCommand as exc:
            self.log.warning("cmd_vel", f"ignored a cmd_vel: {exc}")
            return
        self.pubs["joystick"].put(messages.joy(demand, stamp))

    def _idle(self) -> None:
        assert self.gate is not None
        now = time.time_ns()
        self.gate.timeout_s = self.params.cmd_vel_timeout
        neutral = self.gate.idle(now)
        if neutral is not None:
            self.pubs["joystick"].put(messages.joy(neutral, now))


def serve(ctx: ServiceContext) -> None:
    params: Ros2Params = ctx.params  # type: ignore[assignment]
    source = str(ctx.args.config) if ctx.args.config else "ros2 options"
    settings = BridgeSettings.parse(ctx.options, ctx.chair_id, source)
    bus = ctx.bus
    refuse_second_owner(bus, settings.bus_outputs())
    queued = [t for t in settings.bus_inputs() if t not in KEEP_LATEST]
    bus.subscribe(queued, latest=[t for t in settings.bus_inputs() if t in KEEP_LATEST])
    ros = rosnode.RosNode(NODE_NAME, settings.namespace, settings.domain_id, settings.discovery)
    try:
        to_ros = ToRos(ros, settings, ctx)
        from_ros = FromRos(ros, settings, ctx, params)
        guard = SequenceGuard()
        unconverted: dict[str, int] = {}
        warn = RateLimitedLog(ctx.log)
        bus.extra_stats = lambda: {
            "unconverted": dict(unconverted),
            "namespace": settings.namespace,
            "rmw": ros.rmw,
            "to_ros": dict(to_ros.counts),
            "from_ros": dict(from_ros.received),
            "cmd_vel": dict(from_ros.gate.counts) if from_ros.gate else None,
            "cmd_vel_error": from_ros.gate.last_error if from_ros.gate else "",
            "cmd_vel_safe": dict(to_ros.safe.counts) if to_ros.safe else None,
            "rejected": guard.counts(),
        }
        ros.start()
        ctx.log.info(
            "ROS 2 node %s on %s (domain %s, discovery %s): to ROS %s; from ROS %s%s",
            ros.node.get_fully_qualified_name(),
            ros.rmw,
            settings.domain_id if settings.domain_id is not None else "from the environment",
            settings.discovery,
            ", ".join(settings.to_ros) or "nothing",
            json.dumps(settings.inputs) if settings.inputs else "nothing",
            f"; cmd_vel {settings.cmd_vel} -> joystick, cmd_vel_safe {settings.cmd_vel_safe}"
            if settings.cmd_vel
            else "",
        )
        next_tick = time.monotonic()
        while not ctx.stopping:
            if not ros.alive:
                raise RuntimeError(f"the ROS 2 executor stopped: {ros.error!r}")
            for r in bus.poll(max(0.0, min(next_tick - time.monotonic(), 0.02))):
                if not guard.accept(r.topic, r.envelope):
                    continue
                try:
                    to_ros.take(r, time.time_ns())
                except (ArithmeticError, ValueError, TypeError) as exc:  # a sample, not a crash
                    unconverted[r.topic] = unconverted.get(r.topic, 0) + 1
                    warn.warning(r.topic, f"{r.topic}: not shown on ROS 2: {exc!r}")
            if to_ros.safe is not None:
                to_ros.safe.timeout_s = params.command_timeout
            now = time.monotonic()
            if now >= next_tick:
                next_tick = max(next_tick + 1.0 / params.rate_hz, now)
                to_ros.idle(time.time_ns())
    finally:
        ros.close()


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    why = rosnode.missing()
    if why and not {"-h", "--help"} & set(argv):
        print(f"forcefield ros2: {why}", file=sys.stderr)
        return 3
    return run_service("ros2", serve, Ros2Params(), argv, __doc__, options=dict(OPTIONS))


if __name__ == "__main__":
    sys.exit(main())
