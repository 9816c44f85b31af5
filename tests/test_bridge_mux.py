"""`forcefield bridge`: a single-port bridge module served to the joystick gateway and the
motor driver as two links, with real processes and a pty pair as the module's port."""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path

import pytest

from services.bridge.__main__ import BridgeParams
from services.bridge.core import JOYSTICK_LINK, MOTOR_LINK, Backlog, Routing
from shared import messages
from shared.bridge import (
    HeartbeatFrame,
    JoystickFrame,
    MotorDemandFrame,
    MotorStateFrame,
    encode_motor_state,
)
from shared.config import ConfigError
from tests.procs import Stack
from tests.test_hil import Bridge, MotorReader, Stick

# ------------------------------------------------------------------------- the core


def test_frames_from_the_port_go_to_the_link_of_their_kind() -> None:
    r = Routing()
    js, st, hb = (
        JoystickFrame(1, 0.0, 0.5, 0),
        MotorStateFrame(2, 0.1, 0.1, 0),
        HeartbeatFrame(3, 9),
    )
    demand = MotorDemandFrame(4, 0.2, 0.2, 0)  # the computer's frame, echoed back: nobody's
    out = r.from_port([js, st, hb, demand])
    assert out == {JOYSTICK_LINK: [js, hb], MOTOR_LINK: [st, hb]}
    assert r.counters["port_unrouted"] == 1


def test_only_the_motor_link_may_send_and_only_motor_frames() -> None:
    r = Routing()
    demand, hb = MotorDemandFrame(1, 0.3, 0.3, 0), HeartbeatFrame(2, 0)
    forged = JoystickFrame(3, 0.0, 1.0, 0)
    assert r.to_port(MOTOR_LINK, [demand, forged, hb]) == [demand, hb]
    assert r.to_port(JOYSTICK_LINK, [demand, forged]) == []
    assert r.counters["motor_refused"] == 1 and r.counters["joystick_refused"] == 2


def test_backlog_flushes_only_bytes_left_unread_past_the_age() -> None:
    b = Backlog(0.1)
    # read at once every time: never stale
    assert not any(b.stale(t, p) for t, p in [(0.0, 12), (0.01, 0), (0.02, 12), (0.03, 0)])
    # unread from t = 1.0: not stale at 1.09, stale at 1.11
    assert not b.stale(1.0, 12) and not b.stale(1.05, 24) and not b.stale(1.09, 36)
    assert b.stale(1.11, 48)
    # after a flush the age starts again with the next unread byte
    assert not b.stale(1.12, 12) and not b.stale(1.2, 24) and b.stale(1.25, 36)


def test_bad_bridge_params_name_the_key() -> None:
    with pytest.raises(ConfigError, match="motor_link"):
        BridgeParams(joystick_link="/tmp/x", motor_link="/tmp/x").validate()
    with pytest.raises(ConfigError, match="stale_s"):
        BridgeParams().update({"stale_s": 0.0})


# ----------------------------------------------------------------- real processes


class StateSender(threading.Thread):
    """The controller's MOTOR_STATE frames at 50 Hz on the module's one port."""

    def __init__(self, bridge: Bridge, speed: float) -> None:
        super().__init__(daemon=True)
        self.bridge, self.speed = bridge, speed
        self.stop_flag = threading.Event()

    def run(self) -> None:
        seq = 0
        while not self.stop_flag.is_set():
            seq = (seq + 1) & 0xFFFF
            self.bridge.write(encode_motor_state(seq, self.speed, self.speed))
            time.sleep(0.02)


def _stats(stack: Stack, service: str) -> dict:
    r = list(stack.client().get(stack.key(f"stats/{service}"), timeout=2.0))
    return json.loads(r[0].ok.payload.to_bytes())


def _start_mux(stack: Stack, tmp: Path) -> None:
    stack.start(
        "bridge",
        "--set",
        f"port={tmp / 'ttyBRIDGE'}",
        "--set",
        f"joystick_link={tmp / 'link-joystick'}",
        "--set",
        f"motor_link={tmp / 'link-motor'}",
    )
    stack.wait_alive("bridge")


@pytest.fixture
def rig(stack: Stack, tmp_path: Path):  # type: ignore[no-untyped-def]
    module = Bridge(tmp_path / "ttyBRIDGE")  # the module's single port
    stick, reader, state = Stick(module), MotorReader(module), StateSender(module, 0.25)
    for t in (stick, reader, state):
        t.start()
    stack.start("router")
    _start_mux(stack, tmp_path)
    stack.start("joystick", "--set", f"source=serial:{tmp_path / 'link-joystick'}")
    stack.start("arbiter", "--set", "mode=none")
    stack.start("motor", "--set", f"output=serial:{tmp_path / 'link-motor'}")
    stack.wait_alive("joystick", "arbiter", "motor")
    yield module, stick, reader
    for t in (stick, reader, state):
        t.stop_flag.set()


def test_one_port_carries_the_stick_in_and_the_wheel_demands_out(
    stack: Stack, tmp_path: Path, rig
) -> None:  # type: ignore[no-untyped-def]
    module, stick, reader = rig
    stick.y = 0.5  # mode none: 0.5 * 1.2 m/s on both wheels
    reader.wait_for(lambda f: abs(f.left - 0.6) < 0.002 and abs(f.right - 0.6) < 0.002)
    # the controller's MOTOR_STATE frames reach the motor driver through its link
    got: list[bytes] = []
    sub = stack.client().declare_subscriber(
        stack.key("motor/state"), lambda s: got.append(s.payload.to_bytes())
    )
    deadline = time.monotonic() + 3.0
    while not got and time.monotonic() < deadline:
        time.sleep(0.02)
    sub.undeclare()
    assert got, "no motor/state from the controller's frames"
    assert messages.decode("motor/state", got[-1]).twist.twist.linear.x == pytest.approx(0.25)
    s = _stats(stack, "bridge")
    assert s["routing"]["to_joystick"] > 0 and s["routing"]["to_motor"] > 0
    assert s["routing"]["from_motor"] > 0 and s["routing"].get("joystick_refused", 0) == 0
    stick.y = 0.0
    reader.wait_for(lambda f: f.left == 0.0 and f.right == 0.0)


def test_module_unplugged_and_the_bridge_killed_both_stop_and_then_resume(
    stack: Stack, tmp_path: Path, rig
) -> None:  # type: ignore[no-untyped-def]
    module, stick, reader = rig
    stick.y = 0.3  # 0.36 m/s
    reader.wait_for(lambda f: abs(f.left - 0.36) < 0.002)

    # the module unplugged and plugged back: the bridge reopens its port
    module.unplug()
    time.sleep(0.5)
    reader.frames.clear()
    module.plug()
    reader.wait_for(lambda f: abs(f.left - 0.36) < 0.002, timeout=5)
    assert _stats(stack, "bridge")["port"]["disconnects"] >= 1

    # the bridge process killed: both links vanish, the gateway and the driver notice;
    # the controller gets no frame from a dead bridge (its own watchdog stops the chair)
    stack.procs["bridge"].send_signal(signal.SIGKILL)
    stack.procs["bridge"].wait(5)
    time.sleep(0.5)
    n = len(reader.frames)
    time.sleep(0.3)
    assert len(reader.frames) == n
    reader.frames.clear()
    # a new bridge: new links under the same names; both services reopen them
    t0 = time.monotonic()
    _start_mux(stack, tmp_path)
    t_back = reader.wait_for(lambda f: abs(f.left - 0.36) < 0.002, timeout=10)
    print(f"bridge restarted: wheel demands at the module again after {t_back - t0:.2f} s")
    j = _stats(stack, "joystick")["device"]
    m = _stats(stack, "motor")
    assert j["disconnects"] >= 1 and j["opens"] >= 2
    assert m["motor"]["accepted"] > 0


def test_frames_a_stalled_gateway_left_unread_are_not_read_later_as_new(
    stack: Stack, tmp_path: Path, rig
) -> None:  # type: ignore[no-untyped-def]
    module, stick, reader = rig
    stick.y = 0.5
    reader.wait_for(lambda f: abs(f.left - 0.6) < 0.002)
    samples: list[tuple[float, float]] = []
    sub = stack.client().declare_subscriber(
        stack.key("joystick"),
        lambda s: samples.append(
            (time.monotonic(), messages.decode("joystick", s.payload.to_bytes()).axes[1])
        ),
    )
    gateway = stack.procs["joystick"]
    gateway.send_signal(signal.SIGSTOP)
    time.sleep(1.0)  # a second of y = 0.5 frames nobody reads
    stick.y = 0.0
    time.sleep(0.3)  # then released: only these are young enough to keep
    t_cont = time.monotonic()
    gateway.send_signal(signal.SIGCONT)
    time.sleep(1.0)
    sub.undeclare()
    after = [y for t, y in samples if t >= t_cont]
    assert after, "the gateway published nothing after SIGCONT"
    assert 0.5 not in after, "a frame from the stall reached the bus as new"
    assert _stats(stack, "bridge")["links"]["joystick"]["flushed"] > 0


def test_a_link_that_cannot_be_made_is_a_clear_error(stack: Stack, tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")  # a file where the link's folder would be
    stack.start("router")
    proc = stack.start(
        "bridge",
        "--set",
        f"port={tmp_path / 'tty'}",
        "--set",
        f"motor_link={tmp_path / 'file' / 'm'}",
    )
    assert proc.wait(15) == 2
    assert f"motor_link: cannot make the link {tmp_path / 'file' / 'm'}" in stack.log("bridge")
