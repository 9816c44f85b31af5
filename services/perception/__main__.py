"""`forcefield perception`: sensors/depth + sensors/camera_info + sensors/scan -> perception/layers.

The shell around the perception core: one source per sensor of the chair profile (each
depth camera on its topics, `sensors/depth` and `sensors/camera_info` for the first,
`sensors/depth/<name>` and `sensors/camera_info/<name>` for each further one; the LIDAR on
`sensors/scan`), keeping the newest usable frame of each; on every new frame it publishes
the layers with the stamp of the OLDEST input that went into them, so a sensor that stops
makes the output stale and the arbiter stops the chair. Nothing is published until every
required source has been seen (`depth` requires every camera).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.perception.core import CameraModel, DepthSource, Perception, ScanInput, ScanSource
from shared import contract, messages
from shared.bus import LOG_EVERY_S
from shared.config import ChairProfile, DepthCameraProfile, Params, require
from shared.freshness import SequenceGuard
from shared.service import ServiceContext, run_service
from shared.types import LayeredRanges

SOURCES = ("depth", "scan")
FUTURE_TOLERANCE_S = contract.FUTURE_TOLERANCE_S  # a frame stamped further ahead: ignored


@dataclass
class PerceptionParams(Params):
    sources: str = "depth,scan"  # which sensors are required: depth (every camera), scan or both

    def validate(self) -> None:
        names = [s for s in self.sources.split(",") if s]
        require(
            bool(names) and all(s in SOURCES for s in names),
            "sources",
            f"expected a comma-separated subset of {', '.join(SOURCES)}, got {self.sources!r}",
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


def serve(ctx: ServiceContext) -> None:
    params: PerceptionParams = ctx.params  # type: ignore[assignment]
    bus = ctx.bus
    core = Perception(ctx.chair)
    inputs = Inputs(ctx.chair)
    queued, latest = inputs.topics
    bus.subscribe(queued, latest=latest)
    out = bus.publisher("perception/layers")
    guard = SequenceGuard()
    bus.extra_stats = lambda: {
        "rejected": guard.counts(),
        "future": dict(inputs.future),
        "bad_frames": inputs.bad_frames,
        "bad": dict(inputs.bad),
        "last_bad": inputs.last_bad,
    }
    logged_at = 0.0
    while not ctx.stopping:
        fresh = False
        bad_before = inputs.bad_frames
        for r in bus.poll(0.05):
            if guard.accept(r.topic, r.envelope):
                fresh |= inputs.take(r.topic, r.msg, time.time_ns())
        layers = inputs.layers(core, params.required()) if fresh else None
        if inputs.bad_frames > bad_before and time.monotonic() - logged_at >= LOG_EVERY_S:
            ctx.log.warning(
                "ignored %d frame(s) so far; last: %s", inputs.bad_frames, inputs.last_bad
            )
            logged_at = time.monotonic()
        if layers is not None:
            out.put(messages.layers_msg(layers))


HELP = """Turns the depth camera's frames and the LIDAR's scans into the nearest obstacle per
direction around the chair in each height layer (legs, body, head), the assistance's one
input. Its output carries the age of its oldest input, so a sensor that stops makes it
stale and the chair stops."""


def main(argv: list[str] | None = None) -> int:
    return run_service("perception", serve, PerceptionParams(), argv, HELP)


if __name__ == "__main__":
    sys.exit(main())
