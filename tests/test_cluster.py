"""`--cluster`: runs on a real Dask scheduler and two workers (processes on loopback).

The results must be those of the local process pool for the same seeds, field for field
except the wall-clock ones and where a run ran; a worker killed mid-run costs only its
runs, which the scheduler runs again on the other worker.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from distributed import Client

from shared.config import ConfigError
from tests.procs import REPO, forcefield, free_port
from tests.samples import hall
from tools.cluster import START_TOPIC
from tools.common import terminate
from tools.evaluate import MODES, PARTICIPANTS
from tools.trial import Job, pack, run_job

pytestmark = pytest.mark.slow

WALL_CLOCK = {"wall_s", "sim_rtf", "elapsed_s", "workers", "worker", "started_on"}
WHERE = {"cluster", "placement"}


class Cluster:
    def __init__(self, tmp: Path) -> None:
        self.address = f"tcp://127.0.0.1:{free_port()}"
        self.tmp = tmp
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, *args: str) -> None:
        log = open(self.tmp / f"{name}.log", "ab")  # noqa: SIM115 - closed with the process
        self.procs[name] = subprocess.Popen(
            [sys.executable, "-m", "dask", *args, "--no-dashboard"],
            cwd=self.tmp,  # not the checkout: the tasks carry what they need
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def worker(self, name: str) -> None:
        self.start(
            name,
            "worker",
            self.address,
            "--name",
            name,
            "--nthreads",
            "1",
            "--no-nanny",  # a killed worker stays dead: its runs must go to the other
            "--host",
            "127.0.0.1",
        )

    def close(self) -> None:
        """The workers first: a worker whose scheduler is gone first waits to reconnect."""
        terminate([p for n, p in self.procs.items() if n != "scheduler"], timeout=5.0)
        terminate([self.procs["scheduler"]], timeout=5.0)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    c = Cluster(tmp_path_factory.mktemp("dask"))
    port = c.address.rsplit(":", 1)[1]
    try:
        c.start("scheduler", "scheduler", "--host", "127.0.0.1", "--port", port)
        c.worker("w1")
        c.worker("w2")
        with Client(c.address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        yield c
    finally:
        c.close()


def comparable(result: dict, drop: set[str] = WALL_CLOCK | WHERE) -> object:
    """The result without wall-clock fields and placement, at any depth."""
    if isinstance(result, dict):
        return {k: comparable(v, drop) for k, v in result.items() if k not in drop}
    if isinstance(result, list):
        return [comparable(v, drop) for v in result]
    return result


def test_evaluate_on_the_cluster_gives_the_local_results(cluster: Cluster, tmp_path: Path) -> None:
    course = hall(tmp_path, 2.2)
    args = ("evaluate", "--course", course, "--runs", "1", "--no-library", "--json")
    remote = forcefield(
        *args, "--cluster", cluster.address, "--report", str(tmp_path / "r"), timeout=240
    )
    assert remote.returncode == 0, remote.stderr
    local = forcefield(*args, "--jobs", "2", timeout=240)
    assert local.returncode == 0, local.stderr
    got, want = json.loads(remote.stdout), json.loads(local.stdout)
    runs = len(PARTICIPANTS) * len(MODES)  # one run each, every mode
    assert got["runs_total"] == want["runs_total"] == runs
    assert comparable(got) == comparable(want)
    place = got["placement"]
    assert sum(place["workers"].values()) == runs and set(place["workers"]) <= {"w1", "w2"}
    assert place["retried"] == []
    assert f"evaluate: {runs}/{runs} done" in remote.stderr  # progress as runs finish
    assert "ran on " in remote.stderr
    md = (tmp_path / "r" / "evaluate.md").read_text()
    assert "Where the runs ran" in md and ("| w1 |" in md or "| w2 |" in md)


def test_a_worker_killed_mid_run_costs_only_its_runs(cluster: Cluster, tmp_path: Path) -> None:
    course = hall(tmp_path, 12.0)  # a run of about 15 s simulated: long enough to be cut
    args = ("trial", "--scenario", course, "--driver", "proficient", "--assist", "none")
    args += ("--runs", "2", "--seed", "5", "--json")
    victim = cluster.procs["w1"]
    with Client(cluster.address, timeout=30) as client:
        before = len(client.get_events(START_TOPIC))
        remote = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", *args, "--cluster", cluster.address],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:  # kill w1 once it has started a run
                starts = client.get_events(START_TOPIC)[before:]
                if any(m.get("name") == "w1" for _, m in starts):
                    break
                time.sleep(0.02)
            else:
                pytest.fail("w1 never started a run")
            os.kill(victim.pid, signal.SIGKILL)
            out, err = remote.communicate(timeout=180)
        finally:
            if remote.poll() is None:
                remote.kill()
                remote.communicate()
    assert remote.returncode == 0, err
    local = forcefield(*args, "--jobs", "2", timeout=180)
    assert local.returncode == 0, local.stderr
    got, want = json.loads(out), json.loads(local.stdout)
    assert comparable(got) == comparable(want)
    retried = got["placement"]["retried"]
    assert retried, err
    assert all(x["started_on"][0] == "w1" and x["worker"] == "w2" for x in retried), retried
    assert "worker w1 lost" in err


def test_a_cluster_that_is_not_there_is_named() -> None:
    address = f"tcp://127.0.0.1:{free_port()}"
    r = forcefield("trial", "--scenario", "desk-approach", "--cluster", address, timeout=60)
    assert r.returncode == 2 and address in r.stderr and "no Dask scheduler" in r.stderr


def test_a_packed_job_runs_from_its_data_alone(tmp_path: Path) -> None:
    """What travels to a worker is the scenario and chair as data: the files may be gone."""
    scn, chair = Path(hall(tmp_path, 2.2)), tmp_path / "chair.yaml"
    chair.write_text((REPO / "deploy" / "chairs" / "default.yaml").read_text())
    job = Job(str(scn), "novice", "dlaff3d", 3, str(chair))
    packed = pack([job])[0]
    want = run_job(job)
    scn.unlink()
    chair.unlink()
    got = run_job(packed)
    assert comparable(got) == comparable(want)
    with pytest.raises(ConfigError, match="hall-2.2.yaml"):
        run_job(job)  # unpacked, the same job needs the files


def test_without_dask_the_local_pool_runs_and_cluster_says_what_to_install(
    tmp_path: Path,
) -> None:
    """The default needs no Dask: with dask and distributed made unimportable, a trial runs;
    `--cluster` then names the extra to install."""
    course = hall(tmp_path, 2.2)
    code = (
        "import sys; sys.modules['dask'] = sys.modules['distributed'] = None;"
        " from tools.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    base = [sys.executable, "-c", code, "trial", "--scenario", course, "--json"]
    r = subprocess.run(base, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["summary"]["runs"] == 1
    r = subprocess.run(
        [*base, "--cluster", "tcp://127.0.0.1:1"], cwd=REPO, capture_output=True, text=True
    )
    assert r.returncode == 2 and "pip install -e '.[cluster]'" in r.stderr, r.stderr
