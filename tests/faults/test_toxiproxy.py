"""Network faults on one service's link to the router, through Toxiproxy.

The driving stack of test_stack_faults, with the arbiter (its joystick and layers in, its
commands out) and the perception (depth images in) each connected through a Toxiproxy
proxy. Latency with jitter, a bandwidth limit, connection resets and a black hole; in
every case no command older than the contract acts, and the stack drives again once the
toxic is gone. Skipped when toxiproxy-server is not built (.ci/run builds it).
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from tests.faults.harness import (
    COMMAND_TIMEOUT_S,
    PERIOD_S,
    DriveStack,
    motor_stop,
    received,
    rising_after,
    unsafe_arbiter_commands,
    unsafe_motor_outputs,
)
from tests.faults.toxi import Toxiproxy, binary
from tests.timing import margin

pytestmark = [
    pytest.mark.slow,
    pytest.mark.timeout(240),
    pytest.mark.skipif(
        binary() is None,
        reason="toxiproxy-server not built: GOBIN=.cache/bin go install"
        " github.com/Shopify/toxiproxy/v2/cmd/server@v2.11.0 (what .ci/run does)",
    ),
]

MARGIN_MS = 120.0


@pytest.fixture(scope="module")
def net(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[DriveStack, Toxiproxy]]:
    tmp = tmp_path_factory.mktemp("toxi")
    tp = Toxiproxy.start(tmp / "toxiproxy.log")
    assert tp is not None
    d = DriveStack(tmp)
    try:
        for name in ("arbiter", "perception"):
            d.via[name] = f"tcp/127.0.0.1:{tp.proxy(name, d.stack.port)}"
        d.up()
        d.wait_driving()
        yield d, tp
    finally:
        d.close()
        tp.close()


def _window(d: DriveStack, seconds: float) -> tuple[int, list]:
    t = time.time_ns()
    time.sleep(seconds)
    return t, d.rows()


def _driving_share(rows: list, since: int) -> float:
    out = received(rows, "motor/command", since)
    return sum(r.state == "drive" and r.left > 0.3 for r in out) / max(1, len(out))


def test_latency_with_jitter(net) -> None:  # noqa: ANN001
    d, tp = net
    d.wait_driving()
    tp.both("arbiter", "lat", "latency", latency=25, jitter=10)  # 50 ms round trip
    try:
        t, rows = _window(d, 3.0)
    finally:
        tp.clear("arbiter")
    cmds = received(rows, "arbiter/command", t)
    ages = sorted((c.recv_ns - c.stamp_ns) / 1e6 for c in cmds)
    share = _driving_share(rows, t + int(0.5e9))
    assert not unsafe_arbiter_commands(rows) and not unsafe_motor_outputs(rows)
    margin(share > 0.9, f"driving {share:.0%}")  # 50 ms is inside the 150 ms contract
    d.wait_driving()
    tp.both("arbiter", "lat", "latency", latency=200, jitter=20)  # beyond the contract
    try:
        t, rows = _window(d, 2.0)
    finally:
        tp.clear("arbiter")
    late = [c for c in received(rows, "arbiter/command", t + int(0.6e9))]
    assert late and not any(c.moving for c in late)  # stale joystick: zero commands
    assert not unsafe_arbiter_commands(rows) and not unsafe_motor_outputs(rows)
    moving = [m for m in received(rows, "motor/command", t + int(0.8e9)) if m.moving]
    assert not moving
    d.wait_driving()
    print(
        f"\ntoxiproxy latency 25+-10 ms each way on the arbiter's link: commands reach the"
        f" router {ages[len(ages) // 2]:.0f} ms (median), {ages[-1]:.0f} ms (worst) after their"
        f" stamp; driving {share:.0%} of the time. 200 ms each way: every command zero"
        f" ({late[0].state}), the chair stopped"
    )


def test_bandwidth_limit_on_perception(net) -> None:  # noqa: ANN001
    d, tp = net
    d.wait_driving()
    tp.toxic("perception", "bw", "bandwidth", "downstream", rate=20)  # KB/s, depth is ~1 MB/s
    try:
        t, rows = _window(d, 2.5)
    finally:
        tp.clear("perception")
    cmds = received(rows, "arbiter/command", t + int(1.0e9))
    assert cmds and not any(c.moving for c in cmds)
    assert {c.state for c in cmds} == {"perception stale"}
    assert not unsafe_arbiter_commands(rows) and not unsafe_motor_outputs(rows)
    t_clear = time.monotonic()
    d.wait_driving(timeout=30)
    print(
        "\ntoxiproxy 20 KB/s on perception's link: layers go stale, every command zero;"
        f" driving again {time.monotonic() - t_clear:.1f} s after the limit is lifted"
    )


def test_black_hole_then_resets(net) -> None:  # noqa: ANN001
    d, tp = net
    d.wait_driving()
    t_cut = time.time_ns()
    tp.both("arbiter", "hole", "timeout", timeout=0)  # data stops, the connection stays
    try:
        _, rows = _window(d, 2.0)
    finally:
        tp.clear("arbiter")
    t0 = max(c.stamp_ns for c in received(rows, "arbiter/command", t_cut - int(0.5e9)))
    f = motor_stop(rows, t0)
    assert not unsafe_motor_outputs(rows) and not rising_after(rows, t0, t_cut + int(1.5e9))
    margin(f.ramp_ms <= (COMMAND_TIMEOUT_S + PERIOD_S) * 1e3 + MARGIN_MS, f)
    t_clear = time.monotonic()
    d.wait_driving(timeout=30)
    back_hole = time.monotonic() - t_clear
    tp.both("arbiter", "reset", "reset_peer", timeout=500)
    try:
        t, rows = _window(d, 2.5)
    finally:
        tp.clear("arbiter")
    assert not unsafe_arbiter_commands(rows) and not unsafe_motor_outputs(rows)
    assert d.stack.procs["arbiter"].poll() is None
    t_clear = time.monotonic()
    d.wait_driving(timeout=30)
    back_reset = time.monotonic() - t_clear
    print(
        f"\ntoxiproxy black hole on the arbiter's link: the motor stops following"
        f" {f.ramp_ms:.0f} ms after the last command (zero after {f.zero_ms:.0f} ms at"
        f" {f.speed:.2f} m/s); driving {back_hole:.1f} s after it ends. reset_peer every"
        f" 500 ms for 2.5 s: driving {back_reset:.1f} s after it ends"
    )
