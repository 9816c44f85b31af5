"""`forcefield bench --scaling`: how each stage's cost grows, as JSON and a picture.

Curves (medians per point, each beside the budgets of the brief; the in-process ones are
measured in rounds that visit every point in turn, so that a change in the load of the
shared machine hits every point alike):
- raycast: a depth frame (640x480 and the lockstep's 160x120) and a LIDAR scan against the
  number of obstacles in the 8 x 5 m room (10 to 1,000, seeded random clutter); a depth
  frame of the cluttered room (39 obstacles) against resolution (160x120 to 1280x720);
- perception: one frame plus a scan against resolution (720 beams) and against beams
  (640x480);
- arbiter: one DLAFF step against polar bins (90 to 720), one line per layer count;
- bus: joystick -> motor command p99 through router, arbiter and motor, against the
  number of chairs sharing the router (1, 4, 16), beside two bare relays under the same
  load. A chair besides the measured one is its message load (tools/busload.py: every
  topic of a stack at its rate and size) and, where it fits, also a full stack (sim,
  perception, arbiter, motor, virtual driver on the paper's course).
Each curve gets a fit (an affine one, t = fixed + slope * x, and the power-law exponent
of t against x: 1 = linear) and where it crosses each budget: between two measured
points, or by the affine fit past the last one ("extrapolated").
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from shared.config import ChairProfile, load_chair
from shared.scenario import Scenario, parse_scenario
from shared.types import JoystickDemand, LayeredRanges, LayerRanges, Motion
from tools.common import save_figure

FRAME_MS = 1000.0 / 30.0  # the depth camera's period
JOYSTICK_MS = 1000.0 / 50.0  # the arbiter's period (joystick at 50 Hz)
GOALS = {  # the brief's figures to reach
    "raycast": ("goal: 640x480 frame in 5 ms", 5.0),
    "perception": ("goal: 10 % of the frame period", FRAME_MS / 10),
    "arbiter": ("goal: a step in 0.2 ms", 0.2),
    "bus": ("goal: p99 under 5 ms", 5.0),
}
SECTIONS = ("raycast", "perception", "arbiter", "bus")


@dataclasses.dataclass(frozen=True)
class Grid:
    obstacles: tuple[int, ...] = (10, 30, 100, 300, 1000)
    resolutions: tuple[tuple[int, int], ...] = (
        (160, 120),
        (320, 240),
        (640, 480),
        (960, 540),
        (1280, 720),
    )
    beams: tuple[int, ...] = (180, 360, 720, 1440, 2880)
    bins: tuple[int, ...] = (90, 180, 360, 720)
    layers: tuple[int, ...] = (1, 2, 3, 4, 6, 8)
    chairs: tuple[int, ...] = (1, 4, 16)
    full_stacks: tuple[int, ...] = (4,)  # chair counts also run as whole stacks
    # rounds over every point of a curve: a lap of 10 poses per raycast point, 5 calls per
    # perception point, 50 per arbiter point
    raycast_rounds: int = 3
    perception_rounds: int = 10
    arbiter_rounds: int = 20
    bus_samples: int = 300
    bus_rounds: int = 2  # the whole chair plan twice, interleaved; medians of the rounds


QUICK = Grid(  # a smoke test's grid: every curve, two points each, no processes
    obstacles=(10, 30),
    resolutions=((160, 120), (320, 240)),
    beams=(180, 360),
    bins=(90, 180),
    layers=(1, 3),
    chairs=(1, 2),
    full_stacks=(),
    raycast_rounds=1,
    perception_rounds=1,
    arbiter_rounds=1,
    bus_samples=40,
    bus_rounds=1,
)


def say(msg: str) -> None:
    print(f"scaling: {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- fits


def fit(x: Sequence[float], y: Sequence[float], unit: str) -> dict[str, Any]:
    """An affine fit weighted for relative error, and the power-law exponent."""
    xa, ya = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(ya) & (ya > 0)
    xa, ya = xa[ok], ya[ok]
    if len(xa) < 2:
        return {"fixed_ms": None, "per_unit_ms": None, "exponent": None, "growth": "-"}
    slope, fixed = np.polyfit(xa, ya, 1, w=1.0 / ya)
    exponent = float(np.polyfit(np.log(xa), np.log(ya), 1)[0])
    if exponent < 0.25:
        shape = "about flat"
    elif exponent < 0.8:
        shape = "sub-linear"
    elif exponent < 1.25:
        shape = "linear"
    elif exponent < 1.75:
        shape = "super-linear"
    else:
        shape = "quadratic or worse"
    return {
        "fixed_ms": float(fixed),
        "per_unit_ms": float(slope),
        "unit": unit,
        "exponent": round(exponent, 3),
        "growth": f"{shape} in {unit}s (exponent {exponent:.2f};"
        f" {fixed:.3g} ms + {slope:.3g} ms per {unit})",
    }


def crossing(x: Sequence[float], y: Sequence[float], budget: float, f: dict[str, Any]) -> dict:
    """Where the curve first reaches `budget`: interpolated in log-log between measured
    points, or by the affine fit past the last point."""
    pts = [(a, b) for a, b in zip(x, y, strict=True) if b is not None and math.isfinite(b)]
    if not pts:
        return {"budget_ms": budget, "at": None, "how": "no data"}
    if pts[0][1] >= budget:
        return {"budget_ms": budget, "at": pts[0][0], "how": "over at the first point"}
    for (x0, y0), (x1, y1) in zip(pts, pts[1:], strict=False):
        if y1 >= budget:
            t = (math.log(budget) - math.log(y0)) / (math.log(y1) - math.log(y0))
            at = math.exp(math.log(x0) + t * (math.log(x1) - math.log(x0)))
            return {"budget_ms": budget, "at": round(at, 3), "how": "measured"}
    slope, fixed = f.get("per_unit_ms"), f.get("fixed_ms")
    if slope and slope > 0:
        return {
            "budget_ms": budget,
            "at": round((budget - fixed) / slope, 3),
            "how": "extrapolated",
        }
    return {"budget_ms": budget, "at": None, "how": "does not grow"}


def curve(
    name: str,
    title: str,
    x_label: str,
    x: Sequence[float],
    series: dict[str, list[float | None]],
    unit: str,
    budgets: list[tuple[str, float]],
    fit_x: Sequence[float] | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """One panel: x values, named series of medians, each with its fit and crossings."""
    fx = list(fit_x if fit_x is not None else x)
    out: dict[str, Any] = {
        "name": name,
        "title": title,
        "x_label": x_label,
        "x": list(x),
        "budgets": [{"label": lab, "ms": ms} for lab, ms in budgets],
        "series": {},
        **extra,
    }
    for label, ys in series.items():
        f = fit(fx, [v if v is not None else math.nan for v in ys], unit)
        out["series"][label] = {
            "ms": [None if v is None else round(v, 4) for v in ys],
            "fit": f,
            "crossings": [crossing(fx, ys, ms, f) | {"label": lab} for lab, ms in budgets],
        }
    return out


# --------------------------------------------------------------------------- raycast


def clutter(n: int, seed: int = 0) -> Scenario:
    """The 8 x 5 m walled room with `n` seeded random obstacles: boxes, cylinders and
    convex polygons, standing on the floor or floating (table tops, shelves)."""
    rng = np.random.default_rng([seed, n])
    obstacles: list[dict[str, Any]] = []
    for i in range(n):
        cx, cy = float(rng.uniform(0.3, 7.7)), float(rng.uniform(-2.2, 2.2))
        if rng.random() < 0.6:
            z = [0.0, round(float(rng.uniform(0.3, 2.0)), 3)]
        else:
            z0 = float(rng.uniform(0.4, 1.2))
            z = [round(z0, 3), round(z0 + float(rng.uniform(0.03, 0.3)), 3)]
        kind = rng.choice(["box", "circle", "polygon"], p=[0.4, 0.3, 0.3])
        ob: dict[str, Any] = {"name": f"clutter-{i}", "z": z}
        if kind == "box":
            size = [round(float(s), 3) for s in rng.uniform(0.08, 0.5, 2)]
            ob["box"] = {"center": [cx, cy], "size": size, "yaw": float(rng.uniform(0, math.pi))}
        elif kind == "circle":
            ob["circle"] = {"center": [cx, cy], "radius": round(float(rng.uniform(0.03, 0.25)), 3)}
        else:
            k = int(rng.integers(3, 7))
            angles = np.sort(rng.uniform(0, 2 * math.pi, k))
            r = float(rng.uniform(0.08, 0.3))
            ob["polygon"] = [
                [round(cx + r * math.cos(a), 4), round(cy + r * math.sin(a), 4)] for a in angles
            ]
        obstacles.append(ob)
    return parse_scenario(
        {
            "name": f"clutter-{n}",
            "world": {"size": [8.0, 5.0], "walls": True},
            "obstacles": obstacles,
            "start": [0.5, 0.0, 0.0],
            "route": [[0.5, 0.0], [4.0, 0.0]],
            "goal": {"center": [4.0, 0.0], "radius": 0.3},
        },
        f"clutter-{n}",
    )


def interleaved(points: list[list[Callable[[], Any]]], rounds: int, what: str) -> list[float]:
    """Median ms of each point's calls, measured in rounds that visit every point in turn,
    so that a change in the machine's load (it is shared) hits every point alike."""
    for calls in points:  # warm-up
        for call in calls:
            call()
    times: list[list[float]] = [[] for _ in points]
    clock = time.perf_counter
    for r in range(rounds):
        say(f"{what}, round {r + 1}/{rounds}")
        for i, calls in enumerate(points):
            for call in calls:
                t0 = clock()
                call()
                times[i].append(clock() - t0)
    return [statistics.median(t) * 1e3 for t in times]


def _lap(fn: Callable[[Any], Any]) -> list[Callable[[], Any]]:
    """`fn(pose)` for each pose of the raycast benchmark's lap round the room."""
    from tools.bench_raycast import bench_poses

    return [lambda pose=pose: fn(pose) for pose in bench_poses()]


def scaling_raycast(grid: Grid) -> list[dict[str, Any]]:
    from services.sim.raycast import Raycaster
    from tools.bench_raycast import cluttered_room

    chair = load_chair()
    w, h = chair.depth.width, chair.depth.height
    points: list[list[Callable[[], Any]]] = []
    for i, n in enumerate(grid.obstacles):
        say(f"raycast, building the room with {n} obstacles ({i + 1}/{len(grid.obstacles)})")
        scene = clutter(n)
        full = Raycaster(scene, chair)
        points += [
            _lap(full.depth),
            _lap(Raycaster(scene, chair, scale=0.25).depth),
            _lap(full.scan),
        ]
    room = cluttered_room()
    points += [
        _lap(Raycaster(room, chair, width=rw, height=rh).depth) for rw, rh in grid.resolutions
    ]
    ms = interleaved(points, grid.raycast_rounds, "raycast")
    k = 3 * len(grid.obstacles)
    by_obstacles = curve(
        "raycast_obstacles",
        "Raycast against scene size (8 x 5 m room)",
        "obstacles in the room",
        grid.obstacles,
        {
            f"depth {w}x{h}": ms[0:k:3],
            f"depth {w // 4}x{h // 4} (lockstep)": ms[1:k:3],
            f"LIDAR scan, {chair.lidar.beams} beams": ms[2:k:3],
        },
        "obstacle",
        [(f"frame period {FRAME_MS:.1f} ms", FRAME_MS), GOALS["raycast"]],
        y_label="ms per frame or scan",
    )
    pixels = [rw * rh for rw, rh in grid.resolutions]
    by_resolution = curve(
        "raycast_resolution",
        f"Raycast against resolution ({len(room.obstacles)} obstacles)",
        "pixels per depth frame",
        pixels,
        {"depth frame": ms[k:]},
        "megapixel",
        [(f"frame period {FRAME_MS:.1f} ms", FRAME_MS), GOALS["raycast"]],
        fit_x=[px / 1e6 for px in pixels],
        x_ticks=[f"{rw}x{rh}" for rw, rh in grid.resolutions],
        y_label="ms per frame",
    )
    return [by_obstacles, by_resolution]


# --------------------------------------------------------------------------- perception


def scaling_perception(grid: Grid) -> list[dict[str, Any]]:
    from tools.bench_perception import perception_call

    chair = load_chair()
    say("perception, rendering the inputs")
    points = [
        [
            perception_call(
                dataclasses.replace(
                    chair, cameras=(dataclasses.replace(chair.depth, width=rw, height=rh),)
                ),
                720,
            )
        ]
        * 5
        for rw, rh in grid.resolutions
    ]
    points += [[perception_call(chair, b)] * 5 for b in grid.beams]
    ms = interleaved(points, grid.perception_rounds, "perception")
    k = len(grid.resolutions)
    pixels = [rw * rh for rw, rh in grid.resolutions]
    budgets = [(f"frame period {FRAME_MS:.1f} ms", FRAME_MS), GOALS["perception"]]
    return [
        curve(
            "perception_resolution",
            "Perception against resolution (+ a 720-beam scan)",
            "pixels per depth frame",
            pixels,
            {"depth frame + scan": ms[:k]},
            "megapixel",
            budgets,
            fit_x=[px / 1e6 for px in pixels],
            x_ticks=[f"{rw}x{rh}" for rw, rh in grid.resolutions],
            y_label="ms per frame and scan",
        ),
        curve(
            "perception_beams",
            "Perception against LIDAR beams (+ a 640x480 frame)",
            "beams per scan",
            grid.beams,
            {"depth frame + scan": ms[k:]},
            "beam",
            budgets,
            y_label="ms per frame and scan",
        ),
    ]


# --------------------------------------------------------------------------- arbiter


def layered_chair(chair: ChairProfile, n: int) -> ChairProfile:
    """The chair cut into `n` equal height bands, each tuned like the profile's layer
    that holds its middle."""
    top = chair.layers[-1].z_max
    edges = np.linspace(0.0, top, n + 1)
    layers = []
    for i in range(n):
        mid = 0.5 * (edges[i] + edges[i + 1])
        base = next((lp for lp in chair.layers if lp.z_min <= mid < lp.z_max), chair.layers[-1])
        layers.append(
            dataclasses.replace(
                base, name=f"L{i}", z_min=float(edges[i]), z_max=float(edges[i + 1])
            )
        )
    return dataclasses.replace(chair, layers=tuple(layers))


def layered_ranges(chair: ChairProfile, layered: ChairProfile, bins: int) -> LayeredRanges:
    """The benchmark corridor seen in each band: the ranges of the profile's layer that
    holds the band's middle, plus the scan."""
    from tools.bench_arbiter import corridor_layers

    base = corridor_layers(chair, bins)
    by_name = {lr.name: lr for lr in base.layers}
    out: list[LayerRanges] = []
    for lp in layered.layers:
        mid = 0.5 * (lp.z_min + lp.z_max)
        src = next((b for b in chair.layers if b.z_min <= mid < b.z_max), chair.layers[-1])
        out.append(LayerRanges(lp.name, lp.z_min, lp.z_max, by_name[src.name].ranges))
    out.append(by_name["scan"])
    return LayeredRanges(0, base.angle_min, base.angle_increment, tuple(out))


def scaling_arbiter(grid: Grid) -> list[dict[str, Any]]:
    from services.arbiter.dlaff import arbitrate

    chair = load_chair()
    demand, motion = JoystickDemand(speed=0.6, turn=0.2), Motion(v=0.55, w=0.25)
    points = []
    for n in grid.layers:
        lc = layered_chair(chair, n)
        for b in grid.bins:
            lr = layered_ranges(chair, lc, b)
            call = functools.partial(arbitrate, demand, lr, motion, lc, "dlaff3d")
            points.append([call] * 50)
    ms = interleaved(points, grid.arbiter_rounds, "arbiter")
    nb = len(grid.bins)
    series: dict[str, list[float | None]] = {
        f"{n} layer{'s' if n > 1 else ''}": list(ms[i * nb : (i + 1) * nb])
        for i, n in enumerate(grid.layers)
    }
    by_bins = curve(
        "arbiter_bins",
        "Arbiter step against polar bins, per layer count",
        "polar bins over 360 degrees",
        grid.bins,
        series,
        "bin",
        [(f"joystick period {JOYSTICK_MS:.0f} ms", JOYSTICK_MS), GOALS["arbiter"]],
        y_label="ms per step",
    )
    # the whole grid against bins x layers, for one growth figure
    cells = sorted(
        (n * b, ms[i * nb + j]) for i, n in enumerate(grid.layers) for j, b in enumerate(grid.bins)
    )
    by_bins["product_fit"] = fit([c for c, _ in cells], [v for _, v in cells], "bin-layer")
    return [by_bins]


# --------------------------------------------------------------------------- bus


def _bus_point(chairs: int, full: bool, samples: int, tmp: Path) -> dict[str, Any]:
    from tools.bench import bare_latency, stack_latency, start_bus_path
    from tools.common import Procs, free_port, open_client, wait_alive

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    me = f"scale{os.getpid()}x{free_port()}"
    others = [f"{me}c{k}" for k in range(1, chairs)]
    stats = [tmp / f"{c}.json" for c in others]
    with Procs(me, endpoint) as procs:
        procs.service("router")
        start_bus_path(procs)
        for cid, st in zip(others, stats, strict=True):
            if full:
                for svc, *args in (
                    ("perception",),
                    ("arbiter", "--set", "mode=dlaff3d"),
                    ("motor",),
                    ("sim", "--set", "scenario=paper-course", "--set", "seed=1"),
                    ("joystick", "--set", "source=novice", "--set", "scenario=paper-course"),
                ):
                    procs.service(svc, *args, chair_id=cid)
            else:
                procs.module(
                    "tools.busload", "--connect", endpoint, "--chair-id", cid, "--stats", str(st)
                )
        procs.relay(f"{me}/bare/in", f"{me}/bare/mid")
        procs.relay(f"{me}/bare/mid", f"{me}/bare/out")
        with open_client(endpoint) as s:
            wait_alive(s, me, {"arbiter", "motor"}, timeout=60)
            if full:
                for cid in others:
                    wait_alive(
                        s, cid, {"sim", "perception", "arbiter", "motor", "joystick"}, timeout=90
                    )
            time.sleep(2.0)
            load0 = os.getloadavg()[0]
            stack = stack_latency(s, me, samples)
            bare = bare_latency(s, f"{me}/bare", samples)
            load1 = os.getloadavg()[0]
    out: dict[str, Any] = {
        "chairs": chairs,
        "others_as": "full stacks" if full else "message load",
        "samples": int(len(stack)),
        "p50_ms": round(float(np.percentile(stack, 50)), 3) if len(stack) else None,
        "p99_ms": round(float(np.percentile(stack, 99)), 3) if len(stack) else None,
        "bare_p50_ms": round(float(np.percentile(bare, 50)), 3) if len(bare) else None,
        "bare_p99_ms": round(float(np.percentile(bare, 99)), 3) if len(bare) else None,
        "load_avg_1min": round(max(load0, load1), 2),
    }
    if not full and others:
        sent = [json.loads(p.read_text()) for p in stats if p.exists()]
        if sent:
            secs = sum(x["seconds"] for x in sent) / len(sent)
            mb_in = sum(x["sent"]["bytes"] for x in sent) / 1e6 / secs
            mb_out = sum(x["received"]["bytes"] for x in sent) / 1e6 / secs
            out["load_mb_s_in"] = round(mb_in, 1)
            out["load_mb_s_out"] = round(mb_out, 1)
            out["load_delivered"] = round(mb_out / mb_in, 3) if mb_in else None
    return out


def _median_of(rounds: list[dict[str, Any]]) -> dict[str, Any]:
    """One bus point from its rounds: the median of each figure, every round kept."""
    out = dict(rounds[0])
    for k, v in rounds[0].items():
        vals = [r[k] for r in rounds if isinstance(r.get(k), int | float)]
        if isinstance(v, float) and vals:
            out[k] = round(float(np.median(vals)), 3)
    out["rounds"] = rounds
    return out


def scaling_bus(grid: Grid) -> list[dict[str, Any]]:
    plan = [(n, False) for n in grid.chairs] + [(n, True) for n in grid.full_stacks]
    rounds: list[list[dict[str, Any]]] = [[] for _ in plan]
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(grid.bus_rounds):
            for i, (n, full) in enumerate(plan):
                say(
                    f"bus, {n} chair{'s' if n > 1 else ''} on one router"
                    f" ({'full stacks' if full else 'message load'}), round {r + 1}/"
                    f"{grid.bus_rounds} ({i + 1}/{len(plan)})"
                )
                rounds[i].append(_bus_point(n, full, grid.bus_samples, Path(tmp)))
    points = [_median_of(rs) for rs in rounds]
    load = [p for p in points if p["others_as"] == "message load"]
    full_pts = {p["chairs"]: p for p in points if p["others_as"] == "full stacks"}
    for pt in points:
        if pt["p99_ms"] and pt["bare_p99_ms"]:
            pt["over_bare_p99"] = round(pt["p99_ms"] / pt["bare_p99_ms"], 2)
    series: dict[str, list[float | None]] = {}
    for q in ("p99", "p50"):
        series[f"stack {q}, others as message load"] = [p[f"{q}_ms"] for p in load]
        series[f"bare relay {q}, same load"] = [p[f"bare_{q}_ms"] for p in load]
        if full_pts:  # one chair alone is the same in both variants
            series[f"stack {q}, others as full stacks"] = [
                full_pts[n][f"{q}_ms"] if n in full_pts else (p[f"{q}_ms"] if n == 1 else None)
                for n, p in zip(grid.chairs, load, strict=True)
            ]
    return [
        curve(
            "bus_chairs",
            "Joystick -> motor command, chairs sharing one router",
            "chairs on the router",
            grid.chairs,
            series,
            "chair",
            [GOALS["bus"]],
            points=points,
            y_label="latency p99 and p50, ms",
        )
    ]


# --------------------------------------------------------------------------- picture


def draw(curves: list[dict[str, Any]], path: Path, note: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, LogLocator

    n = len(curves)
    cols = 3 if n > 4 else 2
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6.2 * cols, 4.6 * rows), dpi=100, squeeze=False)
    budget_style = [("tab:red", "--"), ("tab:orange", ":")]
    for ax, c in zip(axes.flat, curves, strict=False):
        x = np.asarray(c["x"], float)
        colours: dict[str, str] = {}  # a series' p50 and p99 in one colour
        for label, s in c["series"].items():
            kind = label.replace(" p99", "").replace(" p50", "")
            colour = colours.setdefault(kind, f"C{len(colours)}")
            y = np.asarray([np.nan if v is None else v for v in s["ms"]], float)
            ls = "--" if " p50" in label else "-"
            (line,) = ax.plot(x, y, marker="o", lw=1.6, ls=ls, color=colour, label=label)
            exp = s["fit"].get("exponent")
            if exp is not None:
                line.set_label(f"{label} (exponent {exp:.2f})")
        for (col, ls), b in zip(budget_style, c["budgets"], strict=False):
            ax.axhline(b["ms"], color=col, ls=ls, lw=1.2, label=b["label"])
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        if "x_ticks" in c:
            ax.set_xticks(c["x"])
            ax.set_xticklabels(c["x_ticks"], rotation=30, fontsize=8)
            ax.minorticks_off()
        else:
            ax.set_xticks(c["x"])
            ax.set_xticklabels([str(v) for v in c["x"]], fontsize=8)
            ax.minorticks_off()
        ax.set_xlabel(c["x_label"] + " (log)")
        ax.set_ylabel(c.get("y_label", "ms per call") + " (log)")
        ax.set_title(c["title"], fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="best")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("forcefield cost curves (medians; " + note + ")", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    save_figure(fig, path)


# --------------------------------------------------------------------------- entry


def run_scaling(only: set[str], grid: Grid, plot: Path) -> dict[str, Any]:
    t0 = time.monotonic()
    load_start = os.getloadavg()[0]
    curves: list[dict[str, Any]] = []
    for name, fn in (
        ("raycast", scaling_raycast),
        ("perception", scaling_perception),
        ("arbiter", scaling_arbiter),
        ("bus", scaling_bus),
    ):
        if name in only:
            t = time.monotonic()
            curves += fn(grid)
            say(f"{name} done in {time.monotonic() - t:.0f} s")
    load_end = os.getloadavg()[0]
    note = (
        f"{os.cpu_count()} cores, 1-min load average {load_start:.1f} at the start,"
        f" {load_end:.1f} at the end"
    )
    draw(curves, plot, note)
    say(f"wrote {plot}")
    result = {
        "curves": {c["name"]: c for c in curves},
        "frame_period_ms": FRAME_MS,
        "cores": os.cpu_count(),
        "load_avg_start": round(load_start, 2),
        "load_avg_end": round(load_end, 2),
        "elapsed_s": round(time.monotonic() - t0, 1),
        "png": str(plot),
    }
    plot.with_suffix(".json").write_text(json.dumps(result))
    return result


def summary(result: dict[str, Any]) -> str:
    """One line per series: its growth and where it crosses each budget."""
    lines = []
    for c in result["curves"].values():
        for label, s in c["series"].items():
            cross = "; ".join(
                f"{x['label']}: "
                + (
                    "never reached"
                    if x["at"] is None
                    else f"at {x['at']:.4g} {s['fit'].get('unit', '')}s ({x['how']})"
                )
                for x in s["crossings"]
            )
            lines.append(f"{c['name']} / {label}: {s['fit']['growth']}; {cross}")
        if "product_fit" in c:
            lines.append(f"{c['name']} / all: {c['product_fit']['growth']}")
    return "\n".join(lines)
