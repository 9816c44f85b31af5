"""`forcefield trial --bus`: the same trial through the real processes, in real time.

Router, sim, perception, arbiter, motor and the virtual driver each run as their own
process on a private loopback port and chair id, with the trial's scenario, mode, seed
and depth resolution. The run ends at the sim's run-ending event (goal, drop, no progress,
time limit); its outcome is read from the sim's stats queryable, so a run over the bus
reports exactly the fields of one in lockstep. Real time: a run takes as long as it
drives. What differs from lockstep is what the bus adds: latency, and samples that
cross in flight.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from typing import Any

from shared import messages
from shared.bus import key
from tools.common import Procs, free_port, open_client, wait_alive

END_KINDS = ("goal", "drop", "no_progress", "time_limit")
SERVICES = ("sim", "perception", "arbiter", "motor", "joystick")


def run_bus_trial(
    scenario: str,
    driver: str,
    mode: str,
    seed: int,
    depth_scale: float,
    chair: str | None,
    time_limit: float,
) -> dict[str, Any]:
    chair_id = f"bus{seed}x{free_port()}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    chair_args = ["--chair", chair] if chair else []
    ended = threading.Event()
    with Procs(chair_id, endpoint) as procs:
        procs.service("router")
        with open_client(endpoint) as s:

            def on_event(sample) -> None:  # noqa: ANN001
                try:
                    if messages.decode("sim/events", sample.payload.to_bytes()).kind in END_KINDS:
                        ended.set()
                except messages.DecodeError:
                    pass

            s.declare_subscriber(key(chair_id, "sim/events"), on_event)
            procs.service("perception", *chair_args)
            procs.service("arbiter", "--set", f"mode={mode}", *chair_args)
            procs.service("motor", *chair_args)
            wait_alive(s, chair_id, {"perception", "arbiter", "motor"})
            # the sim starts the clock: the driver comes up once the world is there
            procs.service(
                "sim",
                "--set",
                f"scenario={scenario}",
                "--set",
                f"seed={seed}",
                "--set",
                f"depth_scale={depth_scale}",
                *chair_args,
            )
            procs.service(
                "joystick",
                "--set",
                f"source={driver}",
                "--set",
                f"scenario={scenario}",
                "--set",
                f"seed={seed}",
                *chair_args,
            )
            wait_alive(s, chair_id, set(SERVICES))
            t0 = time.monotonic()
            while not ended.wait(0.2):
                if time.monotonic() - t0 > time_limit + 15:
                    break
                dead = [p.args[3] for p in procs.procs if p.poll() is not None]
                if dead:
                    raise RuntimeError(f"trial --bus: {dead} exited during the run")
            wall = time.monotonic() - t0
            replies = list(s.get(key(chair_id, "stats/sim"), timeout=2.0))
            if not replies or replies[0].ok is None:
                raise RuntimeError("trial --bus: no outcome from the sim")
            body = json.loads(replies[0].ok.payload.to_bytes())
            cmd = list(s.get(key(chair_id, "stats/arbiter"), timeout=2.0))
    run = dict(body["outcome"])
    run.update(
        {
            "scenario": scenario,
            "driver": driver,
            "mode": mode,
            "seed": seed,
            "sim_s": body["t"],
            "wall_s": round(wall, 3),
            "bus": True,
            "override": None,
            "path": [],
        }
    )
    if cmd and cmd[0].ok is not None:
        arb = json.loads(cmd[0].ok.payload.to_bytes())
        run["override"] = round(arb.get("override", 0.0), 4)
        run["arbiter_stats"] = arb.get("topics", {})
    return run


def run_bus_trials(args: argparse.Namespace) -> list[dict[str, Any]]:
    from shared.scenario import load_scenario

    limit = load_scenario(args.scenario).time_limit
    runs = []
    for i in range(args.runs):
        print(
            f"trial --bus: run {i + 1}/{args.runs} (real time, up to {limit:.0f} s)",
            file=sys.stderr,
            flush=True,
        )
        runs.append(
            run_bus_trial(
                args.scenario,
                args.driver,
                args.assist,
                args.seed + i,
                args.depth_scale,
                args.chair,
                limit,
            )
        )
    return runs
