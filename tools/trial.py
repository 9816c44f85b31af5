"""`forcefield trial`: N runs of one scenario, driver profile and assistance mode.

In-process in lockstep by default (fast, deterministic for a seed), on a local process
pool (`--jobs`) or a Dask cluster (`--cluster ADDRESS`, tools/cluster.py); `--bus` runs the
same trial through the real processes instead. JSON on stdout (`--json`):
`{"runs": [...], "summary": {...}}`, each run with `completed`, `time_s`, `collisions`
(`layer`, `obstacle`, `where`, `in_view`), `min_clearance` per layer and `override`.
A progress line goes to stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.arbiter.dlaff import MODES
from services.joystick.virtual import PROFILES
from shared.config import DEFAULT_CHAIR, ConfigError, load_chair, load_yaml, parse_chair
from shared.scenario import SCENARIO_DIR, list_scenarios, load_scenario, parse_scenario
from shared.schema import did_you_mean
from tools.common import mean_sd, plural
from tools.lockstep import TrialSpec, run_trial, summarize


@dataclass(frozen=True)
class Job:
    """One run, as plain data so it can cross to a worker process or another machine.

    `scenario` and `chair` name files on the machine that made the job; `pack` puts
    their parsed YAML into `scenario_doc` and `chair_doc`, and a packed job is run from
    those alone, so a worker never reads the files. `arbiter` sets arbiter parameters.
    """

    scenario: str
    driver: str
    mode: str
    seed: int
    chair: str | None = None
    depth_scale: float = 0.25
    label: str = ""
    arbiter: tuple[tuple[str, Any], ...] = ()
    scenario_doc: Any = None
    chair_doc: Any = None


def scenario_path(name_or_path: str) -> Path:
    p = Path(name_or_path)
    return SCENARIO_DIR / f"{name_or_path}.yaml" if not p.suffix else p


def pack(jobs: list[Job]) -> list[Job]:
    """The jobs with their scenario and chair profile as data (each file read once)."""
    docs: dict[Path, Any] = {}

    def doc(path: Path) -> Any:
        if path not in docs:
            docs[path] = load_yaml(path)
        return docs[path]

    return [
        dataclasses.replace(
            j,
            scenario_doc=doc(scenario_path(j.scenario))
            if j.scenario_doc is None
            else j.scenario_doc,
            chair_doc=doc(Path(j.chair) if j.chair else DEFAULT_CHAIR)
            if j.chair_doc is None
            else j.chair_doc,
        )
        for j in jobs
    ]


def job_spec(job: Job) -> TrialSpec:
    """The trial a job describes, from its data when packed, else from its files."""
    scenario = (
        parse_scenario(job.scenario_doc, str(scenario_path(job.scenario)))
        if job.scenario_doc is not None
        else load_scenario(job.scenario)
    )
    chair = (
        parse_chair(job.chair_doc, job.chair or str(DEFAULT_CHAIR))
        if job.chair_doc is not None
        else load_chair(job.chair)
    )
    return TrialSpec(
        scenario,
        chair,
        job.driver,
        job.mode,
        job.seed,
        depth_scale=job.depth_scale,
        arbiter=job.arbiter,
    )


def run_job(job: Job) -> dict[str, Any]:
    t0 = time.perf_counter()
    spec = job_spec(job)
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


class Progress:
    """`what: done/total done, elapsed, ~to go` on stderr: in place on a terminal, a line
    every 10 s in a log."""

    def __init__(self, total: int, what: str) -> None:
        self.total, self.what = total, what
        self.t0 = time.monotonic()
        self.tty = sys.stderr.isatty()
        self.last = 0.0

    def __call__(self, done: int, note: str = "", force: bool = False) -> None:
        el = time.monotonic() - self.t0
        if not (self.tty or force) and done < self.total and el - self.last < 10.0:
            return
        self.last = el
        eta = el / done * (self.total - done) if done else 0.0
        line = f"{self.what}: {done}/{self.total} done, {el:.0f} s elapsed, ~{eta:.0f} s to go"
        line += f" ({note})" if note else ""
        end = "" if self.tty else "\n"
        print(("\r" + line) if self.tty else line, end=end, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=sys.stderr)


def run_jobs(
    jobs: list[Job], workers: int, what: str = "runs", cluster: str | None = None
) -> list[dict[str, Any]]:
    """Run jobs (in parallel when workers > 1, on a Dask cluster when `cluster` is its
    scheduler's address), results in the jobs' order, with a progress line on stderr."""
    jobs = pack(jobs)
    if cluster:
        from tools.cluster import run_jobs_on_cluster

        return run_jobs_on_cluster(jobs, cluster, what)
    out: list[dict[str, Any] | None] = [None] * len(jobs)
    progress = Progress(len(jobs), what)
    if workers <= 1 or len(jobs) == 1:
        for i, job in enumerate(jobs):
            out[i] = run_job(job)
            progress(i + 1)
    else:
        # forkserver, not fork: a fork of a process with Zenoh's (or any) threads running
        # can inherit a lock one of them held, and the worker waits on it for ever
        with ProcessPoolExecutor(
            workers, mp_context=multiprocessing.get_context("forkserver")
        ) as ex:
            futures = {ex.submit(run_job, job): i for i, job in enumerate(jobs)}
            for done, fut in enumerate(as_completed(futures), start=1):
                out[futures[fut]] = fut.result()
                progress(done)
    progress.close()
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
    p.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="run on a Dask cluster: its scheduler's address (tcp://host:8786); needs .[cluster]"
        " (default: this computer)",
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
        if args.bus and args.cluster:
            raise ConfigError("--bus and --cluster: a trial over the bus runs on this machine")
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
        try:
            runs = run_jobs(jobs, args.jobs, cluster=args.cluster)
        except ConfigError as exc:
            print(f"forcefield trial: {exc}", file=sys.stderr)
            return 2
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
            "cluster": args.cluster,
        },
        "runs": runs,
        "summary": summarize(runs),
        "sim_rtf": round(sim / wall, 2) if wall else None,
    }
    if args.cluster:
        from tools.cluster import placement, placement_text

        result["placement"] = placement(runs)
        print(placement_text(result["placement"]), file=sys.stderr)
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
