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
from typing import Any

import numpy as np

from services.perception.core import CameraModel, Perception, ScanInput
from shared import contract, messages
from shared.bus import LOG_EVERY_S
from shared.config import ChairProfile, Params, require
from shared.freshness import SequenceGuard
from shared.service import ServiceContext, run_service
from shared.types import LayeredRanges

SOURCES = ("depth", "scan")
FUTURE_TOLERANCE_S = contract.FUTURE_TOLERANCE_S  # a frame stamped further ahead: ignored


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


class Inputs:
    """The newest usable frame of each sensor and the camera model of the depth frames.

    A frame that cannot be used (intrinsics no camera has, a depth image whose size is
    not the camera's, a frame stamped ahead) is counted by reason and ignored: the last
    good frame stays, growing older, so the layers go stale and the arbiter stops the chair
    rather than acting on it.
    """

    def __init__(self, chair: ChairProfile) -> None:
        self.chair = chair
        self.cam = CameraModel.from_profile(chair.depth)
        self._cam_key: tuple = ()
        self.depth: np.ndarray | None = None
        self.depth_ns = 0
        self.scan: ScanInput | None = None
        self.scan_ns = 0
        self.bad: dict[str, int] = {}  # reason -> frames ignored
        self.future: dict[str, int] = {}
        self.last_bad = ""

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
        if topic == "sensors/camera_info":
            key = (msg.width, msg.height, tuple(float(v) for v in msg.k))
            if key != self._cam_key:
                p = self.chair.depth
                try:
                    self.cam = CameraModel.from_k(
                        msg.width, msg.height, list(msg.k), p.range_min, p.range_max, p.mount
                    )
                except ValueError as exc:
                    return self._refuse("camera_info", str(exc))
                self._cam_key = key
            return False
        if topic == "sensors/depth":
            img = messages.depth_array(msg)
            if img.shape != (self.cam.height, self.cam.width):
                return self._refuse(
                    "depth_size",
                    f"{img.shape[1]}x{img.shape[0]} image, camera_info says"
                    f" {self.cam.width}x{self.cam.height}",
                )
            self.depth, self.depth_ns = img, stamp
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
        has been seen, or when the frame cannot be fused (counted)."""
        if ("depth" in need and self.depth is None) or ("scan" in need and self.scan is None):
            return None
        depth = self.depth if "depth" in need else None
        scan = self.scan if "scan" in need else None
        stamps = [
            t for t, used in ((self.depth_ns, depth), (self.scan_ns, scan)) if used is not None
        ]
        try:
            return core.process(depth, self.cam, scan, min(stamps))
        except Exception as exc:  # noqa: BLE001 - one bad frame must not end perception
            self._refuse("frame", f"{type(exc).__name__}: {exc}")
            return None

    @property
    def bad_frames(self) -> int:
        return sum(self.bad.values())


def serve(ctx: ServiceContext) -> None:
    params: PerceptionParams = ctx.params  # type: ignore[assignment]
    bus = ctx.bus
    bus.subscribe(["sensors/camera_info"], latest=["sensors/depth", "sensors/scan"])
    out = bus.publisher("perception/layers")
    guard = SequenceGuard()
    core = Perception(ctx.chair)
    inputs = Inputs(ctx.chair)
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
