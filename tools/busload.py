"""One chair's message load on the bus, without the chair: for the bus-scaling benchmark.

Where a whole stack per chair does not fit on the machine (16 stacks on 2 cores), this
process stands for one: under its own chair id it publishes what a stack publishes, at
the stack's rates and sizes (30 Hz 640x480 16UC1 depth and its camera_info, the 720-beam
scan at 20 Hz, layers at 30 Hz, joystick, arbiter and motor commands, motor state and sim
truth at 50 Hz), and subscribes to every topic of its chair as the stack's consumers do,
so the router carries each message in and out once. What it leaves out is the stack's
computing (rendering, perception), which loads the CPU rather than the bus.

`python -m tools.busload --connect ENDPOINT --chair-id ID [--stats FILE]`; SIGTERM stops
it and writes what it sent and received as JSON to FILE.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from shared import messages
from shared.bus import BusConfig, key
from shared.messages import Envelope
from shared.types import JoystickDemand, Motion, Pose2D

TICK_HZ = 150.0  # each topic goes out every round(TICK_HZ / rate) ticks


def stack_payloads(
    width: int = 640, height: int = 480, beams: int = 720
) -> list[tuple[str, float, bytes]]:
    """(topic, rate Hz, encoded payload) of one chair's stack, as the services publish them."""
    from shared.config import load_chair
    from tools.bench_arbiter import corridor_layers

    chair = load_chair()
    now = time.time_ns()
    rng = np.random.default_rng(0)
    depth = rng.integers(800, 4000, size=(height, width), dtype=np.uint16)
    cam = chair.depth
    odo = messages.odometry(now, Pose2D(1, 2, 0.3), Motion(0.3, 0.0))
    demand = JoystickDemand(0.3, 0.0)
    msgs: list[tuple[str, float, Any]] = [
        ("sensors/depth", 30.0, messages.depth_image_msg(now, depth)),
        (
            "sensors/camera_info",
            30.0,
            messages.camera_info_msg(now, width, height, cam.fx, cam.fy, cam.cx, cam.cy),
        ),
        ("perception/layers", 30.0, messages.layers_msg(corridor_layers(chair))),
        (
            "sensors/scan",
            chair.lidar.rate_hz,
            messages.scan_msg(
                now, np.full(beams, 3.0, np.float32), -np.pi, 2 * np.pi / beams, 0.08, 10.0, 0.05
            ),
        ),
        ("joystick", 50.0, messages.joy(demand, now)),
        ("motor/state", 50.0, odo),
        ("sim/truth", 50.0, odo),
        ("motor/command", 50.0, messages.wheel_demand_msg(now, 0.3, 0.3, "drive")),
        (
            "arbiter/command",
            50.0,
            messages.wheel_command_msg(
                now, "dlaff3d", demand, 0.3, 0.3, 0.3, 0.3, (0.0, 0.0, 0.0, 0.0), ""
            ),
        ),
    ]
    return [(t, hz, messages.encode(t, m)) for t, hz, m in msgs]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="busload", description=__doc__)
    p.add_argument("--connect", required=True)
    p.add_argument("--chair-id", required=True)
    p.add_argument("--stats", type=Path, help="write sent/received counts here at exit")
    args = p.parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    payloads = stack_payloads()
    lock = threading.Lock()
    received = {"messages": 0, "bytes": 0}

    def on_sample(sample: zenoh.Sample) -> None:
        n = len(sample.payload)
        with lock:
            received["messages"] += 1
            received["bytes"] += n

    sent = {"messages": 0, "bytes": 0}
    with zenoh.open(BusConfig(connect=(args.connect,)).zenoh()) as session:
        session.declare_subscriber(key(args.chair_id, "**"), on_sample)
        pubs = [
            (session.declare_publisher(key(args.chair_id, t)), max(1, round(TICK_HZ / hz)), data)
            for t, hz, data in payloads
        ]
        t0 = time.monotonic()
        tick = 0
        while not stop.is_set():
            for pub, every, data in pubs:
                if tick % every == 0:
                    att = Envelope(tick + 1, time.time_ns(), b"forcefield-load").pack()
                    pub.put(data, attachment=att)
                    sent["messages"] += 1
                    sent["bytes"] += len(data)
            tick += 1
            stop.wait(max(0.0, t0 + tick / TICK_HZ - time.monotonic()))
        elapsed = time.monotonic() - t0
    if args.stats:
        with lock:
            args.stats.write_text(
                json.dumps({"sent": sent, "received": dict(received), "seconds": elapsed})
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
