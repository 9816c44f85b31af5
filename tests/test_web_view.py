"""`VIEW=web`: Rerun's own web viewer served by the stack, loopback by default, its address
in `up`'s start line; headless Chromium loads it and, once the data has arrived, the
view shows the chair's layers and the depth image (a screenshot over the DevTools
protocol: a plain --screenshot fires before the viewer has drawn anything)."""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.cdp import Browser, chromium
from tests.procs import UpRun, free_port
from tests.timing import RERUN_TIMING

RENDER_WITHIN_S = 75.0  # 12-40 s seen: the viewer's WebAssembly on a software rasterizer


def _listening_on(port: int) -> set[str]:
    """Local addresses (hex, as /proc/net/tcp has them) listening on `port`."""
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for row in Path(table).read_text().splitlines()[1:]:
            local, state = row.split()[1], row.split()[3]
            addr, _, p = local.rpartition(":")
            if state == "0A" and int(p, 16) == port:
                out.add(addr)
    return out


def web_servers(port: int) -> list[int]:
    """Pids of `rerun --serve-web` processes serving the web viewer on `port`."""
    pids = []
    for p in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            if f"--web-viewer-port\0{port}\0".encode() in p.read_bytes():
                pids.append(int(p.parent.name))
        except OSError:
            continue
    return pids


def _drawn(png: bytes) -> tuple[int, int]:
    """Pixels of the layers' saturated red and of the depth image's green: none on the
    viewer's own pages (welcome, loading), plenty once the stack's data is drawn."""
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(int)
    b, g, r = img[..., 0], img[..., 1], img[..., 2]
    red = int(((r > 150) & (g < 70) & (b < 70)).sum())
    green = int(((g > 150) & (r < 140) & (b < 100)).sum())
    return red, green


@pytest.mark.flaky(**RERUN_TIMING)  # a browser and a stack on a loaded 2-core machine
def test_the_web_view_renders_the_stack_in_headless_chromium(tmp_path: Path) -> None:
    if chromium() is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: .ci/run installs Debian's chromium package")
        pytest.skip("needs Debian's chromium (apt-get install chromium)")
    tag, web = f"web{os.getpid()}", free_port()
    up = UpRun("--chair-id", tag, "--endpoint", f"tcp/127.0.0.1:{free_port()}", "--record",
               "off", "--view", f"web:127.0.0.1:{web}", "--stay", "--set",
               "sim.depth_scale=0.25")  # fmt: skip
    browser = None
    try:
        start = up.wait_for("services up")
        m = re.search(r"live view: (http://\S+)", start)
        assert m, start
        url = m.group(1)
        assert url.startswith(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1"), url
        assert _listening_on(web) == {"0100007F"}, "the web viewer listens beyond loopback"
        browser = Browser()
        session = browser.open(url)
        t0 = time.monotonic()
        shot, seen = b"", (0, 0)
        while time.monotonic() - t0 < RENDER_WITHIN_S:
            time.sleep(2.0)
            try:
                shot = browser.screenshot(session)
            except TimeoutError:
                continue  # a page busy drawing on a loaded machine: ask again
            seen = _drawn(shot)
            if seen[0] > 300 and seen[1] > 300:
                break
        (tmp_path / "web-view.png").write_bytes(shot)
        print(f"web view drawn after {time.monotonic() - t0:.1f} s: red {seen[0]}, green {seen[1]}")
        assert seen[0] > 300 and seen[1] > 300, f"nothing drawn: {tmp_path / 'web-view.png'}"
        assert up.proc.poll() is None
    finally:
        if browser is not None:
            browser.close()
        code = up.stop()
    assert code == 0, up.text[-3000:]
    assert not web_servers(web), "the web viewer's server outlived the stack"


SHORT_RUN = """
name: short-run
world: {size: [6.0, 4.0], walls: true}
start: [1.0, 0.0, 0.0]
route: [[1.0, 0.0], [2.6, 0.0]]
goal: {center: [2.2, 0.0], radius: 0.3}
time_limit: 30
"""


def test_a_virtual_driver_lets_go_at_the_end_of_the_run_and_up_stops(tmp_path: Path) -> None:
    """DRIVER=proficient, no --duration: the run ends at the goal, the stick is let go,
    `up` says so and stops by itself with exit 0."""
    import zenoh

    from shared import messages
    from shared.bus import BusConfig, key

    tag, endpoint = f"end{os.getpid()}", f"tcp/127.0.0.1:{free_port()}"
    scenario = tmp_path / "short-run.yaml"
    scenario.write_text(SHORT_RUN)
    up = UpRun("--chair-id", tag, "--endpoint", endpoint, "--record", "off", "--view", "off",
               "--scenario", str(scenario), "--set", "sim.depth_scale=0.25")  # fmt: skip
    joy: list[tuple[float, float, str]] = []
    try:
        start = up.wait_for("services up")
        assert "the stack stops at the end of the run (--stay keeps it up)" in start
        with zenoh.open(BusConfig(chair_id=tag, connect=(endpoint,)).zenoh()) as s:

            def on_joy(sample: zenoh.Sample) -> None:
                m = messages.decode("joystick", sample.payload.to_bytes())
                joy.append((float(m.axes[1]), float(m.axes[0]), m.header.frame_id))

            sub = s.declare_subscriber(key(tag, "joystick"), on_joy)
            up.proc.wait(90)
            sub.undeclare()
    finally:
        code = up.stop()
    text = up.text
    assert code == 0, text[-3000:]
    assert re.search(r"run ended at \d+\.\d s: goal reached, \d+ collisions?; the virtual driver"
                     r" let go of the stick; stopping the stack", text), text[-3000:]  # fmt: skip
    released = [i for i, (_, _, src) in enumerate(joy) if "the run ended (goal)" in src]
    assert released, joy[-5:]
    after = joy[released[0] :]
    assert all(v == 0.0 and w == 0.0 for v, w, _ in after), "the stick was pushed after the run"
    assert any(v != 0.0 for v, _, _ in joy[: released[0]]), "the driver never pushed the stick"
