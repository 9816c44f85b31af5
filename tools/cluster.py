"""Runs on a Dask distributed cluster: `forcefield evaluate --cluster tcp://HOST:8786`.

Start the cluster with Dask's own commands, on machines that have forcefield installed
at the same commit (`pip install -e '.[cluster]'`):

    dask scheduler --host 10.0.0.5 --port 8786
    dask worker tcp://10.0.0.5:8786 --nworkers 2 --nthreads 1 --name lab-pc

Each run is one task (`tools.trial.Job`). The task carries its scenario and chair profile
as data (the parsed YAML), so a worker reads none of the client's files; it runs the same
code, which is checked: a worker whose sources or numeric libraries differ from the
client's (`code_fingerprint`) is refused with its name, since its results would not be
those of a local run. A worker lost mid-evaluation costs only the runs it had started:
the scheduler runs them again on another worker. Each result names the worker that ran
it (`worker`) and every worker that started it (`started_on`).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import sys
import time
import uuid
from functools import lru_cache
from pathlib import Path
from typing import Any

from shared.config import ConfigError
from tools.trial import Job, Progress, run_job

START_TOPIC = "forcefield-run-start"
CODE_DIRS = ("shared", "services", "tools")
# the libraries whose arithmetic a run's numbers depend on
NUMERIC = ("numpy", "pymunk", "opencv-python-headless", "rosbags")


@lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """A hash of the project's sources and the numeric libraries' versions."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256(f"python {sys.version_info[0]}.{sys.version_info[1]}\n".encode())
    for name in NUMERIC:
        try:
            h.update(f"{name} {importlib.metadata.version(name)}\n".encode())
        except importlib.metadata.PackageNotFoundError:
            h.update(f"{name} -\n".encode())
    for d in CODE_DIRS:
        for p in sorted((root / d).rglob("*")):
            if p.suffix in (".py", ".msg", ".yaml") and "__pycache__" not in p.parts:
                h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes())
    return h.hexdigest()[:16]


def _worker_name() -> str:
    from distributed import get_worker

    w = get_worker()
    return str(w.name if w.name is not None else w.address)


def run_task(job: Job, fingerprint: str, key: str) -> dict[str, Any]:
    """One run on a worker: says where it starts (an event on the scheduler), then runs."""
    from distributed import get_worker

    name = _worker_name()
    if code_fingerprint() != fingerprint:
        raise RuntimeError(
            f"worker {name} runs different forcefield code or libraries (fingerprint"
            f" {code_fingerprint()}, the client's {fingerprint}): install the client's commit there"
        )
    get_worker().log_event(START_TOPIC, {"key": key, "name": name})
    run = run_job(job)
    run["worker"] = name
    return run


def connect(address: str):  # type: ignore[no-untyped-def]
    """A Dask client of the scheduler at `address`, or a ConfigError that says why not."""
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError(
            "--cluster needs Dask's distributed scheduler: pip install -e '.[cluster]'"
        ) from None
    try:
        return Client(address, timeout=5, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"--cluster {address}: no Dask scheduler answers there ({exc})") from None


def check_workers(client, address: str, timeout: float = 30.0) -> dict[str, str]:  # type: ignore[no-untyped-def]
    """Wait for a worker; refuse workers whose code differs. Returns address -> name."""
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError:
        raise ConfigError(
            f"--cluster {address}: no worker joined the scheduler in {timeout:.0f} s"
            f" (start one: dask worker {address} --nthreads 1)"
        ) from None
    mine = code_fingerprint()
    theirs = client.run(code_fingerprint)
    names = {a: str(w.get("name", a)) for a, w in client.scheduler_info()["workers"].items()}
    bad = sorted(names.get(a, a) for a, fp in theirs.items() if fp != mine)
    if bad:
        raise ConfigError(
            f"--cluster {address}: workers {', '.join(bad)} run different forcefield code or"
            f" libraries than this client (fingerprint {mine}): install the same commit there"
        )
    return names


def run_jobs_on_cluster(jobs: list[Job], address: str, what: str = "runs") -> list[dict[str, Any]]:
    """Run packed jobs on the cluster; results in the jobs' order, progress as runs finish."""
    client = connect(address)
    try:
        workers = check_workers(client, address)
        print(
            f"{what}: {len(jobs)} runs on the cluster at {address}, {len(workers)} workers"
            f" ({', '.join(sorted(workers.values()))})",
            file=sys.stderr,
            flush=True,
        )
        token = uuid.uuid4().hex[:12]
        fp = code_fingerprint()
        keys = [f"forcefield-{token}-{i}" for i in range(len(jobs))]
        futures = [
            client.submit(run_task, job, fp, k, key=k, pure=False)
            for job, k in zip(jobs, keys, strict=True)
        ]
        out = _gather(client, futures, jobs, Progress(len(jobs), what), workers)
        started = _starts(client, token)
    finally:
        client.close()
    for k, run in zip(keys, out, strict=True):
        run["started_on"] = started.get(k, [run["worker"]])
    return out


def _gather(client, futures, jobs: list[Job], progress: Progress, workers: dict[str, str]):  # type: ignore[no-untyped-def]
    """Collect results as they come, naming workers that join or leave on the way."""
    out: list[dict[str, Any] | None] = [None] * len(futures)
    pending = dict(enumerate(futures))
    next_check = time.monotonic() + 2.0
    try:
        while pending:
            finished = [i for i, f in pending.items() if f.done()]
            for i in finished:
                fut = pending.pop(i)
                if fut.status != "finished":
                    j = jobs[i]
                    why = repr(fut.exception()) if fut.status == "error" else fut.status
                    raise RuntimeError(
                        f"run {j.scenario}/{j.driver}/{j.mode} seed {j.seed}"
                        f" {j.label} failed on the cluster: {why}"
                    )
                out[i] = fut.result()
                futures[i] = None
                fut.release()  # a result held on a worker lost later is not run again
            if finished:
                progress(len(futures) - len(pending), _n(len(workers), "worker"))
            if time.monotonic() >= next_check or not pending:
                next_check = time.monotonic() + 2.0
                if not _membership(client, workers) and pending:
                    progress(len(futures) - len(pending), "no workers: waiting", force=True)
            time.sleep(0.05)
    finally:
        for fut in pending.values():
            fut.cancel()
    progress.close()
    return out


def _membership(client, workers: dict[str, str]) -> bool:  # type: ignore[no-untyped-def]
    """Name the workers that left or joined since the last look (also once at the end,
    so a loss in a run shorter than the look's period is still reported); False: none left."""
    now = {a: str(w.get("name", a)) for a, w in client.scheduler_info()["workers"].items()}
    for a in sorted(set(workers) - set(now)):
        print(
            f"\nworker {workers[a]} lost: its unfinished runs go to the others",
            file=sys.stderr,
            flush=True,
        )
    for a in sorted(set(now) - set(workers)):
        print(f"\nworker {now[a]} joined", file=sys.stderr, flush=True)
    workers.clear()
    workers.update(now)
    return bool(now)


def _starts(client, token: str) -> dict[str, list[str]]:  # type: ignore[no-untyped-def]
    """Task key -> the workers that started it, in order (more than one: retried)."""
    prefix = f"forcefield-{token}-"
    started: dict[str, list[str]] = {}
    for _, msg in client.get_events(START_TOPIC):
        if isinstance(msg, dict) and str(msg.get("key", "")).startswith(prefix):
            started.setdefault(msg["key"], []).append(str(msg.get("name")))
    return started


def placement(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Which worker ran what: runs per worker, and the runs that were started again."""
    per: dict[str, list[str]] = {}
    retried = []
    for r in runs:
        name = r.get("worker", "?")
        per.setdefault(name, []).append(_what(r))
        if len(r.get("started_on", [])) > 1:
            retried.append({"run": _what(r), "started_on": r["started_on"], "worker": name})
    return {
        "workers": {w: len(v) for w, v in sorted(per.items())},
        "runs": {w: v for w, v in sorted(per.items())},
        "retried": retried,
    }


def _what(r: dict[str, Any]) -> str:
    label = f" {r['label']}" if r.get("label") else ""
    return f"{r['scenario']}/{r['driver']}/{r['mode']} seed {r['seed']}{label}"


def _n(count: int, what: str) -> str:
    return f"{count} {what}" + ("" if count == 1 else "s")


def placement_text(place: dict[str, Any]) -> str:
    lines = [
        "ran on "
        + ", ".join(f"{w} ({_n(n, 'run')})" for w, n in place["workers"].items())
        + f"; {_n(len(place['retried']), 'run')} started again after a worker was lost"
    ]
    lines += [
        f"  {x['run']}: started on {', '.join(x['started_on'])}, finished on {x['worker']}"
        for x in place["retried"]
    ]
    return "\n".join(lines)


def placement_markdown(address: str, place: dict[str, Any]) -> list[str]:
    """The report's section on which worker ran what."""
    md = [f"Where the runs ran (the Dask cluster at `{address}`):", ""]
    md += ["| worker | runs |", "|---|---|"]
    md += [f"| {w} | {n} |" for w, n in place["workers"].items()]
    md.append("")
    if place["retried"]:
        md += ["Started again after a worker was lost:", ""]
        md += [
            f"- {x['run']}: started on {', '.join(x['started_on'])}, finished on {x['worker']}"
            for x in place["retried"]
        ]
        md.append("")
    md += ["`placement.runs` in the JSON beside this file lists the runs of each worker.", ""]
    return md
