"""Size limits on every input: the router's (Zenoh's low_pass_filter, from the per-topic
limits of shared/messages.py) and the bus layer's, behind it, for what still arrives.

Real processes on loopback: the router and perception. Oversized samples that decode
perfectly well (a CameraInfo with a 2 MB distortion vector, a 40 MB depth image, a joystick
with 10,000 buttons) are dropped by the shipped router; through a router without the
filters, the bus layer drops and counts them (stats `oversized`) before copying them, and
nothing acts on them. Every service lives on.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from shared import messages
from shared.bus import ROUTER_ZENOH_CONFIG, BusConfig
from shared.messages import Envelope
from shared.types import JoystickDemand
from tests.procs import Stack
from tools.identities import size_filters

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]


def _oversized(now: int) -> dict[str, bytes]:
    """Valid messages, each past its topic's limit."""
    info = messages.camera_info_msg(now, 640, 480, 500.0, 500.0, 319.5, 239.5)
    info = dataclasses.replace(info, d=np.zeros(250_000))  # 2 MB of distortion coefficients
    joy = messages.joy(JoystickDemand(0.0, 0.0), now)
    joy = dataclasses.replace(joy, buttons=np.zeros(10_000, np.int32))
    depth = messages.depth_image_msg(now, np.zeros((2500, 4096), np.float32))  # 41 MB
    return {
        "sensors/camera_info": messages.encode("sensors/camera_info", info),
        "joystick": messages.encode("joystick", joy),
        "sensors/depth": messages.encode("sensors/depth", depth),
    }


def _stats(stack: Stack, service: str) -> dict:
    replies = list(stack.client().get(stack.key(f"stats/{service}"), timeout=2.0))
    assert replies and replies[0].ok is not None, f"no stats from {service}"
    return json.loads(replies[0].ok.payload.to_bytes())


def _count(body: dict, topic: str, name: str) -> int:
    return int(body.get("topics", {}).get(topic, {}).get(name, 0))


def _run(stack: Stack, router_config: Path) -> tuple[dict, dict, list[str]]:
    stack.start("router", "--zenoh", str(router_config))
    stack.start("perception")
    stack.start("arbiter")
    stack.wait_alive("router", "perception", "arbiter")
    seen: list[str] = []
    sub = stack.client().declare_subscriber(
        stack.key("**"), lambda s: seen.append(str(s.key_expr)) if len(s.payload) > 60_000 else None
    )
    now = time.time_ns()
    src = os.urandom(16)
    # from a session of its own: a session's own subscriber would get its puts directly
    with zenoh.open(BusConfig(chair_id=stack.chair_id, connect=(stack.endpoint,)).zenoh()) as s:
        for i, (topic, payload) in enumerate(_oversized(now).items(), 1):
            for j in range(3):
                s.put(
                    stack.key(topic),
                    payload,
                    attachment=Envelope(10 * i + j, now, src).pack(),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
        time.sleep(1.5)
    sub.undeclare()
    for name, p in stack.procs.items():
        assert p.poll() is None, f"{name} died:\n{stack.log(name)}"
    return _stats(stack, "perception"), _stats(stack, "arbiter"), seen


def test_the_router_drops_oversized_samples(stack: Stack) -> None:
    perception, arbiter, seen = _run(stack, ROUTER_ZENOH_CONFIG)
    assert not seen, seen  # nobody got them, not even a subscriber to everything
    for body, topic in ((perception, "sensors/camera_info"), (arbiter, "joystick")):
        assert _count(body, topic, "received") == 0 and _count(body, topic, "oversized") == 0


def test_the_bus_layer_drops_and_counts_what_a_router_let_through(
    stack: Stack, tmp_path: Path
) -> None:
    text = ROUTER_ZENOH_CONFIG.read_text()
    bare = json.loads(text[text.index("{") :])
    del bare["low_pass_filter"]
    bare["transport"]["link"]["rx"]["max_message_size"] = 64 * messages.MIB
    open_router = tmp_path / "router-no-limits.json5"
    open_router.write_text(json.dumps(bare))
    perception, arbiter, seen = _run(stack, open_router)
    assert seen  # this router delivered them
    assert _count(perception, "sensors/camera_info", "oversized") == 3
    assert _count(perception, "sensors/camera_info", "received") == 0  # never decoded
    assert _count(perception, "sensors/depth", "oversized") >= 1  # keep-latest: one or more
    assert _count(arbiter, "joystick", "oversized") == 3
    assert _count(arbiter, "joystick", "received") == 0
    assert re.search(
        r"dropped \d+ oversized sample\(s\) on sensors/camera_info", stack.log("perception")
    )
    # a parameter change past its limit: refused before it is parsed
    big = json.dumps({"mode": "x" * (messages.MAX_QUERY_PAYLOAD + 1)})
    replies = list(stack.client().get(stack.key("params/arbiter"), payload=big, timeout=2.0))
    assert replies and replies[0].err is not None
    assert "more than 65536 bytes" in replies[0].err.payload.to_string()


def test_the_routers_filters_are_the_topics_limits() -> None:
    text = ROUTER_ZENOH_CONFIG.read_text()
    shipped = json.loads(text[text.index("{") :])["low_pass_filter"]
    assert shipped == size_filters()
    limits = {k: f["size_limit"] for f in shipped for k in f["key_exprs"]}
    for topic, limit in messages.MAX_PAYLOAD.items():
        assert limits[f"forcefield/*/{topic}"] == limit
    puts = [k for f in shipped if "put" in f["messages"] for k in f["key_exprs"]]
    assert len(puts) == len(set(puts))  # no key in two filters: all that match apply
