"""`forcefield up` (what `make up` runs): the whole stack, stopped cleanly in every case."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.procs import REPO, forcefield, free_port
from tests.timing import RERUN_TIMING, margin
from tools.cli import COMMANDS
from tools.up import STACK_DIR, load_stack


def _ours(tag: str) -> list[int]:
    """Pids of live processes whose command line carries this test's chair id."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().split()[2]
        except OSError:
            continue
        if tag in cmd and state != "Z" and int(d.name) != os.getpid():
            pids.append(int(d.name))
    return pids


def _wait_gone(tag: str, timeout: float = 10.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        left = _ours(tag)
        if not left:
            return []
        time.sleep(0.1)
    return _ours(tag)


def _up(tmp: Path, tag: str, *extra: str) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "tools.cli",
        "up",
        "--chair-id",
        tag,
        "--endpoint",
        f"tcp/127.0.0.1:{free_port()}",
        "--record",
        str(tmp / "run.mcap"),
        "--view",
        str(tmp / "run.rrd"),
        "--set",
        "sim.depth_scale=0.5",
        *extra,
    ]
    return subprocess.Popen(
        cmd,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _wait_all_up(proc: subprocess.Popen, tag: str, n: int = 8, timeout: float = 40.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if len(_ours(tag)) >= n + 1:  # up itself and its services
            time.sleep(1.5)
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    margin(False, f"the stack was not up after {timeout} s: {len(_ours(tag))} processes")


@pytest.fixture
def tag(request) -> str:  # noqa: ANN001
    t = f"up{os.getpid()}{request.node.name[-12:]}".replace("[", "").replace("]", "")
    yield t
    for pid in _ours(t):
        os.kill(pid, signal.SIGKILL)


def test_duration_runs_the_whole_stack_and_exits_zero_leaving_nothing(tmp_path, tag) -> None:  # noqa: ANN001
    proc = _up(tmp_path, tag, "--duration", "8")
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 0, err
    assert "alive 8/8" in err
    assert "dlaff3d" in err
    assert _wait_gone(tag) == []
    assert (tmp_path / "run.mcap").stat().st_size > 0
    assert (tmp_path / "run.rrd").stat().st_size > 0


def test_a_service_that_dies_is_named_and_up_exits_nonzero(tmp_path, tag) -> None:  # noqa: ANN001
    proc = _up(tmp_path, tag)
    _wait_all_up(proc, tag)
    victims = [
        p
        for p in _ours(tag)
        if b" arbiter " in Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ")
    ]
    assert len(victims) == 1
    os.kill(victims[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 1
    assert "arbiter exited with code -9" in err
    assert _wait_gone(tag) == []


def test_ctrl_c_stops_cleanly(tmp_path, tag) -> None:  # noqa: ANN001
    proc = _up(tmp_path, tag)
    _wait_all_up(proc, tag)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert _wait_gone(tag) == []


@pytest.mark.flaky(**RERUN_TIMING)  # the stack's start-up time on a loaded machine
def test_killing_up_itself_leaves_no_service_behind(tmp_path, tag) -> None:  # noqa: ANN001
    proc = _up(tmp_path, tag)
    _wait_all_up(proc, tag)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)  # the launcher itself; its children hold its stderr pipe a while
    assert _wait_gone(tag, timeout=20) == []  # PR_SET_PDEATHSIG: SIGTERM, then a clean stop
    proc.communicate(timeout=10)


def test_replay_profile_ends_cleanly_at_the_end_of_the_file(tmp_path, tag) -> None:  # noqa: ANN001
    rec = forcefield(
        "up",
        "--chair-id",
        tag + "r",
        "--endpoint",
        f"tcp/127.0.0.1:{free_port()}",
        "--record",
        str(tmp_path / "src.mcap"),
        "--view",
        "off",
        "--duration",
        "4",
        "--set",
        "sim.depth_scale=0.25",
        timeout=90,
    )
    assert rec.returncode == 0, rec.stderr
    r = forcefield(
        "up",
        "--profile",
        "replay",
        "--file",
        str(tmp_path / "src.mcap"),
        "--chair-id",
        tag,
        "--endpoint",
        f"tcp/127.0.0.1:{free_port()}",
        "--record",
        "off",
        "--view",
        "off",
        timeout=90,
    )
    assert r.returncode == 0, r.stderr
    assert "replay finished" in r.stderr
    assert _wait_gone(tag) == []


def test_replay_profile_without_a_file_says_what_is_missing() -> None:
    r = forcefield("up", "--profile", "replay", timeout=30)
    assert r.returncode == 2 and "needs FILE=" in r.stderr


@pytest.mark.parametrize("profile", sorted(p.stem for p in STACK_DIR.glob("*.yaml")))
def test_every_stack_profile_loads_and_names_only_known_services(profile: str) -> None:
    values = dict.fromkeys(
        ("scenario", "driver", "assist", "record", "view_flag", "file", "interactive"), "x"
    )
    specs = load_stack(profile, values)
    assert specs
    unknown = [s.name for s in specs if s.name not in COMMANDS]
    assert not unknown, f"{profile}: no such command {unknown}"


def test_keyboard_driver_under_up_drives_and_the_terminal_is_restored(tmp_path, tag) -> None:  # noqa: ANN001
    """DRIVER=keyboard: the joystick service reads the keys typed into `up`'s terminal."""
    import pty
    import termios

    import zenoh

    from shared import messages
    from shared.bus import BusConfig, key

    master, slave = pty.openpty()
    before = termios.tcgetattr(slave)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [sys.executable, "-m", "tools.cli", "up", "--chair-id", tag, "--endpoint", endpoint]
    cmd += ["--record", "off", "--view", "off", "--driver", "keyboard", "--duration", "12"]
    cmd += ["--set", "sim.depth_scale=0.25", "--scenario", "corridor"]
    proc = subprocess.Popen(
        cmd, cwd=REPO, stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    speeds: list[tuple[float, str]] = []
    try:
        with zenoh.open(BusConfig(chair_id=tag, connect=(endpoint,)).zenoh()) as s:

            def on_joy(sample: zenoh.Sample) -> None:
                m = messages.decode("joystick", sample.payload.to_bytes())
                speeds.append((float(m.axes[1]), m.header.frame_id))

            sub = s.declare_subscriber(key(tag, "joystick"), on_joy)
            deadline = time.monotonic() + 40
            while not speeds and time.monotonic() < deadline:
                time.sleep(0.1)
            assert speeds, "no joystick samples from the stack"
            assert all(v == 0.0 for v, _ in speeds), "moving before a key was pressed"
            assert not termios.tcgetattr(slave)[3] & termios.ICANON, "the keys are not in cbreak"
            n0 = len(speeds)
            for _ in range(40):  # 'w' held: the terminal's auto-repeat, every 50 ms
                os.write(master, b"w")
                time.sleep(0.05)
            time.sleep(1.2)  # released: back to 0 after the hold time
            sub.undeclare()
        pressed = speeds[n0:]
        assert any(v == pytest.approx(0.6) and src == "keyboard" for v, src in pressed), pressed[
            -5:
        ]
        assert pressed[-1][0] == 0.0
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        assert termios.tcgetattr(slave) == before, "the terminal was left in cbreak mode"
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
        os.close(slave)
    assert _wait_gone(tag) == []
