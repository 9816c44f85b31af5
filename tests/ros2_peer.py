"""A plain rclpy node in its own process, driven by the ROS 2 tests over JSON lines.

`python -m tests.ros2_peer` reads commands on stdin and writes events on stdout, one JSON
object a line (NaN and Infinity as Python's json writes them):

  {"op": "sub", "topic": T, "type": "sensor_msgs/msg/LaserScan", "limit": N}
      -> {"ev": "msg", "topic": T, "recv_ns": ..., "msg": {...}} per message (up to N)
  {"op": "pub", "id": I, "topic": T, "type": TY, "cdr": base64, "rate_hz": R, "stamp": bool}
      the message (CDR bytes, deserialised by rclpy into its own class) published at R Hz
      (once when R is 0); with stamp, header.stamp is set to now on every publish
  {"op": "set", "id": I, "cdr": base64}    replaces what publisher I sends
  {"op": "stop", "id": I}                  stops publisher I
  {"op": "quit"}

The node publishes and subscribes with rclpy's own generated types and serialisation, so
what it reports is what any ROS 2 node would see. `Peer` runs one from a test.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent


def to_plain(msg: Any) -> Any:
    """An rclpy message as plain JSON values (arrays as lists)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {f: to_plain(getattr(msg, f)) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, list | tuple):
        return [to_plain(v) for v in msg]
    if hasattr(msg, "tolist"):  # array.array, numpy arrays
        return msg.tolist()
    if isinstance(msg, bytes):
        return list(msg)
    return msg


def run() -> None:  # pragma: no cover - runs in the peer's own process
    from rclpy.serialization import deserialize_message

    from services.ros2.rosnode import RosNode, message_class

    node = RosNode(f"peer_{os.getpid()}", "/", int(os.environ["ROS_DOMAIN_ID"]), "localhost")
    out_lock = threading.Lock()

    def emit(obj: dict[str, Any]) -> None:
        line = json.dumps(obj)
        with out_lock:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()

    subs: list[Any] = []
    pubs: dict[str, dict[str, Any]] = {}

    def on_msg(topic: str, limit: int) -> Callable[[Any], None]:
        seen = [0]

        def cb(msg: Any) -> None:
            if limit and seen[0] >= limit:
                return
            seen[0] += 1
            emit({"ev": "msg", "topic": topic, "recv_ns": time.time_ns(), "msg": to_plain(msg)})

        return cb

    def send(entry: dict[str, Any]) -> None:
        msg = entry["msg"]
        if entry["stamp"]:
            now = time.time_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 1_000_000_000)
        entry["pub"].publish(msg)
        entry["sent"] += 1

    node.start()
    emit({"ev": "ready", "rmw": node.rmw})
    try:
        for line in sys.stdin:
            cmd = json.loads(line)
            op = cmd["op"]
            if op == "sub":
                subs.append(
                    node.node.create_subscription(
                        message_class(cmd["type"]),
                        cmd["topic"],
                        on_msg(cmd["topic"], int(cmd.get("limit", 0))),
                        10,
                    )
                )
            elif op == "pub":
                cls = message_class(cmd["type"])
                entry = {
                    "pub": node.node.create_publisher(cls, cmd["topic"], 10),
                    "cls": cls,
                    "msg": deserialize_message(base64.b64decode(cmd["cdr"]), cls),
                    "stamp": bool(cmd.get("stamp")),
                    "sent": 0,
                    "timer": None,
                }
                pubs[cmd["id"]] = entry
                rate = float(cmd.get("rate_hz", 0))
                if rate > 0:
                    entry["timer"] = node.timer(1.0 / rate, lambda e=entry: send(e))
                else:
                    send(entry)
            elif op == "set":
                entry = pubs[cmd["id"]]
                entry["msg"] = deserialize_message(base64.b64decode(cmd["cdr"]), entry["cls"])
            elif op == "stop":
                entry = pubs.pop(cmd["id"])
                if entry["timer"] is not None:
                    entry["timer"].cancel()
                emit({"ev": "stopped", "id": cmd["id"], "sent": entry["sent"]})
            elif op == "quit":
                break
    finally:
        node.close()


class Peer:
    """The test's side of a peer process: commands out, events into a queue."""

    def __init__(self, domain_id: int, log: Path) -> None:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), PYTHONUNBUFFERED="1")
        self._log = open(log, "ab")  # noqa: SIM115 - closed in close()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.ros2_peer"],
            cwd=REPO,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._log,
            text=True,
            env=env,
            start_new_session=True,
        )
        self.events: queue.Queue[dict[str, Any]] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        ev = self.next(lambda e: e["ev"] == "ready", timeout=20)
        assert ev is not None, f"the ROS 2 peer did not start:\n{log.read_text()}"

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with contextlib.suppress(json.JSONDecodeError):
                self.events.put(json.loads(line))

    def send(self, **cmd: Any) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()

    def sub(self, topic: str, typename: str, limit: int = 0) -> None:
        self.send(op="sub", topic=topic, type=typename, limit=limit)

    def pub(
        self,
        pid: str,
        topic: str,
        typename: str,
        cdr: bytes,
        rate_hz: float = 0,
        stamp: bool = False,
    ) -> None:
        self.send(
            op="pub",
            id=pid,
            topic=topic,
            type=typename,
            cdr=base64.b64encode(cdr).decode(),
            rate_hz=rate_hz,
            stamp=stamp,
        )

    def set(self, pid: str, cdr: bytes) -> None:
        self.send(op="set", id=pid, cdr=base64.b64encode(cdr).decode())

    def stop(self, pid: str) -> None:
        self.send(op="stop", id=pid)

    def next(self, pred: Callable[[dict[str, Any]], bool], timeout: float) -> dict[str, Any] | None:
        """The next event for which `pred` holds (others are dropped), or None."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                ev = self.events.get(timeout=left)
            except queue.Empty:
                return None
            if pred(ev):
                return ev
        return None

    def close(self) -> None:
        with contextlib.suppress(BrokenPipeError, OSError, ValueError):
            self.send(op="quit")
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._log.close()


if __name__ == "__main__":
    run()
