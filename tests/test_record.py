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
from tests.samples import legs_field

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
    # the log gives the file's real size on disk, not the bytes as sent
    line = next(x for x in stack.log("record").splitlines() if "MB on disk" in x)
    logged = float(line.split(": ", 2)[-1].split(" MB on disk")[0].split()[-1])
    assert logged == pytest.approx(out.stat().st_size / 1e6, abs=0.05), line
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
            "tools.cli",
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


def _one_of_each(now: int) -> dict:
    import numpy as np

    from shared.config import load_chair
    from shared.types import JoystickDemand, Motion, Pose2D
    from tools.bench_arbiter import corridor_layers

    chair = load_chair()
    cam = chair.depth
    lay = corridor_layers(chair)
    odo = messages.odometry(now, Pose2D(1.0, 2.0, 0.5), Motion(0.3, 0.1))
    t = messages.typestore().types
    lf = legs_field(0.5)
    return {
        "joystick": messages.joy(JoystickDemand(0.3, 0.1), now),
        "sensors/depth": messages.depth_image_msg(now, np.full((48, 64), 2000, np.uint16)),
        "sensors/camera_info": messages.camera_info_msg(
            now, 64, 48, cam.fx / 10, cam.fy / 10, 31.5, 23.5
        ),
        "sensors/scan": messages.scan_msg(
            now, np.full(720, 3.0, np.float32), -3.14159, 0.008727, 0.08, 10.0, 0.05
        ),
        "motor/state": odo,
        "sim/truth": odo,
        "motor/command": messages.wheel_demand_msg(now, 0.3, 0.3, "drive"),
        "arbiter/command": messages.wheel_command_msg(
            now, "dlaff3d", JoystickDemand(0.3, 0.0), 0.3, 0.3, 0.2, 0.2, (0.1, 0, 0, 0), ""
        ),
        "arbiter/field": messages.field_msg(now, "dlaff3d", 2.0, 1.0, (0.1, 0, 0, 0), lf),
        "perception/layers": messages.layers_msg(
            type(lay)(now, lay.angle_min, lay.angle_increment, lay.layers)
        ),
        "sim/events": messages.sim_event_msg(
            now, "collision", 1.0, "legs", "wall", "front", True, 1.0, 2.0
        ),
        "clock": messages.new(
            "rosgraph_msgs/msg/Clock", clock=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0)
        ),
    }


def test_rerun_reads_and_decodes_every_channel(stack: Stack, tmp_path: Path) -> None:
    from shared.messages import Envelope

    out = tmp_path / "all.mcap"
    stack.start("router")
    stack.start("record", "--out", str(out), "--set", "depth_hz=0")  # 3 depth frames in 0.1 s
    stack.wait_alive("record")
    time.sleep(0.5)
    for i in range(3):
        for topic, msg in _one_of_each(time.time_ns()).items():
            stack.client().put(
                stack.key(topic),
                messages.encode(topic, msg),
                attachment=Envelope(i + 1, time.time_ns(), b"t" * 16).pack(),
            )
        time.sleep(0.05)
    time.sleep(0.5)
    assert stack.stop("record") == 0
    counts, _ = _read(out)
    assert set(counts) == {"/" + t for t in messages.TOPICS}
    assert all(n == 3 for n in counts.values()), counts
    info = subprocess.run(
        [RERUN, "mcap", "info", str(out)], capture_output=True, text=True, timeout=60
    )
    assert info.returncode == 0
    for t in messages.TOPICS:
        assert f"/{t} " in info.stdout, t
    conv = subprocess.run(
        [
            RERUN,
            "mcap",
            "convert",
            "-d",
            "ros2_reflection",
            "-d",
            "ros2msg",
            "--disable-raw-fallback",
            str(out),
            "-o",
            str(tmp_path / "all.rrd"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert conv.returncode == 0, conv.stderr
    for t in messages.TOPICS:  # decoded from the ros2msg schemas alone, no raw fallback
        assert f"/{t}," in conv.stderr or f"/{t}/" in conv.stderr, (t, conv.stderr[-2000:])


def _depth(now: int) -> bytes:
    import numpy as np

    rng = np.random.default_rng(now % 1000)
    img = rng.integers(0, 65535, size=(240, 320), dtype=np.uint16)  # does not compress
    return messages.encode("sensors/depth", messages.depth_image_msg(now, img))


def test_depth_is_kept_at_depth_hz_and_everything_else_whole(tmp_path: Path) -> None:
    from services.record.writer import McapSink
    from shared.types import JoystickDemand

    out = tmp_path / "rate.mcap"
    sink = McapSink(out, "c", depth_hz=10.0)
    t0 = 1_000_000_000_000
    for i in range(90):  # 3 s of a 30 Hz camera, 2 ms of jitter
        t = t0 + i * 33_333_333 + (i % 3) * 2_000_000
        sink.write("sensors/depth", _depth(t), None, t)
        sink.write(
            "joystick", messages.encode("joystick", messages.joy(JoystickDemand(0, 0), t)), None, t
        )
    sink.close()
    counts, _ = _read(out)
    assert counts["/joystick"] == 90
    assert counts["/sensors/depth"] == 30, "every third frame of 30 Hz at depth_hz=10"
    assert sink.stats.depth_skipped == 60
    sink = McapSink(tmp_path / "all.mcap", "c", depth_hz=0.0)
    for i in range(9):
        sink.write("sensors/depth", _depth(t0 + i * 33_333_333), None, t0 + i * 33_333_333)
    sink.close()
    assert _read(tmp_path / "all.mcap")[0]["/sensors/depth"] == 9


def test_a_budget_keeps_the_recording_within_it_by_removing_the_oldest_parts(
    tmp_path: Path,
) -> None:
    from services.record.writer import McapSink

    said: list[str] = []
    out = tmp_path / "long.mcap"
    budget = 3_000_000
    sink = McapSink(out, "c", budget_bytes=budget, compression="none", log=said.append)
    assert sink.split_bytes == 1_000_000, "parts of a tenth of the budget, at least 1 MB"
    t0 = 1_000_000_000_000
    peak = 0
    for i in range(70):  # 70 frames of 154 kB: about 10.8 MB, more than three budgets
        t = t0 + i * 100_000_000
        sink.write("sensors/depth", _depth(t), None, t)
        sink.flush()
        peak = max(peak, sink.stats.disk_bytes())
    sink.close()
    kept = [Path(f) for f in sink.stats.files if f not in sink.stats.removed]
    assert sink.stats.removed and all(not Path(f).exists() for f in sink.stats.removed)
    assert all(p.exists() for p in kept) and len(kept) >= 2
    assert peak <= budget * 1.1, f"{peak} bytes on disk at most, budget {budget}"
    assert sum(p.stat().st_size for p in kept) <= budget * 1.1
    # what is left is the newest stretch, whole and readable
    seen = sum(_read(p)[0]["/sensors/depth"] for p in kept)
    assert 10 <= seen < 70
    assert said and "removed the oldest part" in said[0] and str(out) in said[0]
