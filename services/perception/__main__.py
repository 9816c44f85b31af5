"""`forcefield perception`: sensors/depth + sensors/camera_info + sensors/scan -> perception/layers.

The shell around `Perception.process`: keeps the newest frame of each sensor, and on
every new frame publishes the layers with the stamp of the OLDEST input that went into
them, so a sensor that stops makes the output stale and the arbiter stops the chair.
Nothing is published until every required source has been seen.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np

from services.perception.core import CameraModel, Perception, ScanInput
from shared import messages
from shared.config import Params, require
from shared.freshness import SequenceGuard
from shared.service import ServiceContext, run_service

SOURCES = ("depth", "scan")
FUTURE_TOLERANCE_S = 0.05  # a frame stamped further ahead is ignored (and counted)


@dataclass
class PerceptionParams(Params):
    sources: str = "depth,scan"  # which sensors are required: depth, scan or both

    def validate(self) -> None:
        names = [s for s in self.sources.split(",") if s]
        require(
            bool(names) and all(s in SOURCES for s in names),
            "sources",
            f"expected a comma-separated subset of {', '.join(SOURCES)}, got {self.sources!r}",
        )

    def required(self) -> set[str]:
        return {s for s in self.sources.split(",") if s}


def serve(ctx: ServiceContext) -> None:
    params: PerceptionParams = ctx.params  # type: ignore[assignment]
    bus = ctx.bus
    bus.subscribe(["sensors/camera_info"], latest=["sensors/depth", "sensors/scan"])
    out = bus.publisher("perception/layers")
    guard = SequenceGuard()
    core = Perception(ctx.chair)
    profile = ctx.chair.depth
    cam = CameraModel.from_profile(profile)
    cam_key: tuple = ()
    depth: np.ndarray | None = None
    depth_ns = 0
    scan: ScanInput | None = None
    scan_ns = 0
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
            if r.topic == "sensors/camera_info":
                k = (r.msg.width, r.msg.height, tuple(float(v) for v in r.msg.k))
                if k != cam_key:
                    try:
                        cam = CameraModel.from_k(
                            r.msg.width,
                            r.msg.height,
                            list(r.msg.k),
                            profile.range_min,
                            profile.range_max,
                            profile.mount,
                        )
                        cam_key = k
                    except ValueError as exc:
                        bad_frames += 1
                        ctx.log.warning("ignoring camera_info: %s", exc)
            elif r.topic == "sensors/depth":
                depth = messages.depth_array(r.msg)
                depth_ns = messages.stamp_ns(r.msg)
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
                scan_ns = messages.stamp_ns(m)
                fresh = True
        need = params.required()
        if not fresh or ("depth" in need and depth is None) or ("scan" in need and scan is None):
            continue
        use_depth = depth if "depth" in need else None
        use_scan = scan if "scan" in need else None
        stamps = [t for t, used in ((depth_ns, use_depth), (scan_ns, use_scan)) if used is not None]
        try:
            layers = core.process(use_depth, cam, use_scan, min(stamps))
        except ValueError as exc:
            bad_frames += 1
            ctx.log.warning("dropped a frame: %s", exc)
            continue
        out.put(messages.layers_msg(layers))


HELP = """Turns the depth camera's frames and the LIDAR's scans into the nearest obstacle per
direction around the chair in each height layer (legs, body, head), the assistance's one
input. Its output carries the age of its oldest input, so a sensor that stops makes it
stale and the chair stops."""


def main(argv: list[str] | None = None) -> int:
    return run_service("perception", serve, PerceptionParams(), argv, HELP)


if __name__ == "__main__":
    sys.exit(main())
