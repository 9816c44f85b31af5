"""Benchmark of the sensor renderer in a cluttered room (~30 obstacles and a kerb), the chair
rendered into its own camera as the sim does (`raycast_world_ms`: the world alone)."""

from __future__ import annotations

import math
import statistics
import time
from typing import Any

import numpy as np

from services.sim.raycast import Raycaster
from shared.config import load_chair
from shared.scenario import Scenario, parse_scenario
from shared.types import Pose2D


def cluttered_room() -> Scenario:
    """An 8 x 5 m room: desk, round table, chairs, shelves, bins, pillars, boxes, a kerb."""
    obstacles: list[dict[str, Any]] = [
        {"name": "desk-top", "box": {"center": [5.0, 0.0], "size": [0.8, 1.6]}, "z": [0.70, 0.75]},
        {"name": "table-top", "circle": {"center": [2.5, 1.6], "radius": 0.45}, "z": [0.72, 0.76]},
        {"name": "table-leg", "circle": {"center": [2.5, 1.6], "radius": 0.05}, "z": [0.0, 0.72]},
        {"name": "shelf-n", "box": {"center": [3.5, 2.3], "size": [1.6, 0.35]}, "z": [0.0, 1.8]},
        {"name": "shelf-s", "box": {"center": [6.5, -2.3], "size": [1.2, 0.35]}, "z": [0.0, 1.2]},
        {
            "name": "cabinet",
            "box": {"center": [7.6, 1.6], "size": [0.6, 0.9], "yaw": 0.2},
            "z": [0.0, 0.9],
        },
        {"name": "pillar-a", "polygon": [[2.0, -2.0], [2.3, -2.0], [2.3, -1.7]], "z": [0.0, 2.0]},
        {
            "name": "pillar-b",
            "polygon": [[6.2, 0.9], [6.6, 0.8], [6.7, 1.2], [6.4, 1.0], [6.2, 1.3]],
            "z": [0.0, 2.0],
        },
        {
            "name": "sofa",
            "box": {"center": [0.6, -1.9], "size": [0.9, 1.8], "yaw": 0.0},
            "z": [0.0, 0.45],
        },
        {"name": "sofa-back", "box": {"center": [0.2, -1.9], "size": [0.2, 1.8]}, "z": [0.45, 0.9]},
    ]
    for i, (x, y) in enumerate([(4.65, 0.75), (4.65, -0.75), (5.35, 0.75), (5.35, -0.75)]):
        obstacles.append(
            {
                "name": f"desk-leg-{i}",
                "circle": {"center": [x, y], "radius": 0.03},
                "z": [0.0, 0.70],
            }
        )
    for i, (x, y, yaw) in enumerate([(3.6, 0.9, 0.3), (4.2, -1.4, -0.5), (1.6, 1.5, 1.2)]):
        obstacles.append(
            {
                "name": f"chair-seat-{i}",
                "box": {"center": [x, y], "size": [0.45, 0.45], "yaw": yaw},
                "z": [0.42, 0.47],
            }
        )
        c, s = math.cos(yaw), math.sin(yaw)
        for j, (lx, ly) in enumerate([(-0.2, -0.2), (0.2, -0.2), (0.2, 0.2), (-0.2, 0.2)]):
            if j % 2 == 0:  # two round legs and two square ones per chair
                obstacles.append(
                    {
                        "name": f"chair-leg-{i}-{j}",
                        "circle": {
                            "center": [x + c * lx - s * ly, y + s * lx + c * ly],
                            "radius": 0.02,
                        },
                        "z": [0.0, 0.42],
                    }
                )
            else:
                obstacles.append(
                    {
                        "name": f"chair-leg-{i}-{j}",
                        "box": {
                            "center": [x + c * lx - s * ly, y + s * lx + c * ly],
                            "size": [0.04, 0.04],
                            "yaw": yaw,
                        },
                        "z": [0.0, 0.42],
                    }
                )
    for i, (x, y) in enumerate([(1.2, 2.2), (7.5, -0.5), (3.0, -2.1)]):
        obstacles.append(
            {"name": f"bin-{i}", "circle": {"center": [x, y], "radius": 0.18}, "z": [0.0, 0.5]}
        )
    for i, (x, y, yaw) in enumerate([(3.3, -0.9, 0.4), (5.6, 1.8, -0.3), (1.9, 0.6, 0.9)]):
        obstacles.append(
            {
                "name": f"box-{i}",
                "box": {"center": [x, y], "size": [0.4, 0.3], "yaw": yaw},
                "z": [0.0, 0.35],
            }
        )
    return parse_scenario(
        {
            "name": "cluttered-room",
            "world": {"size": [8.0, 5.0], "walls": True},
            "obstacles": obstacles,
            "floor": [
                {"polygon": [[6.0, -1.8], [8.0, -1.8], [8.0, 0.4], [6.0, 0.4]], "height": -0.15}
            ],
            "start": [0.5, 0.0, 0.0],
            "route": [[0.5, 0.0], [4.0, 0.0]],
            "goal": {"center": [4.0, 0.0], "radius": 0.3},
        },
        "cluttered-room",
    )


def bench_poses() -> list[Pose2D]:
    """A lap around the room: looking along it, across it, into corners and at the kerb."""
    return [
        Pose2D(0.8, 0.0, 0.0),
        Pose2D(2.0, -0.5, 0.4),
        Pose2D(3.0, 0.2, -0.3),
        Pose2D(4.0, -0.3, 0.0),
        Pose2D(4.5, 0.5, 1.4),
        Pose2D(5.2, -1.0, -0.6),
        Pose2D(6.8, -0.4, 3.1),
        Pose2D(5.0, 1.2, 2.6),
        Pose2D(2.5, -1.0, 2.2),
        Pose2D(1.2, 0.8, -1.2),
    ]


def _median_ms(fn: Any, poses: list[Pose2D], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        for pose in poses:
            t0 = time.perf_counter()
            fn(pose)
            times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def bench_raycast(repeats: int = 30) -> dict:
    """Median wall time per frame over a lap of poses (each pose `repeats` times)."""
    chair = load_chair()
    scene = cluttered_room()
    poses = bench_poses()
    full = Raycaster(scene, chair)  # the chair in its own view, as the sim renders
    small = Raycaster(scene, chair, scale=0.25)
    world = Raycaster(scene, chair, self_render=False)  # the world alone, every row
    for pose in poses:  # warm up
        full.depth(pose)
        small.depth(pose)
        full.scan(pose)
    rng = np.random.default_rng(0)
    return {
        "raycast_ms": _median_ms(full.depth, poses, repeats),
        "raycast_world_ms": _median_ms(world.depth, poses, repeats),
        "raycast_small_ms": _median_ms(small.depth, poses, repeats),
        "raycast_noisy_ms": _median_ms(lambda p: full.depth(p, rng), poses, repeats),
        "raycast_mm_ms": _median_ms(full.depth_mm, poses, repeats),
        "scan_ms": _median_ms(full.scan, poses, repeats),
        "obstacles": len(scene.obstacles),
        "resolution": [chair.depth.width, chair.depth.height],
        "small_resolution": [small.camera.width, small.camera.height],
    }


if __name__ == "__main__":
    print(bench_raycast())
