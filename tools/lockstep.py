"""One trial in lockstep, in one process, as fast as the machine goes.

The same cores as the stack on the bus, in the same order and at the same rates, on a
simulated clock: the sim world (`SimWorld`), its sensors (a `Raycaster` per depth camera,
the chair rendered into each), perception (`Perception`, one source per sensor), a
virtual driver at 50 Hz, the DLAFF arbiter behind its safety wrapper (`dlaff.step`, fed
the odometry's motion, as `motor/state` carries it) and the motor driver's core
(`MotorCore`), which feeds the wheel demands back to the world; in the `predictive` mode
also the obstacle memory (`ObstacleMemory`), fed with every perception frame at the
odometry pose (the sim's `motor/state`, never its truth) and carried in the layers'
`remembered` ranges (`remember_frame`), as perception publishes them on the bus: the
arbiter reads the memory from the layers alone. Deterministic for a seed.
What is left out is the bus's latency (a few milliseconds): a trial over the bus
(`--bus`) measures that.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from services.arbiter.dlaff import ArbiterParams, step
from services.joystick.virtual import VirtualDriver
from services.motor.core import MotorCore, MotorParams
from services.perception.core import CameraModel, Perception, ScanInput
from services.perception.memory import ObstacleMemory, remember_frame
from services.sim.physics import SimWorld
from services.sim.raycast import sensor_rig
from shared.config import ChairProfile
from shared.scenario import Scenario
from shared.types import JoystickDemand, LayeredRanges, WheelDemand

DT = 0.01  # s, the world's step (physics substeps inside)
JOYSTICK_HZ = 50.0
MOTOR_HZ = 50.0
PATH_HZ = 5.0
CLEARANCE_HZ = 20.0  # minimum clearance sampled at 20 Hz: 6 cm of travel at full speed
GRACE_S = 1.0  # after the time limit, the world says time_limit; stop a little later


@dataclass(frozen=True)
class TrialSpec:
    scenario: Scenario
    chair: ChairProfile
    driver: str  # a virtual driver profile name
    mode: str  # none, dlaff2d, dlaff3d, predictive
    seed: int
    depth_scale: float = 0.25  # 160x120: the same field of view, a sixteenth of the rays
    noise: bool = True
    memory: bool = True  # predictive mode: the obstacle memory on (off: what is seen now only)
    arbiter: tuple[tuple[str, Any], ...] = ()  # arbiter parameters other than the mode


@dataclass
class TrialResult:
    outcome: dict[str, Any]
    override: float  # mean |demand - command| per wheel over the run, / max_speed
    sim_time_s: float
    steps: int
    frames: int  # depth frames rendered, every camera counted
    counters: dict[str, int] = field(default_factory=dict)
    path: list[tuple[float, float, float]] = field(default_factory=list)  # x, y, yaw at 5 Hz

    def as_run(self) -> dict[str, Any]:
        out = dict(self.outcome)
        out["override"] = round(self.override, 4)
        out["path"] = [[round(x, 3), round(y, 3), round(yaw, 3)] for x, y, yaw in self.path]
        return out


class Every:
    """A periodic clock on the simulated time line."""

    def __init__(self, hz: float) -> None:
        self.period = 1.0 / hz
        self.next = 0.0

    def due(self, t: float) -> bool:
        if t + 1e-9 < self.next:
            return False
        self.next += self.period
        if self.next <= t:
            self.next = t + self.period
        return True


def run_trial(spec: TrialSpec, on_step: Callable[[float], None] | None = None) -> TrialResult:
    """Run one trial to its end (goal, drop, no progress or time limit).

    On one thread: OpenCV's thread pool costs more than it gives on a trial's small frames
    (and the cores are the other trials' in a pool); its setting is restored after.
    """
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        return _run(spec, on_step)
    finally:
        cv2.setNumThreads(threads)


def _run(spec: TrialSpec, on_step: Callable[[float], None] | None) -> TrialResult:
    scn, chair = spec.scenario, spec.chair
    rig = sensor_rig(scn, chair, scale=spec.depth_scale)
    ray = rig[0]
    world = SimWorld(scn, chair, seed=spec.seed, clearance_hz=CLEARANCE_HZ)
    memory_on = spec.mode == "predictive" and spec.memory
    perception = Perception(chair, seen_whole=memory_on)
    cameras = [
        (r, perception.depth_source(CameraModel.from_profile(r.camera), r.camera.name)) for r in rig
    ]
    scan_source = perception.scan_source()
    sources = [src for _, src in cameras] + [scan_source]
    rng = np.random.default_rng([spec.seed, 7]) if spec.noise else None
    d = chair.drive
    driver = VirtualDriver.for_scenario(scn, spec.driver, spec.seed, d)
    motor = MotorCore(MotorParams.from_chair(chair))
    params = ArbiterParams(mode=spec.mode)
    params.update(dict(spec.arbiter))
    a_min, a_inc, _ = ray.scan_angles()
    lidar = chair.lidar
    names = [lp.name for lp in chair.layers]
    memory = ObstacleMemory(names) if memory_on else None

    depth_clocks, scan_clock = [Every(r.camera.rate_hz) for r in rig], Every(lidar.rate_hz)
    joy_clock, motor_clock = Every(JOYSTICK_HZ), Every(MOTOR_HZ)
    path_clock = Every(PATH_HZ)
    path: list[tuple[float, float, float]] = []
    layers: LayeredRanges | None = None
    demand: JoystickDemand | None = None
    wheels = WheelDemand(0.0, 0.0)
    seq = 0
    override_sum = 0.0
    override_n = 0
    frames = 0
    steps = 0
    t_end = scn.time_limit + GRACE_S
    while not world.ended and world.t < t_end:
        t = world.t
        t_ns = int(round(t * 1e9))
        pose = world.pose
        if path_clock.due(t):
            path.append((pose.x, pose.y, pose.yaw))
        fresh = False
        for (r, src), clock in zip(cameras, depth_clocks, strict=True):
            if clock.due(t):
                src.update(r.depth_mm(pose, rng), t_ns)
                fresh = True
                frames += 1
        if scan_clock.due(t):
            scan = ScanInput(
                ray.scan(pose, rng), a_min, a_inc, lidar.range_min, lidar.range_max, lidar.mount
            )
            scan_source.update(scan, t_ns)
            fresh = True
        if fresh and all(src.stamp_ns is not None for src in sources):
            layers = perception.fuse(sources)  # stamped with the oldest input
            if memory is not None:  # as perception's shell: remembered in the layers
                layers = remember_frame(memory, world.odometry, layers)
        if joy_clock.due(t):
            demand = driver.step(t, pose, world.motion)
            odo = world.odometry_motion
            res = step(t_ns, demand, t_ns, layers, odo, t_ns, chair, params, False)
            seq += 1
            motor.command(t_ns, t_ns, seq, res.wheels.left, res.wheels.right)
            override_sum += (
                abs(res.demand.left - res.wheels.left) + abs(res.demand.right - res.wheels.right)
            ) / (2 * d.max_speed)
            override_n += 1
        if motor_clock.due(t):
            left, right, _ = motor.update(t_ns)
            wheels = WheelDemand(left, right)
        world.step(DT, wheels)
        steps += 1
        if on_step is not None:
            on_step(world.t)
    outcome = world.outcome().as_dict()
    p = world.pose
    path.append((p.x, p.y, p.yaw))
    return TrialResult(
        outcome,
        override_sum / max(1, override_n),
        world.t,
        steps,
        frames,
        dict(motor.counters),
        path,
    )


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean and standard deviation over runs, as Table I (time over completed runs)."""

    def stats(values: list[float]) -> dict[str, float | None]:
        if not values:
            return {"mean": None, "sd": None}
        a = np.asarray(values, dtype=float)
        return {
            "mean": round(float(a.mean()), 4),
            "sd": round(float(a.std(ddof=1)) if len(a) > 1 else 0.0, 4),
        }

    completed = [r for r in runs if r["completed"]]
    layers = sorted({k for r in runs for k in r["min_clearance"]})
    return {
        "runs": len(runs),
        "completed": len(completed),
        "completion_rate": round(len(completed) / len(runs), 4) if runs else None,
        "time_s": stats([r["time_s"] for r in completed]),
        "collisions": stats([len(r["collisions"]) for r in runs]),
        "collisions_total": sum(len(r["collisions"]) for r in runs),
        "collisions_in_view": sum(c["in_view"] for r in runs for c in r["collisions"]),
        "override": stats([r["override"] for r in runs]),
        "min_clearance": {
            k: stats(
                [
                    r["min_clearance"][k]
                    for r in runs
                    if r["min_clearance"].get(k) is not None
                    and math.isfinite(r["min_clearance"][k])
                ]
            )
            for k in layers
        },
    }
