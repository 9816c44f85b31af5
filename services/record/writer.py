"""Writing the bus to MCAP: the bytes as received, with their ros2msg schemas.

The ROS 2 profile of MCAP: schema encoding `ros2msg`, message encoding `cdr`, topic
names `/<topic>`, channel metadata `offered_qos_profiles`, so that Foxglove and
`rerun mcap` read the files. Chunks are closed at least every `flush_s` (default
0.5 s), so a SIGKILL loses at most the open chunk; `recover()` rewrites the complete
chunks of a cut-off file into a whole one.

A recording that can be left on: depth frames are kept at `depth_hz` (by default a third
of a 30 Hz camera's frames; measured in README), files split by size on disk or by
duration, and past a size budget the oldest part is removed, so the recording never holds
more than the budget. Sizes are what is on disk (chunks compressed), not what was sent.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from shared import messages
from shared.recording import channel_topic

QOS = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n"
    "  deadline: {sec: 2147483647, nsec: 4294967295}\n"
    "  lifespan: {sec: 2147483647, nsec: 4294967295}\n  liveliness: 1\n"
    "  liveliness_lease_duration: {sec: 2147483647, nsec: 4294967295}\n"
    "  avoid_ros_namespace_conventions: false\n"
)


@dataclass
class RecorderStats:
    recorded: int = 0
    unknown_topic: int = 0
    lost: int = 0
    bytes: int = 0  # payload bytes as sent on the bus
    depth_skipped: int = 0  # depth frames not kept (depth_hz)
    files: list[str] = field(default_factory=list)  # every part written, removed ones too
    removed: list[str] = field(default_factory=list)  # parts removed to keep within the budget
    error: str = ""

    def disk_bytes(self) -> int:
        """The recording's size on disk now: its parts that are still there."""
        total = 0
        for f in self.files:
            with contextlib.suppress(OSError):
                total += os.path.getsize(f)
        return total


class McapSink:
    """One recording, possibly split into several files: `<stem>.mcap`, `<stem>-001.mcap`..."""

    def __init__(
        self,
        path: str | Path,
        chair_id: str,
        split_bytes: int = 0,
        split_s: float = 0.0,
        compression: str = "zstd",
        budget_bytes: int = 0,
        depth_hz: float = 0.0,
        log: Callable[[str], None] = lambda _m: None,
    ) -> None:
        self.base = Path(path)
        self.chair_id = chair_id
        # with a budget, parts of a tenth of it (at least 1 MB), so the oldest can go
        self.split_bytes = split_bytes or (
            max(budget_bytes // 10, 1_000_000) if budget_bytes else 0
        )
        self.split_ns = int(split_s * 1e9)
        self.budget_bytes = budget_bytes
        # a frame is kept once 0.8 of the period has passed (camera timing jitters)
        self.depth_gap_ns = int(0.8e9 / depth_hz) if depth_hz > 0 else 0
        self._last_depth_ns: int | None = None
        self.log = log
        self.compression = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }[compression]
        self.stats = RecorderStats()
        self._index = 0
        self._stream: BinaryIO | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._file_start_ns = 0

    def _path(self) -> Path:
        if self._index == 0:
            return self.base
        return self.base.with_name(f"{self.base.stem}-{self._index:03d}{self.base.suffix}")

    def _open(self, first_ns: int) -> None:
        path = self._path()
        path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = open(path, "wb")  # noqa: SIM115 - owned until _close
        self._writer = Writer(
            self._stream, chunk_size=4 * 1024 * 1024, compression=self.compression
        )
        self._writer.start(profile="ros2", library="forcefield")
        self._writer.add_metadata(
            "forcefield", {"chair_id": self.chair_id, "part": str(self._index)}
        )
        self._channels = {}
        self._file_start_ns = first_ns
        self.stats.files.append(str(path))

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            assert self._writer is not None
            typename = messages.msg_type(topic)
            text, type_hash = messages.schema(typename)
            sid = self._writer.register_schema(typename, "ros2msg", text.encode())
            cid = self._writer.register_channel(
                channel_topic(topic),
                "cdr",
                sid,
                {"offered_qos_profiles": QOS, "topic_type_hash": type_hash},
            )
            self._channels[topic] = cid
        return cid

    def write(self, topic: str, payload: bytes, attachment: bytes | None, recv_ns: int) -> None:
        if not messages.known_topic(topic):
            self.stats.unknown_topic += 1
            return
        seq, sent_ns = 0, recv_ns
        if attachment is not None and len(attachment) == messages.ATTACHMENT.size:
            env = messages.Envelope.unpack(topic, attachment)
            seq, sent_ns = env.seq, env.sent_ns
        if topic == "sensors/depth" and self.depth_gap_ns:
            last = self._last_depth_ns
            if last is not None and 0 <= recv_ns - last < self.depth_gap_ns:
                self.stats.depth_skipped += 1
                return
            self._last_depth_ns = recv_ns
        if self._writer is None:
            self._open(recv_ns)
        elif (self.split_bytes and self.file_bytes() >= self.split_bytes) or (
            self.split_ns and recv_ns - self._file_start_ns >= self.split_ns
        ):
            self._close()
            self._index += 1
            self._open(recv_ns)
            self._keep_within_budget()
        assert self._writer is not None
        self._writer.add_message(
            self._channel(topic),
            log_time=recv_ns,
            data=payload,
            publish_time=sent_ns,
            sequence=seq & 0xFFFFFFFF,
        )
        self.stats.recorded += 1
        self.stats.bytes += len(payload)

    def file_bytes(self) -> int:
        """The open part's size on disk (with what is buffered for it)."""
        return self._stream.tell() if self._stream is not None else 0

    def _keep_within_budget(self) -> None:
        """At a new part: remove the oldest while the rest leave less room than a part takes,
        so that with the new part full the recording is still within its budget."""
        if not self.budget_bytes:
            return
        live = [f for f in self.stats.files if f not in self.stats.removed]
        while len(live) > 1 and self.stats.disk_bytes() > self.budget_bytes - self.split_bytes:
            oldest = live.pop(0)
            size = 0
            with contextlib.suppress(OSError):
                size = os.path.getsize(oldest)
                os.remove(oldest)
            self.stats.removed.append(oldest)
            self.log(
                f"recording budget {self.budget_bytes / 1e6:.0f} MB reached: removed the oldest"
                f" part {oldest} ({size / 1e6:.1f} MB)"
            )

    def flush(self) -> None:
        """Close the open chunk and push it to the file: what a SIGKILL cannot take."""
        if self._writer is not None and self._stream is not None:
            self._writer.flush()
            os.fsync(self._stream.fileno())

    def _close(self) -> None:
        if self._writer is not None:
            self._writer.finish()
        if self._stream is not None:
            self._stream.close()
        self._writer = None
        self._stream = None

    def close(self) -> None:
        self._close()


@dataclass
class RecoverResult:
    messages: int
    chunks: int
    output: str
    truncated: bool


def recover(path: str | Path, output: str | Path | None = None) -> RecoverResult:
    """Rewrite every complete record of a (possibly cut-off) MCAP file into a whole file."""
    src = Path(path)
    out = Path(output) if output else src.with_name(src.stem + ".recovered" + src.suffix)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    count = 0
    chunks = 0
    truncated = False
    with open(src, "rb") as f, open(out, "wb") as g:
        w = Writer(g)
        w.start(profile="ros2", library="forcefield recover")
        sid_map: dict[int, int] = {}
        cid_map: dict[int, int] = {}
        try:
            for rec in StreamReader(f, emit_chunks=False).records:
                if isinstance(rec, Schema) and rec.id not in schemas:
                    schemas[rec.id] = rec
                    sid_map[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel) and rec.id not in channels:
                    channels[rec.id] = rec
                    cid_map[rec.id] = w.register_channel(
                        rec.topic, rec.message_encoding, sid_map.get(rec.schema_id, 0), rec.metadata
                    )
                elif isinstance(rec, Message) and rec.channel_id in cid_map:
                    w.add_message(
                        cid_map[rec.channel_id],
                        rec.log_time,
                        rec.data,
                        rec.publish_time,
                        rec.sequence,
                    )
                    count += 1
        except Exception:  # noqa: BLE001 - a cut-off file ends in a partial record
            truncated = True
        w.finish()
    return RecoverResult(count, chunks, str(out), truncated)
