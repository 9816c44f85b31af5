"""`forcefield replay`: a recording back on the bus, and the stack's answer compared with it.

The regression test records a short drive of the whole stack (sim, perception, arbiter,
motor, virtual driver), replays its sensors, joystick and motor state into a fresh
perception and arbiter, and compares the new arbiter commands with the recorded ones at
the same recording time.
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.record.writer import McapSink
from shared import messages
from shared.bus import topic_of
from shared.recording import (
    DEFAULT_TOPICS,
    Clock,
    Recording,
    RecordingError,
    prefetched,
    restamp,
    restamp_ns,
    select_topics,
)
from shared.types import JoystickDemand
from tests.procs import REPO, Stack
from tests.timing import RERUN_TIMING, margin

RECORD_S = 6.0
WHEEL_TOL = 0.05  # m/s, damped wheel demand, new vs recorded
FORCE_TOL = 0.05  # field force per quadrant (0..1), new vs recorded
WITHIN = 0.90  # fraction of commands that must agree
ALIGN_NS = 25_000_000  # "the same time": within one joystick period and a bit

# --- the pure parts -----------------------------------------------------------------


def test_clock_maps_recording_time_to_replay_time_and_back() -> None:
    # log0 = 10 s is due at wall0 = 100 s; at rate 2, log 13 s is 3 s / 2 = 1.5 s later:
    # due 101.5 s; and wall 101.5 s replays log 13 s.
    c = Clock(10_000_000_000, 100_000_000_000, 2.0)
    assert c.due_ns(13_000_000_000) == 101_500_000_000
    assert c.log_ns(101_500_000_000) == 13_000_000_000
    assert Clock(5, 7).due_ns(5) == 7


def test_restamp_keeps_the_recorded_age() -> None:
    # stamped 5.000 s, received by the recorder at 5.002 s (2 ms old); replayed at
    # now = 100 s, it must be stamped 99.998 s so that it is again 2 ms old.
    assert restamp_ns(5_000_000_000, 5_002_000_000, 100_000_000_000) == 99_998_000_000
    payload = messages.encode(
        "joystick", messages.joy(JoystickDemand(0.4, -0.2, source="pad"), 5_000_000_000)
    )
    out = messages.decode("joystick", restamp("joystick", payload, 5_002_000_000, 10**11))
    assert messages.stamp_ns(out) == 99_998_000_000
    assert out.header.frame_id == "pad"
    assert list(out.axes) == pytest.approx([-0.2, 0.4])
    with pytest.raises(messages.DecodeError):
        restamp("joystick", b"\x00\x01garbage", 0, 0)


def test_topic_selection() -> None:
    assert select_topics(None) == DEFAULT_TOPICS
    assert "arbiter/command" not in DEFAULT_TOPICS and "motor/command" not in DEFAULT_TOPICS
    assert select_topics(["sensors/*,joystick", "/motor/state"]) == (
        "sensors/depth",
        "sensors/camera_info",
        "sensors/scan",
        "joystick",
        "motor/state",
    )
    with pytest.raises(ValueError, match="no such topic"):
        select_topics(["sensors/lidar"])


def _joy_bytes(i: int) -> bytes:
    return messages.encode("joystick", messages.joy(JoystickDemand(0.0, i / 1000.0), i))


def _write(path: Path, log_times: list[int], topic: str = "joystick") -> None:
    sink = McapSink(path, "t", compression="none")
    for i, t in enumerate(log_times):
        sink.write(topic, _joy_bytes(i), messages.Envelope(i + 1, t).pack(), t)
        if i % 100 == 99:
            sink.flush()  # a chunk per 100 messages, as the recorder closes one every 0.5 s
    sink.close()


@settings(max_examples=15, deadline=None)
@given(st.lists(st.integers(0, 400_000_000), min_size=1, max_size=60))
def test_messages_come_out_in_log_time_order(jitter: list[int]) -> None:
    # 10 ms apart, each received up to 0.4 s late (less than the 0.5 s reorder window)
    import tempfile

    times = [i * 10_000_000 + j for i, j in enumerate(jitter)]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "r.mcap"
        _write(path, times)
        out = list(Recording(path).messages(["joystick"]))
    assert [m.log_ns for m in out] == sorted(times)
    assert sorted(m.seq for m in out) == list(range(1, len(times) + 1))


def test_cut_off_and_foreign_files(tmp_path: Path) -> None:
    whole = tmp_path / "whole.mcap"
    _write(whole, [i * 10_000_000 for i in range(3000)])
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    rec = Recording(cut)
    got = list(rec.messages())
    assert rec.truncated and 0 < len(got) < 3000
    assert [m.seq for m in got] == list(range(1, len(got) + 1))  # a prefix, in order
    assert Recording(whole).info().messages == 3000
    assert not Recording(cut).info().complete
    assert list(Recording(whole).messages(["sensors/scan"])) == []
    (tmp_path / "text.mcap").write_text("hello\n")
    with pytest.raises(RecordingError, match=r"text\.mcap: not an MCAP file"):
        Recording(tmp_path / "text.mcap")
    with pytest.raises(RecordingError, match="cannot read"):
        Recording(tmp_path / "missing.mcap")


def test_prefetched_keeps_order_and_hands_over_errors() -> None:
    stop = threading.Event()
    assert list(prefetched(iter(range(1000)), stop, ahead=8)) == list(range(1000))

    def failing() -> Iterator[int]:
        yield 1
        raise RecordingError("boom")

    with pytest.raises(RecordingError, match="boom"):
        list(prefetched(failing(), stop))


# --- real processes -------------------------------------------------------------------


@dataclass
class Commands:
    log_ns: np.ndarray
    wheels: np.ndarray  # (n, 2) damped left, right
    force: np.ndarray  # (n, 4) per quadrant
    reason: list[str]


def _commands(path: Path) -> Commands:
    rows = [
        (r.log_ns, messages.decode(r.topic, r.payload))
        for r in Recording(path).messages(["arbiter/command"])
    ]
    return Commands(
        np.array([t for t, _ in rows], dtype=np.int64),
        np.array([(c.left, c.right) for _, c in rows]),
        np.array([c.force for _, c in rows], dtype=float),
        [c.reason for _, c in rows],
    )


def _clock(log: str) -> Clock:
    m = re.findall(r"replay clock: log0_ns=(\d+) wall0_ns=(\d+) rate=([\d.]+)", log)
    assert m, log
    log0, wall0, rate = m[-1]
    return Clock(int(log0), int(wall0), float(rate))


def _stop_all(s: Stack, *names: str) -> None:
    """SIGTERM to all at once, then each must exit 0."""
    for n in names:
        s.procs[n].send_signal(signal.SIGTERM)
    for n in names:
        assert s.procs[n].wait(5) == 0, s.log(n)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """~6 s of the doorway, driven by the proficient virtual driver, assisted (the LIDAR sees
    the door frame: the field acts; the desk top is hidden from the default chair)."""
    tmp = tmp_path_factory.mktemp("drive")
    out = tmp / "drive.mcap"
    s = Stack(tmp)
    try:
        s.start("router")
        s.start("record", "--out", str(out), "--set", "depth_hz=0")  # every frame, to compare
        s.start("sim", "--set", "depth_scale=0.5", "--set", "scenario=doorway")
        s.start("perception")
        s.start("arbiter")
        s.start("motor")
        s.start("joystick", "--set", "source=proficient")
        s.wait_alive("record", "sim", "perception", "arbiter", "motor", "joystick")
        time.sleep(RECORD_S)
        _stop_all(s, "joystick", "motor", "arbiter", "perception", "sim")
        _stop_all(s, "record")
    finally:
        s.close()
    return out


@pytest.mark.flaky(**RERUN_TIMING)
def test_replay_reproduces_the_recorded_commands(
    recording: Path, stack: Stack, tmp_path: Path
) -> None:
    out = tmp_path / "again.mcap"
    stack.start("router")
    stack.start("record", "--out", str(out))
    stack.start("perception")
    stack.start("arbiter")
    stack.wait_alive("record", "perception", "arbiter")
    rp = stack.start("replay", str(recording), "--topics", "sensors/*,joystick,motor/state")
    assert rp.wait(30) == 0, stack.log("replay")
    _stop_all(stack, "arbiter", "perception")
    _stop_all(stack, "record")
    clock = _clock(stack.log("replay"))
    old, new = _commands(recording), _commands(out)
    # the new commands on the recording's clock, while the replayed joystick was fresh
    joy = [m.log_ns for m in Recording(recording).messages(["joystick"])]
    t_new = np.array([clock.log_ns(t) for t in new.log_ns])
    sel = (t_new >= joy[0] + 500_000_000) & (t_new <= joy[-1])
    assert sel.sum() > 150  # ~50 commands per second for ~5 s
    # |new - recorded| for every pair; a recorded command "at the same time" is one within
    # ALIGN_NS (or the nearest): which camera frame was the newest when a joystick sample
    # came in differs by one frame between runs, and the field flickers frame to frame
    dt = np.abs(t_new[sel][:, None] - old.log_ns[None, :])
    same_time = dt <= np.maximum(ALIGN_NS, dt.min(axis=1, keepdims=True))
    d_wheels = np.abs(new.wheels[sel][:, None, :] - old.wheels[None, :, :]).max(axis=2)
    d_force = np.abs(new.force[sel][:, None, :] - old.force[None, :, :]).max(axis=2)
    nearest = dt.argmin(axis=1)
    rows = np.arange(len(nearest))
    strict = d_wheels[rows, nearest]
    d_wheels = np.where(same_time, d_wheels, np.inf).min(axis=1)
    d_force = np.where(same_time, d_force, np.inf).min(axis=1)
    # the drive must have exercised the field, or agreeing would prove little
    assert (old.force[nearest].max(axis=1) > 0.2).mean() > 0.2
    within_wheels = (d_wheels <= WHEEL_TOL).mean()
    within_force = (d_force <= FORCE_TOL).mean()
    late = []  # replayed message received - due (the recorded log time on the replay clock)
    for topic in ("joystick", "sensors/depth", "motor/state"):
        orig = list(Recording(recording).messages([topic]))
        for m in Recording(out).messages([topic]):
            late.append(m.log_ns - clock.due_ns(orig[m.seq - 1].log_ns))
    print(
        f"replay regression: {sel.sum()} commands; wheels within {WHEEL_TOL} m/s:"
        f" {within_wheels:.1%} (median {np.median(d_wheels):.4f}, p95"
        f" {np.percentile(d_wheels, 95):.4f}); force within {FORCE_TOL}: {within_force:.1%};"
        f" nearest only: {(strict <= WHEEL_TOL).mean():.1%} (median {np.median(strict):.4f},"
        f" p95 {np.percentile(strict, 95):.4f}); received - due: median"
        f" {np.median(late) / 1e6:.2f} ms, p99 {np.percentile(late, 99) / 1e6:.2f} ms"
    )
    # how many replayed commands line up with the recorded ones depends on when each
    # replayed sample reaches the arbiter: on a loaded machine 87.5 % once (timing margins)
    margin(within_wheels >= WITHIN, f"wheels within {WHEEL_TOL}: {within_wheels:.1%}")
    margin(within_force >= WITHIN, f"force within {FORCE_TOL}: {within_force:.1%}")
    # paced, not poured out: each message arrives about when it is due (sent at once, most
    # would arrive seconds early)
    assert np.percentile(np.abs(late), 90) < 100e6


def _listen(stack: Stack) -> list[tuple[str, int, bytes, int]]:
    """Every sample on the chair's keys: (topic, receive time, payload, sequence number)."""
    got: list[tuple[str, int, bytes, int]] = []

    def on_sample(s) -> None:  # noqa: ANN001
        att = s.attachment.to_bytes() if s.attachment is not None else None
        seq = messages.Envelope.unpack("", att).seq
        got.append(
            (topic_of(stack.chair_id, str(s.key_expr)), time.time_ns(), s.payload.to_bytes(), seq)
        )

    stack.client().declare_subscriber(stack.key("**"), on_sample)
    return got


def test_rate_2_takes_half_the_time_topics_filter_and_a_cut_off_file_plays(
    recording: Path, stack: Stack, tmp_path: Path
) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(recording.read_bytes()[: int(recording.stat().st_size * 0.45)])
    topics = ["joystick", "sensors/scan"]
    orig = list(Recording(cut).messages(topics))
    stack.start("router")
    got = _listen(stack)
    rp = stack.start("replay", str(cut), "--rate", "2", "--topics", ",".join(topics))
    assert rp.wait(30) == 0, stack.log("replay")
    time.sleep(0.2)
    assert {g[0] for g in got} == set(topics)
    assert len(got) >= 0.9 * len(orig)
    span_orig = orig[-1].log_ns - orig[0].log_ns
    span_new = got[-1][1] - got[0][1]
    assert 0.4 < span_new / span_orig < 0.65, (span_new, span_orig)
    assert "cut off" in stack.log("replay")


@pytest.fixture
def short_drive(recording: Path, tmp_path: Path) -> Path:
    """0.5 s of the recording's joystick samples while the chair was being driven."""
    path = tmp_path / "joy.mcap"
    joy = [
        m
        for m in Recording(recording).messages(["joystick"])
        if messages.decode("joystick", m.payload).axes[1] > 0.3
    ][:25]
    assert len(joy) == 25
    sink = McapSink(path, "t")
    for m in joy:
        sink.write("joystick", m.payload, m.attachment, m.log_ns)
    sink.close()
    return path


def test_loop_replays_again_until_sigterm(short_drive: Path, stack: Stack) -> None:
    stack.start("router")
    got = _listen(stack)
    rp = stack.start("replay", str(short_drive), "--loop", "--rate", "4")
    deadline = time.monotonic() + 20
    while len(got) < 60 and time.monotonic() < deadline and rp.poll() is None:
        time.sleep(0.05)
    assert len(got) >= 60, stack.log("replay")  # 25 per pass: the third pass has begun
    assert stack.stop("replay") == 0
    # sequence numbers go on rising across passes (a SequenceGuard takes every pass) and
    # the stamps are fresh in every pass: the third is stamped after the first
    seqs = [g[3] for g in got]
    assert seqs == sorted(set(seqs))
    stamps = [messages.stamp_ns(messages.decode("joystick", g[2])) for g in got]
    assert min(stamps[50:60]) > max(stamps[:25])


def test_joystick_gateway_replays_a_recording_with_fresh_stamps(
    short_drive: Path, stack: Stack
) -> None:
    recorded = [messages.decode("joystick", m.payload) for m in Recording(short_drive).messages()]
    stack.start("router")
    got = _listen(stack)
    stack.start("joystick", "--set", f"source=replay:{short_drive}")
    deadline = time.monotonic() + 20
    while len(got) < len(recorded) + 10 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert stack.stop("joystick") == 0
    msgs = [(g[1], messages.decode("joystick", g[2])) for g in got]
    neutral_source = f"replay:{short_drive}"
    replayed = [(t, m) for t, m in msgs if m.header.frame_id != neutral_source]
    after = [m for _, m in msgs if m.header.frame_id == neutral_source]
    assert [list(m.axes) for _, m in replayed] == [list(m.axes) for m in recorded]
    ages = [recv - messages.stamp_ns(m) for recv, m in replayed]
    assert max(ages) < 100e6  # fresh: the arbiter drops a joystick older than 150 ms
    # after the end, neutral: a replay that ran out must not hold the last demand
    assert after and all(list(m.axes[:2]) == [0.0, 0.0] for m in after)
    assert "end of" in stack.log("joystick")


def test_a_file_that_is_not_a_recording_is_a_clear_error(tmp_path: Path) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    cases = {text: "not an MCAP file", junk: "not a readable MCAP", tmp_path / "no.mcap": "cannot"}
    procs = {
        p: subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "replay", str(p)],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for p in cases
    }
    for path, proc in procs.items():
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 1, err
        assert str(path) in err and cases[path] in err, err
        assert "Traceback" not in err
