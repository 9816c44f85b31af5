"""`forcefield sweep PARAM=v1,v2,... [PARAM=...]`: a grid of tunings, each a full evaluation.

Every point of the grid (the product of the values given) is a whole `forcefield evaluate`
(the paper's protocol on the course, every mode, and the library unless `--no-library`)
with the chair profile or the arbiter changed as the point says; the chair's current
tuning is run beside them as the baseline (`--no-baseline` leaves it out). The result is a
table per point and mode and a Pareto plot of collisions against time overhead, one colour
per mode, so an owner sees what a change costs and buys before making it.

PARAM is one of:
  <layer>.<key>     a DLAFF layer's tuning: legs.a, legs.l, body.k_f, head.x, legs.friction
  <section>.<key>   any other chair-profile key: drive.max_speed, perception.bins,
                    sensors.lidar.rate_hz (a dotted path into the profile's YAML)
  arbiter.<param>   an arbiter parameter: arbiter.perception_timeout, ...
Values are numbers (or JSON); each point is validated as a profile is (eq 9 and eq 19
bounds) before any run starts. Runs locally (`--jobs`) or on a Dask cluster (`--cluster`).

Example: forcefield sweep legs.k_f=0.08,0.16 body.a=0.42,0.46 --runs 1 --no-library
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import sys
import time
from pathlib import Path
from typing import Any

from services.arbiter.dlaff import ArbiterParams
from shared.config import DEFAULT_CHAIR, ConfigError, apply_overrides, load_yaml, parse_chair
from shared.config import parse_value as parse_json_value
from tools.common import save_figure
from tools.evaluate import (
    MODES,
    add_evaluation_arguments,
    check_evaluation_arguments,
    evaluation_jobs,
    evaluation_result,
    markdown_table,
    text_table,
)
from tools.trial import run_jobs

ARBITER = "arbiter."
FIGURES = (
    "collisions",
    "collisions_per_run",
    "completion_rate",
    "mean_time_s",
    "time_overhead_pct",
    "collision_reduction_pct",
    "override",
)


@dataclasses.dataclass(frozen=True)
class Param:
    name: str  # as the user wrote it
    path: str  # the dotted path into the chair profile, or arbiter.<field>
    values: tuple[Any, ...]


def split_values(text: str) -> list[str]:
    """`0.1,0.2,[1,2]` -> ['0.1', '0.2', '[1,2]']: commas inside brackets stay."""
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [v.strip() for v in out]


def arbiter_fields() -> list[str]:
    return [f.name for f in dataclasses.fields(ArbiterParams) if f.name != "mode"]


def resolve(name: str, doc: dict[str, Any], source: str) -> str:
    """The chair-profile path a parameter name stands for, or a ConfigError naming it."""
    layers = [lp.get("name") for lp in doc.get("layers", []) if isinstance(lp, dict)]
    hint = (
        f"expected <layer>.<key> (layers: {', '.join(map(str, layers))}), a chair-profile key"
        f" such as drive.max_speed, or arbiter.<param> ({', '.join(arbiter_fields())})"
    )
    if name.startswith(ARBITER):
        field = name[len(ARBITER) :]
        if field not in arbiter_fields():
            raise ConfigError(f"unknown parameter {name!r}: the arbiter has no {field!r}; {hint}")
        return name
    parts = name.split(".")
    if len(parts) < 2 or not all(parts):
        raise ConfigError(f"unknown parameter {name!r}: {hint}")
    if parts[0] in layers:
        parts = ["layers", str(layers.index(parts[0])), *parts[1:]]
    node: Any = doc
    for i, part in enumerate(parts):
        here = ".".join(parts[:i]) or "the profile"
        if isinstance(node, dict):
            if part not in node:
                keys = ", ".join(sorted(map(str, node)))
                raise ConfigError(
                    f"unknown parameter {name!r}: {source} has no key {part!r} in {here}"
                    f" (its keys: {keys})" + (f"; {hint}" if i == 0 else "")
                )
            node = node[part]
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        else:
            raise ConfigError(f"unknown parameter {name!r}: {here} has no {part!r}; {hint}")
    if isinstance(node, dict):
        keys = ", ".join(sorted(map(str, node)))
        raise ConfigError(f"parameter {name!r} is a section, not a value: pick one of {keys}")
    return ".".join(parts)


def parse_grid(items: list[str], doc: dict[str, Any], source: str) -> list[Param]:
    if not items:
        raise ConfigError("no parameters: give at least one PARAM=v1,v2,... (see --help)")
    params: list[Param] = []
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name or not text.strip():
            raise ConfigError(f"{item!r}: expected PARAM=v1,v2,...")
        values = split_values(text)
        if any(v == "" for v in values):
            raise ConfigError(f"{item!r}: an empty value")
        if name in {p.name for p in params}:
            raise ConfigError(f"{name!r} is given twice")
        params.append(Param(name, resolve(name, doc, source), tuple(map(parse_json_value, values))))
    return params


@dataclasses.dataclass(frozen=True)
class Point:
    values: dict[str, Any]  # parameter name -> value
    chair_doc: Any
    arbiter: tuple[tuple[str, Any], ...]
    baseline: bool = False

    def label(self) -> str:
        text = " ".join(f"{k}={v}" for k, v in self.values.items())
        return text + (" (current)" if self.baseline else "")


def current_value(param: Param, doc: dict[str, Any]) -> Any:
    if param.path.startswith(ARBITER):
        return getattr(ArbiterParams(), param.path[len(ARBITER) :])
    node: Any = doc
    for part in param.path.split("."):
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


def make_point(
    params: list[Param], combo: tuple[Any, ...], doc: dict[str, Any], source: str
) -> Point:
    """One grid point, validated: its chair profile parses, its arbiter parameters apply."""
    chair_sets = {p.path: v for p, v in zip(params, combo, strict=True) if not _arb(p)}
    arb = {p.path[len(ARBITER) :]: v for p, v in zip(params, combo, strict=True) if _arb(p)}
    values = {p.name: v for p, v in zip(params, combo, strict=True)}
    where = " ".join(f"{k}={v}" for k, v in values.items())
    new = apply_overrides(doc, chair_sets, source)
    try:
        parse_chair(new, source)
        ArbiterParams().update(arb)
    except ConfigError as exc:
        raise ConfigError(f"grid point {where}: {exc}") from None
    base = all(v == current_value(p, doc) for p, v in zip(params, combo, strict=True))
    return Point(values, new, tuple(sorted(arb.items())), base)


def _arb(p: Param) -> bool:
    return p.path.startswith(ARBITER)


def grid(params: list[Param], doc: dict[str, Any], source: str, baseline: bool) -> list[Point]:
    points = [
        make_point(params, combo, doc, source)
        for combo in itertools.product(*(p.values for p in params))
    ]
    if baseline and not any(p.baseline for p in points):
        current = {p.name: current_value(p, doc) for p in params}
        points.insert(0, Point(current, doc, (), True))
    return points


def pareto(points: list[dict[str, Any]], mode: str) -> list[int]:
    """Indices of the points no other point beats on both collisions and time overhead."""
    xy = [
        (i, p["modes"][mode]["time_overhead_pct"], p["modes"][mode]["collisions_per_run"])
        for i, p in enumerate(points)
        if p["modes"][mode].get("time_overhead_pct") is not None
    ]
    return sorted(
        i
        for i, x, y in xy
        if not any(x2 <= x and y2 <= y and (x2 < x or y2 < y) for _, x2, y2 in xy)
    )


def sweep_table(result: dict[str, Any]) -> list[list[str]]:
    names = list(result["params"])
    head = ["point", *names]
    for m in MODES:
        head += [f"{m} coll./run", f"{m} done", f"{m} time"]
        if m != "none":
            head += [f"{m} overhead"]
    out = [head]
    for i, p in enumerate(result["points"]):
        tag = " *" if p["baseline"] else ""
        cells = [f"{i}{tag}", *[str(p["values"][n]) for n in names]]
        for m in MODES:
            s = p["modes"][m]
            cells += [
                f"{s['collisions_per_run']:.2f}",
                f"{100 * s['completion_rate']:.0f}%",
                "-" if s["mean_time_s"] is None else f"{s['mean_time_s']:.1f}",
            ]
            if m != "none":
                ov = s.get("time_overhead_pct")
                cells.append("-" if ov is None else f"{ov:+.1f}%")
        out.append(cells)
    return out


def draw_pareto(result: dict[str, Any], path: Path) -> None:
    """Collisions per run against time overhead, per mode; the Pareto front joined."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {
        "none": "0.5",
        "dlaff2d": "tab:orange",
        "dlaff3d": "tab:blue",
        "predictive": "tab:green",
    }
    markers = {"none": "s", "dlaff2d": "^", "dlaff3d": "o", "predictive": "D"}
    fig, ax = plt.subplots(figsize=(10, 5.5), dpi=110)
    pts = result["points"]
    for m in MODES:
        xs, ys, idx = [], [], []
        for i, p in enumerate(pts):
            s = p["modes"][m]
            x = 0.0 if m == "none" else s.get("time_overhead_pct")
            if x is None:
                continue
            xs.append(x)
            ys.append(s["collisions_per_run"])
            idx.append(i)
        colour = colours.get(m)
        ax.scatter(
            xs, ys, label=m, color=colour, marker=markers.get(m, "D"), s=46, zorder=3, alpha=0.9
        )
        for x, y, i in zip(xs, ys, idx, strict=True):
            if pts[i]["baseline"]:
                ax.scatter([x], [y], s=180, facecolors="none", edgecolors="k", zorder=4)
            if m != "none":
                ax.annotate(str(i), (x, y), textcoords="offset points", xytext=(5, 4), fontsize=8)
        front = result["pareto"].get(m, [])
        if len(front) > 1:
            f = sorted(
                (pts[i]["modes"][m]["time_overhead_pct"], pts[i]["modes"][m]["collisions_per_run"])
                for i in front
            )
            ax.step(
                [a for a, _ in f],
                [b for _, b in f],
                where="post",
                color=colour,
                lw=1.2,
                ls="--",
                zorder=2,
            )
    ax.scatter([], [], s=180, facecolors="none", edgecolors="k", label="current tuning")
    ax.plot([], [], color="k", ls="--", lw=1.2, label="Pareto front (per mode)")
    ax.set_xlabel("time overhead against unassisted, same runs (%)")
    ax.set_ylabel(f"collisions per run on {Path(result['course']).stem}")
    ax.set_title(
        "Sweep of " + ", ".join(result["params"]) + f" ({result['runs_total']} runs)", fontsize=10
    )
    ax.grid(alpha=0.3)
    ax.set_ylim(bottom=-0.05 * max(1e-9, ax.get_ylim()[1]))
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    keys = "\n".join(f"{i}: {p['label']}" for i, p in enumerate(pts))
    ax.text(
        1.02,
        0.62,
        "points:\n" + keys,
        transform=ax.transAxes,
        fontsize=8,
        va="top",
        family="monospace",
    )
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="forcefield sweep",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "grid",
        nargs="*",
        metavar="PARAM=v1,v2,...",
        help="a chair profile key and the values to try, e.g. layers.0.friction=5,10,20"
        " (repeatable: every combination is run)",
    )
    add_evaluation_arguments(p)
    p.add_argument("--no-baseline", action="store_true", help="do not run the current tuning")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument(
        "--report",
        type=Path,
        default=Path("reports/sweep"),
        metavar="DIR",
        help="folder for the table (Markdown, CSV), JSON and pareto.png (default: %(default)s)",
    )
    args = p.parse_args(argv)
    try:
        scenarios = check_evaluation_arguments(args)
        source = args.chair or str(DEFAULT_CHAIR)
        doc = load_yaml(source)
        params = parse_grid(args.grid, doc, source)
        points = grid(params, doc, source, not args.no_baseline)
    except ConfigError as exc:
        print(f"forcefield sweep: {exc}", file=sys.stderr)
        return 2
    per_point = []
    for pt in points:
        per_point.append(
            evaluation_jobs(
                args.runs,
                args.library_runs,
                scenarios,
                args.chair,
                args.course,
                chair_doc=pt.chair_doc,
                arbiter=pt.arbiter,
            )
        )
    total = sum(len(j) for j in per_point)
    print(
        f"sweep: {len(points)} points x {len(per_point[0])} runs = {total} runs"
        + (f" on the cluster at {args.cluster}" if args.cluster else f" on {args.jobs} workers"),
        file=sys.stderr,
        flush=True,
    )
    t0 = time.monotonic()
    try:
        runs = run_jobs([j for jobs in per_point for j in jobs], args.jobs, "sweep", args.cluster)
    except ConfigError as exc:
        print(f"forcefield sweep: {exc}", file=sys.stderr)
        return 2
    elapsed = time.monotonic() - t0
    out_points, at = [], 0
    for pt, jobs in zip(points, per_point, strict=True):
        res, _, _ = evaluation_result(runs[at : at + len(jobs)], args.runs, scenarios, args.course)
        at += len(jobs)
        modes = {m: {k: res[m].get(k) for k in FIGURES} for m in MODES}
        for m in MODES:
            modes[m]["library_collisions"] = sum(row[m]["collisions"] for row in res["library"])
        out_points.append(
            {
                "values": pt.values,
                "arbiter": dict(pt.arbiter),
                "baseline": pt.baseline,
                "label": pt.label(),
                "modes": modes,
            }
        )
    result: dict[str, Any] = {
        "params": {q.name: list(q.values) for q in params},
        "course": args.course,
        "chair": source,
        "points": out_points,
        "runs_total": len(runs),
        "elapsed_s": round(elapsed, 1),
    }
    result["pareto"] = {m: pareto(out_points, m) for m in MODES if m != "none"}
    if args.cluster:
        from tools.cluster import placement, placement_text

        result["cluster"] = args.cluster
        result["placement"] = placement(runs)
        print(placement_text(result["placement"]), file=sys.stderr)
    cells = sweep_table(result)
    print(f"\nSweep on {args.course} (* = the current tuning):", file=sys.stderr)
    print(text_table(cells), file=sys.stderr)
    for m, front in result["pareto"].items():
        print(f"Pareto front, {m}: points {', '.join(map(str, front)) or '-'}", file=sys.stderr)
    write_report(args.report, result, cells)
    print(f"{len(runs)} runs in {elapsed:.0f} s; wrote {args.report}/", file=sys.stderr)
    if args.json:
        print(json.dumps(result))
    return 0


def write_report(folder: Path, result: dict[str, Any], cells: list[list[str]]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    draw_pareto(result, folder / "pareto.png")
    md = [
        f"# Sweep of {', '.join(result['params'])}",
        "",
        f"Each point is a full evaluation on `{result['course']}` (simulated participants),"
        f" chair profile `{result['chair']}`; * marks the current tuning. Overhead is the mean"
        " of the paired time differences against unassisted runs.",
        "",
        markdown_table(cells),
        "",
        "![Pareto plot](pareto.png)",
        "",
    ]
    md += [
        f"Pareto front, {m}: points {', '.join(map(str, f)) or '-'}"
        for m, f in result["pareto"].items()
    ]
    if "placement" in result:
        from tools.cluster import placement_markdown

        md += ["", *placement_markdown(result["cluster"], result["placement"])]
    (folder / "sweep.md").write_text("\n".join(md) + "\n")
    with open(folder / "sweep.csv", "w", newline="") as f:
        csv.writer(f).writerows(cells)
    (folder / "sweep.json").write_text(json.dumps(result))


if __name__ == "__main__":
    sys.exit(main())
