"""The motor driver core: freshness of commands, ramp limits and the watchdog stop."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.motor.core import DRIVE, STOPPED, WATCHDOG, MotorCore, MotorParams, ramp
from shared.config import ConfigError, load_chair

MS = 1_000_000  # ns


def test_ramp_worked_by_hand() -> None:
    # accel 1 m/s^2 from 0 to 0.5 m/s takes 0.5 s: 0.1 per 0.1 s step, five steps.
    v = 0.0
    for k in range(1, 6):
        v = ramp(v, 0.5, 0.1, accel=1.0, decel=2.0)
        assert v == pytest.approx(0.1 * k)
    assert ramp(v, 0.5, 0.1, 1.0, 2.0) == 0.5  # reached: no overshoot
    # decel 2 m/s^2 from 0.5 to 0.2: 0.2 per 0.1 s -> 0.3, then 0.2 (not past it)
    assert ramp(0.5, 0.2, 0.1, 1.0, 2.0) == pytest.approx(0.3)
    assert ramp(0.3, 0.2, 0.1, 1.0, 2.0) == pytest.approx(0.2)
    # reversal 0.5 -> -0.5 over 0.5 s: 0.25 s to reach zero at decel 2, then 0.25 s at
    # accel 1 the other way: -0.25
    assert ramp(0.5, -0.5, 0.5, 1.0, 2.0) == pytest.approx(-0.25)
    # reversal slower than one step: only the decel part, 0.5 - 2*0.1 = 0.3
    assert ramp(0.5, -0.5, 0.1, 1.0, 2.0) == pytest.approx(0.3)
    # backwards speed growing uses accel: -0.1 -> -0.2 in 0.1 s
    assert ramp(-0.1, -1.0, 0.1, 1.0, 2.0) == pytest.approx(-0.2)


def test_core_ramps_up_in_half_a_second() -> None:
    core = MotorCore(MotorParams(accel=1.0, decel=2.0))
    outs = []
    core.update(0)
    for k in range(1, 61):  # 10 ms loop, a fresh command each step
        now = k * 10 * MS
        assert core.command(now, now, k, 0.5, 0.5)
        outs.append(core.update(now))
    assert outs[48][0] == pytest.approx(0.49)  # t = 0.49 s
    assert outs[49][:2] == pytest.approx((0.5, 0.5))  # t = 0.50 s
    assert outs[-1] == (pytest.approx(0.5), pytest.approx(0.5), DRIVE)


def test_watchdog_ramps_to_zero_by_timeout_plus_v_over_decel() -> None:
    p = MotorParams(accel=1.0, decel=2.0, command_timeout=0.15)
    core = MotorCore(p)
    core.update(0)
    now = 0
    for k in range(1, 151):  # 1.5 s at 1.0 m/s demand: reaches 1.0 after 1 s
        now = k * 10 * MS
        core.command(now, now, k, 1.0, 1.0)
        core.update(now)
    assert core.output == pytest.approx((1.0, 1.0))
    last = now  # the last fresh command's stamp
    states = {}
    for k in range(1, 101):
        t = last + k * 10 * MS
        left, right, state = core.update(t)
        states[k * 10] = (left, state)
    assert states[150][1] == DRIVE  # 150 ms: still fresh (not older than the timeout)
    assert states[160][1] == WATCHDOG
    # ramps, not jumps: 100 ms into the stop, 1.0 - 2.0 * 0.1 = 0.8 (within one 10 ms step)
    assert 0.78 <= states[250][0] <= 0.82
    # zero by command_timeout + v/decel = 0.15 + 1.0/2.0 = 0.65 s (+ one 10 ms step)
    assert states[660][0] == 0.0 and states[660][1] == STOPPED
    assert states[600][0] > 0.0
    assert core.counters["watchdog_trips"] == 1
    # a fresh command after the stop drives again
    t = last + 2000 * MS
    assert core.command(t, t, 1000, 0.2, 0.2)
    assert core.update(t + 10 * MS)[2] == DRIVE


def test_stale_duplicate_out_of_order_future_ignored_and_counted() -> None:
    core = MotorCore(MotorParams(command_timeout=0.15, future_tolerance=0.05))
    now = 10_000 * MS
    assert core.command(now, now - 10 * MS, 5, 0.3, 0.3)
    assert not core.command(now, now - 5 * MS, 5, 0.9, 0.9)  # same seq
    assert not core.command(now, now - 5 * MS, 4, 0.9, 0.9)  # older seq
    assert not core.command(now, now - 20 * MS, 6, 0.9, 0.9)  # older stamp, newer seq
    assert not core.command(now, now + 60 * MS, 7, 0.9, 0.9)  # 60 ms in the future
    assert not core.command(now, now, 9, float("nan"), 0.0)
    later = now + 300 * MS  # newer than the last accepted stamp, but 151 ms old on arrival
    assert not core.command(later, later - 151 * MS, 8, 0.9, 0.9)
    now = later
    assert core.command(now, now + 40 * MS, 10, 0.4, 0.4)  # 40 ms ahead: within tolerance
    c = core.counters
    assert (c["accepted"], c["duplicate"], c["out_of_order"], c["future"], c["stale"]) == (
        2,
        1,
        2,
        1,
        1,
    )
    assert c["invalid"] == 1
    core.update(now)
    core.update(now + 100 * MS)
    assert core.output[0] > 0.0  # following the 0.4 command, not any ignored 0.9


def test_restarted_publisher_accepted_after_the_timeout() -> None:
    core = MotorCore()
    t0 = 5_000 * MS
    assert core.command(t0, t0, 900, 0.3, 0.3)
    t1 = t0 + 100 * MS
    assert not core.command(t1, t1, 0, 0.3, 0.3)  # within the timeout: out of order
    t2 = t0 + 400 * MS  # the arbiter restarted; its sequence starts again at 0
    assert core.command(t2, t2, 0, 0.3, 0.3)
    assert core.counters["seq_restart"] == 1
    assert not core.command(t2, t0 + 50 * MS, 1, 0.3, 0.3)  # but never an older stamp


def test_clamp_keeps_the_wheel_ratio() -> None:
    p = MotorParams(max_wheel_speed=1.0, accel=100.0, decel=100.0)
    core = MotorCore(p)
    core.update(0)
    core.command(10 * MS, 10 * MS, 1, 2.0, 1.0)
    left, right, _ = core.update(50 * MS)
    assert (left, right) == pytest.approx((1.0, 0.5))  # scaled together: same curvature
    assert core.counters["clamped"] == 1


def test_params_from_chair_and_validation() -> None:
    p = MotorParams.from_chair(load_chair())
    # default chair: max_speed 1.2 + track 0.54 * max_turn 1.6 / 2 = 1.632 m/s
    assert p.max_wheel_speed == pytest.approx(1.632)
    assert (p.accel, p.decel, p.command_timeout) == (1.0, 2.0, 0.15)
    with pytest.raises(ConfigError, match="decel"):
        p.update({"decel": -1.0})
    assert p.decel == 2.0  # rejected atomically


ops = st.lists(
    st.tuples(
        st.integers(0, 80),  # ms until the next update
        st.booleans(),  # send a command before it
        st.floats(-5.0, 5.0),
        st.floats(-5.0, 5.0),
        st.integers(-200, 100),  # stamp offset from now, ms
    ),
    max_size=60,
)


@settings(max_examples=200, deadline=None)
@given(ops, st.floats(0.2, 5.0), st.floats(0.2, 5.0), st.floats(0.3, 2.0))
def test_output_bounded_and_ramp_limited(
    seq_ops: list[tuple[int, bool, float, float, int]], accel: float, decel: float, vmax: float
) -> None:
    p = MotorParams(accel=accel, decel=decel, max_wheel_speed=vmax)
    core = MotorCore(p)
    now = 1_000 * MS
    prev = core.update(now)[:2]
    for seq, (dt_ms, send, left, right, offset_ms) in enumerate(seq_ops):
        if send:
            core.command(now, now + offset_ms * MS, seq, left, right)
        now += dt_ms * MS
        out = core.update(now)
        dt = dt_ms / 1000.0
        limit = max(accel, decel) * dt + 1e-9
        for a, b in zip(prev, out[:2], strict=True):
            assert abs(b) <= vmax + 1e-9
            assert abs(b - a) <= limit
            if abs(b) > abs(a) and (a >= 0) == (b >= 0):
                assert abs(b) - abs(a) <= accel * min(dt, p.max_dt) + 1e-9
        assert out[2] in (DRIVE, WATCHDOG, STOPPED)
        prev = out[:2]


def test_an_emergency_watchdog_deceleration_reaches_zero_within_200_ms() -> None:
    # 1.2 m/s, last fresh command at t = 0; the watchdog engages after 150 ms and with
    # watchdog_decel 24 m/s^2 the ramp takes 1.2 / 24 = 50 ms: zero by 200 ms (+ one 10 ms step)
    p = MotorParams(accel=1000.0, decel=2.0, watchdog_decel=24.0)
    core = MotorCore(p)
    ms = 1_000_000
    assert core.command(0, 0, 1, 1.2, 1.2)
    core.update(0)
    core.update(10 * ms)
    assert core.output == (1.2, 1.2)
    t = 10
    while core.output != (0.0, 0.0):
        t += 10
        core.update(t * ms)
        assert t <= 210, core.output
    assert core.state == "stopped"
    # the default (0) keeps the contract's ramp at decel: 1.2 / 2 = 0.6 s after the watchdog
    slow = MotorCore(MotorParams(accel=1000.0, decel=2.0))
    slow.command(0, 0, 1, 1.2, 1.2)
    slow.update(0)
    slow.update(10 * ms)
    for t in range(20, 500, 10):
        slow.update(t * ms)
    assert slow.output[0] > 0.0
