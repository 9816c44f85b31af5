"""(e) The serial bridge to the chair's controller: garbage and unplugs, both directions.

Real processes: router, arbiter (mode none: no perception needed), the motor driver with
`output=serial:<pty>` and the joystick on another pty. The test plays the controller's
bridge module on both ptys: it streams JOYSTICK frames, reads the MOTOR_DEMAND frames the
driver writes, and answers with MOTOR_STATE frames buried in garbage.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from shared import bridge
from shared.bridge import FLAG_STOP, FrameParser, MotorDemandFrame
from tests.faults.harness import DECEL, PERIOD_S, V_DRIVE, Observer, PtyBridge, received
from tests.procs import Stack
from tests.timing import margin

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

SILENCE_MS = 100.0  # the joystick gateway's silence_s: neutral after this long without a frame
MARGIN_MS = 120.0  # scheduling slack on a loaded 2-core machine
GARBAGE = b"\x00\xff\xaa\x55\x03\x05\x01\x00garbage\xaa\x55\x7f\x01S,1,2*0000\n\xaaS,"


class Controller:
    """The controller's side of the motor pty: reads demands, answers with state frames."""

    def __init__(self, pty: PtyBridge) -> None:
        self.pty = pty
        self.demands: list[tuple[float, MotorDemandFrame]] = []
        self.garbage = b""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        parser = FrameParser()
        seq = 0
        while not self._stop.is_set():
            data = self.pty.read()
            now = time.monotonic()
            for f in parser.feed(data):
                if isinstance(f, MotorDemandFrame):
                    self.demands.append((now, f))
                    seq = (seq + 1) & 0xFFFF
                    state = bridge.encode_motor_state(seq, f.left, f.right)
                    self.pty.write(self.garbage + state)
            if not data:
                time.sleep(0.005)

    def since(self, t: float) -> list[MotorDemandFrame]:
        return [f for at, f in list(self.demands) if at >= t]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[Stack, PtyBridge, Controller]]:
    joy = PtyBridge(tmp_path / "ttyJOY")
    mot = PtyBridge(tmp_path / "ttyMOT")
    mot.streaming = False
    ctl = Controller(mot)
    stack = Stack(tmp_path)
    try:
        stack.start("router")
        stack.start("arbiter", "--set", "mode=none")
        stack.start("motor", "--set", f"output=serial:{mot.path}")
        stack.start("joystick", "--set", f"source=serial:{joy.path}")
        stack.wait_alive("router", "arbiter", "motor", "joystick")
        yield stack, joy, ctl
    finally:
        stack.close()
        ctl.close()
        joy.close()
        mot.close()


def _wait_demand(ctl: Controller, want: float, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        recent = ctl.since(time.monotonic() - 0.3)
        if len(recent) >= 5 and all(abs(f.left - want) < 2e-3 for f in recent):
            return
        time.sleep(0.05)
    margin(False, f"no steady {want} m/s demand on the wire: {ctl.since(0)[-3:]}")


def test_garbage_and_unplugs_on_both_serial_links(rig) -> None:  # noqa: ANN001
    stack, joy, ctl = rig
    obs = Observer(stack.client(), stack.chair_id, ("motor/state",))
    _wait_demand(ctl, V_DRIVE)
    # garbage around every MOTOR_STATE frame, and around every JOYSTICK frame
    ctl.garbage = GARBAGE
    joy.garbage = GARBAGE
    t_g = time.time_ns()
    time.sleep(1.5)
    _wait_demand(ctl, V_DRIVE, timeout=1)  # the joystick's frames still arrive whole
    states = received(obs.snapshot(), "motor/state", t_g)
    assert states  # the driver still parses the controller's MOTOR_STATE frames
    margin(len(states) >= 40, f"{len(states)} MOTOR_STATE frames in 1.5 s")  # 50 Hz: 75
    ctl.garbage = joy.garbage = b""

    # the controller's link pulled for 1 s: the driver goes on, reopens, writes again
    ctl.pty.unplug()
    time.sleep(1.0)
    assert stack.procs["motor"].poll() is None
    ctl.pty.plug()
    t_plug = time.monotonic()
    _wait_demand(ctl, V_DRIVE)
    back_ms = (min(at for at, _ in ctl.demands if at >= t_plug) - t_plug) * 1e3
    margin(back_ms <= 1000, f"demands again {back_ms:.0f} ms after the replug")  # reopen: 0.2 s
    assert "lost" in stack.log("motor") and "reconnected" in stack.log("motor")

    # the joystick's link pulled: neutral after 100 ms, the demands on the wire ramp to 0
    t_unplug = time.monotonic()
    joy.unplug()
    time.sleep(1.0)
    after = [(at, f) for at, f in ctl.demands if at >= t_unplug]
    # safety: from the unplug on, the demands on the wire never rise, and reach zero
    wire = [max(abs(f.left), abs(f.right)) for _, f in after]
    assert all(b <= a + 1e-3 for a, b in zip(wire, wire[1:], strict=False)), wire[:20]
    assert wire and wire[-1] == 0.0, wire[-5:]
    first_down = next(at for at, f in after if f.left < V_DRIVE - 1e-3)
    first_zero = next(at for at, f in after if f.left == 0.0 and f.right == 0.0)
    # the figures against the contract: neutral after 100 ms of silence, then a zero command
    # within a period or two of the joystick and the arbiter, then the ramp at decel
    down_ms, zero_ms = (first_down - t_unplug) * 1e3, (first_zero - first_down) * 1e3
    margin(down_ms <= SILENCE_MS + 3 * PERIOD_S * 1e3 + MARGIN_MS, f"ramp began {down_ms:.0f} ms")
    margin(
        zero_ms <= V_DRIVE / DECEL * 1e3 + 2 * PERIOD_S * 1e3 + MARGIN_MS, f"zero {zero_ms:.0f} ms"
    )
    joy.plug()
    _wait_demand(ctl, V_DRIVE)

    # SIGTERM: the driver's last frame brakes
    stack.stop("motor", signal.SIGTERM)
    time.sleep(0.2)
    last = ctl.demands[-1][1]
    assert last.flags & FLAG_STOP and last.left == 0.0 and last.right == 0.0
    obs.close()
    print(
        f"\nserial: {len(states)} MOTOR_STATE frames parsed through garbage in 1.5 s;"
        f" motor link replugged, demands again within {back_ms:.0f} ms;"
        f" joystick unplug: wire demand falls {(first_down - t_unplug) * 1e3:.0f} ms and is"
        f" zero {(first_zero - t_unplug) * 1e3:.0f} ms after the unplug; SIGTERM ends on a"
        " STOP frame"
    )
