"""Benchmarks of the predictive mode: an arbiter step and a frame's memory update.

The figures to reach (design brief): an arbiter step with 3 layers and 20,000
remembered points in 2 ms or less; one frame's memory update in 3 ms or less. Medians,
beside the DLAFF step and the frame period measured in the same run. `remembered_ms`:
what perception adds per frame to publish the memory (`with_remembered`, the memory at
its cap binned into the layers' `remembered`), beside the frame period.

The memory is full to its cap, 20,000 points over the three layers: the walls beside
the chair every 2 cm for 5 m either way, and the rooms beyond them (clutter the walls
hide, as a memory that has been round a flat holds). Three steps, as perception sees
them now (`bench_arbiter.corridor_layers`):
- `predictive_clear_ms`: a 1.2 m corridor, the path clear: the demand passes;
- `predictive_deflect_ms`: a 3 m hall with a post on the line: the search finds a
  way round;
- `predictive_blocked_ms`: the corridor with a desk ahead: the search finds no way
  round and the demand passes (the most the step does).
`predictive_ms` is the largest of the three medians.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from services.arbiter.dlaff import arbitrate
from services.perception.memory import (
    MemoryParams,
    ObstacleMemory,
    observation_from_layers,
    with_remembered,
)
from shared.config import ChairProfile, load_chair
from shared.types import JoystickDemand, Motion, Pose2D
from tools.bench_arbiter import _time, corridor_layers

POINTS = 20_000


def remembered_scene(
    chair: ChairProfile,
    half_width: float = 0.6,
    total: int = POINTS,
    extent: float = 5.0,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """`total` body-frame points over the chair's layers: walls at y = +-half_width for
    |x| <= extent, and the rest scattered in the rooms beyond them (to `extent` out)."""
    rng = np.random.default_rng(seed)
    names = [lp.name for lp in chair.layers]
    per = total // len(names)
    x = np.arange(-extent, extent, 0.02)
    walls = np.concatenate([np.stack([x, np.full_like(x, s * half_width)], 1) for s in (-1, 1)])
    out = {}
    for name in names:
        n = per - len(walls)
        side = rng.choice([-1.0, 1.0], n)
        across = side * rng.uniform(half_width + 0.1, max(extent, half_width + 0.2), n)
        out[name] = np.concatenate([walls, np.stack([rng.uniform(-extent, extent, n), across], 1)])
    return out


def post(x: float, y: float, r: float = 0.04) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False)
    return np.stack([x + r * np.cos(a), y + r * np.sin(a)], axis=1)


def bench_predictive(repeats: int = 300) -> dict:
    chair = load_chair()
    demand = JoystickDemand(speed=0.6, turn=0.05)
    motion = Motion(v=0.7, w=0.08)
    legs = chair.layers[0].name
    hall = remembered_scene(chair, half_width=1.5)
    hall[legs] = np.concatenate([hall[legs], post(1.35, 0.05)])
    cases = {
        "clear": (corridor_layers(chair, desk=None), remembered_scene(chair)),
        "deflect": (corridor_layers(chair, half_width=1.5, desk=None), hall),
        "blocked": (corridor_layers(chair), remembered_scene(chair)),
    }
    out: dict = {}
    for name, (layers, mem) in cases.items():

        def step(layers=layers, mem=mem):  # noqa: ANN001, ANN202
            return arbitrate(demand, layers, motion, chair, "predictive", False, mem)

        res = step()
        assert (res.wheels == res.demand) == (name != "deflect"), name  # the case it claims
        ms = _time(step, repeats)
        out[f"predictive_{name}_ms"] = float(np.median(ms))
        out[f"predictive_{name}_p99_ms"] = float(np.percentile(ms, 99))
    out["predictive_ms"] = max(out[f"predictive_{n}_ms"] for n in cases)
    out["predictive_points"] = sum(len(v) for v in cases["clear"][1].values())
    layers = cases["blocked"][0]
    ms = _time(lambda: arbitrate(demand, layers, motion, chair, "dlaff3d", False), repeats)
    out["predictive_dlaff3d_ms"] = float(np.median(ms))
    out["predictive_over_dlaff3d"] = round(out["predictive_ms"] / out["predictive_dlaff3d_ms"], 2)
    out.update(bench_memory(chair))
    return out


def bench_memory(chair: ChairProfile, frames: int = 200) -> dict:
    """One frame's update of a memory at its cap: the corridor seen from a chair that
    drives 2 cm a frame (new cells, cleared cells, the cap's oldest dropped)."""
    layers = corridor_layers(chair)
    names = [lp.name for lp in chair.layers]
    # travel off: the chair drives to and fro over the same metre, which would age the
    # whole store out by motion within 200 frames; the figure is the update at the cap
    mem = ObstacleMemory(names, MemoryParams(cap=POINTS, travel=1e6))
    # more than the cap, all of it within the memory's radius of the chair as it drives
    # to and fro over 1 m, so that the store stays full and the cap acts every frame
    for name, pts in remembered_scene(chair, total=3 * POINTS, extent=3.0).items():
        mem.add(name, pts, 0)
    period_ns = int(1e9 / chair.depth.rate_hz)
    seen = observation_from_layers(layers, names)
    k = [0]

    def update() -> None:
        k[0] += 1
        obs = dataclasses.replace(seen, stamp_ns=k[0] * period_ns)
        mem.update(Pose2D(0.02 * (k[0] % 50), 0.0, 0.0), obs)

    ms = _time(update, frames)
    # and what perception adds to publish it: the memory binned into the layers
    pose = Pose2D(0.5, 0.0, 0.0)
    rem = _time(lambda: with_remembered(layers, mem, pose), frames)
    return {
        "memory_ms": float(np.median(ms)),
        "memory_p99_ms": float(np.percentile(ms, 99)),
        "memory_points": len(mem),
        "memory_over_period": round(float(np.median(ms)) / (1e3 / chair.depth.rate_hz), 4),
        "remembered_ms": float(np.median(rem)),
        "remembered_over_period": round(float(np.median(rem)) / (1e3 / chair.depth.rate_hz), 4),
    }


if __name__ == "__main__":
    print(bench_predictive())
