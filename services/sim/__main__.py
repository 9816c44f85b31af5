"""`forcefield sim`: the 2.5D sim world on the bus.

Physics (`SimWorld`) driven by `motor/command`, the depth cameras and the LIDAR
(`Raycaster`, the chair rendered into each), ground truth and events. Publishes
`sensors/depth` + `sensors/camera_info` (the first camera, 30 Hz; a further camera
<name> on `sensors/depth/<name>` + `sensors/camera_info/<name>`), `sensors/scan` (20 Hz),
`motor/state` (the drifting odometry) and `sim/truth` (the exact pose, 50 Hz) and
`sim/events`.
Like a real chair controller, the sim stops driving the wheels when `motor/command` is
older than `command_timeout`, so a dead motor driver cannot leave the chair running.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.sim.events import RunEvent
from services.sim.physics import SimWorld
from services.sim.raycast import sensor_rig
from shared import contract, messages
from shared.config import ChairProfile, Params, contract_bounded, require
from shared.freshness import SequenceGuard
from shared.scenario import load_scenario
from shared.service import ServiceContext, run_service
from shared.types import CollisionEvent, WheelDemand

STEP_S = 0.01
FUTURE_TOLERANCE_S = contract.FUTURE_TOLERANCE_S  # further ahead: ignored, as the motor does


@dataclass
class SimParams(Params):
    scenario: str = "desk-approach"
    seed: int = 0
    depth_scale: float = 1.0  # 0.25 renders 160x120 at the same field of view
    noise: bool = True
    # s: like the chair's own controller, no wheel demand older than the contract's
    command_timeout: float = contract_bounded(contract.COMMAND_TIMEOUT_S, "command timeout")
    state_hz: float = 50.0
    interactive: bool = False  # a person drives: the run never ends for lack of progress

    def validate(self) -> None:
        require(
            0.05 <= self.depth_scale <= 1.0,
            "depth_scale",
            f"must be in [0.05, 1], got {self.depth_scale}",
        )
        require(self.state_hz > 0, "state_hz", "must be > 0")


class Schedule:
    """When each periodic output is next due, in sim seconds."""

    def __init__(self, rates: dict[str, float]) -> None:
        self.period = {k: 1.0 / v for k, v in rates.items()}
        self.next = dict.fromkeys(rates, 0.0)

    def due(self, t: float) -> list[str]:
        out = [k for k, n in self.next.items() if t + 1e-9 >= n]
        for k in out:
            self.next[k] = max(self.next[k] + self.period[k], t)
        return out


def event_msg(stamp: int, ev: CollisionEvent | RunEvent):  # type: ignore[no-untyped-def]
    if isinstance(ev, CollisionEvent):
        return messages.sim_event_msg(
            stamp,
            "collision",
            ev.t,
            ev.layer,
            ev.obstacle,
            ev.where,
            ev.in_view,
            ev.point[0],
            ev.point[1],
        )
    return messages.sim_event_msg(
        stamp, ev.kind, ev.t, obstacle=ev.detail, x=ev.point[0], y=ev.point[1]
    )


def wheel_demand(msg: Any, chair: ChairProfile) -> WheelDemand | None:
    """The wheel demand of a `motor/command`, or None past the chair's wheel limit (the
    chair's controller refuses what its own joystick could never ask for)."""
    left, right = float(msg.left), float(msg.right)
    if max(abs(left), abs(right)) > chair.drive.wheel_limit + 1e-6:
        return None
    return WheelDemand(left, right)


def serve(ctx: ServiceContext) -> None:
    params: SimParams = ctx.params  # type: ignore[assignment]
    chair = ctx.chair
    scn = load_scenario(params.scenario)
    world = SimWorld(scn, chair, seed=params.seed)
    if params.interactive:
        world.monitor.no_progress_s = math.inf
    rig = sensor_rig(scn, chair, scale=params.depth_scale)
    ray = rig[0]
    rng = np.random.default_rng([params.seed, 7]) if params.noise else None  # as lockstep
    a_min, a_inc, _ = ray.scan_angles()
    bus = ctx.bus
    bus.subscribe(["motor/command"])
    cameras = {
        f"depth:{r.camera.name}": (r, *messages.depth_topics(i, r.camera.name))
        for i, r in enumerate(rig)
    }
    topics = [t for _, image, info in cameras.values() for t in (image, info)]
    pubs = {
        t: bus.publisher(t)
        for t in (*topics, "sensors/scan", "motor/state", "sim/truth", "sim/events")
    }
    guard = SequenceGuard()
    future = {"motor/command": 0}
    invalid = {"motor/command": 0}
    bus.extra_stats = lambda: {
        "rejected": guard.counts(),
        "future": dict(future),
        "invalid": dict(invalid),
        "scenario": scn.name,
        "t": round(world.t, 3),
        "outcome": world.outcome().as_dict(),
    }
    ctx.log.info(
        "scenario %s (%s): %d obstacles, depth %s",
        scn.name,
        scn.source,
        len(scn.obstacles),
        ", ".join(f"{r.camera.name} {r.camera.width}x{r.camera.height}" for r in rig),
    )
    rates = {k: r.camera.rate_hz for k, (r, _, _) in cameras.items()}
    sched = Schedule({**rates, "scan": chair.lidar.rate_hz, "state": params.state_hz})
    demand = WheelDemand(0.0, 0.0)
    demand_ns = 0
    t0 = time.monotonic()
    announced = False
    while not ctx.stopping:
        wait = max(0.0, t0 + world.t + STEP_S - time.monotonic())
        for r in bus.poll(wait):
            if not guard.accept(r.topic, r.envelope):
                continue
            if messages.stamp_ns(r.msg) - time.time_ns() > FUTURE_TOLERANCE_S * 1e9:
                future[r.topic] += 1  # else it would keep the watchdog below fresh for that long
            elif (d := wheel_demand(r.msg, chair)) is None:
                invalid[r.topic] += 1  # past the chair's wheel limit: no drive would follow it
            else:
                demand = d
                demand_ns = messages.stamp_ns(r.msg)
        if time.monotonic() < t0 + world.t + STEP_S:
            continue
        now_ns = time.time_ns()
        fresh = now_ns - demand_ns <= params.command_timeout * 1e9
        events = world.step(STEP_S, demand if fresh else WheelDemand(0.0, 0.0))
        for ev in events:
            pubs["sim/events"].put(event_msg(now_ns, ev))
            if isinstance(ev, RunEvent) and not announced:
                out = world.outcome()
                ctx.log.info(
                    "run ended: %s at %.1f s, %d collisions",
                    out.reason,
                    out.time_s,
                    len(out.collisions),
                )
                announced = True
            elif isinstance(ev, CollisionEvent):
                ctx.log.info(
                    "collision: %s layer with %s (%s, %s)",
                    ev.layer,
                    ev.obstacle,
                    ev.where,
                    "in view" if ev.in_view else "out of view",
                )
        for what in sched.due(world.t):
            stamp = time.time_ns()
            if what == "state":
                pubs["sim/truth"].put(messages.odometry(stamp, world.pose, world.motion, "world"))
                odo, odo_motion = world.odometry, world.odometry_motion
                pubs["motor/state"].put(messages.odometry(stamp, odo, odo_motion, "odom"))
            elif what == "scan":
                pubs["sensors/scan"].put(
                    messages.scan_msg(
                        stamp,
                        ray.scan(world.pose, rng),
                        a_min,
                        a_inc,
                        chair.lidar.range_min,
                        chair.lidar.range_max,
                        1.0 / chair.lidar.rate_hz,
                    )
                )
            elif what in cameras:
                r, image, info = cameras[what]
                cam, frame = r.camera, f"{r.camera.name}_optical"
                img = r.depth_mm(world.pose, rng)
                pubs[image].put(messages.depth_image_msg(stamp, img, frame))
                pubs[info].put(
                    messages.camera_info_msg(
                        stamp, cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, frame
                    )
                )
        lag = time.monotonic() - (t0 + world.t)
        if lag > 1.0:
            ctx.log.warning("sim is %.1f s behind real time; skipping ahead", lag)
            t0 += lag


HELP = """A simulated room in place of a real chair: the chair's motion (physics of its
footprint), its depth camera and LIDAR (rendered, with noise), the ground truth and the
run's events (collisions, goal). Like a real chair controller it stops driving the
wheels when no motor command came for command_timeout."""


def main(argv: list[str] | None = None) -> int:
    return run_service(
        "sim", serve, SimParams(), argv, HELP, check=lambda _s, p: load_scenario(p.scenario)
    )


if __name__ == "__main__":
    sys.exit(main())
