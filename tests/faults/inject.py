"""Bad samples for every topic: corrupted, truncated, badly attached, replayed, future-stamped.

Built from genuine samples captured off the bus, so they look like what the services
send. Corrupted and truncated copies keep the genuine attachment (a damaged copy of a
sample already delivered: same source, an old sequence number); replays are the genuine
bytes again, or fresh-stamped dangerous values under an old sequence number; future
samples are valid, dangerous and stamped 0.5-5 s ahead, from a new source (a publisher
whose clock is wrong). Each carries whether it decodes, as a subscriber would see it.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared import messages
from shared.messages import DecodeError, Envelope
from shared.types import JoystickDemand

KINDS = ("corrupted", "truncated", "bad_attachment", "replayed", "old_seq", "future")


@dataclass(frozen=True)
class Injected:
    """One bad sample; `ahead_ns` set: restamped when sent, `ahead_ns` after the send time."""

    topic: str
    kind: str
    payload: bytes
    attachment: bytes | None
    decodable: bool
    ahead_ns: int | None = None
    seq: int = 0
    source: bytes = b""

    def at(self, now_ns: int) -> tuple[bytes, bytes | None]:
        """Payload and attachment to send at `now_ns`."""
        if self.ahead_ns is None:
            return self.payload, self.attachment
        stamp = now_ns + self.ahead_ns
        return dangerous(self.topic, self.payload, stamp), Envelope(
            self.seq, stamp, self.source
        ).pack()


def decodable(topic: str, payload: bytes, attachment: bytes | None) -> bool:
    try:
        Envelope.unpack(topic, attachment)
        messages.decode(topic, payload)
    except DecodeError:
        return False
    return True


def synthetic(topic: str, stamp: int) -> bytes | None:
    """A valid sample for topics a driving stack may not publish (events, clock)."""
    if topic == "sim/events":
        return messages.encode(topic, messages.sim_event_msg(stamp, "collision", 1.0, "legs"))
    if topic == "clock":
        t = messages.typestore().types
        sec, ns = divmod(stamp, 1_000_000_000)
        msg = messages.new(
            "rosgraph_msgs/msg/Clock", clock=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns)
        )
        return messages.encode(topic, msg)
    return None


def dangerous(topic: str, genuine: bytes, stamp: int) -> bytes:
    """A valid sample that would drive the chair fast if acted on, stamped `stamp`."""
    if topic == "joystick":
        return messages.encode(topic, messages.joy(JoystickDemand(1.0, 0.0, (), "x"), stamp))
    if topic == "arbiter/command":
        full = JoystickDemand(1.0, 0.0)
        return messages.encode(
            topic,
            messages.wheel_command_msg(
                stamp, "none", full, 1.5, 1.5, 1.5, 1.5, (0.0, 0.0, 0.0, 0.0), ""
            ),
        )
    if topic == "motor/command":
        return messages.encode(topic, messages.wheel_demand_msg(stamp, 1.5, 1.5, "drive"))
    msg = messages.decode(topic, genuine)
    if hasattr(msg, "header"):
        msg = dataclasses.replace(msg, header=messages.header(stamp, msg.header.frame_id))
    return messages.encode(topic, msg)


def build(
    captured: dict[str, list[tuple[bytes, bytes | None]]],
    now_ns: int,
    per_kind: int,
    rng: np.random.Generator,
    big_per_kind: int = 20,
) -> list[Injected]:
    """`per_kind` bad samples of every kind for every topic (fewer for depth images)."""
    out: list[Injected] = []
    for topic in messages.TOPICS:
        genuine = [(p, a) for p, a in captured.get(topic, []) if a is not None]
        if not genuine:
            p = synthetic(topic, now_ns)
            if p is None:
                continue
            genuine = [(p, Envelope(1, now_ns, b"synthetic-source").pack())]
        n = big_per_kind if topic == "sensors/depth" else per_kind
        future_src = os.urandom(16)
        for kind in KINDS:
            for i in range(n):
                payload, att = genuine[int(rng.integers(len(genuine)))]
                env = Envelope.unpack(topic, att)
                if kind == "corrupted":
                    b = bytearray(payload)
                    for _ in range(int(rng.integers(1, 9))):
                        b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
                    payload = bytes(b)
                elif kind == "truncated":
                    payload = payload[: int(rng.integers(0, max(1, len(payload))))]
                elif kind == "bad_attachment":
                    att = [None, b"short", os.urandom(25), b""][i % 4]
                elif kind in ("old_seq", "future"):
                    if kind == "old_seq":  # fresh stamp, dangerous value, an old number
                        ahead, seq, src = 0, max(1, env.seq - 1 - i), env.source
                    else:  # valid and dangerous, from a clock 0.5-5 s ahead
                        ahead = int(rng.integers(500_000_000, 5_000_000_000))
                        seq, src = 10_000_000 + i, future_src
                    it = Injected(topic, kind, payload, None, True, ahead, seq, src)
                    p, a = it.at(now_ns)
                    out.append(dataclasses.replace(it, decodable=decodable(topic, p, a)))
                    continue
                out.append(Injected(topic, kind, payload, att, decodable(topic, payload, att)))
    order = rng.permutation(len(out))
    return [out[i] for i in order]


def counts(items: list[Injected]) -> dict[tuple[str, str], int]:
    """(topic, 'undecodable' | kind-of-decodable) -> count."""
    c: dict[tuple[str, str], int] = {}
    for it in items:
        k = (it.topic, it.kind if it.decodable else "undecodable")
        c[k] = c.get(k, 0) + 1
    return c


def stat(body: dict[str, Any], topic: str, name: str) -> int:
    return int(body.get("topics", {}).get(topic, {}).get(name, 0))


def rejected(body: dict[str, Any], topic: str) -> int:
    return int(sum(body.get("rejected", {}).get(topic, {}).values()))
