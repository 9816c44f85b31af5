"""`forcefield perception`: sensors/depth + sensors/camera_info + sensors/scan -> perception/layers.

The shell around the perception core: one source per sensor of the chair profile (each
depth camera on its topics, `sensors/depth` and `sensors/camera_info` for the first,
`sensors/depth/<name>` and `sensors/camera_info/<name>` for each further one; the LIDAR on
`sensors/scan`), keeping the newest usable frame of each; on every new frame it publishes
the layers with the stamp of the OLDEST input that went into them, so a sensor that stops
makes the output stale and the arbiter stops the chair. Nothing is published until every
required source has been seen (`depth` requires every camera).

In the layers goes perception's obstacle memory (`services/perception/memory.py`, for
the `predictive` mode): every fused frame is remembered at the odometry pose of the
newest `motor/state` (never the sim's truth), and each layer carries, per bin, the
nearest remembered obstacle (`remembered`, `remembered_drop`). Without odometry, or with
odometry older than `odometry_timeout`, the layers go out without memory (said once in
the log per outage): a memory placed by a stale pose would be in the wrong place.
Odometry that does not decode or holds values no chair has (NaN, inf, huge) is dropped
and counted by the bus (`decode_errors` of motor/state in the stats).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.perception.core import CameraModel, DepthSource, Perception, ScanInput, ScanSource
from services.perception.memory import MemoryParams, ObstacleMemory, remember_frame
from shared import contract, messages
from shared.bus import LOG_EVERY_S
from shared.config import (
    ChairProfile,
    ConfigError,
    DepthCameraProfile,
    Params,
    bounded,
    contract_bounded,
    require,
)
from shared.freshness import SequenceGuard
from shared.service import ServiceContext, run_service
from shared.types import LayeredRanges, Pose2D

SOURCES = ("depth", "scan")
FUTURE_TOLERANCE_S = contract.FUTURE_TOLERANCE_S  # a frame stamped further ahead: ignored


_MEMORY = MemoryParams()


@dataclass
class PerceptionParams(Params):
    sources: str = "depth,scan"  # which sensors are required: depth (every camera), scan or both
    # the obstacle memory (MemoryParams): off, the layers carry no `remembered`
    memory: bool = True
    memory_horizon: float = bounded(_MEMORY.horizon, gt=0.0, le=3600.0)  # s unseen -> forgotten
    memory_radius: float = bounded(_MEMORY.radius, gt=0.0, le=50.0)  # m from the chair
    memory_cap: int = bounded(_MEMORY.cap, ge=1, le=1_000_000)  # points, all layers
    memory_cell: float = bounded(_MEMORY.cell, gt=0.0, le=1.0)  # m, one point per cell
    memory_free_tolerance: float = bounded(_MEMORY.free_tolerance, ge=0.0, le=1.0)  # m
    memory_travel: float = bounded(_MEMORY.travel, gt=0.0, le=100.0)  # m of motion unseen
    memory_drop_travel: float = bounded(_MEMORY.drop_travel, gt=0.0, le=100.0)  # the same, drops
    memory_align: bool = _MEMORY.align  # the memory aligned with the LIDAR's scans (drift out)
    # s: older odometry places no memory (the layers go out without it)
    odometry_timeout: float = contract_bounded(contract.PERCEPTION_TIMEOUT_S, "odometry timeout")

    def validate(self) -> None:
        names = [s for s in self.sources.split(",") if s]
        require(
            bool(names) and all(s in SOURCES for s in names),
            "sources",
            f"expected a comma-separated subset of {', '.join(SOURCES)}, got {self.sources!r}",
        )
        try:
            self.memory_params()
        except ConfigError as exc:
            raise ConfigError(f"memory_{exc}") from None

    def memory_params(self) -> MemoryParams:
        return MemoryParams(
            cell=self.memory_cell,
            horizon=self.memory_horizon,
            cap=int(self.memory_cap),
            radius=self.memory_radius,
            free_tolerance=self.memory_free_tolerance,
            travel=self.memory_travel,
            drop_travel=self.memory_drop_travel,
            align=bool(self.memory_align),
        )

    def required(self) -> set[str]:
        return {s for s in self.sources.split(",") if s}


@dataclass
class Camera:
    """One depth camera of the profile: its topics, its model and its newest usable frame."""

    profile: DepthCameraProfile
    image_topic: str
    info_topic: str
    cam: CameraModel
    key: tuple = ()
    depth: np.ndarray | None = None
    depth_ns: int = 0


class Inputs:
    """The newest usable frame of each sensor and the camera model of each camera's frames.

    A frame that cannot be used (intrinsics no camera has, a depth image whose size is
    not the camera's, a frame stamped ahead) is counted by reason and ignored: the last
    good frame stays, growing older, so the layers go stale and the arbiter stops the chair
    rather than acting on it. `cam` and `depth` are the first camera's.
    """

    def __init__(self, chair: ChairProfile) -> None:
        self.chair = chair
        self.cameras: list[Camera] = []
        for i, prof in enumerate(chair.cameras):
            image, info = messages.depth_topics(i, prof.name)
            self.cameras.append(Camera(prof, image, info, CameraModel.from_profile(prof)))
        self._by_image = {c.image_topic: c for c in self.cameras}
        self._by_info = {c.info_topic: c for c in self.cameras}
        self.scan: ScanInput | None = None
        self.scan_ns = 0
        self.bad: dict[str, int] = {}  # reason -> frames ignored
        self.future: dict[str, int] = {}
        self.last_bad = ""
        self._sources: tuple[Perception, list[DepthSource], ScanSource] | None = None

    @property
    def topics(self) -> tuple[list[str], list[str]]:
        """(queued: the camera_info topics, newest only: the depth topics and the scan)."""
        return list(self._by_info), [*self._by_image, "sensors/scan"]

    @property
    def cam(self) -> CameraModel:
        return self.cameras[0].cam

    @property
    def depth(self) -> np.ndarray | None:
        return self.cameras[0].depth

    def _refuse(self, reason: str, detail: str) -> bool:
        self.bad[reason] = self.bad.get(reason, 0) + 1
        self.last_bad = f"{reason}: {detail}"
        return False

    def take(self, topic: str, msg: Any, now_ns: int) -> bool:
        """Keep `msg` if it can be used; True when it is a new depth frame or scan."""
        stamp = messages.stamp_ns(msg)
        if stamp - now_ns > FUTURE_TOLERANCE_S * 1e9:
            # a frame from ahead would make the oldest-input stamp of the layers look fresh
            self.future[topic] = self.future.get(topic, 0) + 1
            return False
        if topic in self._by_info:
            c = self._by_info[topic]
            key = (msg.width, msg.height, tuple(float(v) for v in msg.k))
            if key != c.key:
                p = c.profile
                try:
                    c.cam = CameraModel.from_k(
                        msg.width, msg.height, list(msg.k), p.range_min, p.range_max, p.mount
                    )
                except ValueError as exc:
                    return self._refuse("camera_info", str(exc))
                c.key = key
            return False
        if topic in self._by_image:
            c = self._by_image[topic]
            img = messages.depth_array(msg)
            if img.shape != (c.cam.height, c.cam.width):
                return self._refuse(
                    "depth_size",
                    f"{img.shape[1]}x{img.shape[0]} image on {topic}, camera_info says"
                    f" {c.cam.width}x{c.cam.height}",
                )
            c.depth, c.depth_ns = img, stamp
            return True
        if topic == "sensors/scan":
            self.scan = ScanInput(
                msg.ranges,
                msg.angle_min,
                msg.angle_increment,
                msg.range_min,
                msg.range_max,
                self.chair.lidar.mount,
            )
            self.scan_ns = stamp
            return True
        return False

    def layers(self, core: Perception, need: set[str]) -> LayeredRanges | None:
        """The fused layers, stamped with the oldest input; None until every source needed
        has been seen, or when a frame cannot be fused (counted)."""
        if ("depth" in need and any(c.depth is None for c in self.cameras)) or (
            "scan" in need and self.scan is None
        ):
            return None
        if self._sources is None or self._sources[0] is not core:
            cams = [core.depth_source(c.cam, c.profile.name) for c in self.cameras]
            self._sources = (core, cams, core.scan_source())
        _, cam_sources, scan_source = self._sources
        sources: list[DepthSource | ScanSource] = []
        if "depth" in need:
            for c, src in zip(self.cameras, cam_sources, strict=True):
                src.update(c.depth, c.depth_ns, c.cam)  # type: ignore[arg-type]
                sources.append(src)
        if "scan" in need:
            scan_source.update(self.scan, self.scan_ns)  # type: ignore[arg-type]
            sources.append(scan_source)
        try:
            return core.fuse(sources)
        except Exception as exc:  # noqa: BLE001 - one bad frame must not end perception
            for src in sources:
                src.clear()  # fused again from its next frame
            self._sources = None
            self._refuse("frame", f"{type(exc).__name__}: {exc}")
            return None

    @property
    def bad_frames(self) -> int:
        return sum(self.bad.values())


JUMP_SLACK_M = 0.25  # m beyond twice the chair's top speed over the gap: a jump
JUMP_SLACK_RAD = 0.5  # rad beyond twice its top turn rate


class Odometry:
    """The newest usable pose of `motor/state` and what became of the others: a sample
    stamped further ahead than clocks disagree is counted (`future`) and ignored; one
    older than the newest is left to the sequence guard. A pose farther from the last
    than the chair can go in the time between (twice its top speed and turn rate, plus
    JUMP_SLACK_*: an odometry that restarted from zero, or another source) is counted
    (`jumps`) and taken, and `jumped` set: a memory placed by the old frame is wrong."""

    def __init__(self, max_speed: float = math.inf, max_turn: float = math.inf) -> None:
        self.pose: Pose2D | None = None
        self.stamp_ns = 0
        self.received = 0
        self.future = 0
        self.bad = 0
        self.jumps = 0
        self.jumped = False
        self._max_speed, self._max_turn = max_speed, max_turn

    def take(self, msg: Any, now_ns: int) -> None:
        stamp = messages.stamp_ns(msg)
        if stamp - now_ns > FUTURE_TOLERANCE_S * 1e9:
            self.future += 1
            return
        pose = messages.odometry_pose(msg)
        if not all(math.isfinite(v) for v in (pose.x, pose.y, pose.yaw)):  # the bus checks too
            self.bad += 1
            return
        if self.pose is not None:
            dt = max(0.0, (stamp - self.stamp_ns) / 1e9)
            moved = math.hypot(pose.x - self.pose.x, pose.y - self.pose.y)
            turned = abs(math.remainder(pose.yaw - self.pose.yaw, math.tau))
            if (
                moved > 2.0 * self._max_speed * dt + JUMP_SLACK_M
                or turned > 2.0 * self._max_turn * dt + JUMP_SLACK_RAD
            ):
                self.jumps += 1
                self.jumped = True
        self.pose, self.stamp_ns = pose, stamp
        self.received += 1

    def fresh(self, now_ns: int, timeout_s: float) -> Pose2D | None:
        """The pose, or None when there is none or it is older than `timeout_s`."""
        if self.pose is None or now_ns - self.stamp_ns > timeout_s * 1e9:
            return None
        return self.pose


class Memory:
    """The shell's obstacle memory: made from the parameters, made again when the cell
    changes (points are kept per cell), the other settings applied as they change."""

    def __init__(self, chair: ChairProfile) -> None:
        self.names = [lp.name for lp in chair.layers]
        self.memory: ObstacleMemory | None = None
        self.frames = 0  # frames remembered
        self.without = 0  # frames published without memory (no odometry, or stale)

    def apply(self, params: PerceptionParams) -> ObstacleMemory | None:
        if not params.memory:
            self.memory = None
            return None
        want = params.memory_params()
        if self.memory is None or self.memory.params.cell != want.cell:
            self.memory = ObstacleMemory(self.names, want)
        elif self.memory.params != want:
            self.memory.params = want
        return self.memory

    def stats(self) -> dict[str, Any]:
        m = self.memory
        return {
            "frames": self.frames,
            "without_odometry": self.without,
            "points": len(m) if m is not None else 0,
            "cleared": m.cleared if m is not None else 0,
            "expired": m.expired if m is not None else 0,
            "dropped": m.dropped if m is not None else 0,
        }


def serve(ctx: ServiceContext) -> None:
    params: PerceptionParams = ctx.params  # type: ignore[assignment]
    bus = ctx.bus
    core = Perception(ctx.chair)
    inputs = Inputs(ctx.chair)
    queued, latest = inputs.topics
    bus.subscribe(queued, latest=[*latest, "motor/state"])
    out = bus.publisher("perception/layers")
    guard = SequenceGuard()
    odometry = Odometry(ctx.chair.drive.max_speed, ctx.chair.drive.max_turn)
    memory = Memory(ctx.chair)
    bus.extra_stats = lambda: {
        "rejected": guard.counts(),
        "future": {**inputs.future, "motor/state": odometry.future},
        "bad_frames": inputs.bad_frames,
        "bad": dict(inputs.bad),
        "last_bad": inputs.last_bad,
        "odometry": {"used": odometry.received, "bad": odometry.bad, "jumps": odometry.jumps},
        "memory": memory.stats(),
    }
    logged_at = 0.0
    remembering: bool | None = None  # None until the first frame: said once per change
    while not ctx.stopping:
        fresh = False
        bad_before = inputs.bad_frames
        for r in bus.poll(0.05):
            if not guard.accept(r.topic, r.envelope):
                continue
            if r.topic == "motor/state":
                odometry.take(r.msg, time.time_ns())
            else:
                fresh |= inputs.take(r.topic, r.msg, time.time_ns())
        layers = inputs.layers(core, params.required()) if fresh else None
        if inputs.bad_frames > bad_before and time.monotonic() - logged_at >= LOG_EVERY_S:
            ctx.log.warning(
                "ignored %d frame(s) so far; last: %s", inputs.bad_frames, inputs.last_bad
            )
            logged_at = time.monotonic()
        if layers is None:
            continue
        if odometry.jumped:
            odometry.jumped = False
            if memory.memory is not None and len(memory.memory):
                ctx.log.warning(
                    "odometry on motor/state jumped (to %.2f, %.2f): the memory starts afresh",
                    odometry.pose.x,  # type: ignore[union-attr]
                    odometry.pose.y,  # type: ignore[union-attr]
                )
            memory.memory = None
        mem = memory.apply(params)
        if mem is not None:
            pose = odometry.fresh(time.time_ns(), params.odometry_timeout)
            if (pose is not None) != remembering:
                if pose is None and odometry.pose is None:  # normal while the stack starts
                    ctx.log.info("no odometry on motor/state yet: the layers go without memory")
                elif pose is None:
                    ctx.log.warning(
                        "no fresh odometry on motor/state (older than %g s): the layers go"
                        " without memory",
                        params.odometry_timeout,
                    )
                elif remembering is not None:
                    ctx.log.info("fresh odometry on motor/state: the layers carry the memory")
                remembering = pose is not None
            layers = remember_frame(mem, pose, layers)
            if pose is None:
                memory.without += 1
            else:
                memory.frames += 1
        out.put(messages.layers_msg(layers))


HELP = """Turns the depth camera's frames and the LIDAR's scans into the nearest obstacle per
direction around the chair in each height layer (legs, body, head), the assistance's one
input. Its output carries the age of its oldest input, so a sensor that stops makes it
stale and the chair stops. It also remembers what it saw, placed by the odometry of
motor/state, and publishes per direction the nearest remembered obstacle beside what is
seen now (memory_* parameters; without fresh odometry, no memory)."""


def main(argv: list[str] | None = None) -> int:
    return run_service("perception", serve, PerceptionParams(), argv, HELP)


if __name__ == "__main__":
    sys.exit(main())
