"""Run-time parameters cannot switch the safety contract off.

Timeouts may be lowered, never raised past the contract's 150/200 ms; speeds,
accelerations and the wheel limit never past the chair profile's; a refused value names
the parameter and its bound. Hypothesis sets every service's parameters to hostile values
(FORCEFIELD_FUZZ_EXAMPLES / 20 examples per service: 500 in `make test`, 5,000 in
`make fuzz`); whatever is accepted is checked against the contract as written here, apart
from the bounds' own code, and the motor driver's core is driven with it.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import os
from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.arbiter.dlaff import ArbiterParams
from services.bridge.__main__ import BridgeParams
from services.joystick.__main__ import JoystickParams
from services.motor.__main__ import make_params
from services.motor.core import DRIVE, MotorCore
from services.perception.__main__ import PerceptionParams
from services.record.__main__ import RecordParams
from services.ros2.core import Ros2Params
from services.sensors.__main__ import SensorsParams
from services.sim.__main__ import SimParams
from services.view.__main__ import ViewParams
from shared.config import ChairProfile, ConfigError, Params, load_chair
from shared.service import NoParams
from tools.cli import COMMANDS

CHAIR = load_chair()
SLOW_CHAIR = load_chair(
    overrides={"drive.max_speed": 0.6, "drive.accel": 0.4, "drive.decel": 1.5, "drive.track": 0.5}
)
EXAMPLES = max(50, int(os.environ.get("FORCEFIELD_FUZZ_EXAMPLES", "10000")) // 20)

# every service's parameters, built as its shell builds them (then bound to the chair)
SOURCES: dict[str, Callable[[ChairProfile], Params]] = {
    "arbiter": lambda c: ArbiterParams(),
    "motor": make_params,
    "sim": lambda c: SimParams(),
    "joystick": lambda c: JoystickParams(),
    "perception": lambda c: PerceptionParams(),
    "record": lambda c: RecordParams(),
    "view": lambda c: ViewParams(),
    "bridge": lambda c: BridgeParams(),
    "sensors": lambda c: SensorsParams(),
    "router": lambda c: NoParams(),
    "replay": lambda c: NoParams(),
    "ros2": lambda c: Ros2Params(),
}


def bound_params(service: str, chair: ChairProfile = CHAIR) -> Params:
    p = SOURCES[service](chair)
    p.bind(chair)
    return p


def test_every_services_parameters_are_covered() -> None:
    """A new service (or parameter class) must be added to SOURCES, and so get fuzzed."""
    services = {c for c, (mod, _) in COMMANDS.items() if mod.startswith("services.")}
    assert services == set(SOURCES), services ^ set(SOURCES)
    for c in services:
        importlib.import_module(COMMANDS[c][0])

    def all_subclasses(cls: type) -> set[type]:
        out = set()
        for sub in cls.__subclasses__():
            out |= {sub} | all_subclasses(sub)
        return out

    covered = {type(bound_params(s)) for s in SOURCES}
    covered |= {base for cls in covered for base in cls.__mro__}
    # test-local classes (other test modules) are not a service's
    found = {c for c in all_subclasses(Params) if not c.__module__.startswith("tests.")}
    assert found <= covered, found - covered


# ---------------------------------------------------------------- refusals name the bound


@pytest.mark.parametrize(
    ("service", "key", "value", "message"),
    [
        (
            "arbiter",
            "joystick_timeout",
            3600,
            "joystick_timeout: 3600 refused: may not exceed 0.15 (the safety contract's"
            " joystick timeout)",
        ),
        ("arbiter", "perception_timeout", 0.25, "may not exceed 0.2 (the safety contract's"),
        ("arbiter", "future_tolerance", 1.0, "may not exceed 0.05"),
        ("motor", "command_timeout", 3600, "command_timeout: 3600 refused: may not exceed 0.15"),
        (
            "motor",
            "max_wheel_speed",
            1000,
            "max_wheel_speed: 1000 refused: may not exceed 1.632 (the chair profile's"
            " drive.max_speed + track * max_turn / 2)",
        ),
        (
            "motor",
            "accel",
            1000,
            "accel: 1000 refused: may not exceed 1 (the chair profile's drive.accel)",
        ),
        (
            "motor",
            "decel",
            0.5,
            "decel: 0.5 refused: must be >= 2 (the chair profile's drive.decel)",
        ),
        ("motor", "decel", 50, "decel: 50 refused: may not exceed 2"),
        ("motor", "watchdog_decel", 0.5, "watchdog_decel: 0.5 refused: 0 (= decel) or at least"),
        ("motor", "watchdog_decel", 100, "may not exceed 24.5 (the safety contract's hardest"),
        ("motor", "rate_hz", 1, "rate_hz: 1 refused: must be >= 20 (the safety contract's"),
        ("motor", "future_tolerance", 10, "future_tolerance: 10 refused: may not exceed 0.05"),
        ("sim", "command_timeout", 1, "command_timeout: 1 refused: may not exceed 0.15"),
        ("joystick", "silence_s", 5, "silence_s: 5 refused: may not exceed 0.15"),
        ("bridge", "stale_s", 5, "stale_s: 5 refused: may not exceed 0.15"),
    ],
)
def test_a_value_past_its_bound_is_refused_naming_parameter_and_bound(
    service: str, key: str, value: float, message: str
) -> None:
    p = bound_params(service)
    before = p.as_dict()
    with pytest.raises(ConfigError) as err:
        p.update({key: value})
    assert message in str(err.value), str(err.value)
    assert p.as_dict() == before  # refused atomically


def test_lower_timeouts_and_a_slower_chair_are_accepted() -> None:
    p = bound_params("arbiter")
    p.update({"joystick_timeout": 0.1, "perception_timeout": 0.12})
    assert (p.joystick_timeout, p.perception_timeout) == (0.1, 0.12)
    m = bound_params("motor", SLOW_CHAIR)
    assert (m.accel, m.decel) == (0.4, 1.5)  # the profile's values are the defaults
    # the slower chair's own limits: wheel 0.6 + 0.5 * 1.6 / 2 = 1.0 m/s, accel 0.4
    with pytest.raises(ConfigError, match=r"max_wheel_speed: 1\.2 refused: may not exceed 1 "):
        m.update({"max_wheel_speed": 1.2})
    with pytest.raises(ConfigError, match=r"accel: 1 refused: may not exceed 0\.4"):
        m.update({"accel": 1.0})
    m.update({"max_wheel_speed": 0.8, "accel": 0.3, "watchdog_decel": 12.0})
    assert (m.max_wheel_speed, m.accel, m.watchdog_decel) == (0.8, 0.3, 12.0)


# ---------------------------------------------------------------- the contract, restated


def contract_breaches(service: str, p: Any, chair: ChairProfile) -> list[str]:
    """What the design brief's safety contract forbids, written out apart from the bounds."""
    d = chair.drive
    bad = []

    def within(key: str, lo: float, hi: float, lo_open: bool = True) -> None:
        v = getattr(p, key)
        if not (math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi):
            bad.append(f"{key}={v}")

    if service == "arbiter":
        within("joystick_timeout", 0.0, 0.15)
        within("perception_timeout", 0.0, 0.2)
        within("state_timeout", 0.0, 0.2)
        within("future_tolerance", 0.0, 0.05)
    elif service == "motor":
        within("command_timeout", 0.0, 0.15)
        within("future_tolerance", 0.0, 0.05, lo_open=False)
        within("accel", 0.0, d.accel)
        within("decel", d.decel - 1e-12, d.decel)
        within("max_wheel_speed", 0.0, d.max_speed + d.track * d.max_turn / 2)
        within("max_dt", 0.0, 0.1)
        if p.watchdog_decel != 0:
            within("watchdog_decel", p.decel - 1e-12, 24.5)
        within("rate_hz", 20.0 - 1e-12, 1000.0)
    elif service == "sim":
        within("command_timeout", 0.0, 0.15)
    elif service == "joystick":
        within("silence_s", 0.0, 0.15)
    elif service == "bridge":
        within("stale_s", 0.0, 0.15)
    elif service == "ros2":
        within("cmd_vel_timeout", 0.0, 0.15)
        within("command_timeout", 0.0, 0.15)
    return bad


def motor_breaches(p: Any, chair: ChairProfile) -> list[str]:
    """Drive the motor core with accepted parameters: one full-speed command, then none."""
    d = chair.drive
    limit = d.max_speed + d.track * d.max_turn / 2
    core = MotorCore(p)
    ms = 1_000_000
    period_ns = int(1e9 / p.rate_hz)
    bad = []
    t = 0
    core.update(t)
    prev = (0.0, 0.0)
    core.command(0, 0, 1, limit, limit)
    for _ in range(int(3.0 * p.rate_hz)):  # 3 s: from full speed, zero after at most 1 s
        t += period_ns
        left, right, state = core.update(t)
        for a, b in zip(prev, (left, right), strict=True):
            if abs(b) > limit + 1e-9:
                bad.append(f"wheel {b} above the chair's {limit}")
            if abs(b) - abs(a) > d.accel * min(period_ns / 1e9, 0.1) + 1e-9:
                bad.append(f"accelerated {abs(b) - abs(a)} in one step")
        if state == DRIVE and t > 150 * ms:
            bad.append(f"followed a command {t / 1e6:.0f} ms old")
        prev = (left, right)
        if (left, right) == (0.0, 0.0) and t > 150 * ms:
            break
    # stops following within 150 ms + one period, then at the chair's decel at least
    if prev != (0.0, 0.0) or t > 150 * ms + period_ns + (limit / d.decel) * 1e9 + period_ns:
        bad.append(f"not zero {t / 1e6:.0f} ms after the last command: {prev}")
    return bad


def hostile_values(current: Any) -> st.SearchStrategy[Any]:
    near = [0, -1, 1e-12, 0.5, 1, 1 + 1e-9, 2, 10, 1000, 1e300]
    numbers = st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-(10**6), 10**6),
        st.sampled_from([current * f for f in near] if isinstance(current, int | float) else near),
    )
    return st.one_of(numbers, st.just(current), st.booleans(), st.text(max_size=5), st.none())


@pytest.mark.parametrize("service", sorted(SOURCES))
def test_fuzz_parameters_no_accepted_set_breaks_the_contract(service: str) -> None:
    fields = [f.name for f in dataclasses.fields(bound_params(service))]
    if not fields:
        assert bound_params(service).as_dict() == {}
        return
    seen = {"accepted": 0, "refused": 0}

    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
    )
    @given(
        st.sampled_from([CHAIR, SLOW_CHAIR]),
        st.lists(st.sampled_from(fields), min_size=1, max_size=3, unique=True).flatmap(
            lambda keys: st.tuples(
                st.just(keys),
                st.tuples(*(hostile_values(getattr(bound_params(service), k)) for k in keys)),
            )
        ),
        st.booleans(),
    )
    def run(chair: ChairProfile, case: tuple[list[str], tuple[Any, ...]], twice: bool) -> None:
        p = bound_params(service, chair)
        keys, values = case
        changes = dict(zip(keys, values, strict=True))
        for _ in range(2 if twice else 1):  # a second set starts from the first's result
            try:
                p.update(changes)
            except ConfigError as exc:
                seen["refused"] += 1
                assert any(str(exc).startswith(k) for k in keys), str(exc)
                continue
            seen["accepted"] += 1
            assert not contract_breaches(service, p, chair), (changes, p)
            if service == "motor":
                assert not motor_breaches(p, chair), (changes, p)
            changes = {k: v for k, v in changes.items() if isinstance(v, int | float)}

    run()
    assert seen["refused"] > 0 and seen["accepted"] > 0, seen  # both sides of the bounds
