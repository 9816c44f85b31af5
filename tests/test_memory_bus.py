"""Perception's obstacle memory on the bus: real processes, real Zenoh on loopback.

The whole stack in the `predictive` mode drives a course and the layers it publishes
carry what left the view (`remembered`); perception without odometry, or with hostile
odometry, keeps publishing (without memory), counts what it dropped and does not crash.
"""

from __future__ import annotations

import contextlib
import json
import math
import queue
import time

import numpy as np
import pytest

from services.perception.memory import MemoryParams
from shared import messages
from shared.config import load_chair
from shared.messages import Envelope
from shared.types import Motion, Pose2D
from tests.procs import Stack
from tests.timing import RERUN_TIMING, margin

CHAIR = load_chair()


def _stats(stack: Stack, service: str) -> dict:
    replies = list(stack.client().get(stack.key(f"stats/{service}"), timeout=2.0))
    assert replies and replies[0].ok is not None, f"no stats from {service}"
    return json.loads(replies[0].ok.payload.to_bytes())


def _layers_queue(stack: Stack) -> queue.Queue:
    got: queue.Queue = queue.Queue()
    stack.client().declare_subscriber(
        stack.key("perception/layers"), lambda s: got.put(s.payload.to_bytes())
    )
    return got


@pytest.mark.flaky(**RERUN_TIMING)
def test_the_stack_in_predictive_mode_publishes_what_left_the_view(stack: Stack) -> None:
    # shelf-turn: a head-height shelf over the passage's left side; the camera sees it
    # ahead, the chair passes under and beside it and turns left at its end. Perception
    # keeps it (placed by motor/state's odometry): head-layer bins that no sensor sees
    # now (NaN) carry it as remembered, and the predictive arbiter drives the course
    scenario, seed = "shelf-turn", 1
    stack.start("router")
    got = _layers_queue(stack)
    events: queue.Queue = queue.Queue()
    stack.client().declare_subscriber(
        stack.key("sim/events"), lambda s: events.put(s.payload.to_bytes())
    )
    stack.start("perception")
    stack.start("arbiter", "--set", "mode=predictive")
    stack.start("motor")
    stack.wait_alive("router", "perception", "arbiter", "motor")
    stack.start(
        "sim", "--set", f"scenario={scenario}", "--set", f"seed={seed}", "--set", "depth_scale=0.25"
    )
    stack.start(
        "joystick",
        "--set",
        "source=proficient",
        "--set",
        f"scenario={scenario}",
        "--set",
        f"seed={seed}",
    )
    left_view = 0  # messages with a head bin remembered but not seen now
    behind = 0  # ... and that bin more than 90 degrees off the chair's heading
    frames = 0
    kinds: list[str] = []
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and not {"goal", "drop", "no_progress", "time_limit"} & set(
        kinds
    ):
        try:
            raw = got.get(timeout=0.5)
        except queue.Empty:
            raw = None
        while not events.empty():
            kinds.append(messages.decode("sim/events", events.get()).kind)
        if raw is None:
            continue
        lr = messages.layered_ranges(messages.decode("perception/layers", raw))
        frames += 1
        head = lr.layer("head")
        if head.remembered is None:
            continue
        gone = np.isnan(head.ranges) & np.isfinite(head.remembered)
        if gone.any():
            left_view += 1
            behind += bool((np.abs(lr.bearings()[gone]) > math.pi / 2).any())
    for name in ("perception", "arbiter", "sim", "motor", "joystick"):
        assert stack.procs[name].poll() is None, f"{name} exited:\n{stack.log(name)}"
    print(f"layers {frames}, with a head bin left the view {left_view}, behind {behind}")
    margin("goal" in kinds, f"no goal within 60 s: events {kinds}")
    assert frames > 50
    assert left_view > 10 and behind > 0, (left_view, behind, frames)
    assert "collision" not in kinds, stack.log("sim")
    stats = _stats(stack, "perception")
    assert stats["memory"]["frames"] > 50 and stats["memory"]["points"] > 0
    ok, arbiter = stack.params("arbiter")
    assert ok and arbiter["mode"] == "predictive"


def _scan(stamp: int, r: float = 2.0) -> bytes:
    lid = CHAIR.lidar
    ranges = np.full(lid.beams, r, np.float32)
    msg = messages.scan_msg(
        stamp,
        ranges,
        math.radians(-lid.fov_deg / 2),
        math.radians(lid.step_deg),
        lid.range_min,
        lid.range_max,
        1.0 / lid.rate_hz,
    )
    return messages.encode("sensors/scan", msg)


def _odometry(pose: Pose2D) -> bytes:
    return messages.encode("motor/state", messages.odometry(time.time_ns(), pose, Motion(0.0, 0.0)))


def test_perception_without_or_with_hostile_odometry_publishes_without_memory(
    stack: Stack,
) -> None:
    stack.start("router")
    stack.start("perception", "--set", "sources=scan")
    stack.wait_alive("router", "perception")
    got = _layers_queue(stack)
    time.sleep(0.3)
    cli = stack.client()
    seq = {"scan": 0, "odo": 0}

    def scan() -> None:
        seq["scan"] += 1
        env = Envelope(seq["scan"], time.time_ns(), b"test-scan-000000")
        cli.put(stack.key("sensors/scan"), _scan(time.time_ns()), attachment=env.pack())

    def odo(payload: bytes) -> None:
        seq["odo"] += 1
        env = Envelope(seq["odo"], time.time_ns(), b"test-odometry-00")
        cli.put(stack.key("motor/state"), payload, attachment=env.pack())

    def layers_after(n: int, feed=None) -> list:  # noqa: ANN001
        while not got.empty():
            got.get()
        out = []
        for _ in range(n):
            if feed is not None:
                feed()
            scan()
            time.sleep(0.05)
        deadline = time.monotonic() + 3.0
        while len(out) < n // 2 and time.monotonic() < deadline:
            with contextlib.suppress(queue.Empty):
                raw = got.get(timeout=0.5)
                out.append(messages.layered_ranges(messages.decode("perception/layers", raw)))
        margin(len(out) >= n // 2, f"{len(out)} layers for {n} scans:\n{stack.log('perception')}")
        return out

    # no odometry at all: layers, no memory
    for lr in layers_after(10):
        assert all(layer.remembered is None for layer in lr.layers)

    # hostile odometry: NaN, inf, huge (beyond any chair's), a zero quaternion
    def odometry_with(**orientation: float) -> bytes:
        msg = messages.odometry(time.time_ns(), Pose2D(0.0, 0.0, 0.0), Motion(0.0, 0.0))
        for k, v in orientation.items():
            setattr(msg.pose.pose.orientation, k, v)
        return messages.encode("motor/state", msg)

    hostile = [
        _odometry(Pose2D(math.nan, 0.0, 0.0)),
        _odometry(Pose2D(math.inf, 0.0, 0.0)),
        _odometry(Pose2D(1e9, 0.0, 0.0)),  # beyond any chair's odometry
        odometry_with(z=math.inf),
        odometry_with(w=0.0),  # not a rotation
    ]
    sent = iter(hostile * 4)
    for lr in layers_after(20, lambda: odo(next(sent))):
        assert all(layer.remembered is None for layer in lr.layers)
    assert stack.procs["perception"].poll() is None, stack.log("perception")
    stats = _stats(stack, "perception")
    assert stats["topics"]["motor/state"]["decode_errors"] == 20
    assert stats["odometry"]["used"] == 0
    # good odometry: the wall seen 2 m round the LIDAR is remembered
    lr = layers_after(10, lambda: odo(_odometry(Pose2D(1.0, 2.0, 0.5))))[-1]
    legs = lr.layer(CHAIR.layers[0].name)
    assert legs.remembered is not None and legs.remembered_drop is not None
    seen = np.isfinite(legs.ranges)
    # the LIDAR's returns are remembered as its own slice, which acts at the legs, each
    # return where it was measured, one per memory cell: in every bin seen the nearest
    # remembered point (the bin's, or a neighbour's whose return holds the cell) is no
    # further than the wall seen there, give or take a cell's diagonal
    lidar = lr.layer("scan")
    assert lidar.remembered is not None
    rem = np.fmin(legs.remembered, lidar.remembered)
    around = np.fmin(np.fmin(rem, np.roll(rem, 1)), np.roll(rem, -1))
    assert seen.any() and np.isfinite(around[seen]).all()
    assert np.all(around[seen] <= legs.ranges[seen] + MemoryParams().cell * math.sqrt(2))
    # the odometry jumps 2 m in a sample (a restarted odometry, well within the memory's
    # radius): the memory placed by the old frame is dropped (kept, it would hold two
    # circles of wall), and the wall is remembered again from the new pose
    before = _stats(stack, "perception")["memory"]["points"]
    lr = layers_after(10, lambda: odo(_odometry(Pose2D(3.0, 2.0, 0.5))))[-1]
    low = np.fmin(lr.layer(CHAIR.layers[0].name).remembered, lr.layer("scan").remembered)
    assert np.isfinite(low).any()
    stats = _stats(stack, "perception")
    assert stats["odometry"]["jumps"] == 1
    assert 0 < stats["memory"]["points"] < 1.5 * before  # the new frame's points, not both
    # odometry stops: older than odometry_timeout, the layers go out without memory again
    time.sleep(0.4)
    for lr in layers_after(10):
        assert all(layer.remembered is None for layer in lr.layers)
    stats = _stats(stack, "perception")
    assert stats["memory"]["frames"] >= 5 and stats["memory"]["without_odometry"] >= 20
    log = stack.log("perception")
    # said once at the start, once when it went stale, once when it came back
    assert log.count("no odometry on motor/state yet") == 1, log
    assert log.count("no fresh odometry on motor/state (older than 0.2 s)") == 1, log
    assert log.count("fresh odometry on motor/state: the layers carry") == 1, log
    assert log.count("odometry on motor/state jumped (to 3.00, 2.00)") == 1, log
    assert stack.procs["perception"].poll() is None
