"""Joystick sources on real ptys and FIFOs: frames in, demands out, unplug and replug."""

from __future__ import annotations

import logging
import os
import termios
import time
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.joystick.sources import (
    JS_EVENT,
    JS_EVENT_AXIS,
    JS_EVENT_BUTTON,
    JS_EVENT_INIT,
    KeyboardJoystick,
    KeyHold,
    LinuxJoystick,
    SerialJoystick,
    decode_keys,
    neutral_on_silence,
    open_source,
)
from shared import bridge
from shared.bridge import FrameParser, JoystickFrame, MotorDemandFrame, encode_joystick
from shared.types import JoystickDemand

DEADLINE_S = 5.0  # generous: the tests wait for behaviour, they do not time it


class FakeBridge:
    """The chair's bridge module as a pty, exposed under a stable symlink (like udev)."""

    def __init__(self, tmp: Path) -> None:
        self.link = tmp / "ttyBRIDGE"
        self.master: int | None = None
        self.slave: int | None = None
        self.plug()

    def plug(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        tmp_link = self.link.with_suffix(".new")
        tmp_link.unlink(missing_ok=True)
        tmp_link.symlink_to(os.ttyname(self.slave))
        os.replace(tmp_link, self.link)  # atomic, as udev renames a by-id link

    def unplug(self) -> None:
        for fd in (self.master, self.slave):
            if fd is not None:
                os.close(fd)
        self.master = self.slave = None

    def write(self, data: bytes) -> None:
        assert self.master is not None
        os.write(self.master, data)

    def read(self) -> bytes:
        assert self.master is not None
        import select

        out = b""
        while select.select([self.master], [], [], 0.2)[0]:
            out += os.read(self.master, 4096)
        return out


@pytest.fixture
def fake(tmp_path: Path) -> Iterator[FakeBridge]:
    fb = FakeBridge(tmp_path)
    yield fb
    fb.unplug()


def poll_until(src: SerialJoystick, write: bytes | None = None, fake: FakeBridge | None = None):
    """Poll until a demand arrives, rewriting `write` meanwhile (a bridge streams at 50 Hz)."""
    end = time.monotonic() + DEADLINE_S
    while time.monotonic() < end:
        if write is not None and fake is not None and fake.master is not None:
            fake.write(write)
        d = src.poll(0.05)
        if d is not None:
            return d
    raise AssertionError(f"no demand within {DEADLINE_S} s; counters {src.counters}")


def test_frames_in_demands_out(fake: FakeBridge) -> None:
    with SerialJoystick(str(fake.link)) as src:
        assert src.connected
        fake.write(encode_joystick(1, 0.5, 0.8, 0b101))
        d = poll_until(src)
        # protocol x is the stick's right deflection: turn = -x
        assert d.speed == pytest.approx(0.8, abs=1e-4)
        assert d.turn == pytest.approx(-0.5, abs=1e-4)
        assert d.buttons[:3] == (1, 0, 1) and len(d.buttons) == 16
        assert d.source == f"serial:{fake.link}"
        assert src.counters["frames"] == 1


def test_garbage_between_frames_and_bad_crc(fake: FakeBridge) -> None:
    with SerialJoystick(str(fake.link)) as src:
        bad = bytearray(encode_joystick(2, 0.9, 0.9))
        bad[7] ^= 0x01
        fake.write(
            b"\x00\xffgarbage"
            + encode_joystick(1, 0.0, 0.1)
            + b"\x13\x37"
            + bytes(bad)
            + encode_joystick(3, 0.0, 0.3)
        )
        got = [poll_until(src), poll_until(src)]
        assert [round(d.speed, 3) for d in got] == [0.1, 0.3]
        c = src.counters
        assert c["bad_crc"] == 1 and c["resync_bytes"] >= 9 + 2 + len(bad)
        assert c["lost"] == 1  # seq 2 never arrived whole
        assert src.poll(0.05) is None


def test_text_form(fake: FakeBridge) -> None:
    with SerialJoystick(str(fake.link)) as src:
        fake.write(bridge.encode_text(JoystickFrame(9, -1.0, 0.25, 2)))
        d = poll_until(src)
        assert (round(d.speed, 3), d.turn, d.buttons[1]) == (0.25, 1.0, 1)


def test_motor_demand_frames_written(fake: FakeBridge) -> None:
    with SerialJoystick(str(fake.link)) as src:
        assert src.send_motor_demand(0.3, -0.2, bridge.FLAG_STOP)
        assert src.send_motor_demand(0.0, 0.0)
        frames = FrameParser().feed(fake.read())
        assert frames == [
            MotorDemandFrame(0, 0.3, -0.2, bridge.FLAG_STOP),
            MotorDemandFrame(1, 0.0, 0.0, 0),
        ]


def test_other_frames_kept_aside(fake: FakeBridge) -> None:
    with SerialJoystick(str(fake.link)) as src:
        fake.write(bridge.encode_motor_state(5, 0.4, 0.41) + encode_joystick(6, 0.0, 0.5))
        poll_until(src)
        assert list(src.other_frames) == [bridge.MotorStateFrame(5, 0.4, 0.41, 0)]


def test_unplug_and_replug_on_the_same_path(fake: FakeBridge, caplog) -> None:
    caplog.set_level(logging.WARNING, logger="forcefield.joystick")
    with SerialJoystick(str(fake.link)) as src:
        poll_until(src, encode_joystick(1, 0.0, 0.2), fake)
        fake.unplug()
        end = time.monotonic() + DEADLINE_S
        while src.connected and time.monotonic() < end:
            assert src.poll(0.05) is None
        assert not src.connected
        for _ in range(5):  # still unplugged: retries, and says so once
            assert src.poll(0.05) is None
        fake.plug()
        d = poll_until(src, encode_joystick(1, 0.0, 0.7), fake)
        assert d.speed == pytest.approx(0.7, abs=1e-4)
        assert src.counters["disconnects"] == 1 and src.counters["opens"] == 2
        assert src.counters["lost"] == 0  # a new link starts a new sequence
    lost = [r for r in caplog.records if "lost" in r.getMessage()]
    assert len(lost) == 1
    assert any("reconnected" in r.getMessage() for r in caplog.records)


def test_port_path_moved_to_another_device(fake: FakeBridge, caplog) -> None:
    """The old device still answers, but the stable path now names a new one: follow it."""
    caplog.set_level(logging.WARNING, logger="forcefield.joystick")
    with SerialJoystick(str(fake.link)) as src:
        poll_until(src, encode_joystick(1, 0.0, 0.2), fake)
        old = (fake.master, fake.slave)
        fake.plug()  # the old pty stays open and silent
        try:
            d = poll_until(src, encode_joystick(1, 0.0, 0.6), fake)
        finally:
            for fd in old:
                os.close(fd)
        assert d.speed == pytest.approx(0.6, abs=1e-4)
        assert src.counters["opens"] == 2
    assert any("another device" in r.getMessage() for r in caplog.records)


def test_missing_port_retries_without_raising(tmp_path: Path, caplog) -> None:
    caplog.set_level(logging.WARNING, logger="forcefield.joystick")
    src = SerialJoystick(str(tmp_path / "nothing"))
    for _ in range(4):
        assert src.poll(0.1) is None
    assert not src.connected
    assert src.counters["open_failures"] >= 2
    assert len([r for r in caplog.records if "cannot open" in r.getMessage()]) == 1
    src.close()


# ---------------------------------------------------------------- neutral on silence


def test_neutral_after_100_ms_of_silence() -> None:
    last = JoystickDemand(0.8, -0.2, (1,), "serial:/dev/ttyUSB0")
    ms = 1_000_000
    assert neutral_on_silence(last, 0, 99 * ms, last.source) == (last, None)
    d, reason = neutral_on_silence(last, 0, 100 * ms, last.source)
    assert (d.speed, d.turn, d.buttons, d.source) == (0.0, 0.0, (), last.source)
    assert reason == "serial: no frame for 100 ms"
    d, reason = neutral_on_silence(None, None, 5 * ms, "js:/dev/input/js0")
    assert (d.speed, d.turn, reason) == (0.0, 0.0, "js: no frame yet")


def test_serial_source_goes_silent_then_neutral(fake: FakeBridge) -> None:
    with SerialJoystick(str(fake.link)) as src:
        fake.write(encode_joystick(1, 0.0, 0.9))
        last = poll_until(src)
        last_ns = time.monotonic_ns()
        assert src.poll(0.15) is None  # the bridge went quiet
        d, reason = neutral_on_silence(last, last_ns, time.monotonic_ns(), src.name)
        assert d.speed == 0.0 and reason == "serial: no frame for 100 ms"


# ---------------------------------------------------------------- kernel joystick on a FIFO


def js_event(kind: int, number: int, value: int, t_ms: int = 0) -> bytes:
    return JS_EVENT.pack(t_ms, value, kind, number)


def test_linux_joystick_on_a_fifo(tmp_path: Path) -> None:
    path = tmp_path / "js0"
    os.mkfifo(path)
    w = os.open(path, os.O_RDWR)  # a writer that never blocks, like the kernel's device
    src = LinuxJoystick(str(path), deadzone=0.0)
    try:
        init = b"".join(
            js_event(k | JS_EVENT_INIT, n, 0) for k, n in ((2, 0), (2, 1), (1, 0), (1, 1))
        )
        os.write(w, init)
        d = src.poll(1.0)
        assert d is not None and (d.speed, d.turn, d.buttons) == (0.0, 0.0, (0, 0))
        # stick right (axis 0 positive) and up (axis 1 negative), button 1 down
        ev = js_event(JS_EVENT_AXIS, 0, 16384) + js_event(JS_EVENT_AXIS, 1, -32767)
        ev += js_event(JS_EVENT_BUTTON, 1, 1)
        os.write(w, ev[:5])  # a struct split across reads
        os.write(w, ev[5:])
        end = time.monotonic() + DEADLINE_S
        while (d := src.poll(0.05)) is not None and d.speed != 1.0 and time.monotonic() < end:
            pass
        assert d is not None
        assert d.speed == 1.0  # up is negative in the kernel: flipped
        assert d.turn == pytest.approx(-16384 / 32767)  # right = clockwise = negative turn
        assert d.buttons == (0, 1)
        assert d.source == f"js:{path}"
        # a held stick is silent in the kernel API, but still the demand
        assert src.poll(0.05) == d
        # unplug: the writer goes away
        os.close(w)
        w = -1
        end = time.monotonic() + DEADLINE_S
        while src.poll(0.05) is not None and time.monotonic() < end:
            pass
        assert src.poll(0.05) is None
        assert src.counters["disconnects"] >= 1
        # replug: state rebuilt from the new device's events
        w = os.open(path, os.O_RDWR)
        end = time.monotonic() + DEADLINE_S
        d = None
        while time.monotonic() < end:
            os.write(w, js_event(JS_EVENT_AXIS | JS_EVENT_INIT, 1, 16384))
            d = src.poll(0.05)
            if d is not None and d.speed != 0.0:
                break
        assert d is not None and d.speed == pytest.approx(-16384 / 32767)
        assert d.turn == 0.0 and d.buttons == ()
    finally:
        src.close()
        if w >= 0:
            os.close(w)


def test_linux_joystick_mapping_and_deadzone(tmp_path: Path) -> None:
    path = tmp_path / "js1"
    os.mkfifo(path)
    w = os.open(path, os.O_RDWR)
    src = LinuxJoystick(str(path), turn_axis=3, speed_axis=4, turn_sign=1.0, deadzone=0.1)
    try:
        # axis 3 at 0.05 (inside the deadzone), axis 4 at -0.55: (0.55-0.1)/0.9 = 0.5, flipped
        os.write(w, js_event(JS_EVENT_AXIS, 3, 1638) + js_event(JS_EVENT_AXIS, 4, -18022))
        d = src.poll(1.0)
        assert d is not None
        assert d.turn == 0.0
        assert d.speed == pytest.approx((18022 / 32767 - 0.1) / 0.9)
    finally:
        src.close()
        os.close(w)


# ---------------------------------------------------------------- keyboard


def test_decode_keys() -> None:
    assert decode_keys(b"\x1b[A\x1b[DwS ") == (["up", "left", "up", "down", "stop"], b"")
    assert decode_keys(b"d\x1b[") == (["right"], b"\x1b[")
    assert decode_keys(b"\x1bOCxyz") == (["right"], b"")


def test_key_hold_decays() -> None:
    k = KeyHold(first_hold=0.6, hold=0.3)
    k.press("up", 0.0)
    assert k.demand(0.5) == (0.6, 0.0)  # the first press bridges the auto-repeat delay
    assert k.demand(0.61) == (0.0, 0.0)
    k.press("up", 1.0)
    k.press("up", 1.1)  # a repeat: held 0.3 s from here
    assert k.demand(1.39) == (0.6, 0.0)
    assert k.demand(1.41) == (0.0, 0.0)
    k.press("left", 2.0)
    k.press("down", 2.0)
    assert k.demand(2.1) == (-0.4, 0.5)
    k.press("stop", 2.2)
    assert k.demand(2.2) == (0.0, 0.0)


def test_keyboard_on_a_pty_restores_the_terminal() -> None:
    master, slave = os.openpty()
    before = termios.tcgetattr(slave)
    now = [0.0]
    try:
        kb = KeyboardJoystick(fd=slave, clock=lambda: now[0])
        assert termios.tcgetattr(slave)[3] & termios.ICANON == 0  # cbreak while running
        assert termios.tcgetattr(slave)[3] & termios.ISIG  # Ctrl-C still interrupts
        os.write(master, b"\x1b")
        assert kb.poll(0.5).speed == 0.0  # half an escape sequence: wait for the rest
        os.write(master, b"[A")
        d = kb.poll(0.5)
        assert (d.speed, d.turn, d.source) == (0.6, 0.0, "keyboard")
        now[0] = 0.7
        assert kb.poll(0.0).speed == 0.0
        kb.close()
        assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)


def test_open_source_specs(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="serial:<port>"):
        open_source("serial:")
    src = open_source(f"js:{tmp_path / 'none'}")
    assert isinstance(src, LinuxJoystick) and src.poll(0.0) is None
    src.close()
