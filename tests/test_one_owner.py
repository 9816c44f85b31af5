"""One owner per actuator and per port, one stack per chair: with real processes.

A second motor driver for the same chair refuses to run (liveliness claims), two started
together leave exactly one; a second owner of a serial port is refused whatever its chair
(an exclusive lock on the device); `up` refuses, before starting anything, a second stack
for a chair that is alive at its endpoint, naming the endpoint and the services.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from shared.bus import Envelope
from tests.procs import REPO, UpRun, forcefield, free_port
from tests.timing import RERUN_TIMING
from tools.common import terminate


def _exits(p: subprocess.Popen, timeout: float = 15.0) -> int:
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        pytest.fail("the second owner kept running")


def test_a_second_motor_driver_for_the_chair_refuses_to_run(stack) -> None:  # noqa: ANN001
    stack.start("router")
    stack.start("motor", alias="first")
    stack.wait_alive("router", "motor")
    sources: set[bytes] = set()
    sub = stack.client().declare_subscriber(
        stack.key("motor/command"),
        lambda s: sources.add(Envelope.unpack("motor/command", s.attachment.to_bytes()).source),
    )
    second = stack.start("motor", alias="second")
    assert _exits(second) == 3
    log = stack.log("second")
    assert f"another motor driver is live on chair {stack.chair_id}" in log, log
    assert f"pid {stack.procs['first'].pid}" in log, log
    time.sleep(0.3)
    sub.undeclare()
    assert stack.procs["first"].poll() is None, "the first motor driver stopped"
    assert len(sources) == 1, "the refused driver published motor/command"


def test_two_motor_drivers_started_together_leave_exactly_one(stack) -> None:  # noqa: ANN001
    stack.start("router")
    stack.wait_alive("router")
    a = stack.start("motor", alias="a")
    b = stack.start("motor", alias="b")
    deadline = time.monotonic() + 20
    while a.poll() is None and b.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(1.0)  # the survivor stays
    codes = sorted([a.poll(), b.poll()], key=lambda c: c is None)
    assert codes[0] == 3 and codes[1] is None, (codes, stack.log("a"), stack.log("b"))


def test_a_serial_port_has_one_owner_whatever_the_chair(stack, tmp_path: Path) -> None:  # noqa: ANN001
    """Two joystick gateways on one serial port, different chairs: the second is refused."""
    import pty

    master, slave = pty.openpty()
    port = os.ttyname(slave)
    try:
        stack.start("router")
        stack.start("joystick", "--set", f"source=serial:{port}", alias="first")
        stack.wait_alive("router", "joystick")
        other = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "joystick", "--chair-id", stack.chair_id + "b",
             "--connect", stack.endpoint, "--set", f"source=serial:{port}"],
            cwd=REPO, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert _exits(other) == 3
        err = other.stderr.read()
        assert f"{port} is held by another process" in err, err
        assert stack.procs["first"].poll() is None
    finally:
        os.close(master)
        os.close(slave)


def _mini_profile(tmp: Path) -> Path:
    p = tmp / "mini.yaml"
    p.write_text("name: mini\nservices:\n  - {name: router}\n  - {name: arbiter}\n")
    return p


@pytest.mark.flaky(**RERUN_TIMING)  # start-up timing on a loaded machine
def test_up_refuses_a_second_stack_for_a_live_chair_before_starting_anything(tmp_path) -> None:  # noqa: ANN001
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    tag = f"own{os.getpid()}"
    profile = _mini_profile(tmp_path)
    first = UpRun("--profile", str(profile), "--chair-id", tag, "--endpoint", endpoint,
                  "--record", "off", "--view", "off")  # fmt: skip
    try:
        first.wait_for("services up")
        t0 = time.monotonic()
        r = forcefield("up", "--chair-id", tag, "--endpoint", endpoint, "--record", "off",
                       "--view", "off")  # fmt: skip
        took = time.monotonic() - t0
        assert r.returncode == 2, r.stderr
        assert f"a stack for chair {tag} is already running at {endpoint}" in r.stderr
        assert "arbiter" in r.stderr and "router" in r.stderr and "nothing started" in r.stderr
        assert "starting" not in r.stderr, r.stderr
        print(f"second up refused in {took:.1f} s")
        other = forcefield("up", "--chair-id", tag + "x", "--endpoint", endpoint, "--record",
                           "off", "--view", "off")  # fmt: skip
        assert other.returncode == 2
        assert f"another router already listens at {endpoint}" in other.stderr, other.stderr
        assert first.proc.poll() is None, "the first stack stopped"
    finally:
        first.stop()


@pytest.mark.flaky(**RERUN_TIMING)
def test_when_two_buses_join_the_later_motor_driver_stops(tmp_path: Path) -> None:
    """Each motor driver alone on its own router; a third router then links the two: the
    driver that started later sees the older claim and stops (exit 3)."""
    tag = f"join{os.getpid()}"
    a, b = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    procs = []

    def run(*args: str) -> subprocess.Popen:
        log = open(tmp_path / f"{len(procs)}.log", "wb")  # noqa: SIM115 - closed with the test
        p = subprocess.Popen([sys.executable, "-m", "tools.cli", *args, "--chair-id", tag],
                             cwd=REPO, stderr=log, stdout=log)  # fmt: skip
        procs.append(p)
        return p

    try:
        run("router", "--listen", a)
        run("router", "--listen", b)
        older = run("motor", "--connect", a)
        time.sleep(3.0)  # older's claim is made before the newer starts
        newer = run("motor", "--connect", b)
        time.sleep(3.0)
        assert older.poll() is None and newer.poll() is None, "each alone runs"
        run("router", "--listen", f"tcp/127.0.0.1:{free_port()}", "--connect", a, "--connect", b)
        assert _exits(newer, 20) == 3
        log = (tmp_path / "3.log").read_text()
        assert f"another motor driver is live on chair {tag} (pid {older.pid}" in log, log
        assert older.poll() is None, "the older driver stopped"
    finally:
        terminate(reversed(procs))
