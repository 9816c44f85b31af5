"""Joystick sources: the chair's serial bridge, a kernel joystick, the keyboard.

Each source has a `name` ("serial:/dev/ttyUSB0", "js:/dev/input/js0", "keyboard"),
`poll(timeout) -> JoystickDemand | None` and `close()`. None means "nothing new": the
gateway applies `neutral_on_silence` so that a silent or unplugged source gives a
neutral demand, never a held one. Device sources reconnect by themselves after an
unplug (retrying every 0.2 s, logging once per outage), so a pulled USB lead is a
pause, not a crash. The virtual drivers are in `virtual.py` (they need the pose).
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import errno
import logging
import os
import re
import select
import struct
import sys
import termios
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from shared.bridge import (
    Frame,
    JoystickFrame,
    buttons_tuple,
)
from shared.serial_link import REOPEN_INTERVAL_S, SerialBridge
from shared.types import JoystickDemand

log = logging.getLogger("forcefield.joystick")

SILENCE_S = 0.1


class JoystickSource(Protocol):
    name: str

    def poll(self, timeout: float) -> JoystickDemand | None: ...

    def close(self) -> None: ...


def neutral(source: str) -> JoystickDemand:
    return JoystickDemand(speed=0.0, turn=0.0, buttons=(), source=source)


def neutral_on_silence(
    last: JoystickDemand | None,
    last_ns: int | None,
    now_ns: int,
    source: str,
    silence_s: float = SILENCE_S,
) -> tuple[JoystickDemand, str | None]:
    """The demand to publish now: the last sample, or neutral once the source is silent.

    A source silent for `silence_s` (or that never spoke) gives speed 0, turn 0 and a
    reason such as "serial: no frame for 100 ms"; a fresh sample gives (sample, None).
    Neutral, not held: a stick frozen at full speed by a dead link must not drive on.
    """
    kind = source.split(":", 1)[0] or "joystick"
    if last is None or last_ns is None:
        return neutral(source), f"{kind}: no frame yet"
    if now_ns - last_ns >= int(silence_s * 1e9):
        return neutral(source), f"{kind}: no frame for {round(silence_s * 1000)} ms"
    return last, None


def open_source(spec: str, logger: logging.Logger | None = None) -> JoystickSource:
    """A source from a DRIVER spec: serial:<port>, js:<path>, joystick, keyboard.
    `logger`: the owner's, for the serial link's lines (default forcefield.joystick)."""
    if spec.startswith("serial:") and len(spec) > len("serial:"):
        return SerialJoystick(spec[len("serial:") :], logger=logger)
    if spec.startswith("js:") and len(spec) > len("js:"):
        return LinuxJoystick(spec[len("js:") :])
    if spec == "joystick":
        return LinuxJoystick("/dev/input/js0")
    if spec == "keyboard":
        return KeyboardJoystick()
    raise ValueError(
        f"driver {spec!r}: expected serial:<port>, js:<path>, joystick or keyboard"
        " (virtual drivers: see services.joystick.virtual.PROFILES)"
    )


class SerialJoystick(SerialBridge):
    """Joystick samples from the bridge's JOYSTICK frames (binary or text form).

    Protocol x is the stick's right deflection, so turn = -x (counter-clockwise > 0);
    speed = y. Frames of other types (MOTOR_STATE, HEARTBEAT) are kept in `other_frames`
    for a process that owns the port for both directions.
    """

    def __init__(
        self,
        port: str,
        baud: int = 115200,
        *,
        reopen_interval: float = REOPEN_INTERVAL_S,
        write_timeout: float = 0.02,
        clock: Callable[[], float] = time.monotonic,
        logger: logging.Logger | None = None,
    ) -> None:
        self._queue: collections.deque[JoystickDemand] = collections.deque(maxlen=64)
        self.other_frames: collections.deque[Frame] = collections.deque(maxlen=256)
        self._rx_seq: int | None = None
        self._js = {"samples": 0, "lost": 0, "reordered": 0, "dropped": 0}
        super().__init__(
            port,
            baud,
            reopen_interval=reopen_interval,
            write_timeout=write_timeout,
            clock=clock,
            logger=logger or log,
        )

    @property
    def counters(self) -> dict[str, int]:
        return {**super().counters, **self._js}

    def _on_connect(self) -> None:
        self._rx_seq = None

    def _take(self, frame: Frame) -> None:
        if not isinstance(frame, JoystickFrame):
            self.other_frames.append(frame)
            return
        if self._rx_seq is not None:
            gap = (frame.seq - self._rx_seq) & 0xFFFF
            if gap == 0 or gap >= 0x8000:
                self._js["reordered"] += 1
                return
            self._js["lost"] += gap - 1
        self._rx_seq = frame.seq
        if len(self._queue) == self._queue.maxlen:
            self._js["dropped"] += 1
        self._js["samples"] += 1
        self._queue.append(
            JoystickDemand(
                speed=frame.y, turn=-frame.x, buttons=buttons_tuple(frame.buttons), source=self.name
            )
        )

    def poll(self, timeout: float) -> JoystickDemand | None:
        """The next joystick sample, waiting up to `timeout` s; None if none came."""
        deadline = self._clock() + max(0.0, timeout)
        while not self._queue:
            remaining = deadline - self._clock()
            for frame in self.read_frames(max(0.0, remaining)):
                self._take(frame)
            if remaining <= 0:
                break
        return self._queue.popleft() if self._queue else None


# ---------------------------------------------------------------- kernel joystick

JS_EVENT_BUTTON = 0x01
JS_EVENT_AXIS = 0x02
JS_EVENT_INIT = 0x80
JS_EVENT = struct.Struct("=IhBB")  # struct js_event: time (ms), value, type, number


class LinuxJoystick:
    """A /dev/input/js* device through the kernel joystick API (no extra dependency).

    The kernel only reports changes, so a held stick is silent: `poll` returns the
    current state whenever the device is open (after waiting up to `timeout` for
    events), and None only while it is unplugged. Axes map to the body convention:
    by default axis 0 is turn with the sign flipped (right = negative turn) and axis 1
    is speed with the sign flipped (the kernel reports up as negative).
    """

    def __init__(
        self,
        path: str = "/dev/input/js0",
        *,
        turn_axis: int = 0,
        speed_axis: int = 1,
        turn_sign: float = -1.0,
        speed_sign: float = -1.0,
        deadzone: float = 0.05,
        reopen_interval: float = REOPEN_INTERVAL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 0.0 <= deadzone < 1.0:
            raise ValueError(f"js:{path}: deadzone must be in [0, 1), got {deadzone}")
        self.path = path
        self.name = f"js:{path}"
        self.turn_axis, self.speed_axis = turn_axis, speed_axis
        self.turn_sign, self.speed_sign = turn_sign, speed_sign
        self.deadzone = deadzone
        self.reopen_interval = reopen_interval
        self._clock = clock
        self._fd: int | None = None
        self._rest = b""
        self._axes: dict[int, float] = {}
        self._buttons: dict[int, int] = {}
        self._next_open = 0.0
        self._outage_logged = False
        self.counters = dict.fromkeys(("opens", "open_failures", "disconnects", "events"), 0)
        self._try_open()

    @property
    def connected(self) -> bool:
        return self._fd is not None

    def _try_open(self) -> None:
        now = self._clock()
        if now < self._next_open:
            return
        try:
            self._fd = os.open(self.path, os.O_RDONLY | os.O_NONBLOCK)
        except OSError as exc:
            self.counters["open_failures"] += 1
            self._next_open = now + self.reopen_interval
            if not self._outage_logged:
                log.warning(
                    "%s: cannot open (%s); retrying every %.1f s",
                    self.name,
                    exc.strerror or exc,
                    self.reopen_interval,
                )
                self._outage_logged = True
            return
        self.counters["opens"] += 1
        if self._outage_logged:
            log.warning("%s: reconnected", self.name)
        self._outage_logged = False

    def _disconnect(self, reason: str) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)
        self._rest = b""
        self._axes.clear()  # the INIT events after reopening rebuild the state
        self._buttons.clear()
        self.counters["disconnects"] += 1
        self._next_open = self._clock() + self.reopen_interval
        if not self._outage_logged:
            log.warning(
                "%s: lost (%s); reopening every %.1f s", self.name, reason, self.reopen_interval
            )
            self._outage_logged = True

    def _axis(self, n: int) -> float:
        v = self._axes.get(n, 0.0)
        dz = self.deadzone
        if abs(v) <= dz:
            return 0.0
        return max(-1.0, min(1.0, (abs(v) - dz) / (1.0 - dz))) * (1.0 if v > 0 else -1.0)

    def state(self) -> JoystickDemand:
        nb = max(self._buttons, default=-1) + 1
        return JoystickDemand(
            speed=self.speed_sign * self._axis(self.speed_axis),
            turn=self.turn_sign * self._axis(self.turn_axis),
            buttons=tuple(self._buttons.get(i, 0) for i in range(nb)),
            source=self.name,
        )

    def _apply(self, data: bytes) -> None:
        data = self._rest + data
        whole = len(data) - len(data) % JS_EVENT.size
        self._rest = data[whole:]
        for _t, value, etype, number in JS_EVENT.iter_unpack(data[:whole]):
            self.counters["events"] += 1
            kind = etype & ~JS_EVENT_INIT
            if kind == JS_EVENT_AXIS:
                self._axes[number] = max(-1.0, value / 32767.0)
            elif kind == JS_EVENT_BUTTON:
                self._buttons[number] = 1 if value else 0

    def poll(self, timeout: float) -> JoystickDemand | None:
        """The current stick state after waiting up to `timeout` s for events; None if unplugged."""
        deadline = self._clock() + max(0.0, timeout)
        while True:
            now = self._clock()
            if self._fd is None:
                self._try_open()
                if self._fd is None:
                    if now >= deadline:
                        return None
                    time.sleep(max(0.0, min(deadline, self._next_open) - now) or 0.001)
                    continue
            fd = self._fd
            try:
                ready, _, _ = select.select([fd], [], [], max(0.0, deadline - now))
                if not ready:
                    return self.state()
                data = os.read(fd, JS_EVENT.size * 64)
            except BlockingIOError:
                return self.state()
            except InterruptedError:
                continue
            except OSError as exc:
                self._disconnect(exc.strerror or str(exc))  # ENODEV after an unplug
                continue
            if not data:
                self._disconnect("end of file")  # a pipe whose writer went away
                continue
            self._apply(data)
            return self.state()

    def close(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)

    def __enter__(self) -> LinuxJoystick:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------- keyboard

_KEYS = {
    b"\x1b[A": "up",
    b"\x1b[B": "down",
    b"\x1b[C": "right",
    b"\x1b[D": "left",
    b"\x1bOA": "up",
    b"\x1bOB": "down",
    b"\x1bOC": "right",
    b"\x1bOD": "left",
    b"w": "up",
    b"s": "down",
    b"d": "right",
    b"a": "left",
    b" ": "stop",
}
_KEY_RE = re.compile(rb"\x1b[\[O][ABCD]|[wasdWASD ]|\x1b[\[O]?\Z|.", re.DOTALL)


def decode_keys(data: bytes) -> tuple[list[str], bytes]:
    """Key names in `data`, and a trailing partial escape sequence to keep for later."""
    keys: list[str] = []
    for m in _KEY_RE.finditer(data):
        tok = m.group()
        if tok.startswith(b"\x1b") and len(tok) < 3 and m.end() == len(data):
            return keys, tok
        name = _KEYS.get(tok.lower() if len(tok) == 1 else tok)
        if name:
            keys.append(name)
    return keys, b""


@dataclass
class KeyHold:
    """Key-held emulation for a terminal, which reports key repeats, not key releases.

    A key sets its axis; the axis falls back to 0 once no repeat came for `hold` s.
    The first press holds for `first_hold` s, longer, to bridge the terminal's
    auto-repeat delay. Space stops both axes at once.
    """

    speed_level: float = 0.6
    reverse_level: float = 0.4
    turn_level: float = 0.5
    first_hold: float = 0.6
    hold: float = 0.3
    _speed: float = field(default=0.0, init=False, repr=False)
    _turn: float = field(default=0.0, init=False, repr=False)
    _speed_until: float = field(default=float("-inf"), init=False, repr=False)
    _turn_until: float = field(default=float("-inf"), init=False, repr=False)

    def press(self, key: str, t: float) -> None:
        if key == "stop":
            self._speed = self._turn = 0.0
            self._speed_until = self._turn_until = float("-inf")
            return
        if key in ("up", "down"):
            value = self.speed_level if key == "up" else -self.reverse_level
            repeat = self._speed == value and t <= self._speed_until
            self._speed = value
            self._speed_until = t + (self.hold if repeat else self.first_hold)
        elif key in ("left", "right"):
            value = self.turn_level if key == "left" else -self.turn_level
            repeat = self._turn == value and t <= self._turn_until
            self._turn = value
            self._turn_until = t + (self.hold if repeat else self.first_hold)

    def demand(self, t: float) -> tuple[float, float]:
        """(speed, turn) at time t."""
        speed = self._speed if t <= self._speed_until else 0.0
        turn = self._turn if t <= self._turn_until else 0.0
        return speed, turn


class KeyboardJoystick:
    """Arrow keys or WASD in the terminal, space = stop (cbreak mode: Ctrl-C still works).

    The terminal's settings are restored by close(), on leaving a `with` block, and at
    interpreter exit as a safety net.
    """

    name = "keyboard"

    def __init__(
        self,
        fd: int | None = None,
        *,
        keys: KeyHold | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.fd = sys.stdin.fileno() if fd is None else fd
        self.keys = keys or KeyHold()
        self._clock = clock
        self._rest = b""
        self._saved: list | None = None
        self.counters = {"keys": 0}
        if os.isatty(self.fd):
            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd, termios.TCSANOW)
            atexit.register(self.close)

    def poll(self, timeout: float) -> JoystickDemand:
        """The demand now, after reading the keys typed within `timeout` s."""
        try:
            ready, _, _ = select.select([self.fd], [], [], max(0.0, timeout))
            data = os.read(self.fd, 1024) if ready else b""
        except InterruptedError:
            data = b""
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EIO):
                raise
            data = b""
        now = self._clock()
        keys, self._rest = decode_keys(self._rest + data)
        for k in keys:
            self.keys.press(k, now)
        self.counters["keys"] += len(keys)
        speed, turn = self.keys.demand(now)
        return JoystickDemand(speed=speed, turn=turn, buttons=(), source=self.name)

    def close(self) -> None:
        saved, self._saved = self._saved, None
        if saved is not None:
            with contextlib.suppress(termios.error):
                termios.tcsetattr(self.fd, termios.TCSADRAIN, saved)
            atexit.unregister(self.close)

    def __enter__(self) -> KeyboardJoystick:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = [
    "JS_EVENT",
    "JS_EVENT_AXIS",
    "JS_EVENT_BUTTON",
    "JS_EVENT_INIT",
    "SILENCE_S",
    "JoystickSource",
    "KeyHold",
    "KeyboardJoystick",
    "LinuxJoystick",
    "SerialJoystick",
    "decode_keys",
    "neutral",
    "neutral_on_silence",
    "open_source",
]
