"""`forcefield evaluate`: the paper's protocol (Table I) with simulated participants.

Six virtual participants (A proficient, B-F novice, each with its own seeds) drive the
paper's course four times in each mode: `none` (unassisted), `dlaff2d` (the original
2D method), `dlaff3d` (the paper's) and `predictive` (this project's, docs/assist.md).
Then the same modes across the rest of the scenario library, one row per scenario. The participants are simulated: they follow
the route and never see obstacles (services/joystick/virtual.py, docs/drivers.md).

Human text (the table, the headline beside the paper's figures) goes to stderr; `--json`
puts one object on stdout with one key per mode (`collisions`, `completion_rate`,
`mean_time_s`, and for assisted modes `collision_reduction_pct` and `time_overhead_pct`
against `none`), plus the per-run table and the library rows. `--report DIR` writes the
table as Markdown and CSV and the path pictures.

The runs go to a local process pool (`--jobs`), or with `--cluster ADDRESS` to a Dask
cluster (tools/cluster.py), with the same results for the same seeds; `--course` runs the
protocol on another scenario.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from services.arbiter.dlaff import MODES
from shared.config import DEFAULT_CHAIR, ConfigError, load_chair
from shared.scenario import list_scenarios, load_scenario
from shared.schema import shown
from tools.cli import version
from tools.common import plural
from tools.lockstep import summarize
from tools.trial import Job, add_jobs_and_chair, run_jobs

PARTICIPANTS = (
    ("A", "proficient"),
    ("B", "novice"),
    ("C", "novice"),
    ("D", "novice"),
    ("E", "novice"),
    ("F", "novice"),
)
PAPER = {
    "collision_reduction_pct": 91.7,
    "completion_assisted": 1.0,
    "completion_unassisted": 0.875,
    "time_overhead_pct": 42.8,
}
COURSE = "paper-course"


def seed_of(pid: int, run: int) -> int:
    return 1000 * (pid + 1) + run


def mode_stats(runs: list[dict[str, Any]]) -> dict[str, Any]:
    done = [r["time_s"] for r in runs if r["completed"]]
    return {
        "runs": len(runs),
        "collisions": sum(len(r["collisions"]) for r in runs),
        "collisions_per_run": round(sum(len(r["collisions"]) for r in runs) / len(runs), 3),
        "collisions_in_view": sum(c["in_view"] for r in runs for c in r["collisions"]),
        "completion_rate": round(len(done) / len(runs), 4),
        "mean_time_s": round(float(np.mean(done)), 3) if done else None,
        "override": round(float(np.mean([r["override"] for r in runs])), 4),
    }


def compare(
    base: list[dict[str, Any]],
    other: list[dict[str, Any]],
    stats: dict[str, Any],
    ref: dict[str, Any],
) -> None:
    """collision_reduction_pct and time_overhead_pct of `other` against `base` (paired runs)."""
    nb, no = ref["collisions"], stats["collisions"]
    stats["collision_reduction_pct"] = round(100.0 * (nb - no) / nb, 1) if nb else None
    pct = [
        100.0 * (o["time_s"] - b["time_s"]) / b["time_s"]
        for b, o in zip(base, other, strict=True)
        if b["completed"] and o["completed"]
    ]
    stats["time_overhead_pct"] = round(float(np.mean(pct)), 1) if pct else None
    stats["time_overhead_sd"] = round(float(np.std(pct, ddof=1)), 1) if len(pct) > 1 else None


def table_rows(by: dict[tuple[str, int, str], dict[str, Any]], runs: int) -> list[dict[str, Any]]:
    rows = []
    for name, exp in PARTICIPANTS:
        for run in range(1, runs + 1):
            row: dict[str, Any] = {"id": name, "experience": exp, "run": run}
            for m in MODES:
                r = by[(name, run, m)]
                row[f"{m}_time"] = round(r["time_s"], 1) if r["completed"] else None
                row[f"{m}_collisions"] = len(r["collisions"])
                row[f"{m}_completed"] = r["completed"]
            na = by[(name, run, "none")]
            for m, key in (("dlaff3d", "pct_3d_vs_none"), ("predictive", "pct_p_vs_none")):
                a = by[(name, run, m)]
                row[key] = (
                    round(100 * (a["time_s"] - na["time_s"]) / na["time_s"], 1)
                    if a["completed"] and na["completed"]
                    else None
                )
            rows.append(row)
    return rows


def _ms(values: list[float | None]) -> str:
    v = [x for x in values if x is not None]
    if not v:
        return "-"
    return f"{np.mean(v):.1f}/{np.std(v, ddof=1) if len(v) > 1 else 0.0:.1f}"


def render_table(rows: list[dict[str, Any]]) -> list[list[str]]:
    """Table I's shape: per participant and run, then mean/sd per participant."""
    head = [
        "ID",
        "PWC experience",
        "Run",
        "3D time",
        "3D coll.",
        "2D time",
        "2D coll.",
        "NA time",
        "NA coll.",
        "% (t3D-tNA)/tNA",
        "P time",
        "P coll.",
        "% (tP-tNA)/tNA",
    ]
    out = [head]

    def t(v: float | None) -> str:
        return "N/C" if v is None else f"{v:.1f}"

    for name, exp in PARTICIPANTS:
        mine = [r for r in rows if r["id"] == name]
        for i, r in enumerate(mine):
            out.append(
                [
                    name if i == 0 else "",
                    exp if i == 0 else "",
                    str(r["run"]),
                    t(r["dlaff3d_time"]),
                    str(r["dlaff3d_collisions"]),
                    t(r["dlaff2d_time"]),
                    str(r["dlaff2d_collisions"]),
                    t(r["none_time"]),
                    str(r["none_collisions"]),
                    "-" if r["pct_3d_vs_none"] is None else f"{r['pct_3d_vs_none']:.1f}",
                    t(r["predictive_time"]),
                    str(r["predictive_collisions"]),
                    "-" if r["pct_p_vs_none"] is None else f"{r['pct_p_vs_none']:.1f}",
                ]
            )
        out.append(
            [
                "",
                "",
                "mean/sd",
                _ms([r["dlaff3d_time"] for r in mine]),
                _ms([r["dlaff3d_collisions"] for r in mine]),
                _ms([r["dlaff2d_time"] for r in mine]),
                _ms([r["dlaff2d_collisions"] for r in mine]),
                _ms([r["none_time"] for r in mine]),
                _ms([r["none_collisions"] for r in mine]),
                _ms([r["pct_3d_vs_none"] for r in mine]),
                _ms([r["predictive_time"] for r in mine]),
                _ms([r["predictive_collisions"] for r in mine]),
                _ms([r["pct_p_vs_none"] for r in mine]),
            ]
        )
    return out


def text_table(cells: list[list[str]]) -> str:
    w = [max(len(r[i]) for r in cells) for i in range(len(cells[0]))]
    return "\n".join("  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in cells)


def markdown_table(cells: list[list[str]]) -> str:
    lines = ["| " + " | ".join(cells[0]) + " |", "|" + "---|" * len(cells[0])]
    lines += ["| " + " | ".join(r) + " |" for r in cells[1:]]
    return "\n".join(lines)


def headline(result: dict[str, Any]) -> str:
    n, a2, a3, ap = result["none"], result["dlaff2d"], result["dlaff3d"], result["predictive"]

    def pct(v: float | None) -> str:
        return "-" if v is None else f"{v:+.1f}%" if v < 0 else f"{v:.1f}%"

    return "\n".join(
        [
            f"{'':34}{'this run (simulated)':>24}{'paper (6 people)':>20}",
            f"{'collision reduction, 3D vs none':34}{pct(a3['collision_reduction_pct']):>24}"
            f"{PAPER['collision_reduction_pct']:>19.1f}%",
            f"{'collision reduction, 2D vs none':34}{pct(a2['collision_reduction_pct']):>24}{'-':>20}",
            f"{'collision reduction, P vs none':34}{pct(ap['collision_reduction_pct']):>24}{'-':>20}",
            f"{'completion, 3D assisted':34}{100 * a3['completion_rate']:>23.1f}%"
            f"{100 * PAPER['completion_assisted']:>19.1f}%",
            f"{'completion, predictive':34}{100 * ap['completion_rate']:>23.1f}%{'-':>20}",
            f"{'completion, unassisted':34}{100 * n['completion_rate']:>23.1f}%"
            f"{100 * PAPER['completion_unassisted']:>19.1f}%",
            f"{'time overhead, 3D vs none':34}{pct(a3['time_overhead_pct']):>24}"
            f"{PAPER['time_overhead_pct']:>19.1f}%",
            f"{'time overhead, 2D vs none':34}{pct(a2['time_overhead_pct']):>24}{'-':>20}",
            f"{'time overhead, P vs none':34}{pct(ap['time_overhead_pct']):>24}{'-':>20}",
            f"{'collisions (total), none/2D/3D/P':34}"
            f"{'/'.join(str(r['collisions']) for r in (n, a2, a3, ap)):>24}"
            f"{'48/-/4/-':>20}",
        ]
    )


def library_rows(
    by_lib: dict[tuple[str, str], list[dict[str, Any]]], scenarios: list[str]
) -> list[dict[str, Any]]:
    rows = []
    for scn in scenarios:
        row: dict[str, Any] = {"scenario": scn}
        for m in MODES:
            s = summarize(by_lib[(scn, m)])
            row[m] = {
                "collisions": s["collisions_total"],
                "completion_rate": s["completion_rate"],
                "mean_time_s": s["time_s"]["mean"],
                "layers": sorted({c["layer"] for r in by_lib[(scn, m)] for c in r["collisions"]}),
                "reasons": sorted({r["reason"] for r in by_lib[(scn, m)] if not r["completed"]}),
            }
        rows.append(row)
    return rows


def library_table(rows: list[dict[str, Any]]) -> list[list[str]]:
    out = [["scenario"] + [f"{m} {k}" for m in MODES for k in ("coll.", "done", "time")]]
    for r in rows:
        cells = [r["scenario"]]
        for m in MODES:
            v = r[m]
            cells += [
                str(v["collisions"]),
                f"{100 * v['completion_rate']:.0f}%",
                "-" if v["mean_time_s"] is None else f"{v['mean_time_s']:.1f}",
            ]
        out.append(cells)
    return out


def evaluation_jobs(
    runs: int,
    library_runs: int,
    scenarios: list[str],
    chair: str | None = None,
    course: str = COURSE,
    **extra: Any,
) -> list[Job]:
    """Every run of one evaluation: the course in each mode per participant, then the
    library. `extra` goes into each Job (a sweep's `chair_doc`, `arbiter`)."""
    jobs = []
    for pid, (name, driver) in enumerate(PARTICIPANTS):
        for run in range(1, runs + 1):
            for m in MODES:
                jobs.append(
                    Job(course, driver, m, seed_of(pid, run), chair, label=f"{name}:{run}", **extra)
                )
        for scn in scenarios:
            for run in range(1, library_runs + 1):
                for m in MODES:
                    jobs.append(
                        Job(
                            scn,
                            driver,
                            m,
                            seed_of(pid, 100 + run),
                            chair,
                            label=f"{name}:{run}",
                            **extra,
                        )
                    )
    return jobs


def evaluation_result(
    runs: list[dict[str, Any]], n_runs: int, scenarios: list[str], course: str = COURSE
) -> tuple[dict[str, Any], dict, dict]:  # type: ignore[type-arg]
    """The per-mode figures, the table and the library rows of one evaluation's runs;
    also the runs by (participant, run, mode) and by (scenario, mode)."""
    by: dict[tuple[str, int, str], dict[str, Any]] = {}
    by_lib: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in runs:
        name, run = r["label"].split(":")
        if r["scenario"] == course:
            by[(name, int(run), r["mode"])] = r
        else:
            by_lib.setdefault((r["scenario"], r["mode"]), []).append(r)
    course_runs = {
        m: [by[(n, k, m)] for n, _ in PARTICIPANTS for k in range(1, n_runs + 1)] for m in MODES
    }
    result: dict[str, Any] = {m: mode_stats(course_runs[m]) for m in MODES}
    for m in MODES[1:]:
        compare(course_runs["none"], course_runs[m], result[m], result["none"])
    sim = sum(r["sim_s"] for r in runs)
    wall = sum(r["wall_s"] for r in runs)
    result.update(
        {
            "course": course,
            "participants": [{"id": n, "experience": e} for n, e in PARTICIPANTS],
            "simulated_participants": True,
            "table": table_rows(by, n_runs),
            "library": library_rows(by_lib, scenarios),
            "paper": PAPER,
            "runs_total": len(runs),
            "sim_rtf": round(sim / wall, 2) if wall else None,
        }
    )
    return result, by, by_lib


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="forcefield evaluate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_evaluation_arguments(p)
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument(
        "--report",
        type=Path,
        metavar="DIR",
        help="write the tables (Markdown, CSV), the JSON and the path pictures into DIR",
    )
    argv = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(argv)
    args.typed = shlex.join(["forcefield", "evaluate", *argv])
    args.full = full_command(args)
    try:
        scenarios = check_evaluation_arguments(args)
    except ConfigError as exc:
        print(f"forcefield evaluate: {exc}", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    jobs = evaluation_jobs(args.runs, args.library_runs, scenarios, args.chair, args.course)
    try:
        runs = run_jobs(jobs, args.jobs, "evaluate", cluster=args.cluster)
    except ConfigError as exc:
        print(f"forcefield evaluate: {exc}", file=sys.stderr)
        return 2
    elapsed = time.monotonic() - t0
    result, by, by_lib = evaluation_result(runs, args.runs, scenarios, args.course)
    result["elapsed_s"] = round(elapsed, 1)
    result["workers"] = args.jobs
    if args.cluster:
        from tools.cluster import placement

        result["cluster"] = args.cluster
        result["placement"] = placement(runs)
        result["workers"] = len(result["placement"]["workers"])
    rows, lib = result["table"], result["library"]
    cells = render_table(rows)
    print(
        f"Table I with simulated participants on {args.course}"
        f" ({plural(args.runs, 'run')} each per mode):",
        file=sys.stderr,
    )
    print(text_table(cells), file=sys.stderr)
    print("", file=sys.stderr)
    print(headline(result), file=sys.stderr)
    if lib:
        print(
            f"\nThe scenario library ({len(PARTICIPANTS)} simulated participants,"
            f" {plural(args.library_runs, 'run')} each per mode):",
            file=sys.stderr,
        )
        print(text_table(library_table(lib)), file=sys.stderr)
    where = f"the cluster at {args.cluster}" if args.cluster else plural(args.jobs, "worker")
    print(
        f"\n{plural(len(runs), 'run')} in {elapsed:.0f} s on {where}; the simulator ran"
        f" {result['sim_rtf']:.1f}x real time per worker",
        file=sys.stderr,
    )
    if args.cluster:
        from tools.cluster import placement_text

        print(placement_text(result["placement"]), file=sys.stderr)
    if args.report:
        write_report(args.report, result, cells, lib, by, by_lib, args)
    if args.json:
        print(json.dumps(result))
    return 0


def add_evaluation_arguments(p: argparse.ArgumentParser) -> None:
    """The options of one evaluation (shared with `forcefield sweep`)."""
    p.add_argument(
        "--runs",
        type=int,
        default=4,
        help="runs per participant and mode on the course (default: %(default)s, as in the paper)",
    )
    p.add_argument(
        "--library-runs",
        type=int,
        default=1,
        help="runs per participant and mode on each other scenario; 0 = none"
        " (default: %(default)s)",
    )
    p.add_argument("--no-library", action="store_true", help="only the course (= --library-runs 0)")
    p.add_argument(
        "--course",
        default=COURSE,
        help="the protocol's course: a scenario name or file (default: %(default)s, the paper's)",
    )
    add_jobs_and_chair(p)
    p.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="run on a Dask cluster: its scheduler's address (tcp://host:8786); needs .[cluster]"
        " (default: this computer)",
    )


def check_evaluation_arguments(args: argparse.Namespace) -> list[str]:
    """Refuse bad options naming them; the library scenarios to run."""
    if args.runs < 1:
        raise ConfigError(f"--runs {args.runs}: must be at least 1")
    if args.library_runs < 0:
        raise ConfigError(f"--library-runs {args.library_runs}: must be 0 or more")
    if args.jobs < 1:
        raise ConfigError(f"--jobs {args.jobs}: must be at least 1")
    load_scenario(args.course)
    load_chair(args.chair)
    if args.no_library or not args.library_runs:
        return []
    return [s for s in list_scenarios() if s != Path(args.course).stem]


def full_command(args: argparse.Namespace) -> str:
    """The command with every option that shapes the result spelt out, to run it again."""
    parts = ["forcefield", "evaluate", "--course", str(args.course), "--runs", str(args.runs)]
    parts += ["--library-runs", str(0 if args.no_library else args.library_runs)]
    parts += ["--chair", str(args.chair or shown(DEFAULT_CHAIR))]
    if args.report:
        parts += ["--report", str(args.report)]
    return shlex.join(parts)


def write_report(
    folder: Path,
    result: dict[str, Any],
    cells: list[list[str]],
    lib: list[dict[str, Any]],
    by: dict,
    by_lib: dict,  # type: ignore[type-arg]
    args: argparse.Namespace,
) -> None:
    from tools.report import write_side_by_side

    course = result["course"]
    folder.mkdir(parents=True, exist_ok=True)
    md = [
        "# Evaluation (simulated participants)",
        "",
        f"Command: `{args.typed}`, that is `{args.full}`"
        f" (forcefield {version()}, {plural(len(PARTICIPANTS), 'participant')},"
        f" {plural(args.jobs, 'worker') if not args.cluster else 'the cluster at ' + args.cluster},"
        f" {result['elapsed_s']:.0f} s, {datetime.datetime.now():%Y-%m-%d %H:%M}).",
        "",
        f"Table I with simulated participants on `{course}`"
        f" ({plural(args.runs, 'run')} each per mode; times in s, N/C = not completed):",
        "",
        markdown_table(cells),
        "",
        "```",
        headline(result),
        "```",
        "",
    ]
    if lib:
        md += ["The scenario library:", "", markdown_table(library_table(lib)), ""]
    if "placement" in result:
        from tools.cluster import placement_markdown

        md += placement_markdown(result["cluster"], result["placement"])
    (folder / "evaluate.md").write_text("\n".join(md))
    with open(folder / "table.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerows(cells)
    if lib:
        with open(folder / "library.csv", "w", newline="") as f:
            csv.writer(f).writerows(library_table(lib))
    with open(folder / "evaluate.json", "w") as f:
        json.dump({k: v for k, v in result.items()}, f)
    chair = load_chair(args.chair)
    pics = folder / "paths"
    for name, _ in PARTICIPANTS:
        for run in range(1, args.runs + 1):
            write_side_by_side(
                [by[(name, run, m)] for m in MODES],
                pics / f"{Path(course).stem}-{name}{run}.png",
                chair,
            )
    for scn in sorted({s for s, _ in by_lib}):
        write_side_by_side([by_lib[(scn, m)][0] for m in MODES], pics / f"{scn}.png", chair)
    print(f"wrote {folder}/evaluate.md, table.csv and {pics}/", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
