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
    split_mb: float = 0.0  # a new part past this size on disk; 0 = a tenth of the budget
    split_s: float = 0.0  # a new part after this long; 0 = never split by time
    budget_mb: float = 4000.0  # at most this on disk: the oldest parts go; 0 = no budget
    depth_hz: float = 10.0  # depth frames kept per second; 0 = every frame

    def validate(self) -> None:
        require(
            0.05 <= self.flush_s <= 1.0, "flush_s", f"must be in [0.05, 1.0] s, got {self.flush_s}"
        )
        require(self.split_mb >= 0, "split_mb", f"must be >= 0, got {self.split_mb}")
        require(self.split_s >= 0, "split_s", f"must be >= 0, got {self.split_s}")
        require(self.budget_mb >= 0, "budget_mb", f"must be >= 0, got {self.budget_mb}")
        require(
            self.budget_mb == 0 or self.budget_mb >= 10,
            "budget_mb",
            f"must be 0 (none) or at least 10 MB, got {self.budget_mb}",
        )
        require(self.depth_hz >= 0, "depth_hz", f"must be >= 0, got {self.depth_hz}")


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
    sink = McapSink(
        out,
        ctx.chair_id,
        int(params.split_mb * 1e6),
        params.split_s,
        args.compression,
        budget_bytes=int(params.budget_mb * 1e6),
        depth_hz=params.depth_hz,
        log=ctx.log.warning,
    )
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
            "disk_bytes": sink.stats.disk_bytes(),
            "depth_skipped": sink.stats.depth_skipped,
            "files": sink.stats.files,
            "removed": sink.stats.removed,
            "error": sink.stats.error,
        }
    }
    ctx.bus.subscribe_raw(key(ctx.chair_id, "**"), on_raw)
    ctx.log.info(
        "recording %s to %s (depth at %s; at most %s on disk)",
        key(ctx.chair_id, "**"),
        out,
        f"{params.depth_hz:g} Hz" if params.depth_hz else "every frame",
        f"{params.budget_mb:g} MB, the oldest parts removed" if params.budget_mb else "no limit",
    )
    t0 = time.monotonic()
    last_flush = t0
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
        ctx.log.info(recorded_line(sink, time.monotonic() - t0))


def recorded_line(sink: McapSink, seconds: float) -> str:
    """What was recorded, with its real size on disk and the rate at which it grew."""
    st = sink.stats
    kept = [f for f in st.files if f not in st.removed]
    disk = st.disk_bytes()
    parts = f"{len(kept)} parts, " if len(kept) > 1 else ""
    line = (
        f"recorded {st.recorded} messages to {', '.join(kept) or '-'}: {parts}"
        f"{disk / 1e6:.1f} MB on disk ({disk / 1e6 / max(seconds, 1e-9):.2f} MB/s over"
        f" {seconds:.0f} s; {st.bytes / 1e6:.1f} MB as sent on the bus); {st.lost} lost"
    )
    if st.depth_skipped:
        line += f"; {st.depth_skipped} depth frames not kept (depth_hz)"
    if st.removed:
        line += f"; {len(st.removed)} oldest parts removed to stay within the budget"
    return line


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

Made to be left on: depth frames are kept at depth_hz (10 a second by default, a third of
a 30 Hz camera's; 0 keeps every frame), and the recording never takes more than budget_mb
on disk: it is written in parts (split_mb each, by default a tenth of the budget) and the
oldest part is removed when a new one would pass the budget. A crash loses at most the
last flush_s of data; `forcefield record --recover FILE` makes a cut-off file whole again.
If the disk fills up the recorder says so and the chair drives on."""


if __name__ == "__main__":
    sys.exit(main())
