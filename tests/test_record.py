"""The recorder: the whole bus into MCAP, readable by tools no one here wrote."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from services.record.writer import recover
from shared import messages
from tests.procs import REPO, Stack

RERUN = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")


def _read(path: Path) -> tuple[dict[str, int], dict[str, str]]:
    counts: dict[str, int] = {}
    schemas: dict[str, str] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schemas[channel.topic] = f"{schema.encoding}:{schema.name}:{channel.message_encoding}"
            messages.decode(channel.topic.lstrip("/"), message.data)
    return counts, schemas


def test_recorder_writes_every_topic_with_ros2_schemas(stack: Stack, tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    stack.start("router")
    stack.start("record", "--out", str(out))
    stack.start("arbiter", "--set", "mode=none")
    stack.wait_alive("record", "arbiter")
    time.sleep(1.0)
    assert stack.stop("arbiter") == 0
    assert stack.stop("record") == 0
    counts, schemas = _read(out)
    # the arbiter publishes a command every 20 ms: about 50 in a second
    assert counts["/arbiter/command"] >= 30
    assert schemas["/arbiter/command"] == "ros2msg:forcefield_msgs/msg/WheelCommand:cdr"
    info = subprocess.run(
        [RERUN, "mcap", "info", str(out)], capture_output=True, text=True, timeout=60
    )
    assert info.returncode == 0, info.stderr
    assert "arbiter/command" in info.stdout + info.stderr


def test_sigkill_loses_at_most_the_open_chunk_and_recover_makes_it_whole(
    stack: Stack, tmp_path: Path
) -> None:
    out = tmp_path / "cut.mcap"
    stack.start("router")
    stack.start("record", "--out", str(out), "--set", "flush_s=0.2")
    stack.start("arbiter", "--set", "mode=none")
    stack.wait_alive("record", "arbiter")
    time.sleep(1.5)
    stack.procs["record"].send_signal(signal.SIGKILL)
    stack.procs["record"].wait(5)
    with open(out, "rb") as f, pytest.raises(Exception):  # noqa: B017, PT011
        list(make_reader(f).iter_messages())
    res = recover(out)
    assert res.truncated
    # 1.5 s at 50 Hz = ~75 commands; at most the last 0.2 s chunk (~10) may be lost
    counts, _ = _read(Path(res.output))
    assert counts["/arbiter/command"] >= 50
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "shared.cli",
            "record",
            "--recover",
            str(out),
            "--out",
            str(tmp_path / "again.mcap"),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0 and "recovered" in r.stderr


def test_files_split_by_size(stack: Stack, tmp_path: Path) -> None:
    out = tmp_path / "split.mcap"
    stack.start("router")
    stack.start("record", "--out", str(out), "--set", "split_mb=0.002")
    stack.start("arbiter", "--set", "mode=none")
    stack.wait_alive("record", "arbiter")
    time.sleep(1.5)
    stack.stop("arbiter")
    stack.stop("record")
    parts = sorted(tmp_path.glob("split*.mcap"))
    assert len(parts) >= 2
    total = sum(_read(p)[0].get("/arbiter/command", 0) for p in parts)
    assert total >= 40
