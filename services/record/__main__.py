"""`forcefield record`: every message on `forcefield/<chair>/**` into MCAP, as received.

Zenoh's callback only queues the bytes; a writer thread owns the file. The open chunk
is closed every `flush_s`, so a SIGKILL loses at most that much. On a write error
(disk full) the recorder says so, keeps counting what it could not write, and the
rest of the stack is not affected. `forcefield record --recover FILE` makes a cut-off
file whole again.
"""

from __future__ import annotations

import argparse
import collections
import datetime
import sys
import threading
import time
from dataclasses import dataclass

from services.record.writer import McapSink, recover
from shared.bus import key, topic_of
from shared.config import Params, require
from shared.service import ServiceContext, run_service


@dataclass
class RecordParams(Params):
    flush_s: float = 0.5
    split_mb: float = 0.0  # 0 = never split by size
    split_s: float = 0.0  # 0 = never split by time

    def validate(self) -> None:
        require(
            0.05 <= self.flush_s <= 1.0, "flush_s", f"must be in [0.05, 1.0] s, got {self.flush_s}"
        )
        require(self.split_mb >= 0, "split_mb", f"must be >= 0, got {self.split_mb}")
        require(self.split_s >= 0, "split_s", f"must be >= 0, got {self.split_s}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--out", metavar="FILE", help="the MCAP file to write (default: recordings/<time>.mcap)"
    )
    p.add_argument(
        "--recover",
        metavar="FILE",
        help="rewrite a recording cut off by a crash into a whole file, and exit",
    )
    p.add_argument(
        "--compression",
        choices=["zstd", "lz4", "none"],
        default="zstd",
        help="how the file's chunks are compressed (default: %(default)s)",
    )


def serve(ctx: ServiceContext) -> None:
    params: RecordParams = ctx.params  # type: ignore[assignment]
    args = ctx.args
    out = args.out or f"recordings/{datetime.datetime.now():%Y%m%d-%H%M%S}.mcap"
    sink = McapSink(out, ctx.chair_id, int(params.split_mb * 1e6), params.split_s, args.compression)
    pending: collections.deque = collections.deque()
    cond = threading.Condition()

    def on_raw(k: str, payload: bytes, att: bytes | None, recv_ns: int) -> None:
        with cond:
            pending.append((topic_of(ctx.chair_id, k), payload, att, recv_ns))
            cond.notify()

    ctx.bus.extra_stats = lambda: {
        "recorder": {
            "recorded": sink.stats.recorded,
            "lost": sink.stats.lost,
            "queued": len(pending),
            "bytes": sink.stats.bytes,
            "files": sink.stats.files,
            "error": sink.stats.error,
        }
    }
    ctx.bus.subscribe_raw(key(ctx.chair_id, "**"), on_raw)
    ctx.log.info("recording %s to %s", key(ctx.chair_id, "**"), out)
    last_flush = time.monotonic()
    try:
        while True:
            ctx.bus.poll(0)
            with cond:
                if not pending:
                    cond.wait(0.05)
                batch = list(pending)
                pending.clear()
            for item in batch:
                if sink.stats.error:
                    sink.stats.lost += 1
                    continue
                try:
                    sink.write(*item)
                except OSError as exc:
                    fail(ctx, sink, exc)
            if time.monotonic() - last_flush >= params.flush_s and not sink.stats.error:
                try:
                    sink.flush()
                except OSError as exc:
                    fail(ctx, sink, exc)
                last_flush = time.monotonic()
            if ctx.stopping and not pending:
                break
    finally:
        try:
            sink.close()
        except OSError as exc:
            fail(ctx, sink, exc)
        ctx.log.info(
            "recorded %d messages (%.1f MB) to %s; %d lost",
            sink.stats.recorded,
            sink.stats.bytes / 1e6,
            ", ".join(sink.stats.files) or "-",
            sink.stats.lost,
        )


def fail(ctx: ServiceContext, sink: McapSink, exc: OSError) -> None:
    if not sink.stats.error:
        ctx.log.error(
            "recording failed: %s; the stack drives on, messages are no longer recorded", exc
        )
    sink.stats.error = str(exc)
    sink.stats.lost += 1


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--recover" in argv:
        p = argparse.ArgumentParser(prog="forcefield record --recover")
        p.add_argument("--recover", required=True)
        p.add_argument("--out")
        a, _ = p.parse_known_args(argv)
        try:
            res = recover(a.recover, a.out)
        except OSError as exc:
            print(f"forcefield record: {a.recover}: {exc}", file=sys.stderr)
            return 1
        print(
            f"recovered {res.messages} messages into {res.output}"
            f"{' (the input was cut off)' if res.truncated else ''}",
            file=sys.stderr,
        )
        return 0
    return run_service("record", serve, RecordParams(), argv, HELP, add_arguments)


HELP = """Record everything on the chair's bus into an MCAP file, which Foxglove, Rerun
(`rerun mcap convert`) and ROS 2 tools read.

A crash loses at most the last flush_s of data; `forcefield record --recover FILE` makes a
cut-off file whole again. If the disk fills up the recorder says so and the chair drives
on."""


if __name__ == "__main__":
    sys.exit(main())
