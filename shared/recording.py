"""Reading a recording back: a time-ordered stream of what the bus carried, and its pacing.

Recordings are the recorder's MCAP files (`services/record/writer.py`): channel
`/<topic>`, `data` = the CDR payload as it was on the bus, `sequence` = the sender's
sequence number, `publish_time` = the sender's send time, `log_time` = when the recorder
received it. `Recording.messages` walks the file with mcap's `StreamReader`, so a file cut
off by SIGKILL replays up to its last complete chunk; a small reorder buffer puts the
messages in log-time order (the recorder writes them in arrival order from several
Zenoh threads, a few microseconds apart).

Replayed messages get fresh header stamps (`restamp`): every consumer compares stamps with
now (the arbiter zeroes a joystick older than 150 ms, perception passes the oldest sensor
stamp on), so the recorded stamps would all be stale on arrival. The new stamp keeps the
age the message had when it was recorded: `now + (stamp - log_time)`.

No bus here, and no clock but `wait_until`'s: `now` and the replay's start are passed in.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import heapq
import itertools
import queue
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Header, Message
from mcap.stream_reader import StreamReader

from shared import messages

MCAP_MAGIC = b"\x89MCAP0\r\n"
REORDER_NS = 500_000_000  # messages later than this out of order are passed on as they come
PREFETCH = 256  # messages read ahead (about 1 s of a full-rate recording)
SPIN_S = 0.002  # the last stretch of a wait is a plain sleep (precise to ~0.1 ms)
MAX_SLEEP_S = 0.05  # a SIGTERM or a query is answered within this

T = TypeVar("T")

# What the rest of the stack consumes. NOT arbiter/command or motor/command: replayed
# beside a live arbiter and motor they would fight the live ones for the wheels.
DEFAULT_TOPICS: tuple[str, ...] = (
    "sensors/depth",
    "sensors/camera_info",
    "sensors/scan",
    "joystick",
    "motor/state",
    "sim/truth",
)


def channel_topic(topic: str) -> str:
    """The MCAP channel of a bus topic (ROS 2 names: `/<topic>`)."""
    return "/" + topic


def bus_topic(channel: str) -> str:
    return channel.lstrip("/")


class RecordingError(ValueError):
    """The file is missing or is not a recording; the message names the file."""


@dataclass(frozen=True)
class Recorded:
    """One message as the recorder received it."""

    log_ns: int  # receive time at the recorder
    topic: str  # bus topic, e.g. "sensors/depth"
    payload: bytes  # the CDR bytes as they were on the bus
    seq: int  # the sender's sequence number (low 32 bits)
    sent_ns: int  # the sender's send time

    @property
    def attachment(self) -> bytes:
        """The envelope the sender attached (its source id is not recorded)."""
        return messages.Envelope(self.seq, self.sent_ns).pack()


@dataclass
class RecordingInfo:
    start_ns: int | None  # first and last log time; None when the file has no messages
    end_ns: int | None
    messages: int | None  # None when only a chunk scan was possible (a cut-off file)
    complete: bool  # False: no summary section (cut off, or written without one)


@dataclass(frozen=True)
class Clock:
    """Recording time to replay time: due = wall0 + (log - log0) / rate."""

    log0_ns: int
    wall0_ns: int
    rate: float = 1.0

    def due_ns(self, log_ns: int) -> int:
        return self.wall0_ns + round((log_ns - self.log0_ns) / self.rate)

    def log_ns(self, wall_ns: int) -> int:
        """The recording time being replayed at `wall_ns` (the inverse of `due_ns`)."""
        return self.log0_ns + round((wall_ns - self.wall0_ns) * self.rate)


def restamp_ns(stamp_ns: int, log_ns: int, now_ns: int) -> int:
    """A fresh stamp with the recorded age: now - new = log_time - stamp."""
    return now_ns + (stamp_ns - log_ns)


def restamp(topic: str, payload: bytes, log_ns: int, now_ns: int) -> bytes:
    """The payload with header.stamp moved to `restamp_ns`; headerless types unchanged.

    Decodes (and so validates) every message: a payload that does not decode raises
    messages.DecodeError, and the caller skips it rather than publish it.
    """
    msg = messages.decode(topic, payload)
    hdr = getattr(msg, "header", None)
    if hdr is None:
        return bytes(payload)
    new = restamp_ns(messages.stamp_ns(msg), log_ns, now_ns)
    return messages.encode(
        topic, dataclasses.replace(msg, header=messages.header(new, hdr.frame_id))
    )


def select_topics(patterns: Iterable[str] | None) -> tuple[str, ...]:
    """Topics named by comma-separated names or globs ("sensors/*,joystick").

    None or nothing gives DEFAULT_TOPICS (the first depth camera only: a further camera's
    topics, sensors/depth/<name> and sensors/camera_info/<name>, are named in full); a
    pattern that names no forcefield topic is a ValueError that lists the known ones.
    """
    items = [p.strip() for spec in (patterns or ()) for p in spec.split(",") if p.strip()]
    if not items:
        return DEFAULT_TOPICS
    out: list[str] = []
    for pat in items:
        hits = [t for t in messages.TOPICS if fnmatch.fnmatchcase(t, pat.lstrip("/"))]
        if not hits and messages.known_topic(pat.lstrip("/")):
            hits = [pat.lstrip("/")]  # a further camera's topic: sensors/depth/<name>
        if not hits:
            raise ValueError(f"--topics {pat}: no such topic (known: {', '.join(messages.TOPICS)})")
        out += [t for t in hits if t not in out]
    return tuple(out)


@dataclass
class Recording:
    """One MCAP recording, read front to back as often as asked (for --loop)."""

    path: Path
    truncated: bool = False  # set by messages(): the file ended inside a record
    cut_reason: str = ""
    unknown_topics: set[str] = field(default_factory=set)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        try:
            with open(self.path, "rb") as f:
                head = f.read(len(MCAP_MAGIC))
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
        if head != MCAP_MAGIC:
            what = "empty" if not head else "not an MCAP file (no MCAP magic at the start)"
            raise RecordingError(f"{self.path}: {what}; expected a `forcefield record` .mcap")
        with open(self.path, "rb") as f:
            try:
                first = next(iter(StreamReader(f, emit_chunks=True).records))
            except Exception as exc:  # noqa: BLE001 - whatever the bytes are, say so and stop
                first = exc
        if not isinstance(first, Header):
            raise RecordingError(
                f"{self.path}: not a readable MCAP recording (it does not start with a"
                f" header record: {first!r:.80})"
            )

    def info(self) -> RecordingInfo:
        """Start, end and count from the summary; a chunk scan when there is none."""
        try:
            with open(self.path, "rb") as f:
                summary = make_reader(f).get_summary()
            st = summary.statistics if summary is not None else None
            if st is not None:
                empty = st.message_count == 0
                return RecordingInfo(
                    None if empty else st.message_start_time,
                    None if empty else st.message_end_time,
                    st.message_count,
                    True,
                )
        except Exception:  # noqa: BLE001 - no readable summary: scan the chunks instead
            pass
        start = end = None
        with open(self.path, "rb") as f:
            try:
                for rec in StreamReader(f, emit_chunks=True).records:
                    if isinstance(rec, Chunk):
                        t0, t1 = rec.message_start_time, rec.message_end_time
                    elif isinstance(rec, Message):
                        t0 = t1 = rec.log_time
                    else:
                        continue
                    start = t0 if start is None else min(start, t0)
                    end = t1 if end is None else max(end, t1)
            except Exception:  # noqa: BLE001 - the cut-off tail; what came before counts
                pass
        return RecordingInfo(start, end, None, False)

    def messages(
        self, topics: Iterable[str] | None = None, reorder_ns: int = REORDER_NS
    ) -> Iterator[Recorded]:
        """The messages of `topics` (None: all known ones) in log-time order.

        A file that ends inside a record ends the stream there and sets `truncated`; a
        file whose very first record does not read is a RecordingError.
        """
        wanted = set(topics) if topics is not None else set(messages.TOPICS)
        channels: dict[int, str | None] = {}
        heap: list[tuple[int, int, Recorded]] = []
        order = itertools.count()
        newest = None
        read_any = False
        self.truncated = False
        self.cut_reason = ""
        with open(self.path, "rb") as f:
            records = StreamReader(f, emit_chunks=False).records
            while True:
                try:
                    rec = next(records)
                except StopIteration:
                    break
                except Exception as exc:  # noqa: BLE001 - a cut-off file ends in a partial record
                    if not read_any:
                        raise RecordingError(
                            f"{self.path}: not a readable MCAP recording"
                            f" ({type(exc).__name__}: {exc})"
                        ) from None
                    self.truncated = True
                    self.cut_reason = (
                        f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                    )
                    break
                read_any = True
                if isinstance(rec, Channel):
                    channels[rec.id] = self._channel_topic(rec)
                    continue
                if not isinstance(rec, Message):
                    continue
                topic = channels.get(rec.channel_id)
                if topic is None or topic not in wanted:
                    continue
                item = Recorded(rec.log_time, topic, rec.data, rec.sequence, rec.publish_time)
                heapq.heappush(heap, (rec.log_time, next(order), item))
                newest = rec.log_time if newest is None else max(newest, rec.log_time)
                while heap and heap[0][0] <= newest - reorder_ns:
                    yield heapq.heappop(heap)[2]
        while heap:
            yield heapq.heappop(heap)[2]

    def _channel_topic(self, ch: Channel) -> str | None:
        topic = bus_topic(ch.topic)
        if topic not in messages.TOPICS or ch.message_encoding != "cdr":
            self.unknown_topics.add(ch.topic)
            return None
        return topic


def prefetched(items: Iterable[T], stop: threading.Event, ahead: int = PREFETCH) -> Iterator[T]:
    """`items` produced on a reader thread, up to `ahead` in advance.

    Decompressing a chunk takes milliseconds; read ahead, it does not delay the message
    due next. An exception of the reader is raised here, in the consumer.
    """
    q: queue.Queue = queue.Queue(maxsize=ahead)
    done = object()
    abandoned = threading.Event()  # the consumer went away: the reader stops too

    def put(x: object) -> bool:
        while not (stop.is_set() or abandoned.is_set()):
            try:
                q.put(x, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def run() -> None:
        try:
            for x in items:
                if not put(x):
                    return
        except BaseException as exc:  # noqa: BLE001 - handed over to the consumer
            put(_Failed(exc))
            return
        put(done)

    threading.Thread(target=run, name="replay-reader", daemon=True).start()
    try:
        while not stop.is_set():
            try:
                x = q.get(timeout=0.05)
            except queue.Empty:
                continue
            if x is done:
                return
            if isinstance(x, _Failed):
                raise x.exc
            yield x
    finally:
        abandoned.set()


@dataclass(frozen=True)
class _Failed:
    exc: BaseException


def wait_until(
    due_ns: int, stop: threading.Event, poll: Callable[[float], object] = time.sleep
) -> bool:
    """Sleep until `due_ns` on the monotonic clock, calling `poll(timeout)` meanwhile (the
    bus, to answer queries); False when `stop` came first. The player's one clock.

    Condition waits overshoot by up to a millisecond, so the last SPIN_S is a plain sleep.
    """
    while not stop.is_set():
        left = due_ns - time.monotonic_ns()
        if left <= 0:
            return True
        if left > SPIN_S * 1e9:
            poll(min(left / 1e9 - SPIN_S, MAX_SLEEP_S))
        else:
            time.sleep(left / 1e9)
    return False


def percentiles(values_ns: Any, qs: tuple[float, ...] = (50, 99)) -> dict[str, float]:
    """{"p50_ms": ..., "p99_ms": ...} of nanosecond values; empty input gives {}."""
    v = np.asarray(values_ns, dtype=float)
    if v.size == 0:
        return {}
    return {f"p{q:g}_ms": float(np.percentile(v, q)) / 1e6 for q in qs}
