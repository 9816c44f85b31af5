"""Benchmark of the perception core: one 640x480 16UC1 frame plus a 720-beam scan.

The scene is a small room seen by the default chair's camera: floor, walls, a desk top
the legs pass under, a pillar; the frame carries range-squared noise and dropouts like
a real structured-light sensor. Rendered once, outside the timed loop.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import statistics
import time
from collections.abc import Callable

import numpy as np

from services.perception.core import CameraModel, Perception, ScanInput
from shared.config import ChairProfile, Mount, load_chair

# Axis-aligned boxes (x0, y0, z0, x1, y1, z1) in the body frame, metres.
SCENE_BOXES = (
    (-20.0, -20.0, -1.0, 20.0, 20.0, 0.0),  # floor
    (3.5, -3.0, 0.0, 3.6, 3.0, 2.0),  # front wall
    (-3.0, 1.6, 0.0, 3.6, 1.7, 2.0),  # left wall
    (-3.0, -1.7, 0.0, 3.6, -1.6, 2.0),  # right wall
    (-3.1, -3.0, 0.0, -3.0, 3.0, 2.0),  # back wall
    (2.0, -0.6, 0.70, 2.8, 0.6, 0.75),  # desk top
    (1.5, 0.8, 0.0, 1.8, 1.1, 1.2),  # pillar
)


def raycast_boxes(origin: np.ndarray, dirs: np.ndarray, boxes=SCENE_BOXES) -> np.ndarray:
    """Ray parameter t of the first box hit per ray (inf if none); slab method."""
    o = np.asarray(origin, dtype=np.float64)[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        best = np.full(dirs.shape[1], np.inf)
        for box in boxes:
            lo = np.asarray(box[:3])[:, None]
            hi = np.asarray(box[3:])[:, None]
            t1, t2 = (lo - o) * inv, (hi - o) * inv
            t_near = np.nanmax(np.minimum(t1, t2), axis=0)
            t_far = np.nanmin(np.maximum(t1, t2), axis=0)
            hit = (t_near <= t_far) & (t_far > 0.0)
            t = np.where(t_near > 0.0, t_near, t_far)
            best = np.where(hit & (t < best), t, best)
    return best


def render_depth(
    cam: CameraModel, rng: np.random.Generator, sigma_at_1m: float = 0.0015, dropout: float = 0.01
) -> np.ndarray:
    """A 16UC1 depth frame of SCENE_BOXES, optical z in mm, noisy, with dropouts."""
    dx, dy, dz = cam.rays(1)
    dirs = np.stack([dx, dy, dz]).astype(np.float64)
    t = raycast_boxes(np.asarray(cam.mount.xyz), dirs)  # rays have optical z = 1, so t = depth
    t = t + rng.normal(0.0, 1.0, t.shape) * sigma_at_1m * t**2
    t[rng.random(t.shape) < dropout] = 0.0
    t[~np.isfinite(t) | (t > cam.range_max)] = 0.0
    return np.rint(t * 1000.0).astype(np.uint16).reshape(cam.height, cam.width)


def render_scan(profile: ChairProfile, beams: int = 720) -> ScanInput:
    """A 360 deg scan of SCENE_BOXES from the profile's LIDAR mount (yaw-only mounts)."""
    mount: Mount = profile.lidar.mount
    inc = 2.0 * math.pi / beams
    a = -math.pi + np.arange(beams) * inc + math.radians(mount.rpy_deg[2])
    dirs = np.stack([np.cos(a), np.sin(a), np.zeros(beams)])
    t = raycast_boxes(np.asarray(mount.xyz), dirs)
    t[t > profile.lidar.range_max] = np.inf
    return ScanInput(
        t.astype(np.float32),
        -math.pi,
        inc,
        profile.lidar.range_min,
        profile.lidar.range_max,
        mount,
    )


def perception_call(profile: ChairProfile, beams: int = 720) -> Callable[[], object]:
    """One `Perception.process` of a frame of the profile's camera and a `beams` scan, as a
    call to time (the first five, made here, warm the ray cache and the allocator)."""
    cam = CameraModel.from_profile(profile.depth)
    rng = np.random.default_rng(7)
    depth = render_depth(cam, rng)
    scan = render_scan(profile, beams)
    perception = Perception(profile)
    # two copies of each input, alternated: Perception re-fuses only an input it has not
    # just seen (by identity), and every frame of the benchmark must be fused in full
    depths = (depth, depth.copy())
    scans = (scan, dataclasses.replace(scan, ranges=scan.ranges.copy()))
    count = itertools.count()

    def call() -> object:
        i = next(count)
        return perception.process(depths[i % 2], cam, scans[i % 2], i)

    for _ in range(5):
        call()
    return call


def time_perception(profile: ChairProfile, beams: int = 720, repeats: int = 50) -> list[float]:
    """Wall times (ms) of `repeats` calls of `perception_call`."""
    call = perception_call(profile, beams)
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        call()
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def bench_perception(repeats: int = 50) -> dict:
    """Median time of `Perception.process` on one frame and scan, beside the frame period."""
    profile = load_chair()
    times = time_perception(profile, 720, repeats)
    return {
        "perception_ms": statistics.median(times),
        "perception_p90_ms": float(np.percentile(times, 90)),
        "frame_period_ms": 1000.0 / 30.0,
        "perception_pixels": int(profile.depth.width * profile.depth.height),
        "perception_beams": 720,
    }


if __name__ == "__main__":  # pragma: no cover
    import json

    print(json.dumps(bench_perception()))
