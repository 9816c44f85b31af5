"""`forcefield replay FILE... [--rate R] [--topics T,...] [--loop]`: a recording back on the bus.

Each message goes out on its topic at its original time (the log-time offsets of the
recording, divided by `--rate`), with a fresh header stamp that keeps the age it had
when it was recorded (`shared.recording.restamp`), so the consumers' freshness checks pass as
they did live. Sequence numbers are the replayer's own, so `--loop` is not taken for
a replay attack. `--topics` (comma-separated, globs, repeatable) defaults to what the
rest of the stack consumes: the sensors, `joystick`, `motor/state` and `sim/truth`;
never the recorded `arbiter/command` or `motor/command` unless asked, which would
fight the live ones. Several FILEs (the parts of a split recording) play in order.

A cut-off recording plays up to its last complete chunk. Progress goes to stderr every
few seconds. Exit 0 at the end (or on SIGTERM); 1 when a FILE is not a recording (or
--rate, --topics are wrong), before joining the bus.
"""

from __future__ import annotations

import argparse
import array
import contextlib
import itertools
import sys
import time
from collections.abc import Iterator

from shared.bus import Publisher
from shared.config import ConfigError
from shared.messages import DecodeError
from shared.recording import (
    PREFETCH,
    Clock,
    Recorded,
    Recording,
    RecordingError,
    percentiles,
    prefetched,
    restamp,
    select_topics,
    wait_until,
)
from shared.service import NoParams, ServiceContext, common_parser, run_service

PROGRESS_S = 2.0
WARM_UP_S = 0.5


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", metavar="FILE", help="the recording (.mcap); parts in order")
    p.add_argument(
        "--rate",
        type=float,
        default=1.0,
        help="playback speed, 2 = twice as fast (default: %(default)s)",
    )
    p.add_argument(
        "--topics",
        action="append",
        metavar="T1,T2",
        help="topics or globs to replay, e.g. 'sensors/*,joystick' (default: sensors/*,"
        " joystick, motor/state, sim/truth)",
    )
    p.add_argument("--loop", action="store_true", help="start again at the end, until stopped")


def open_all(files: list[str]) -> list[Recording]:
    """Every FILE checked before joining the bus: a bad one is an error naming it."""
    if not [f for f in files if f]:
        raise RecordingError("no FILE given (forcefield replay FILE, or up --file FILE)")
    return [Recording(f) for f in files if f]


class Progress:
    """The replay's counters, its timing error and the one-line status."""

    def __init__(self, total_s: float | None, rate: float) -> None:
        self.total_s = total_s
        self.rate = rate
        self.sent = 0
        self.skipped = 0
        self.lateness_ns = array.array("q")  # woken - due, per message (the pacing error)
        self.t_s = 0.0
        self.passes = 0

    def line(self) -> str:
        total = f"{self.total_s:.1f}" if self.total_s is not None else "?"
        late = percentiles(self.lateness_ns[-2000:], (50, 99))
        lag = f", late p50 {late['p50_ms']:.2f} / p99 {late['p99_ms']:.2f} ms" if late else ""
        return (
            f"t {self.t_s:.1f} / {total} s at x{self.rate:g}, {self.sent} messages"
            f"{f', {self.skipped} skipped' if self.skipped else ''}{lag}"
        )


def serve(ctx: ServiceContext) -> None:
    try:
        play(ctx)
    except RecordingError as exc:  # checked in main(); here when a file changed since
        raise ConfigError(str(exc)) from None


def play(ctx: ServiceContext) -> None:
    args = ctx.args
    topics = select_topics(args.topics)
    recordings = open_all(args.files)
    infos = [r.info() for r in recordings]
    starts = [i.start_ns for i in infos if i.start_ns is not None]
    ends = [i.end_ns for i in infos if i.end_ns is not None]
    total_s = (max(ends) - min(starts)) / 1e9 if starts and ends else None
    pubs: dict[str, Publisher] = {t: ctx.bus.publisher(t) for t in topics}
    prog = Progress(total_s, args.rate)
    ctx.bus.extra_stats = lambda: {
        "replay": {"t_s": prog.t_s, "total_s": total_s, "sent": prog.sent, "passes": prog.passes}
    }
    names = ", ".join(str(r.path) for r in recordings)
    ctx.log.info(
        "replaying %s (%s s) at x%g: %s",
        names,
        "?" if total_s is None else f"{total_s:.1f}",
        args.rate,
        ", ".join(topics),
    )
    while not ctx.stopping:
        played = play_once(ctx, recordings, topics, pubs, prog)
        for rec in recordings:
            if rec.unknown_topics:
                ctx.log.warning(
                    "%s: not replayed (not forcefield topics): %s",
                    rec.path,
                    ", ".join(sorted(rec.unknown_topics)),
                )
                rec.unknown_topics.clear()
            if rec.truncated and not ctx.stopping:
                ctx.log.warning(
                    "%s is cut off (%s); replayed its complete chunks", rec.path, rec.cut_reason
                )
        prog.passes += 1
        if not played:
            ctx.log.warning("no messages on %s in %s", ", ".join(topics), names)
            break
        if not args.loop:
            break
    late = percentiles(prog.lateness_ns, (50, 99))
    ctx.log.info(
        "replay %s: %s; lateness p50 %.2f ms, p99 %.2f ms",
        "stopped" if ctx.stopping else "done",
        prog.line(),
        late.get("p50_ms", 0.0),
        late.get("p99_ms", 0.0),
    )


def play_once(
    ctx: ServiceContext,
    recordings: list[Recording],
    topics: tuple[str, ...],
    pubs: dict[str, Publisher],
    prog: Progress,
) -> bool:
    """One pass through the recordings; False when they hold no message on `topics`."""
    stream = prefetched(
        itertools.chain.from_iterable(r.messages(topics) for r in recordings), ctx.stop
    )
    head = warm_up(stream)
    if not head:
        return False
    # the replay's time origin: the first selected message is due now
    clock = Clock(head[0].log_ns, time.monotonic_ns(), ctx.args.rate)
    wall0 = time.time_ns()  # the same instant on the clock the stamps and the recorder use
    ctx.log.info("replay clock: log0_ns=%d wall0_ns=%d rate=%g", clock.log0_ns, wall0, clock.rate)
    last_progress = time.monotonic()
    for m in itertools.chain(head, stream):
        due = clock.due_ns(m.log_ns)
        if not wait_until(due, ctx.stop, ctx.bus.poll):
            break
        prog.lateness_ns.append(time.monotonic_ns() - due)
        try:
            payload = restamp(m.topic, m.payload, m.log_ns, time.time_ns())
        except DecodeError as exc:
            prog.skipped += 1
            if prog.skipped == 1:
                ctx.log.warning("skipping undecodable recorded messages: %s", exc)
            continue
        pubs[m.topic].put_raw(payload)
        prog.sent += 1
        prog.t_s = (m.log_ns - clock.log0_ns) / 1e9
        if time.monotonic() - last_progress >= PROGRESS_S:
            ctx.log.info("%s", prog.line())
            last_progress = time.monotonic()
    return True


def warm_up(stream: Iterator[Recorded]) -> list[Recorded]:
    """The first WARM_UP_S of the stream, each topic's first message restamped once.

    The first encode of a type builds its serialiser (3-10 ms, 80 ms for the first of
    all); done here, before the clock starts, it does not make the first messages late.
    """
    head: list[Recorded] = []
    for m in stream:
        head.append(m)
        if m.log_ns - head[0].log_ns >= WARM_UP_S * 1e9 or len(head) >= PREFETCH:
            break
    seen: set[str] = set()
    for m in head:
        if m.topic not in seen:
            seen.add(m.topic)
            with contextlib.suppress(DecodeError):
                restamp(m.topic, m.payload, m.log_ns, time.time_ns())
    return head


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = common_parser("replay", __doc__)
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        if args.rate <= 0:
            raise RecordingError(f"--rate {args.rate:g}: must be > 0")
        select_topics(args.topics)
        open_all(args.files)
    except (RecordingError, ValueError) as exc:
        print(f"forcefield replay: {exc}", file=sys.stderr)
        return 1
    return run_service("replay", serve, NoParams(), argv, HELP, add_arguments)


HELP = """Play a recording back onto the bus, at its original pace (or --rate times faster).

Each message keeps the age it had when it was recorded, so the rest of the stack takes it
as it took the live one. By default the sensors, the joystick, motor/state and sim/truth
are played, never the recorded motor commands (they would fight the live ones). Several
FILEs (the parts of a split recording) play in order; a recording cut off by a crash plays
up to its last complete chunk. Exit 0 at the end (or on Ctrl-C), 1 when a FILE is not a
recording."""


if __name__ == "__main__":
    sys.exit(main())
