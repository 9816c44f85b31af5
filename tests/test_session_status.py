"""A person's session: never ended for lack of progress, collisions counted after the run;
`up`'s status line says what the field does or why the chair stopped, and marks a silent
or neutral-filled source in red; on a terminal it stays at the bottom under the logs."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import time

import pytest

from services.sim.events import RunMonitor
from shared import messages
from shared.config import load_chair
from shared.types import JoystickDemand, Pose2D
from tests.procs import REPO, free_port
from tests.samples import box_room, legs_field
from tests.timing import RERUN_TIMING
from tools.up import Monitor, status_line


def test_an_interactive_session_never_ends_for_lack_of_progress() -> None:
    mon = RunMonitor(box_room(), load_chair(None), no_progress_s=math.inf)
    for i in range(600):  # a minute standing still, off the goal
        assert mon.update(i * 0.1, Pose2D(3.0, 1.0, 0.0)) == []
    assert not mon.ended
    timed = RunMonitor(box_room(), load_chair(None))  # a virtual driver's run does end
    ends = [e for i in range(200) for e in timed.update(i * 0.1, Pose2D(3.0, 1.0, 0.0))]
    assert [e.kind for e in ends] == ["no_progress"]


def test_collisions_after_the_run_ended_count_for_the_session_not_the_run() -> None:
    mon = RunMonitor(box_room(), load_chair(None))
    goal = Pose2D(4.0, 0.0, 0.0)
    assert [e.kind for e in mon.update(1.0, goal)] == ["goal"]
    ev = mon.contact_begin(2.0, "legs", "wall-east", (4.9, 0.0), goal)
    assert ev is not None and ev.obstacle == "wall-east"  # published: up counts it
    assert mon.outcome().collisions == [] and mon.outcome().reason == "goal"


def _fed(**latest: bytes) -> Monitor:
    mon = Monitor("c")
    mon.latest.update(latest)
    mon.digest()
    return mon


def test_status_line_names_the_acting_quadrant_force_layer_and_range() -> None:
    field = messages.field_msg(1, "dlaff3d", 1.0, 1.0, (0.63, 0.1, 0.0, 0.0), legs_field(0.63))
    mon = _fed(**{"arbiter/field": messages.encode("arbiter/field", field)})
    plain, _ = status_line(mon, {}, 1.0, [])
    assert "FL F=0.63 legs 1.00 m" in plain, plain


def test_status_line_gives_the_stop_reason_and_marks_silent_sources_red() -> None:
    cmd = messages.wheel_command_msg(
        1, "dlaff3d", JoystickDemand(0, 0), 0, 0, 0, 0, (0, 0, 0, 0), "perception stale"
    )
    joy = messages.joy(
        JoystickDemand(0.0, 0.0, source="serial:/dev/x neutral: serial: no frame for 100 ms"), 1
    )
    mon = _fed(
        **{
            "arbiter/command": messages.encode("arbiter/command", cmd),
            "joystick": messages.encode("joystick", joy),
        }
    )
    mon.last_seen["sensors/depth"] = time.monotonic()  # depth fresh, scan never seen
    plain, parts = status_line(
        mon,
        {"sensors/depth": 30},
        1.0,
        [],
        sources={"sensors/depth": "sensors", "sensors/scan": "sensors"},
        devices={"lidar /dev/forcefield-lidar": "cannot open: [Errno 2] No such file or d"},
    )
    assert "stop: perception stale" in plain
    red = " ".join(p for p, style in parts if "red" in style)
    assert "scan silent never (sensors)" in red and "depth silent" not in red
    assert "joy neutral: serial: no frame for 100 ms" in red
    assert "lidar: not found" in red


@pytest.mark.flaky(**RERUN_TIMING)
def test_on_a_terminal_the_status_line_stays_at_the_bottom_under_the_logs() -> None:
    """`up` in a real terminal (tmux): the services' log lines scroll above the status
    line; none is glued onto it."""
    if shutil.which("tmux") is None:
        if os.environ.get("CI"):
            pytest.fail("tmux is missing: .ci/run installs Debian's tmux package")
        pytest.skip("needs tmux (apt-get install tmux)")
    tag = f"tty{os.getpid()}"
    sock = f"ff{os.getpid()}"
    cmd = (
        f"cd {REPO} && {REPO}/.venv/bin/python -m tools.cli up --chair-id {tag} --endpoint"
        f" tcp/127.0.0.1:{free_port()} --record off --view off --duration 6"
        " --set sim.depth_scale=0.25; sleep 30"
    )
    tmux = ["tmux", "-L", sock]
    subprocess.run([*tmux, "new-session", "-d", "-x", "220", "-y", "40", cmd], check=True)
    screens = []
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end:
            time.sleep(1.0)
            screen = subprocess.run(
                [*tmux, "capture-pane", "-p"], capture_output=True, text=True
            ).stdout
            screens.append(screen)
            if "stopping after" in screen and "alive 6/6" in screen and " INFO " in screen:
                break
        rows = [r for r in screens[-1].splitlines() if r.strip()]
        status = max(i for i, r in enumerate(rows) if "] alive " in r)  # may wrap below
        logs = [i for i, r in enumerate(rows) if " INFO " in r or " WARNING " in r]
        assert logs and max(logs) < status, f"a log line below the status line:\n{screens[-1]}"
        glued = [r for s in screens for r in s.splitlines() if "alive " in r and " INFO " in r]
        assert not glued, glued
    finally:
        subprocess.run([*tmux, "kill-server"], capture_output=True)
