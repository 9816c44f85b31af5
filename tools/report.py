"""Pictures of trials: the chair's path over the course map, drawn with OpenCV.

Obstacles are shaded by height (full-height dark, low ones lighter, overhead ones as
outlines: the legs pass under them), lower floor in blue, the route dashed, the goal a
circle, the path a line with the chair's outline at its end, collisions as dots in the
colour of the layer that touched (head blue, body green, legs red, as the paper's Fig. 7).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from shared.config import ChairProfile, load_chair
from shared.scenario import Scenario, load_scenario

PX_PER_M = 80
MARGIN_PX = 20
LAYER_BGR = {
    "head": (220, 120, 30),
    "body": (40, 170, 40),
    "legs": (40, 40, 220),
    "chair": (40, 40, 220),
}


class Canvas:
    def __init__(self, scn: Scenario, title: str) -> None:
        x0, y0, x1, y1 = scn.bounds
        self.x0, self.y1 = x0, y1
        w = int((x1 - x0) * PX_PER_M) + 2 * MARGIN_PX
        h = int((y1 - y0) * PX_PER_M) + 2 * MARGIN_PX + 24
        self.img = np.full((h, w, 3), 255, np.uint8)
        cv2.putText(
            self.img,
            title,
            (MARGIN_PX, 18),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )

    def px(self, pts: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
        a = np.asarray(pts, dtype=float).reshape(-1, 2)
        u = MARGIN_PX + (a[:, 0] - self.x0) * PX_PER_M
        v = 24 + MARGIN_PX + (self.y1 - a[:, 1]) * PX_PER_M
        return np.stack([u, v], axis=1).round().astype(np.int32)


def draw_map(c: Canvas, scn: Scenario, chair: ChairProfile) -> None:
    for fr in scn.floor:
        cv2.fillPoly(c.img, [c.px(fr.polygon)], (250, 215, 170))
    top = chair.layers[-1].z_max
    for ob in scn.obstacles:
        poly = c.px(ob.polygon)
        if ob.z_min > chair.layers[0].z_max:  # overhead: the legs pass under it
            cv2.polylines(c.img, [poly], True, (90, 90, 90), 1, cv2.LINE_AA)
            continue
        shade = int(200 - 140 * min(1.0, ob.z_max / top))
        cv2.fillPoly(c.img, [poly], (shade, shade, shade))
    route = c.px(scn.route)
    for a, b in zip(route[:-1], route[1:], strict=True):
        n = max(1, int(np.linalg.norm(b - a) / 8))
        for i in range(0, n, 2):
            p0 = a + (b - a) * i / n
            p1 = a + (b - a) * min(n, i + 1) / n
            cv2.line(
                c.img,
                tuple(int(v) for v in p0),
                tuple(int(v) for v in p1),
                (160, 160, 160),
                1,
                cv2.LINE_AA,
            )
    g = c.px([scn.goal.center])[0]
    cv2.circle(
        c.img,
        tuple(int(v) for v in g),
        int(scn.goal.radius * PX_PER_M),
        (0, 150, 0),
        1,
        cv2.LINE_AA,
    )


def draw_run(c: Canvas, run: dict[str, Any], chair: ChairProfile, colour=(200, 60, 0)) -> None:  # noqa: ANN001
    path = run.get("path") or []
    if len(path) >= 2:
        cv2.polylines(c.img, [c.px([p[:2] for p in path])], False, colour, 2, cv2.LINE_AA)
    if path:
        x, y, yaw = path[-1]
        cs, sn = math.cos(yaw), math.sin(yaw)
        for poly in chair.layers[0].footprint:
            world = [(x + cs * px - sn * py, y + sn * px + cs * py) for px, py in poly]
            cv2.polylines(c.img, [c.px(world)], True, colour, 1, cv2.LINE_AA)
    for col in run.get("collisions", []):
        pt = c.px([col.get("point", path[-1][:2] if path else (0, 0))])[0]
        bgr = LAYER_BGR.get(col["layer"], (0, 0, 0))
        cv2.circle(c.img, tuple(int(v) for v in pt), 6, bgr, -1, cv2.LINE_AA)
        cv2.circle(c.img, tuple(int(v) for v in pt), 6, (0, 0, 0), 1, cv2.LINE_AA)


def caption(run: dict[str, Any]) -> str:
    done = "completed" if run["completed"] else f"not completed ({run.get('reason', '')})"
    return (
        f"{run.get('scenario', '')} {run.get('driver', '')} seed {run.get('seed', '')}"
        f" {run.get('mode', '')}: {done}, {run['time_s']:.1f} s,"
        f" {len(run['collisions'])} collisions"
    )


def picture(run: dict[str, Any], chair: ChairProfile, scn: Scenario | None = None) -> np.ndarray:
    scn = scn or load_scenario(run["scenario"])
    c = Canvas(scn, caption(run))
    draw_map(c, scn, chair)
    draw_run(c, run, chair)
    return c.img


def side_by_side(runs: Sequence[dict[str, Any]], chair: ChairProfile) -> np.ndarray:
    """One panel per run (e.g. unassisted | dlaff2d | dlaff3d) of the same scenario."""
    scn = load_scenario(runs[0]["scenario"])
    panels = [picture(r, chair, scn) for r in runs]
    return np.concatenate(panels, axis=1)


def _name(run: dict[str, Any]) -> str:
    return (
        f"{run.get('scenario', 'run')}-{run.get('driver', '')}-{run.get('mode', '')}-"
        f"seed{run.get('seed', 0)}".replace("/", "_")
    )


def draw_trials(
    runs: Sequence[dict[str, Any]], folder: Path, chair_path: str | None = None
) -> list[Path]:
    """One PNG per run into `folder`."""
    chair = load_chair(chair_path)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for run in runs:
        p = folder / f"{_name(run)}.png"
        cv2.imwrite(str(p), picture(run, chair))
        out.append(p)
    return out


def write_side_by_side(runs: Sequence[dict[str, Any]], path: Path, chair: ChairProfile) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), side_by_side(runs, chair))
    return path
