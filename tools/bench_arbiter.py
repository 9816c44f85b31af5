"""Benchmark of the arbiter core: one `arbitrate` on realistic layered ranges.

The figure to reach (design brief) is under 0.2 ms per step, median.
"""

from __future__ import annotations

import time

import numpy as np

from services.arbiter.dlaff import arbitrate
from shared.config import ChairProfile, load_chair
from shared.types import JoystickDemand, LayeredRanges, LayerRanges, Motion


def corridor_layers(
    chair: ChairProfile,
    bins: int = 180,
    seed: int = 0,
    half_width: float = 0.6,
    desk: float | None = 1.1,
) -> LayeredRanges:
    """A 1.2 m corridor (2 x `half_width`) with a desk 1.1 m ahead at body height (none
    for `desk` None), as perception would give: the LIDAR sees 270 degrees at the legs,
    the depth camera only its forward cone."""
    rng = np.random.default_rng(seed)
    inc = 2.0 * np.pi / bins
    t = -np.pi + (np.arange(bins) + 0.5) * inc
    with np.errstate(divide="ignore"):
        walls = np.abs(half_width / np.sin(t))
    walls = np.where(walls > chair.perception.max_range, np.inf, walls)
    lidar_seen = np.abs(t) <= np.radians(chair.lidar.fov_deg / 2.0)
    camera_seen = np.abs(t) <= np.radians(chair.depth.hfov_deg / 2.0 + 5.0)
    scan = np.where(lidar_seen, walls + rng.normal(0.0, 0.01, bins), np.nan)
    with np.errstate(divide="ignore"):
        ahead = np.where(np.cos(t) > 0, desk / np.cos(t), np.inf) if desk else np.inf
    body = np.where(camera_seen, np.minimum(walls, ahead), np.nan)
    head = np.where(camera_seen, walls, np.nan)
    legs = np.where(camera_seen, np.fmin(scan, walls), scan)
    names = [lp.name for lp in chair.layers]
    data = dict(zip(names, (legs, body, head), strict=False))
    # seen from near the chair out to the obstacle (or the reach), where a sensor looks
    reach = np.float32(chair.perception.max_range)

    cells = int(np.ceil(chair.perception.max_range / 0.1))
    centre = (np.arange(cells) + 0.5) * 0.1

    def layer(name: str, z0: float, z1: float, r: np.ndarray) -> LayerRanges:
        r = r.astype(np.float32)
        seen = ~np.isnan(r)
        near = np.where(seen, np.float32(0.3), np.float32(np.nan))
        far = np.where(seen, np.fmin(r, reach), np.float32(np.nan))
        # seen whole (what clears the memory) in the camera's cone from 1.5 m to the wall
        whole = camera_seen[:, None] & (centre >= 1.5) & (centre < np.fmin(r, reach)[:, None])
        return LayerRanges(name, z0, z1, r, seen_from=near, seen_to=far, seen_whole=whole)

    layers = tuple(layer(lp.name, lp.z_min, lp.z_max, data[lp.name]) for lp in chair.layers[:3])
    return LayeredRanges(0, -np.pi, inc, (*layers, layer("scan", 0.2, 0.3, scan)))


def _time(fn, repeats: int) -> np.ndarray:
    for _ in range(50):
        fn()
    out = np.empty(repeats)
    clock = time.perf_counter_ns
    for i in range(repeats):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out / 1e6


def bench_arbiter(repeats: int = 2000) -> dict:
    """Median and p99 of `arbitrate` (dlaff3d, 4 perception layers x 180 bins), ms."""
    chair = load_chair()
    layers = corridor_layers(chair)
    demand = JoystickDemand(speed=0.6, turn=0.2)
    motion = Motion(v=0.55, w=0.25)
    ms3 = _time(lambda: arbitrate(demand, layers, motion, chair, "dlaff3d"), repeats)
    ms2 = _time(lambda: arbitrate(demand, layers, motion, chair, "dlaff2d"), repeats)
    return {
        "arbiter_ms": float(np.median(ms3)),
        "arbiter_p99_ms": float(np.percentile(ms3, 99)),
        "arbiter_2d_ms": float(np.median(ms2)),
        "arbiter_bins": layers.bins,
        "arbiter_layers": len(layers.layers),
    }


if __name__ == "__main__":
    print(bench_arbiter())
