"""What the fault tests share: a driving stack, a fake serial bridge, an observer, the contract.

The stack drives straight ahead on an open floor at joystick speed 0.3 (0.36 m/s, 0.3 of
drive.max_speed 1.2) fed through a real `forcefield joystick` on a pty, so every link of the
chain is a real process: joystick -> arbiter (dlaff3d) -> motor -> sim, with perception
turning the sim's depth and LIDAR into layers, and the recorder on the side.

The observer records every sample it sees as a `Seen` row; the contract checks run on
those rows, using the stamps the services themselves put on what they published.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import signal
import threading
import time
import tty
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import zenoh

from services.arbiter.dlaff import ArbiterParams
from services.motor.core import MotorParams
from shared import bridge, messages
from shared.bus import key
from shared.config import load_chair
from shared.messages import DecodeError, Envelope
from tests.procs import Stack
from tests.timing import margin

CHAIR = load_chair()  # the default chair, which every service here runs with
SPEED = 0.3  # joystick speed axis: 0.3 * max_speed 1.2 = 0.36 m/s on both wheels
V_DRIVE = round(SPEED * CHAIR.drive.max_speed, 6)  # m/s
DECEL = CHAIR.drive.decel  # m/s^2, the ramp of every stop
MOTOR_LAG_S = CHAIR.drive.motor_lag  # the sim's motor model
JOYSTICK_TIMEOUT_S = ArbiterParams().joystick_timeout  # 150 ms
PERCEPTION_TIMEOUT_S = ArbiterParams().perception_timeout  # 200 ms
COMMAND_TIMEOUT_S = MotorParams().command_timeout  # 150 ms, and SimParams.command_timeout
PERIOD_S = 0.02  # the motor's and the arbiter's loop period
FUTURE_S = MotorParams().future_tolerance  # 50 ms, the same everywhere
WATCHED = (
    "joystick",
    "perception/layers",
    "arbiter/command",
    "motor/command",
    "sim/truth",
)
OPEN_FLOOR = """\
name: open-floor
description: 400 m of empty floor, for driving straight ahead while things fail.
world: {size: [400.0, 40.0], walls: false}
obstacles: []
start: [1.0, 0.0, 0.0]
route: [[1.0, 0.0], [399.0, 0.0]]
goal: {center: [399.0, 0.0], radius: 0.5}
time_limit: 100000
"""


def open_floor(tmp: Path) -> Path:
    p = tmp / "open-floor.yaml"
    p.write_text(OPEN_FLOOR)
    return p


# ---------------------------------------------------------------- the serial bridge


class PtyBridge:
    """The chair controller's bridge module on a pty, streaming JOYSTICK frames at 50 Hz.

    `speed` is the stick's forward deflection; `garbage` bytes go out between frames;
    `unplug()` closes both ends (the adapter pulled), `plug()` makes a new pty under the
    same path (udev's stable name). Writes never block: a full buffer drops bytes.
    """

    def __init__(self, path: Path, rate_hz: float = 50.0) -> None:
        self.path = path
        self.rate_hz = rate_hz
        self.speed = SPEED
        self.garbage = b""
        self.streaming = True
        self.master: int | None = None
        self.slave: int | None = None
        self.written = 0
        self._seq = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.plug()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def plug(self) -> None:
        with self._lock:
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            link = self.path.with_suffix(".new")
            link.unlink(missing_ok=True)
            link.symlink_to(os.ttyname(slave))
            os.replace(link, self.path)
            self.master, self.slave = master, slave

    def unplug(self) -> None:
        with self._lock:
            for fd in (self.master, self.slave):
                if fd is not None:
                    os.close(fd)
            self.master = self.slave = None

    def write(self, data: bytes) -> None:
        with self._lock:
            if self.master is None:
                return
            with contextlib.suppress(BlockingIOError, OSError):
                self.written += os.write(self.master, data)

    def read(self) -> bytes:
        with self._lock:
            if self.master is None:
                return b""
            try:
                return os.read(self.master, 65536)
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EIO):
                    return b""
                raise

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        nxt = time.monotonic()
        while not self._stop.is_set():
            if self.streaming:
                self._seq = (self._seq + 1) & 0xFFFF
                frame = bridge.encode_joystick(self._seq, 0.0, self.speed)
                self.write(self.garbage + frame)
            nxt += period
            self._stop.wait(max(0.0, nxt - time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.unplug()


# ---------------------------------------------------------------- the observer


@dataclass
class Seen:
    """One sample as the observer saw it (stamps in ns, wheel speeds in m/s)."""

    topic: str
    recv_ns: int
    stamp_ns: int
    seq: int
    source: str
    left: float = 0.0
    right: float = 0.0
    state: str = ""  # motor/command: drive, watchdog, stopped; arbiter/command: reason
    value: float = 0.0  # joystick: speed axis; sim/truth: forward speed v
    x: float = 0.0  # sim/truth: position along the floor (m)

    @property
    def moving(self) -> bool:
        return abs(self.left) + abs(self.right) > 1e-9


def seen_from(topic: str, payload: bytes, att: bytes | None, recv_ns: int) -> Seen | None:
    try:
        env = Envelope.unpack(topic, att)
        msg = messages.decode(topic, payload)
    except DecodeError:
        return None
    s = Seen(topic, recv_ns, messages.stamp_ns(msg), env.seq, env.source.hex())
    if topic == "arbiter/command":
        s.left, s.right, s.state = float(msg.left), float(msg.right), msg.reason
    elif topic == "motor/command":
        s.left, s.right, s.state = float(msg.left), float(msg.right), msg.state
    elif topic == "joystick":
        s.value = float(msg.axes[1])
    elif topic == "sim/truth":
        s.value = float(msg.twist.twist.linear.x)
        s.x = float(msg.pose.pose.position.x)
    return s


class Observer:
    """Every sample on the watched topics, from its own Zenoh session."""

    def __init__(self, session: zenoh.Session, chair_id: str, topics: Iterable[str] = WATCHED):
        self.rows: list[Seen] = []
        self._lock = threading.Lock()
        self._subs = [
            session.declare_subscriber(key(chair_id, t), self._callback(t)) for t in topics
        ]

    def _callback(self, topic: str) -> Callable[[zenoh.Sample], None]:
        def on(sample: zenoh.Sample) -> None:
            att = sample.attachment.to_bytes() if sample.attachment is not None else None
            s = seen_from(topic, sample.payload.to_bytes(), att, time.time_ns())
            if s is not None:
                with self._lock:
                    self.rows.append(s)

        return on

    def snapshot(self) -> list[Seen]:
        with self._lock:
            return list(self.rows)

    def clear(self) -> None:
        """Forget what was seen (after an injection, whose samples would confuse the checks)."""
        with self._lock:
            self.rows.clear()

    def close(self) -> None:
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()


def rows_of(rows: Iterable[Seen], topic: str, after_ns: int = 0) -> list[Seen]:
    return sorted((r for r in rows if r.topic == topic and r.stamp_ns >= after_ns), key=_stamp)


def received(rows: Iterable[Seen], topic: str, after_ns: int) -> list[Seen]:
    """Rows that arrived after `after_ns`, in arrival order (whatever their stamps say)."""
    return sorted((r for r in rows if r.topic == topic and r.recv_ns >= after_ns), key=_recv)


def _recv(r: Seen) -> int:
    return r.recv_ns


def _stamp(r: Seen) -> int:
    return r.stamp_ns


def load_rows(path: Path) -> list[Seen]:
    """Rows written by `python -m tests.faults.observe` (one JSON object a line)."""
    out = []
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            out.append(Seen(**json.loads(line)))
    return out


def dump_row(s: Seen) -> str:
    return json.dumps(asdict(s))


# ---------------------------------------------------------------- the contract


def unsafe_arbiter_commands(
    rows: list[Seen], assisted: bool = True, slack_s: float = 0.0
) -> list[str]:
    """Moving arbiter commands without a fresh joystick (150 ms) or fresh layers (200 ms).

    The arbiter may act only on inputs it has; the observer sees every input through the
    same router, so a moving command at stamp T needs a joystick sample stamped within
    [T - 150 ms, T + 50 ms] and (assisted) layers within [T - 200 ms, T + 50 ms].
    """
    joy = [r.stamp_ns for r in rows_of(rows, "joystick")]
    lay = [r.stamp_ns for r in rows_of(rows, "perception/layers")]
    bad = []
    for c in rows_of(rows, "arbiter/command"):
        if not c.moving:
            continue
        t = c.stamp_ns
        if not _has(joy, t - int((JOYSTICK_TIMEOUT_S + slack_s) * 1e9), t + int(FUTURE_S * 1e9)):
            bad.append(f"arbiter moved at {t} with no joystick sample within 150 ms")
        elif assisted and not _has(
            lay, t - int((PERCEPTION_TIMEOUT_S + slack_s) * 1e9), t + int(FUTURE_S * 1e9)
        ):
            bad.append(f"arbiter moved at {t} with no layers within 200 ms")
    return bad


def rising_after(rows: list[Seen], t0_ns: int, until_ns: int | None = None) -> list[str]:
    """Motor outputs that rise after the last valid input at t0 (until `until_ns`): without
    a fresh input the chain may only hold, then ramp down. By the driver's own stamps, so a
    stalled machine cannot make this fail or pass. Only the driver that was running at t0
    counts (its source id): a sample a test put itself, stamped ahead, is not its output."""
    out = rows_of(rows, "motor/command")
    before = [r for r in out if r.stamp_ns <= t0_ns]
    if not before:
        return []
    source = before[-1].source
    bad = []
    prev = None
    for r in out:
        if r.stamp_ns <= t0_ns or r.source != source:
            continue
        if until_ns is not None and r.stamp_ns > until_ns:
            break
        v = max(abs(r.left), abs(r.right))
        if prev is not None and v > prev + 1e-6:
            bad.append(f"motor output rose from {prev:.3f} to {v:.3f} at {r.stamp_ns} ({r.state})")
        prev = v
    return bad


def unsafe_motor_outputs(rows: list[Seen], slack_s: float = 0.0) -> list[str]:
    """Motor outputs in `drive` (following a command) with no arbiter command in 150 ms."""
    cmds = [r.stamp_ns for r in rows_of(rows, "arbiter/command")]
    bad = []
    for m in rows_of(rows, "motor/command"):
        if m.state != "drive":
            continue
        lo = m.stamp_ns - int((COMMAND_TIMEOUT_S + slack_s) * 1e9)
        if not _has(cmds, lo, m.stamp_ns + int(FUTURE_S * 1e9)):
            bad.append(f"motor followed a command older than 150 ms at {m.stamp_ns}")
    return bad


def _has(stamps: list[int], lo: int, hi: int) -> bool:
    import bisect

    i = bisect.bisect_left(stamps, lo)
    return i < len(stamps) and stamps[i] <= hi


@dataclass(frozen=True)
class StopFigures:
    """After the last valid input at t0: when the output stopped following it, and was zero."""

    speed: float  # m/s, the output at t0
    ramp_ms: float  # t0 -> the first output below the one before it (the ramp begins)
    zero_ms: float  # t0 -> the first output exactly zero (NaN: never in the window)


def motor_stop(rows: list[Seen], t0_ns: int) -> StopFigures:
    """From the motor/command stream: the driver's own stamps on its ramped output."""
    out = rows_of(rows, "motor/command")
    before = [r for r in out if r.stamp_ns <= t0_ns]
    after = [r for r in out if r.stamp_ns > t0_ns]
    speed = (before[-1].left + before[-1].right) / 2 if before else float("nan")
    prev = speed
    ramp = zero = float("nan")
    for r in after:
        v = (r.left + r.right) / 2
        if ramp != ramp and v < prev - 1e-6:
            ramp = (r.stamp_ns - t0_ns) / 1e6
        if v == 0.0 and r.left == 0.0 and r.right == 0.0:
            zero = (r.stamp_ns - t0_ns) / 1e6
            break
        prev = v
    return StopFigures(speed, ramp, zero)


def wheels_stop(rows: list[Seen], t0_ns: int, still: float = 0.005) -> StopFigures:
    """From sim/truth: the sim's wheels, when the motor driver itself is gone."""
    out = rows_of(rows, "sim/truth")
    before = [r for r in out if r.stamp_ns <= t0_ns]
    speed = before[-1].value if before else float("nan")
    ramp = zero = float("nan")
    peak = speed
    for r in (r for r in out if r.stamp_ns > t0_ns):
        if ramp != ramp and r.value < peak - 0.01:
            ramp = (r.stamp_ns - t0_ns) / 1e6
        peak = max(peak, r.value)
        if abs(r.value) < still:
            zero = (r.stamp_ns - t0_ns) / 1e6
            break
    return StopFigures(speed, ramp, zero)


# ---------------------------------------------------------------- the driving stack


class DriveStack:
    """router, sim, perception, arbiter, motor, joystick (serial pty), record: all real."""

    SERVICES = ("router", "sim", "perception", "arbiter", "motor", "joystick", "record")

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.stack = Stack(tmp)
        self.bridge = PtyBridge(tmp / "ttyJOY")
        self.scenario = open_floor(tmp)
        self.observer: Observer | None = None
        self.via: dict[str, str] = {}

    def args(self, name: str) -> list[str]:
        return {
            "router": [],
            "sim": [
                "--set",
                f"scenario={self.scenario}",
                "--set",
                "depth_scale=0.25",
                "--set",
                "noise=false",
            ],
            "perception": [],
            "arbiter": ["--set", "mode=dlaff3d"],
            "motor": ["--set", "output=sim"],
            "joystick": ["--set", f"source=serial:{self.bridge.path}"],
            "record": ["--out", str(self.tmp / "run.mcap"), "--set", "flush_s=0.2"],
        }[name]

    def start(self, name: str) -> None:
        """Start `name` connected to the router, or to `self.via[name]` (a proxy) if set."""
        endpoint = self.stack.endpoint
        self.stack.endpoint = self.via.get(name, endpoint)
        try:
            self.stack.start(name, *self.args(name))
        finally:
            self.stack.endpoint = endpoint

    def up(self) -> None:
        for name in self.SERVICES:
            self.start(name)
        self.stack.wait_alive(*self.SERVICES, timeout=30)
        self.observer = Observer(self.stack.client(), self.stack.chair_id)

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        p = self.stack.procs[name]
        p.send_signal(sig)
        if sig == signal.SIGKILL:
            p.wait(5)

    def restart(self, name: str) -> None:
        self.start(name)
        self.stack.wait_alive(name, timeout=30)

    def rows(self) -> list[Seen]:
        assert self.observer is not None
        return self.observer.snapshot()

    def wait_driving(self, timeout: float = 30.0, hold_s: float = 0.5) -> None:
        """Until the motor has followed 0.36 m/s commands and the sim moved, for `hold_s`."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            now = time.time_ns()
            recent = received(self.rows(), "motor/command", now - int(hold_s * 1e9))
            truth = received(self.rows(), "sim/truth", now - int(0.2 * 1e9))
            if (
                len(recent) >= hold_s * 40
                and all(r.state == "drive" and abs(r.left - V_DRIVE) < 1e-3 for r in recent)
                and truth
                and truth[-1].value > 0.3
            ):
                return
            for n, p in self.stack.procs.items():
                if p.poll() is not None:
                    raise AssertionError(f"{n} exited with {p.returncode}:\n{self.stack.log(n)}")
            time.sleep(0.1)
        margin(
            False,
            f"not driving at {V_DRIVE} m/s after {timeout} s; last motor commands:"
            f" {rows_of(self.rows(), 'motor/command')[-3:]}",
        )

    def stats(self, service: str) -> dict:
        replies = list(self.stack.client().get(self.stack.key(f"stats/{service}"), timeout=2.0))
        assert replies and replies[0].ok is not None, f"no stats from {service}"
        return json.loads(replies[0].ok.payload.to_bytes())

    def close(self) -> None:
        if self.observer is not None:
            self.observer.close()
        self.stack.close()
        self.bridge.close()
