"""`forcefield motor`: arbiter/command -> ramped wheel demands, to the sim or the serial bridge.

The last link of the safety contract (`MotorCore`): only fresh commands are followed;
without one for `command_timeout` (150 ms) the wheels ramp to a stop at `decel`.
Stale, duplicate, out-of-order and future commands are ignored and counted. Demands go
out on every accepted command and at `rate_hz` in between (the ramp and the watchdog).
`output=sim` publishes `motor/command` for the sim; `output=serial:<port>` also sends
MOTOR_DEMAND frames to the bridge and publishes `motor/state` from its MOTOR_STATE frames.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

from services.motor.core import MotorCore, MotorParams
from shared import contract, messages
from shared.bridge import FLAG_STOP, FLAG_WATCHDOG, MotorStateFrame
from shared.config import ChairProfile, bounded, contract_limit, require
from shared.freshness import SequenceGuard
from shared.service import ServiceContext, run_service
from shared.types import Motion, Pose2D


@dataclass
class MotorServiceParams(MotorParams):
    output: str = "sim"
    # Hz of the loop that ramps and runs the watchdog between commands: at least every
    # 50 ms, so the output stops following within the command timeout plus one period
    rate_hz: float = bounded(
        50.0, ge=contract_limit(contract.MIN_LOOP_HZ, "slowest watchdog loop"), le=1000.0
    )

    def validate(self) -> None:
        super().validate()
        require(
            self.output == "sim" or (self.output.startswith("serial:") and len(self.output) > 7),
            "output",
            f"expected sim or serial:<port>, got {self.output!r}",
        )


def make_params(chair: ChairProfile) -> MotorServiceParams:
    base = MotorParams.from_chair(chair)
    p = MotorServiceParams(**base.as_dict())
    p.bind(chair)
    return p


class Odometry:
    """Pose integrated from measured wheel speeds (eqs 1-4), for motor/state on hardware."""

    def __init__(self, track: float) -> None:
        self.track = track
        self.pose = Pose2D(0.0, 0.0, 0.0)
        self.motion = Motion(0.0, 0.0)
        self._last_ns: int | None = None

    def update(self, now_ns: int, left: float, right: float) -> None:
        v = (left + right) / 2.0  # eq 1
        w = (right - left) / self.track  # eqs 3-4
        if self._last_ns is not None:
            dt = min(0.2, (now_ns - self._last_ns) / 1e9)
            p = self.pose
            self.pose = Pose2D(
                p.x + v * dt * math.cos(p.yaw), p.y + v * dt * math.sin(p.yaw), p.yaw + w * dt
            )
        self._last_ns = now_ns
        self.motion = Motion(v, w)


def serve(ctx: ServiceContext) -> None:
    params: MotorServiceParams = ctx.params  # type: ignore[assignment]
    bus = ctx.bus
    bus.claim("motor", "motor driver")  # before anything reaches the wheels
    core = MotorCore(params)
    bus.subscribe(["arbiter/command"])
    pub = bus.publisher("motor/command")
    state_pub = None
    bridge = None
    odo = Odometry(ctx.chair.drive.track)
    if params.output.startswith("serial:"):
        from shared.serial_link import SerialBridge

        bridge = SerialBridge(params.output[len("serial:") :], logger=ctx.log)
        state_pub = bus.publisher("motor/state")
    guard = SequenceGuard()  # per source: a replay of an old number never counts as a restart
    bus.extra_stats = lambda: {
        "motor": dict(core.counters),
        "rejected": guard.counts(),
        "state": core.state,
        "output": list(core.output),
        "devices": [{"role": "motor link", **bridge.device()}] if bridge is not None else [],
    }
    period = 1.0 / params.rate_hz
    next_tick = time.monotonic()
    last_state = core.state
    try:
        while not ctx.stopping:
            send = False
            for r in bus.poll(max(0.0, min(next_tick - time.monotonic(), 0.02))):
                if not guard.accept(r.topic, r.envelope):
                    continue
                m = r.msg
                send |= core.command(
                    time.time_ns(), messages.stamp_ns(m), r.envelope.seq, m.left, m.right
                )
            if bridge is not None:
                for frame in bridge.read_frames(0):
                    if isinstance(frame, MotorStateFrame):
                        now_ns = time.time_ns()
                        odo.update(now_ns, frame.left, frame.right)
                        state_pub.put(messages.odometry(now_ns, odo.pose, odo.motion))
            if not send and time.monotonic() < next_tick:
                continue
            if time.monotonic() >= next_tick:
                next_tick = time.monotonic() + period
            now_ns = time.time_ns()
            left, right, state = core.update(now_ns)
            if state != last_state:
                ctx.log.info("motor %s -> %s", last_state, state)
                last_state = state
            pub.put(messages.wheel_demand_msg(now_ns, left, right, state))
            if bridge is not None:
                flags = (FLAG_WATCHDOG if state == "watchdog" else 0) | (
                    FLAG_STOP if state == "stopped" else 0
                )
                bridge.send_motor_demand(left, right, flags)
    finally:
        if bridge is not None:
            bridge.send_motor_demand(0.0, 0.0, FLAG_STOP)
            bridge.close()


HELP = """The motor driver: follows only fresh assistance commands, with the chair's
acceleration limits; without a fresh one for command_timeout (at most 150 ms) the wheels
ramp to a stop. output=sim drives the simulated chair; output=serial:<port> drives the
chair controller's serial bridge and reports the wheels' speeds from it."""


def main(argv: list[str] | None = None) -> int:
    return run_service("motor", serve, make_params, argv, HELP)


if __name__ == "__main__":
    sys.exit(main())
