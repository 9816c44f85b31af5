"""Missing hardware is visible: `up --profile chair` on a machine without the chair's
devices names each missing device at start, the status line marks the silent sources
and the missing devices, and each serial link logs under its owner's name."""

from __future__ import annotations

import os

import pytest

from tests.procs import forcefield, free_port
from tests.timing import RERUN_TIMING, margin


@pytest.mark.flaky(**RERUN_TIMING)  # a whole stack on a loaded 2-core machine
def test_chair_profile_without_devices_says_which_are_missing() -> None:
    tag = f"dev{os.getpid()}"
    r = forcefield(
        "up", "--profile", "chair", "--chair-id", tag, "--endpoint",
        f"tcp/127.0.0.1:{free_port()}", "--record", "off", "--view", "off", "--duration", "3",
        timeout=90,
    )  # fmt: skip
    err = r.stderr
    margin("did not come up within" not in err, err[-2000:])  # a loaded machine's start-up
    assert r.returncode == 0, err
    for dev in (
        "lidar /dev/forcefield-lidar",
        "depth /dev/forcefield-depth",
        "motor link /dev/forcefield-bridge-motor",
        "joystick serial:/dev/forcefield-bridge-joystick",
    ):
        assert f"device missing: {dev}" in err, (dev, err[-3000:])
    status = [ln for ln in err.splitlines() if " alive " in ln]
    assert status, err
    assert "scan silent" in status[-1] and "depth silent" in status[-1], status[-1]
    assert "not found" in status[-1] and "stop: " in status[-1], status[-1]
    assert f"motor[{tag}]: serial:/dev/forcefield-bridge-motor: cannot open" in err
    assert f"joystick[{tag}]: serial:/dev/forcefield-bridge-joystick: cannot open" in err
    assert "forcefield.joystick: serial:/dev/forcefield-bridge-motor" not in err
    assert "the stack stops at the end of the run" not in err  # no virtual driver here
