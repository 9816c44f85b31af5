"""Writing the bus to MCAP: the bytes as received, with their ros2msg schemas.

The ROS 2 profile of MCAP: schema encoding `ros2msg`, message encoding `cdr`, topic
names `/<topic>`, channel metadata `offered_qos_profiles`, so that Foxglove and
`rerun mcap` read the files. Chunks are closed at least every `flush_s` (default
0.5 s), so a SIGKILL loses at most the open chunk; `recover()` rewrites the complete
chunks of a cut-off file into a whole one. Files split by size or duration.
"""

from __future__ import annotations

import os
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
    bytes: int = 0
    files: list[str] = field(default_factory=list)
    error: str = ""


class McapSink:
    """One recording, possibly split into several files: `<stem>.mcap`, `<stem>-001.mcap`..."""

    def __init__(
        self,
        path: str | Path,
        chair_id: str,
        split_bytes: int = 0,
        split_s: float = 0.0,
        compression: str = "zstd",
    ) -> None:
        self.base = Path(path)
        self.chair_id = chair_id
        self.split_bytes = split_bytes
        self.split_ns = int(split_s * 1e9)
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
        self._file_bytes = 0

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
        self._file_bytes = 0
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
        if self._writer is None:
            self._open(recv_ns)
        elif (self.split_bytes and self._file_bytes >= self.split_bytes) or (
            self.split_ns and recv_ns - self._file_start_ns >= self.split_ns
        ):
            self._close()
            self._index += 1
            self._open(recv_ns)
        assert self._writer is not None
        self._writer.add_message(
            self._channel(topic),
            log_time=recv_ns,
            data=payload,
            publish_time=sent_ns,
            sequence=seq & 0xFFFFFFFF,
        )
        self._file_bytes += len(payload)
        self.stats.recorded += 1
        self.stats.bytes += len(payload)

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
