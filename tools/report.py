"""Pictures of trials: each run's path over the course map, drawn with matplotlib.

Read without the code: axes and a scale bar in metres, a legend, the assistance mode on
each panel. Obstacles are shaded by how high they reach (full height dark, low ones
lighter, overhead ones hatched: the legs pass under them), lower floor in blue, the route
dashed, the goal a green circle, the path black with the chair's outline where it ended.
Every collision is its own numbered marker in the colour and shape of the layer that
touched (head blue, body green, legs red, as the paper's Fig. 7); collisions at one spot
fan out around it, each joined to the point of contact, so seven collisions show seven
markers, and the legend counts them per layer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch
from matplotlib.patches import Polygon as PolygonPatch
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

from shared.config import ChairProfile, load_chair
from shared.palette import layer_colour as layer_rgb
from shared.scenario import Scenario, load_scenario
from tools.common import plural, save_figure

INCH_PER_M = 0.9
DPI = 110
MARKERS = {"head": "^", "body": "s", "legs": "o", "chair": "o"}
PATH_COLOUR = "black"
FLOOR_COLOUR = "#bcd9f5"
SAME_SPOT_M = 0.15  # collisions nearer than this to each other fan out around their spot
FAN_M = 0.16  # radius of the fan
MODE_NAMES = {
    "none": "none (unassisted)",
    "dlaff2d": "dlaff2d (2D, one layer)",
    "dlaff3d": "dlaff3d (3D, three layers)",
}


def layer_colour(name: str) -> tuple[float, float, float]:
    """The layer's colour of the view (shared/palette.py) for matplotlib."""
    return tuple(c / 255 for c in layer_rgb(name))  # type: ignore[return-value]


def _obstacle_class(ob: Any, chair: ChairProfile) -> str:  # noqa: ANN401
    if ob.z_min > chair.layers[0].z_max:
        return "overhead"
    if ob.z_max <= chair.layers[0].z_max:
        return "low"
    return "tall"


OBSTACLE_STYLE = {
    "tall": {
        "facecolor": "#555555",
        "edgecolor": "#333333",
        "label": "obstacle, body height and up",
    },
    "low": {"facecolor": "#b0b0b0", "edgecolor": "#808080", "label": "low obstacle (legs only)"},
    "overhead": {
        "facecolor": "none",
        "edgecolor": "#555555",
        "hatch": "////",
        "label": "overhead (the legs pass under)",
    },
}


def draw_map(ax: Axes, scn: Scenario, chair: ChairProfile) -> set[str]:
    """The course: floor, obstacles, route, goal. Returns the obstacle classes drawn."""
    for fr in scn.floor:
        ax.add_patch(PolygonPatch(fr.polygon, closed=True, facecolor=FLOOR_COLOUR, lw=0, zorder=0))
    drawn = set()
    for ob in scn.obstacles:
        kind = _obstacle_class(ob, chair)
        style = {k: v for k, v in OBSTACLE_STYLE[kind].items() if k != "label"}
        ax.add_patch(PolygonPatch(ob.polygon, closed=True, lw=0.8, zorder=1, **style))
        drawn.add(kind)
    route = np.asarray(scn.route)
    ax.plot(route[:, 0], route[:, 1], ls=(0, (4, 3)), color="#909090", lw=1.0, zorder=2)
    ax.add_patch(
        Circle(scn.goal.center, scn.goal.radius, fill=False, edgecolor="#1a9641", lw=1.6, zorder=2)
    )
    x0, y0, x1, y1 = scn.bounds
    pad = 0.25
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.tick_params(labelsize=8)
    ax.add_artist(
        AnchoredSizeBar(
            ax.transData, 1.0, "1 m", "lower right", pad=0.4, frameon=True, size_vertical=0.04
        )
    )
    return drawn


def fan_out(points: Sequence[Sequence[float]]) -> list[tuple[float, float]]:
    """Where to draw each collision: its own point, or a place on a ring around a spot
    where several happened, in the order they happened."""
    pts = [tuple(map(float, p[:2])) for p in points]
    groups: list[list[int]] = []
    for i, p in enumerate(pts):
        for g in groups:
            q = pts[g[0]]
            if math.hypot(p[0] - q[0], p[1] - q[1]) < SAME_SPOT_M:
                g.append(i)
                break
        else:
            groups.append([i])
    out = list(pts)
    for g in groups:
        if len(g) < 2:
            continue
        cx = sum(pts[i][0] for i in g) / len(g)
        cy = sum(pts[i][1] for i in g) / len(g)
        radius = FAN_M * max(1.0, len(g) / 6)
        for k, i in enumerate(g):
            t = math.pi / 2 + 2 * math.pi * k / len(g)
            out[i] = (cx + radius * math.cos(t), cy + radius * math.sin(t))
    return out


def draw_run(ax: Axes, run: dict[str, Any], chair: ChairProfile) -> dict[str, int]:
    """The path, the chair where it ended, and the collisions. Returns collisions per layer."""
    path = run.get("path") or []
    if len(path) >= 2:
        p = np.asarray(path)
        ax.plot(p[:, 0], p[:, 1], color=PATH_COLOUR, lw=1.4, zorder=3)
    if path:
        x, y, yaw = path[0]
        ax.plot([x], [y], marker="o", ms=5, mfc="white", mec=PATH_COLOUR, zorder=4)
        x, y, yaw = path[-1]
        cs, sn = math.cos(yaw), math.sin(yaw)
        for poly in chair.layers[0].footprint:
            world = [(x + cs * px - sn * py, y + sn * px + cs * py) for px, py in poly]
            ax.add_patch(
                PolygonPatch(
                    world, closed=True, fill=False, edgecolor=PATH_COLOUR, lw=0.9, zorder=4
                )
            )
    cols = run.get("collisions", [])
    end = path[-1][:2] if path else (0.0, 0.0)
    where = [c.get("point") or end for c in cols]
    shown = fan_out(where)
    counts: dict[str, int] = {}
    for n, (col, at, mark) in enumerate(zip(cols, where, shown, strict=True), start=1):
        layer = col["layer"]
        counts[layer] = counts.get(layer, 0) + 1
        if (mark[0], mark[1]) != (float(at[0]), float(at[1])):
            ax.plot([at[0], mark[0]], [at[1], mark[1]], color="#444444", lw=0.6, zorder=5)
        (marker,) = ax.plot(
            [mark[0]],
            [mark[1]],
            marker=MARKERS.get(layer, "D"),
            ms=11,
            mfc=layer_colour(layer),
            mec="black",
            mew=0.8,
            ls="none",
            zorder=6,
        )
        marker.set_gid("collision")
        ax.annotate(
            str(n),
            mark,
            ha="center",
            va="center",
            fontsize=6.5,
            color="white",
            fontweight="bold",
            zorder=7,
        )
    return counts


def caption(run: dict[str, Any]) -> str:
    done = "completed" if run["completed"] else f"not completed ({run.get('reason', '')})"
    mode = MODE_NAMES.get(run.get("mode", ""), run.get("mode", ""))
    who = " · ".join(
        str(v)
        for v in (run.get("scenario"), run.get("driver"), f"seed {run.get('seed', '')}")
        if v not in (None, "")
    )
    by_layer: dict[str, int] = {}
    for c in run["collisions"]:
        by_layer[c["layer"]] = by_layer.get(c["layer"], 0) + 1
    which = ", ".join(f"{k} {n}" for k, n in by_layer.items())
    return (
        f"{mode}\n{who}: {done}, {run['time_s']:.1f} s,"
        f" {plural(len(run['collisions']), 'collision')}{f' ({which})' if which else ''}"
    )


def _legend(fig: Figure, kinds: set[str], counts: dict[str, int], has_floor: bool) -> None:
    handles: list[Any] = [
        Line2D(
            [],
            [],
            color=PATH_COLOUR,
            lw=1.4,
            marker="o",
            ms=4,
            mfc="white",
            label="path from the start",
        ),
        Patch(facecolor="none", edgecolor=PATH_COLOUR, label="the chair where it ended"),
        Line2D([], [], color="#909090", ls=(0, (4, 3)), label="route to follow"),
        Line2D([], [], marker="o", ms=10, mfc="none", mec="#1a9641", ls="none", label="goal"),
    ]
    for kind in ("tall", "low", "overhead"):
        if kind in kinds:
            style = OBSTACLE_STYLE[kind]
            handles.append(
                Patch(
                    facecolor=style["facecolor"],
                    edgecolor=style["edgecolor"],
                    hatch=style.get("hatch"),
                    label=style["label"],
                )
            )
    if has_floor:
        handles.append(Patch(facecolor=FLOOR_COLOUR, label="lower floor (kerb, step)"))
    for layer in ("head", "body", "legs", "chair"):
        if counts.get(layer) or layer in ("head", "body", "legs"):
            handles.append(
                Line2D(
                    [],
                    [],
                    marker=MARKERS[layer],
                    ms=9,
                    mfc=layer_colour(layer),
                    mec="black",
                    ls="none",
                    label=f"collision of the {layer}" if layer != "chair" else "collision",
                )
            )
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncols=max(2, min(4, int(fig.get_figwidth() / 2.6))),
        fontsize=8,
        frameon=False,
        title="collisions are numbered in the order they happened",
        title_fontsize=8,
    )


def figure(runs: Sequence[dict[str, Any]], chair: ChairProfile, scn: Scenario) -> Figure:
    """One panel per run of the same scenario (e.g. none | dlaff2d | dlaff3d)."""
    x0, y0, x1, y1 = scn.bounds
    w = max(3.5, (x1 - x0 + 0.5) * INCH_PER_M)
    h = max(2.5, (y1 - y0 + 0.5) * INCH_PER_M) + 1.6
    fig = Figure(figsize=(w * len(runs), h), dpi=DPI, layout="constrained")
    axes = fig.subplots(1, len(runs), squeeze=False)[0]
    kinds: set[str] = set()
    counts: dict[str, int] = {}
    for ax, run in zip(axes, runs, strict=True):
        kinds |= draw_map(ax, scn, chair)
        for k, n in draw_run(ax, run, chair).items():
            counts[k] = counts.get(k, 0) + n
        ax.set_title(caption(run), fontsize=9)
    _legend(fig, kinds, counts, bool(scn.floor))
    return fig


def picture(run: dict[str, Any], chair: ChairProfile, scn: Scenario | None = None) -> Figure:
    return figure([run], chair, scn or load_scenario(run["scenario"]))


def side_by_side(runs: Sequence[dict[str, Any]], chair: ChairProfile) -> Figure:
    return figure(runs, chair, load_scenario(runs[0]["scenario"]))


def _name(run: dict[str, Any]) -> str:
    return (
        f"{run.get('scenario', 'run')}-{run.get('driver', '')}-{run.get('mode', '')}-"
        f"seed{run.get('seed', 0)}".replace("/", "_")
    )


def save(fig: Figure, path: Path) -> Path:
    return save_figure(fig, path)


def draw_trials(
    runs: Sequence[dict[str, Any]], folder: Path, chair_path: str | None = None
) -> list[Path]:
    """One PNG per run into `folder`."""
    chair = load_chair(chair_path)
    return [save(picture(run, chair), folder / f"{_name(run)}.png") for run in runs]


def write_side_by_side(runs: Sequence[dict[str, Any]], path: Path, chair: ChairProfile) -> Path:
    return save(side_by_side(runs, chair), path)
