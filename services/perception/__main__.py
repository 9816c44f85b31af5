"""`forcefield perception`: sensors/depth + sensors/camera_info + sensors/scan -> perception/layers.

The shell around the perception core: one source per sensor of the chair profile (each
depth camera on its topics, `sensors/depth` and `sensors/camera_info` for the first,
`sensors/depth/<name>` and `sensors/camera_info/<name>` for each further one; the LIDAR on
`sensors/scan`), keeping the newest frame of each; on every new frame it publishes the
layers with the stamp of the OLDEST input that went into them, so a sensor that stops
makes the output stale and the arbiter stops the chair. Nothing is published until every
required source has been seen; a frame that cannot be fused is dropped, counted, and its
source waits for its next frame.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

from services.perception.core import CameraModel, DepthSource, Perception, ScanInput
from shared import messages
from shared.config import DepthCameraProfile, Params, require
from shared.freshness import SequenceGuard
from shared.service import ServiceContext, run_service

SOURCES = ("depth", "scan")
FUTURE_TOLERANCE_S = 0.05  # a frame stamped further ahead is ignored (and counted)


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
    """One depth camera of the profile: its topics, its profile and its perception source."""

    profile: DepthCameraProfile
    image_topic: str
    info_topic: str
    source: DepthSource
    model: CameraModel
    info_key: tuple = ()


def serve(ctx: ServiceContext) -> None:
    params: PerceptionParams = ctx.params  # type: ignore[assignment]
    bus = ctx.bus
    core = Perception(ctx.chair)
    cameras: list[Camera] = []
    for i, prof in enumerate(ctx.chair.cameras):
        image, info = messages.depth_topics(i, prof.name)
        model = CameraModel.from_profile(prof)
        cameras.append(Camera(prof, image, info, core.depth_source(model, prof.name), model))
    by_image = {c.image_topic: c for c in cameras}
    by_info = {c.info_topic: c for c in cameras}
    scan_source = core.scan_source()
    bus.subscribe(list(by_info), latest=[*by_image, "sensors/scan"])
    out = bus.publisher("perception/layers")
    guard = SequenceGuard()
    bad_frames = 0
    future: dict[str, int] = {}
    bus.extra_stats = lambda: {
        "rejected": guard.counts(),
        "future": dict(future),
        "bad_frames": bad_frames,
    }
    while not ctx.stopping:
        fresh = False
        for r in bus.poll(0.05):
            if not guard.accept(r.topic, r.envelope):
                continue
            if messages.stamp_ns(r.msg) - time.time_ns() > FUTURE_TOLERANCE_S * 1e9:
                # a frame from ahead would make the oldest-input stamp below look fresh
                future[r.topic] = future.get(r.topic, 0) + 1
                continue
            if r.topic in by_info:
                cam = by_info[r.topic]
                k = (r.msg.width, r.msg.height, tuple(float(v) for v in r.msg.k))
                if k != cam.info_key:
                    try:
                        cam.model = CameraModel.from_k(
                            r.msg.width,
                            r.msg.height,
                            list(r.msg.k),
                            cam.profile.range_min,
                            cam.profile.range_max,
                            cam.profile.mount,
                        )
                        cam.info_key = k
                    except ValueError as exc:
                        bad_frames += 1
                        ctx.log.warning("ignoring %s: %s", r.topic, exc)
            elif r.topic in by_image:
                cam = by_image[r.topic]
                cam.source.update(messages.depth_array(r.msg), messages.stamp_ns(r.msg), cam.model)
                fresh = True
            elif r.topic == "sensors/scan":
                m = r.msg
                scan = ScanInput(
                    m.ranges,
                    m.angle_min,
                    m.angle_increment,
                    m.range_min,
                    m.range_max,
                    ctx.chair.lidar.mount,
                )
                scan_source.update(scan, messages.stamp_ns(m))
                fresh = True
        need = params.required()
        sources = ([c.source for c in cameras] if "depth" in need else []) + (
            [scan_source] if "scan" in need else []
        )
        if not fresh or any(s.stamp_ns is None for s in sources):
            continue
        try:
            for s in sources:
                try:
                    s.part()
                except ValueError:
                    s.clear()
                    raise
        except ValueError as exc:
            bad_frames += 1
            ctx.log.warning("dropped a frame: %s", exc)
            continue
        out.put(messages.layers_msg(core.fuse(sources)))


def main(argv: list[str] | None = None) -> int:
    return run_service("perception", serve, PerceptionParams(), argv, __doc__)


if __name__ == "__main__":
    sys.exit(main())
