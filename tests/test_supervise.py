"""`up` supervises: a recorder that dies is restarted while the chair drives on; a service
on the control path whose profile entry says `respawn` stops the chair while it is down
and is restarted. Real processes, SIGKILLed; restart times printed and bounded by the
back-off's first delay plus a start."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest
import zenoh

from shared import messages
from shared.bus import BusConfig, key
from tests.procs import REPO, UpRun, free_port
from tests.test_web_view import web_servers
from tests.timing import RERUN_TIMING, margin
from tools.up import RESPAWN_FIRST_S

RESTART_WITHIN_S = RESPAWN_FIRST_S + 10.0  # the first back-off, then a Python start-up


def _pid_of(tag: str, service: str) -> int:
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if tag.encode() in cmd and service.encode() in cmd and b"up" not in cmd:
                return int(d.name)
    raise AssertionError(f"no {service} process")


class Watch:
    """Liveliness of every service and the wheel demands, from a client of the stack."""

    def __init__(self, endpoint: str, tag: str) -> None:
        self.session = zenoh.open(BusConfig(chair_id=tag, connect=(endpoint,)).zenoh())
        self.lock = threading.Lock()
        self.alive: dict[str, float] = {}  # service -> when its token last appeared
        self.gone: dict[str, float] = {}
        self.wheels: list[tuple[float, float]] = []  # (monotonic, |left| + |right|)

        def on_token(s: zenoh.Sample) -> None:
            name = str(s.key_expr).rsplit("/", 1)[-1]
            with self.lock:
                book = self.alive if s.kind == zenoh.SampleKind.PUT else self.gone
                book[name] = time.monotonic()

        def on_wheels(s: zenoh.Sample) -> None:
            m = messages.decode("motor/command", s.payload.to_bytes())
            with self.lock:
                self.wheels.append((time.monotonic(), abs(m.left) + abs(m.right)))

        self.subs = [
            self.session.liveliness().declare_subscriber(
                key(tag, "alive/*"), on_token, history=True
            ),
            self.session.declare_subscriber(key(tag, "motor/command"), on_wheels),
        ]

    def wait(self, cond, timeout: float, what: str) -> None:  # noqa: ANN001
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if cond():
                    return
            time.sleep(0.05)
        margin(False, f"timed out waiting for {what}")

    def moving_after(self, t: float) -> bool:
        return any(ts > t and w > 0.05 for ts, w in self.wheels)

    def close(self) -> None:
        self.session.close()


def _up(tag: str, endpoint: str, *extra: str) -> UpRun:
    return UpRun("--chair-id", tag, "--endpoint", endpoint, "--stay", "--scenario", "corridor",
                 "--set", "sim.depth_scale=0.25", *extra)  # fmt: skip


@pytest.mark.flaky(**RERUN_TIMING)  # a whole stack on a loaded 2-core machine
def test_a_dead_recorder_is_restarted_while_the_chair_drives_on(tmp_path: Path) -> None:
    tag, endpoint = f"sup{os.getpid()}r", f"tcp/127.0.0.1:{free_port()}"
    web = free_port()
    up = _up(
        tag, endpoint, "--record", str(tmp_path / "run.mcap"), "--view", f"web:127.0.0.1:{web}"
    )
    watch = None
    try:
        up.wait_for("services up")
        watch = Watch(endpoint, tag)
        watch.wait(lambda: watch.moving_after(0), 30, "the chair to move")
        os.kill(_pid_of(tag, "record"), signal.SIGKILL)
        t_kill = time.monotonic()
        watch.wait(lambda: watch.alive.get("record", 0) > t_kill, RESTART_WITHIN_S, "record back")
        back = watch.alive["record"] - t_kill
        watch.wait(lambda: watch.moving_after(t_kill + 0.2), 10, "the chair driving on")
        print(f"recorder back {back:.2f} s after SIGKILL; the chair drove on")
        assert up.proc.poll() is None, "up stopped on the recorder's death"
        text = up.text
        assert "record exited with code -9; the chair drives on; restarting it in 0.5 s" in text
        assert "stopping the chair" not in text
        end = time.monotonic() + 10
        while not (tmp_path / "run-2.mcap").exists():  # a new file: the first one is kept
            margin(time.monotonic() < end, "the restarted recorder wrote no run-2.mcap")
            time.sleep(0.1)
        assert (tmp_path / "run.mcap").stat().st_size > 0
        # the viewer too: its web server goes with it and a new one serves the same port
        old_server = web_servers(web)
        os.kill(_pid_of(tag, "view"), signal.SIGKILL)
        t_kill = time.monotonic()
        watch.wait(lambda: watch.alive.get("view", 0) > t_kill, RESTART_WITHIN_S, "view back")
        new_server = web_servers(web)
        assert len(new_server) == 1 and new_server != old_server, (old_server, new_server)
        print(f"viewer back {watch.alive['view'] - t_kill:.2f} s after SIGKILL")
        assert "view exited with code -9; the chair drives on" in up.text
    finally:
        if watch is not None:
            watch.close()
        code = up.stop()
    assert code == 0, up.text[-3000:]
    assert not web_servers(web), "a web viewer's server outlived the stack"


@pytest.mark.flaky(**RERUN_TIMING)
def test_a_control_path_service_that_says_respawn_stops_the_chair_and_comes_back(
    tmp_path: Path,
) -> None:
    tag, endpoint = f"sup{os.getpid()}a", f"tcp/127.0.0.1:{free_port()}"
    profile = tmp_path / "respawn.yaml"
    text = (REPO / "deploy/stacks/sim.yaml").read_text()
    profile.write_text(
        text.replace('{name: arbiter, args: ["--set", "mode={assist}"]}',
                     '{name: arbiter, args: ["--set", "mode={assist}"], on_exit: respawn}')
    )  # fmt: skip
    assert "on_exit: respawn}" in profile.read_text().split("arbiter")[1]
    up = _up(tag, endpoint, "--record", "off", "--view", "off", "--profile", str(profile))
    watch = None
    try:
        up.wait_for("services up")
        watch = Watch(endpoint, tag)
        watch.wait(lambda: watch.moving_after(0), 30, "the chair to move")
        os.kill(_pid_of(tag, "arbiter"), signal.SIGKILL)
        t_kill = time.monotonic()
        # stopped while it is down: the motor driver's 150 ms watchdog, then its ramp
        watch.wait(
            lambda: any(ts > t_kill and w == 0.0 for ts, w in watch.wheels), 5, "wheels at zero"
        )
        stopped = next(ts for ts, w in watch.wheels if ts > t_kill and w == 0.0) - t_kill
        watch.wait(lambda: watch.alive.get("arbiter", 0) > t_kill, RESTART_WITHIN_S, "arbiter")
        back = watch.alive["arbiter"] - t_kill
        watch.wait(lambda: watch.moving_after(watch.alive["arbiter"]), 15, "moving again")
        print(f"wheels at zero {stopped:.2f} s after the arbiter's SIGKILL; back in {back:.2f} s")
        down = [w for ts, w in watch.wheels if t_kill + 0.5 < ts < t_kill + back]
        assert down and max(down) == 0.0, "the wheels turned while the arbiter was down"
        log = up.text
        assert "arbiter exited with code -9; the chair stops until it is back" in log, log
        assert up.proc.poll() is None
    finally:
        if watch is not None:
            watch.close()
        code = up.stop()
    assert code == 0, up.text[-3000:]
