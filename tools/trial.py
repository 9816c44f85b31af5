"""`forcefield trial`: N runs of one scenario, driver profile and assistance mode.

In-process in lockstep by default (fast, deterministic for a seed); `--bus` runs the
same trial through the real processes instead. JSON on stdout (`--json`):
`{"runs": [...], "summary": {...}}`, each run with `completed`, `time_s`, `collisions`
(`layer`, `obstacle`, `where`, `in_view`), `min_clearance` per layer and `override`.
A progress line goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.arbiter.dlaff import MODES
from services.joystick.virtual import PROFILES
from shared.config import ConfigError, load_chair
from shared.scenario import list_scenarios, load_scenario
from shared.schema import did_you_mean
from tools.common import mean_sd, plural
from tools.lockstep import TrialSpec, run_trial, summarize


@dataclass(frozen=True)
class Job:
    """One run, as plain data so it can cross to a worker process."""

    scenario: str
    driver: str
    mode: str
    seed: int
    chair: str | None = None
    depth_scale: float = 0.25
    label: str = ""


def run_job(job: Job) -> dict[str, Any]:
    t0 = time.perf_counter()
    spec = TrialSpec(
        load_scenario(job.scenario),
        load_chair(job.chair),
        job.driver,
        job.mode,
        job.seed,
        depth_scale=job.depth_scale,
    )
    res = run_trial(spec)
    wall = time.perf_counter() - t0
    run = res.as_run()
    run.update(
        {
            "scenario": job.scenario,
            "driver": job.driver,
            "mode": job.mode,
            "seed": job.seed,
            "label": job.label,
            "sim_s": round(res.sim_time_s, 3),
            "wall_s": round(wall, 3),
        }
    )
    return run


def run_jobs(jobs: list[Job], workers: int, what: str = "runs") -> list[dict[str, Any]]:
    """Run jobs (in parallel when workers > 1), in order, with a progress line on stderr."""
    out: list[dict[str, Any] | None] = [None] * len(jobs)
    t0 = time.monotonic()
    tty = sys.stderr.isatty()

    last = [0.0]

    def progress(done: int) -> None:
        el = time.monotonic() - t0
        if not tty and done < len(jobs) and el - last[0] < 10.0:
            return  # in a log, a line every 10 s is enough
        last[0] = el
        eta = el / done * (len(jobs) - done) if done else 0.0
        line = f"{what}: {done}/{len(jobs)} done, {el:.0f} s elapsed, ~{eta:.0f} s to go"
        print(("\r" + line) if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True)

    if workers <= 1 or len(jobs) == 1:
        for i, job in enumerate(jobs):
            out[i] = run_job(job)
            progress(i + 1)
    else:
        with ProcessPoolExecutor(workers) as ex:
            futures = {ex.submit(run_job, job): i for i, job in enumerate(jobs)}
            for done, fut in enumerate(as_completed(futures), start=1):
                out[futures[fut]] = fut.result()
                progress(done)
    if tty:
        print(file=sys.stderr)
    return [r for r in out if r is not None]


def default_workers() -> int:
    return max(1, min(os.cpu_count() or 1, 8))


def add_jobs_and_chair(p: argparse.ArgumentParser) -> None:
    """--jobs and --chair, as trial and evaluate take them."""
    p.add_argument(
        "--jobs",
        type=int,
        default=default_workers(),
        help="runs in parallel, one process each (default: %(default)s, this computer's cores)",
    )
    p.add_argument(
        "--chair", metavar="FILE", help="chair profile (default: deploy/chairs/default.yaml)"
    )


def summary_line(scenario: str, driver: str, assist: str, result: dict[str, Any]) -> str:
    """One line for people: counts with their plurals, times to a tenth of a second."""
    s = result["summary"]
    n, done = s["runs"], s["completed"]
    c = s["collisions"]
    parts = [
        f"{scenario}, {driver} driver, {assist}: {done} of {plural(n, 'run')} completed",
        f"{plural(s['collisions_total'], 'collision')}"
        + (f" ({mean_sd(c['mean'], c['sd'])} per run)" if n > 1 else ""),
        f"time {mean_sd(s['time_s']['mean'], s['time_s']['sd'] if done > 1 else None, unit='s')}"
        + (" over the completed runs" if 0 < done < n else "")
        if done
        else "no time (no run completed)",
    ]
    if result.get("sim_rtf"):
        parts.append(f"{result['sim_rtf']:.1f}x real time")
    return "; ".join(parts)


def validate_choice(value: str, allowed: list[str] | tuple[str, ...], what: str) -> None:
    if value not in allowed:
        raise ConfigError(
            f"--{what} {value!r}: expected one of {', '.join(allowed)}"
            f"{did_you_mean(value, allowed)}"
        )


HELP = """Runs of one scenario with one virtual driver and one assistance mode.

Each run is measured as in the paper: completed or not (the goal reached within the time
limit), the time, every collision (layer, obstacle, where on the chair, whether in a
sensor's view), the smallest clearance per layer and how much the assistance overrode the
joystick. A summary goes to stderr; --json prints {"runs": [...], "summary": {...}} on
stdout. The same seed gives the same runs."""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="forcefield trial",
        description=HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--scenario",
        default="paper-course",
        help=f"the course: {', '.join(list_scenarios())}, or a scenario file's path"
        " (default: %(default)s)",
    )
    p.add_argument(
        "--driver",
        default="novice",
        metavar="{" + ",".join(PROFILES) + "}",
        help="the virtual driver (docs/drivers.md) (default: %(default)s)",
    )
    p.add_argument(
        "--assist",
        default="dlaff3d",
        metavar="{" + ",".join(MODES) + "}",
        help="assistance mode: none (unassisted), dlaff2d (the original 2D method), dlaff3d"
        " (three height layers) (default: %(default)s)",
    )
    p.add_argument("--runs", type=int, default=1, help="how many runs (default: %(default)s)")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="run i uses seed SEED + i; the same seed gives the same run (default: %(default)s)",
    )
    p.add_argument(
        "--depth-scale",
        type=float,
        default=0.25,
        metavar="FACTOR",
        help="depth camera resolution, 0.25 = 160x120, 1 = the profile's 640x480"
        " (default: %(default)s; not with --bus)",
    )
    add_jobs_and_chair(p)
    p.add_argument(
        "--bus",
        action="store_true",
        help="run through the real services on the bus, in real time (default: in this"
        " process on a simulated clock, far faster than real time)",
    )
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument(
        "--report", type=Path, metavar="DIR", help="write a picture of each run's path into DIR"
    )
    args = p.parse_args(argv)
    try:
        validate_choice(args.driver, list(PROFILES), "driver")
        validate_choice(args.assist, MODES, "assist")
        if args.runs < 1:
            raise ConfigError(f"--runs {args.runs}: must be at least 1")
        if not Path(args.scenario).suffix:
            validate_choice(args.scenario, list_scenarios(), "scenario")
        load_scenario(args.scenario)
        load_chair(args.chair)
    except ConfigError as exc:
        print(f"forcefield trial: {exc}", file=sys.stderr)
        return 2
    if args.bus:
        from tools.bustrial import run_bus_trials

        runs = run_bus_trials(args)
    else:
        jobs = [
            Job(
                args.scenario, args.driver, args.assist, args.seed + i, args.chair, args.depth_scale
            )
            for i in range(args.runs)
        ]
        runs = run_jobs(jobs, args.jobs)
    sim = sum(r["sim_s"] for r in runs)
    wall = sum(r["wall_s"] for r in runs)
    result = {
        "spec": {
            "scenario": args.scenario,
            "driver": args.driver,
            "assist": args.assist,
            "runs": args.runs,
            "seed": args.seed,
            "bus": args.bus,
        },
        "runs": runs,
        "summary": summarize(runs),
        "sim_rtf": round(sim / wall, 2) if wall else None,
    }
    if args.report:
        from tools.report import draw_trials

        for path in draw_trials(runs, args.report, args.chair):
            print(f"wrote {path}", file=sys.stderr)
    if args.json:
        print(json.dumps(result))
    else:
        print(summary_line(args.scenario, args.driver, args.assist, result), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
