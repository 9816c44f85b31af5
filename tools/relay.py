"""A bare Zenoh relay: republish every sample of one key on another, nothing else.

The baseline for the bus latency benchmark: two of these in a row through the router
are the bare two-hop path that joystick -> arbiter -> motor is compared with.
"""

from __future__ import annotations

import argparse
import queue
import signal
import sys
import threading

import zenoh

from shared.bus import BusConfig


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="relay")
    p.add_argument("source")
    p.add_argument("target")
    p.add_argument("--connect", required=True)
    args = p.parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    with zenoh.open(BusConfig(connect=(args.connect,)).zenoh()) as session:
        pub = session.declare_publisher(args.target, express=True)
        session.declare_subscriber(
            args.source,
            lambda s: inbox.put(
                (s.payload.to_bytes(), s.attachment.to_bytes() if s.attachment else None)
            ),
        )
        while not stop.is_set():
            try:
                payload, att = inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            pub.put(payload, attachment=att)
    return 0


if __name__ == "__main__":
    sys.exit(main())
