"""Hardware in the loop over serial, with pty pairs: the bridge's frames in, motor frames out.

joystick (serial source) -> arbiter -> motor (serial output) run as real processes; the
test plays the chair controller's bridge module on the master side of two pty pairs,
reached by the services through symlinks (the stable device names udev would give).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
from pathlib import Path

from shared.bridge import FLAG_WATCHDOG, FrameParser, MotorDemandFrame, encode_joystick
from tests.procs import Stack


class Bridge:
    """The bridge module's side of one serial link: a pty master behind a symlink."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.master = -1
        self.plug()

    def plug(self) -> None:
        self.master, slave = os.openpty()
        path = os.ttyname(slave)
        os.close(slave)  # the service opens it by name
        tmp = self.link.with_suffix(".new")
        if tmp.exists() or tmp.is_symlink():
            tmp.unlink()
        tmp.symlink_to(path)
        tmp.replace(self.link)

    def unplug(self) -> None:
        os.close(self.master)
        self.master = -1
        self.link.unlink()

    def write(self, data: bytes) -> None:
        if self.master >= 0:
            with contextlib.suppress(OSError):
                os.write(self.master, data)


class Stick(threading.Thread):
    """Sends JOYSTICK frames at 50 Hz: (x, y) as set, with optional garbage between frames."""

    def __init__(self, bridge: Bridge) -> None:
        super().__init__(daemon=True)
        self.bridge = bridge
        self.y = 0.0
        self.garbage = b""
        self.on = True
        self.stop_flag = threading.Event()

    def run(self) -> None:
        seq = 0
        while not self.stop_flag.is_set():
            if self.on:
                seq = (seq + 1) & 0xFFFF
                self.bridge.write(self.garbage + encode_joystick(seq, 0.0, self.y))
            time.sleep(0.02)


class MotorReader(threading.Thread):
    """Parses MOTOR_DEMAND frames arriving at the bridge, with their arrival times."""

    def __init__(self, bridge: Bridge) -> None:
        super().__init__(daemon=True)
        self.bridge = bridge
        self.parser = FrameParser()
        self.frames: list[tuple[float, MotorDemandFrame]] = []
        self.stop_flag = threading.Event()

    def run(self) -> None:
        import select

        while not self.stop_flag.is_set():
            fd = self.bridge.master
            if fd < 0:
                time.sleep(0.01)
                continue
            try:
                ready, _, _ = select.select([fd], [], [], 0.02)
                data = os.read(fd, 4096) if ready else b""
            except OSError:
                data = b""
            now = time.monotonic()
            for f in self.parser.feed(data):
                if isinstance(f, MotorDemandFrame):
                    self.frames.append((now, f))

    def latest(self) -> MotorDemandFrame | None:
        return self.frames[-1][1] if self.frames else None

    def wait_for(self, cond, timeout: float = 5.0) -> float:  # noqa: ANN001
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            f = self.latest()
            if f is not None and cond(f):
                return time.monotonic()
            time.sleep(0.005)
        raise AssertionError(f"no motor frame met the condition; last {self.latest()}")


def _start(stack: Stack, tmp: Path) -> tuple[Bridge, Bridge, Stick, MotorReader]:
    js, mo = Bridge(tmp / "ttyJOY"), Bridge(tmp / "ttyMOTOR")
    stick, reader = Stick(js), MotorReader(mo)
    stick.start()
    reader.start()
    stack.start("router")
    stack.start("joystick", "--set", f"source=serial:{js.link}")
    stack.start("arbiter", "--set", "mode=none")
    stack.start("motor", "--set", f"output=serial:{mo.link}")
    stack.wait_alive("joystick", "arbiter", "motor")
    return js, mo, stick, reader


def _stats(stack: Stack, service: str) -> dict:
    r = list(stack.client().get(stack.key(f"stats/{service}"), timeout=2.0))
    return json.loads(r[0].ok.payload.to_bytes())


def test_frames_in_motor_frames_out_through_real_processes(stack: Stack, tmp_path: Path) -> None:
    js, mo, stick, reader = _start(stack, tmp_path)
    try:
        stick.y = 0.5  # half speed ahead: v = 0.5 * 1.2 = 0.6 m/s on both wheels (mode none)
        reader.wait_for(lambda f: abs(f.left - 0.6) < 0.002 and abs(f.right - 0.6) < 0.002)
        # garbage and a frame with a bad CRC between good frames: still driving, all counted
        bad = bytearray(encode_joystick(9, 0.0, 1.0))
        bad[-1] ^= 0xFF
        stick.garbage = b"\x00\xff\xaa\x13garbage" + bytes(bad)
        time.sleep(1.0)
        stick.garbage = b""
        f = reader.latest()
        assert abs(f.left - 0.6) < 0.002, "garbage must not change the demand"
        dev = _stats(stack, "joystick")["device"]
        assert dev["bad_crc"] >= 10 and dev["resync_bytes"] > 0
        # a stick released -> the demand ramps down to zero
        stick.y = 0.0
        reader.wait_for(lambda f: f.left == 0.0 and f.right == 0.0)
    finally:
        stick.stop_flag.set()
        reader.stop_flag.set()


def test_unplug_gives_neutral_and_replug_resumes(stack: Stack, tmp_path: Path) -> None:
    js, mo, stick, reader = _start(stack, tmp_path)
    try:
        stick.y = 0.3  # 0.36 m/s
        reader.wait_for(lambda f: abs(f.left - 0.36) < 0.002)
        stick.on = False
        js.unplug()
        t0 = time.monotonic()
        t_zero = reader.wait_for(lambda f: f.left == 0.0, timeout=5)
        # neutral after 100 ms of silence, then the ramp from 0.36 m/s at 2 m/s^2 (0.18 s)
        print(f"unplugged: demand zero after {1e3 * (t_zero - t0):.0f} ms")
        got: list = []
        sub = stack.client().declare_subscriber(
            stack.key("joystick"), lambda s: got.append(s.payload.to_bytes())
        )
        time.sleep(0.2)
        sub.undeclare()
        from shared import messages

        src = messages.decode("joystick", got[-1]).header.frame_id
        assert "neutral" in src and "no frame for 100 ms" in src, src
        assert t_zero - t0 < 1.0
        js.plug()
        stick.on = True
        reader.wait_for(lambda f: abs(f.left - 0.36) < 0.002, timeout=5)
        dev = _stats(stack, "joystick")["device"]
        assert dev["disconnects"] >= 1 and dev["opens"] >= 2
    finally:
        stick.stop_flag.set()
        reader.stop_flag.set()


def test_watchdog_stops_the_chair_when_the_arbiter_is_killed_mid_drive(
    stack: Stack, tmp_path: Path
) -> None:
    js, mo, stick, reader = _start(stack, tmp_path)
    try:
        stick.y = 0.5
        reader.wait_for(lambda f: abs(f.left - 0.6) < 0.002)
        t_kill = time.monotonic()
        stack.procs["arbiter"].send_signal(signal.SIGKILL)
        t_watch = reader.wait_for(lambda f: f.flags & FLAG_WATCHDOG, timeout=2)
        t_zero = reader.wait_for(lambda f: f.left == 0.0 and f.right == 0.0, timeout=3)
        watch_ms, zero_ms = 1e3 * (t_watch - t_kill), 1e3 * (t_zero - t_kill)
        # contract: no fresh command for 150 ms -> ramp to a stop at decel (2 m/s^2):
        # 150 ms + 0.6 / 2 = 450 ms after the last command, plus one 20 ms period
        print(
            f"arbiter SIGKILLed at 0.6 m/s: watchdog after {watch_ms:.0f} ms,"
            f" wheels at zero after {zero_ms:.0f} ms"
        )
        assert watch_ms <= 150 + 60
        assert zero_ms <= 150 + 300 + 80
        assert _stats(stack, "motor")["motor"]["watchdog_trips"] >= 1
    finally:
        stick.stop_flag.set()
        reader.stop_flag.set()
