"""With no router at all: every service says so, naming the endpoint, and still ends at
once on SIGINT/SIGTERM; the tools' errors carry no library source paths."""

from __future__ import annotations

import datetime
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services.record.writer import McapSink
from shared import messages
from shared.bus import zenoh_error_text
from shared.types import JoystickDemand
from tests.procs import REPO, forcefield, free_port
from tests.timing import RERUN_TIMING, margin

SAY_WITHIN_S = 3.0  # the contract: "cannot reach" on stderr within 3 s
EXIT_WITHIN_S = 2.0  # every process ends within 2 s of SIGINT/SIGTERM
STAMP = re.compile(r"^(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}) ")


def _t(line: str) -> float:
    m = STAMP.match(line)
    assert m, line
    return datetime.datetime.strptime(m.group(1), "%Y-%m-%dT%H:%M:%S.%f").timestamp()


def _tiny_recording(path: Path) -> Path:
    sink = McapSink(path, "t", compression="none")
    for i in range(3):
        t = i * 10_000_000
        payload = messages.encode("joystick", messages.joy(JoystickDemand(0.0, 0.0), t))
        sink.write("joystick", payload, messages.Envelope(i + 1, t).pack(), t)
    sink.close()
    return path


@pytest.mark.flaky(**RERUN_TIMING)  # seven Python start-ups at once on a loaded 2-core machine
def test_every_service_says_it_cannot_reach_its_router_and_stops_at_once(tmp_path) -> None:  # noqa: ANN001
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    rec = _tiny_recording(tmp_path / "r.mcap")
    services = {
        "sim": ["--set", "depth_scale=0.25"],
        "perception": [],
        "arbiter": [],
        "motor": [],
        "joystick": [],
        "record": ["--out", str(tmp_path / "out.mcap")],
        "view": ["--out", str(tmp_path / "out.rrd")],
        "replay": [str(rec)],
        "bridge": ["--set", f"port={tmp_path}/no-port", "--set",
                   f"joystick_link={tmp_path}/j", "--set", f"motor_link={tmp_path}/m"],
        "sensors": ["--config", "deploy/devices/chair.yaml"],
    }  # fmt: skip
    procs = {}
    for i, (name, extra) in enumerate(services.items()):
        procs[name] = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", name, "--connect", endpoint, *extra],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        procs[name].sig = signal.SIGINT if i % 2 else signal.SIGTERM  # type: ignore[attr-defined]
    try:
        logs: dict[str, list[str]] = {}
        for name, p in procs.items():
            lines: list[str] = []
            deadline = time.monotonic() + 40
            while time.monotonic() < deadline:
                line = p.stderr.readline()
                assert line, f"{name} ended before saying anything: {lines}"
                lines.append(line)
                if "cannot reach the router" in line:
                    break
            logs[name] = lines
            assert "cannot reach the router" in lines[-1], f"{name}: {lines}"
            assert endpoint in lines[-1] and ".rs:" not in lines[-1], lines[-1]
            started = next(ln for ln in lines if " starting: " in ln)
            said = _t(lines[-1]) - _t(started)
            margin(said <= SAY_WITHIN_S, f"{name} said it after {said:.2f} s")
        took = {}
        for name, p in procs.items():
            t0 = time.monotonic()
            p.send_signal(p.sig)  # type: ignore[attr-defined]
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                pytest.fail(f"{name} did not end on {p.sig!r} with no router")  # type: ignore[attr-defined]
            took[name] = time.monotonic() - t0
            assert p.returncode == 0, (name, p.returncode, p.stderr.read())
        print("exit after the signal, no router:", {k: round(v, 2) for k, v in took.items()})
        slow = {k: v for k, v in took.items() if v > EXIT_WITHIN_S}
        assert not slow, slow
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()


@pytest.mark.parametrize("tool", [["status"], ["params", "arbiter"]])
def test_tools_name_the_endpoint_without_library_source_paths(tool: list[str]) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    r = forcefield(*tool, "--connect", endpoint)
    assert r.returncode == 1
    assert f"cannot reach the router at {endpoint}" in r.stderr, r.stderr
    assert ".rs:" not in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_zenoh_error_text_drops_the_rust_source_location() -> None:
    raw = (
        "Unable to connect to any of [Single(tcp/127.0.0.1:1)]. Timeout! at /root/.cargo/"
        "git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/zenoh/src/net/runtime/orchestrator.rs:388."
    )
    assert zenoh_error_text(Exception(raw)) == (
        "Unable to connect to any of [Single(tcp/127.0.0.1:1)]. Timeout!"
    )
    assert zenoh_error_text(Exception("plain")) == "plain"


@pytest.mark.flaky(**RERUN_TIMING)
def test_a_service_whose_router_died_still_stops_at_once(stack) -> None:  # noqa: ANN001
    stack.start("router")
    stack.start("arbiter")
    stack.wait_alive("router", "arbiter")
    stack.stop("router", signal.SIGKILL)
    time.sleep(1.5)  # the session notices its router is gone (lease 1 s)
    t0 = time.monotonic()
    assert stack.stop("arbiter", signal.SIGTERM, timeout=10) == 0
    took = time.monotonic() - t0
    print(f"arbiter ended {took:.2f} s after SIGTERM, its router dead")
    margin(took <= EXIT_WITHIN_S, f"took {took:.2f} s")
