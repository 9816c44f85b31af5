"""The motor driver's core: which wheel demands to send, given the commands so far.

It carries the safety contract's last link: a command is followed only while it is
fresh, and without a fresh command for `command_timeout` the wheels ramp to a stop at
`decel`. Fresh = stamp and sequence newer than the last accepted command, stamp not
older than `command_timeout` and not more than `future_tolerance` in the future.
Each wheel ramps toward its target at `accel` while its speed grows and at `decel`
while it falls or reverses, so the chair never jerks whatever the arbiter sends.

Pure: times come in as integer nanoseconds (the bus stamps' clock), no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared import contract
from shared.config import (
    ChairProfile,
    Params,
    bounded,
    chair_limit,
    contract_bounded,
    contract_limit,
    require,
)

DRIVE = "drive"  # following a fresh command
WATCHDOG = "watchdog"  # no fresh command: ramping to a stop
STOPPED = "stopped"  # no fresh command and both wheels at rest


def wheel_limit(chair: ChairProfile) -> float:
    """The chair's `drive.wheel_limit` (1.632 m/s for the default chair)."""
    return chair.drive.wheel_limit


WHEEL_LIMIT = chair_limit("drive.max_speed + track * max_turn / 2", wheel_limit)


@dataclass
class MotorParams(Params):
    """Run-time parameters of the motor driver (defaults: the default chair profile).

    max_wheel_speed defaults to the chair's `wheel_limit`, so the clamp catches faults
    without bending valid commands. Bounds (once bound to a chair profile): timeouts at
    most the contract's, accel and the wheel limit at most the profile's, and decel the
    profile's (the contract's stop ramp: gentler would stop later, harder than the chair).
    """

    command_timeout: float = contract_bounded(  # s, the watchdog
        contract.COMMAND_TIMEOUT_S, "command timeout"
    )
    future_tolerance: float = contract_bounded(  # s, how far ahead a stamp may be (skew)
        contract.FUTURE_TOLERANCE_S, "future tolerance", gt=None, ge=0.0
    )
    # m/s^2 per wheel, speed growing
    accel: float = bounded(1.0, gt=0.0, le=chair_limit("drive.accel"))
    # m/s^2 per wheel, speed falling or reversing, and the watchdog stop
    decel: float = bounded(
        2.0, gt=0.0, ge=chair_limit("drive.decel"), le=chair_limit("drive.decel")
    )
    # m/s, |wheel demand| limit
    max_wheel_speed: float = bounded(1.632, gt=0.0, le=WHEEL_LIMIT)
    max_dt: float = contract_bounded(  # s, the longest step one update may accelerate over
        contract.MAX_STEP_S, "longest motor step"
    )
    # m/s^2 of the watchdog's stop; 0 = `decel` (the brief's contract: ramp at the
    # configured deceleration). An emergency-stop policy sets it higher, at the price of
    # a harder stop for the person in the chair (docs/safety.md); never gentler than decel.
    watchdog_decel: float = bounded(
        0.0,
        ge=0.0,
        le=contract_limit(contract.MAX_EMERGENCY_DECEL, "hardest emergency stop (2.5 g)"),
    )

    @classmethod
    def from_chair(cls, chair: ChairProfile, **overrides: float) -> MotorParams:
        d = chair.drive
        p = cls(accel=d.accel, decel=d.decel, max_wheel_speed=wheel_limit(chair))
        p.bind(chair)
        p.update(overrides)
        return p

    def validate(self) -> None:
        require(
            self.watchdog_decel == 0 or self.watchdog_decel >= self.decel,
            "watchdog_decel",
            f"{self.watchdog_decel:g} refused: 0 (= decel) or at least decel"
            f" {self.decel:g} m/s^2 (a watchdog stop may not be gentler than decel)",
        )


COUNTER_NAMES = (
    "accepted",
    "stale",
    "duplicate",
    "out_of_order",
    "future",
    "invalid",
    "seq_restart",
    "clamped",
    "watchdog_trips",
)


def ramp(
    current: float,
    target: float,
    dt: float,
    accel: float,
    decel: float,
    accel_dt: float | None = None,
) -> float:
    """One wheel's speed after dt, moving toward target under the accel/decel limits.

    Falling magnitude or a sign change uses decel; on a reversal the time left after
    reaching zero (at decel) is spent accelerating (at accel) the other way. `accel_dt`
    caps the time spent accelerating, so that a stalled loop does not become a jump.
    """
    up_dt = dt if accel_dt is None else min(dt, accel_dt)
    if dt <= 0.0 or current == target:
        return current
    if current != 0.0 and (target == 0.0 or (target > 0.0) != (current > 0.0)):
        t_zero = abs(current) / decel  # slowing toward zero first
        if target == 0.0 or t_zero >= dt:
            return current - math.copysign(min(abs(current), decel * dt), current)
        return math.copysign(min(abs(target), accel * min(dt - t_zero, up_dt)), target)
    if abs(target) < abs(current):
        return current - math.copysign(min(abs(current) - abs(target), decel * dt), current)
    return current + math.copysign(min(abs(target - current), accel * up_dt), target - current)


class MotorCore:
    """Freshness checks on incoming wheel commands and the ramped output with a watchdog."""

    def __init__(self, params: MotorParams | None = None) -> None:
        self.params = params or MotorParams()
        self.counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)
        self._seq: int | None = None
        self._stamp_ns: int | None = None
        self._target = (0.0, 0.0)
        self._out = (0.0, 0.0)
        self._last_update_ns: int | None = None
        self.state = STOPPED

    @property
    def output(self) -> tuple[float, float]:
        return self._out

    def command_age(self, now_ns: int) -> float | None:
        """Seconds since the stamp of the last accepted command (None: never)."""
        return None if self._stamp_ns is None else (now_ns - self._stamp_ns) / 1e9

    def command(self, now_ns: int, stamp_ns: int, seq: int, left: float, right: float) -> bool:
        """Offer a wheel command (m/s); True if it was fresh and is now the target.

        NaN, inf and (with a chair profile bound) demands past the chair's wheel limit are
        invalid and ignored; demands between `max_wheel_speed` and that limit are clamped.

        A sequence number not above the last is accepted only once the last command has
        timed out (the publisher restarted, counted as seq_restart); the stamp must still
        be newer than the last accepted one.
        """
        p = self.params
        c = self.counters
        if not (math.isfinite(left) and math.isfinite(right)) or (
            p.chair is not None and max(abs(left), abs(right)) > wheel_limit(p.chair) + 1e-6
        ):
            c["invalid"] += 1  # beyond what the chair's joystick can ever ask: not a command
            return False
        timed_out = self._stamp_ns is None or (now_ns - self._stamp_ns) > p.command_timeout * 1e9
        if self._seq is not None:
            if seq == self._seq and not timed_out:
                c["duplicate"] += 1
                return False
            if seq < self._seq and not timed_out:
                c["out_of_order"] += 1
                return False
            if self._stamp_ns is not None and stamp_ns <= self._stamp_ns:
                c["out_of_order"] += 1
                return False
        if stamp_ns - now_ns > p.future_tolerance * 1e9:
            c["future"] += 1
            return False
        if now_ns - stamp_ns > p.command_timeout * 1e9:
            c["stale"] += 1
            return False
        if self._seq is not None and seq <= self._seq:
            c["seq_restart"] += 1
        if max(abs(left), abs(right)) > p.max_wheel_speed:
            c["clamped"] += 1  # scaled in update(), so a run-time limit change applies too
        self._seq, self._stamp_ns = seq, stamp_ns
        self._target = (left, right)
        c["accepted"] += 1
        return True

    def update(self, now_ns: int) -> tuple[float, float, str]:
        """The wheel demands (m/s) to send now, and the state: drive, watchdog or stopped."""
        p = self.params
        dt = (
            0.0 if self._last_update_ns is None else max(0.0, (now_ns - self._last_update_ns) / 1e9)
        )
        self._last_update_ns = now_ns
        fresh = self._stamp_ns is not None and (now_ns - self._stamp_ns) <= p.command_timeout * 1e9
        if fresh:
            target = self._target
            state = DRIVE
        else:
            target = (0.0, 0.0)
            if self.state == DRIVE:
                self.counters["watchdog_trips"] += 1
            state = WATCHDOG
        # clamp as a pair, keeping the ratio of the wheels (the path's curvature, eqs 3-4)
        peak = max(abs(target[0]), abs(target[1]))
        if peak > p.max_wheel_speed:
            target = (target[0] * p.max_wheel_speed / peak, target[1] * p.max_wheel_speed / peak)
        decel = p.watchdog_decel if state == WATCHDOG and p.watchdog_decel > 0 else p.decel
        out = [
            ramp(cur, tgt, dt, p.accel, decel, accel_dt=p.max_dt)
            for cur, tgt in zip(self._out, target, strict=True)
        ]
        self._out = (out[0], out[1])
        if state == WATCHDOG and self._out == (0.0, 0.0):
            state = STOPPED
        self.state = state
        return self._out[0], self._out[1], state


__all__ = ["DRIVE", "STOPPED", "WATCHDOG", "MotorCore", "MotorParams", "ramp", "wheel_limit"]
