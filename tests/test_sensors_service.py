"""`forcefield sensors` as a process: the emulated LIDAR and recorded depth frames feed a real
perception through a real router; an unplugged LIDAR leaves the service running, silences
sensors/scan (so perception's output goes stale) and a replug brings it back. Also the
chair stack profile and the devices profile it names."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml

from services.sensors.__main__ import camera_of, device_config
from services.sensors.depthcam import DepthDevice, save_frames
from services.sim.raycast import Raycaster
from shared import messages
from shared.config import DEPLOY_DIR, ConfigError, load_chair
from tests.procs import Stack
from tests.samples import POSE, box_room
from tools.emulators.rplidar import RplidarEmulator
from tools.up import load_stack

DEADLINE_S = 15.0  # generous: the test waits for behaviour, it does not time it


# --- the profiles ------------------------------------------------------------------------


def test_chair_stack_runs_sensors_and_the_serial_bridge() -> None:
    values = {
        "assist": "dlaff3d",
        "record": "",
        "view": "",
        "view_flag": "",
        "scenario": "",
        "driver": "",
    }
    specs = {s.name: s.args for s in load_stack("chair", values)}
    assert list(specs) == ["router", "sensors", "perception", "arbiter", "motor", "joystick"]
    assert "sim" not in specs
    cfg = Path(specs["sensors"][specs["sensors"].index("--config") + 1])
    assert specs["motor"] == ("--set", "output=serial:/dev/forcefield-bridge-motor")
    assert specs["joystick"] == ("--set", "source=serial:/dev/forcefield-bridge-joystick")
    assert specs["arbiter"] == ("--set", "mode=dlaff3d")
    lidar, [depth] = device_config({"devices": str(DEPLOY_DIR.parent / cfg)})
    assert lidar is not None and lidar.port == "/dev/forcefield-lidar"
    assert (depth.driver, depth.device) == ("v4l2", "/dev/forcefield-depth")
    assert depth.fourcc == "Z16 "
    with_all = {
        s.name
        for s in load_stack(
            "chair", {**values, "record": "r.mcap", "view": "v", "view_flag": "--out=v.rrd"}
        )
    }
    assert {"record", "view"} <= with_all


def test_device_config_overrides_and_off(tmp_path: Path) -> None:
    f = tmp_path / "devices.yaml"
    f.write_text(yaml.safe_dump({"lidar": {"port": "/dev/a"}, "depth": {"driver": "file",
                                 "device": "x.npy"}}))  # fmt: skip
    lidar, depth = device_config({"devices": str(f), "lidar": "off"})
    assert lidar is None and [d.device for d in depth] == ["x.npy"]
    lidar, depth = device_config({"devices": str(f), "lidar": {"port": "/dev/b"}, "depth": False})
    assert lidar is not None and lidar.port == "/dev/b" and depth == []
    with pytest.raises(ConfigError, match="neither"):
        device_config({"lidar": None, "depth": "off"})
    with pytest.raises(ConfigError, match="port"):
        device_config({"lidar": {"baud": 9600}})


def test_several_depth_devices_pair_with_the_profile_cameras() -> None:
    wide = load_chair(DEPLOY_DIR / "chairs" / "wide-view.yaml")  # cameras head, left, right
    dev = {"driver": "file", "device": "x.npy"}
    _, depth = device_config({"lidar": "off", "depth": [dev, dict(dev, camera="right")]})
    assert [(k, d.camera) for k, d in camera_of(wide, depth)] == [(0, ""), (2, "right")]
    with pytest.raises(
        ConfigError, match=r"depth\[1\].camera: 'rear' is not a camera .* head, left"
    ):
        camera_of(wide, [depth[0], DepthDevice(camera="rear")])
    with pytest.raises(ConfigError, match=r"depth\[1\]: a second device for camera 'head'"):
        camera_of(wide, [depth[0], DepthDevice(camera="head")])
    with pytest.raises(ConfigError, match=r"depth\[1\]: the chair profile .* has 1 depth"):
        camera_of(load_chair(), [depth[0], depth[0]])
    with pytest.raises(ConfigError, match=r"depth\[0\].camera: expected a string, got 3"):
        device_config({"lidar": "off", "depth": [dict(dev, camera=3)]})


# --- the process ---------------------------------------------------------------------------


class Tap:
    """Decoded samples of a few topics, with the time each arrived."""

    def __init__(self, stack: Stack, topics: list[str]) -> None:
        self.lock = threading.Lock()
        self.got: dict[str, list[tuple[float, object]]] = {t: [] for t in topics}
        self._subs = [stack.client().declare_subscriber(stack.key(t), self._on(t)) for t in topics]

    def _on(self, topic: str) -> Callable[[object], None]:
        def cb(sample: object) -> None:
            msg = messages.decode(topic, sample.payload.to_bytes())  # type: ignore[attr-defined]
            with self.lock:
                self.got[topic].append((time.monotonic(), msg))

        return cb

    def count(self, topic: str) -> int:
        with self.lock:
            return len(self.got[topic])

    def since(self, topic: str, t: float) -> list[object]:
        with self.lock:
            return [m for at, m in self.got[topic] if at >= t]

    def last(self, topic: str) -> object | None:
        with self.lock:
            return self.got[topic][-1][1] if self.got[topic] else None


def wait_for(cond: Callable[[], bool], what: str, stack: Stack, timeout: float = DEADLINE_S):
    end = time.monotonic() + timeout
    while not cond():
        for n, p in stack.procs.items():
            assert p.poll() is None, f"{n} exited with {p.returncode}:\n{stack.log(n)}"
        assert time.monotonic() < end, f"{what}: not within {timeout} s\n{stack.log('sensors')}"
        time.sleep(0.05)


def _wall_ahead(msg: object) -> tuple[float, float]:
    """(legs, scan) range of the bin that starts at bearing 0."""
    lr = messages.layered_ranges(msg)
    ahead = int(round((0.0 - lr.angle_min) / lr.angle_increment))
    return float(lr.layer("legs").ranges[ahead]), float(lr.layer("scan").ranges[ahead])


def _lidar_state(stack: Stack) -> str:
    replies = list(stack.client().get(stack.key("stats/sensors"), timeout=2.0))
    if not replies or replies[0].ok is None:
        return ""
    body = json.loads(replies[0].ok.payload.to_bytes())
    return (body.get("lidar") or {}).get("state", "")


@pytest.fixture
def emulator(tmp_path: Path) -> Iterator[RplidarEmulator]:
    emu = RplidarEmulator.from_scenario(tmp_path / "ttyLIDAR", box_room(), load_chair(), POSE)
    emu.start()
    yield emu
    emu.close()


@pytest.mark.slow
def test_sensors_feed_perception_and_survive_unplug_and_replug(
    stack: Stack, tmp_path: Path, emulator: RplidarEmulator
) -> None:
    chair = load_chair()
    frames = Raycaster(box_room(), chair, scale=0.25).depth_mm(POSE)[None]  # 160x120
    devices = tmp_path / "devices.yaml"
    devices.write_text(
        yaml.safe_dump(
            {
                "lidar": {
                    "port": str(emulator.link),
                    "reset_settle": 0.05,
                    "reopen_interval": 0.1,
                    "reopen_max": 0.4,
                },
                "depth": {
                    "driver": "file",
                    "device": str(save_frames(tmp_path / "depth.npy", frames)),
                    "fps": 10,
                },
            }
        )
    )
    stack.start("router")
    stack.start("sensors", "--config", str(devices), "--set", "stall_timeout=0.5")
    stack.start("perception")
    tap = Tap(stack, ["sensors/scan", "sensors/depth", "perception/layers"])
    stack.wait_alive("sensors", "perception")

    # The wall 2.0 m ahead of f1 (east wall x = 5, chair at x = 3) in the depth camera's
    # legs layer and in the LIDAR's scan layer (1.38 m from the LIDAR, 0.62 m ahead of f1).
    def wall_seen() -> bool:
        m = tap.last("perception/layers")
        return m is not None and np.allclose(_wall_ahead(m), 2.0, atol=0.05)

    wait_for(wall_seen, "perception sees the wall", stack)
    # The depth camera alone can show the wall first: wait for a scan to reach the tap too.
    wait_for(lambda: tap.last("sensors/scan") is not None, "a scan reaches the tap", stack)
    scan = tap.last("sensors/scan")
    # The chair profile's grid, as the sim publishes it: 270 deg in 0.5 deg steps.
    assert scan.header.frame_id == "laser" and len(scan.ranges) == chair.lidar.beams == 541
    assert scan.angle_min == pytest.approx(np.radians(-135.0))
    assert scan.range_max == chair.lidar.range_max

    # Unplug: the service stays up, sensors/scan stops, depth goes on, and the layers keep
    # the stamp of the last scan that went into them: stale.
    emulator.unplug()
    wait_for(lambda: _lidar_state(stack) == "disconnected", "the driver notices", stack)
    t_off = time.monotonic()
    last_scan = messages.stamp_ns(tap.last("sensors/scan"))
    wait_for(lambda: len(tap.since("sensors/depth", t_off)) >= 5, "depth goes on", stack)
    assert tap.since("sensors/scan", t_off + 0.2) == []
    stale = tap.since("perception/layers", t_off + 0.2)
    assert stale and all(messages.stamp_ns(m) <= last_scan for m in stale)
    assert stack.procs["sensors"].poll() is None

    # Replug: scans come back and the layers are fresh again, with the wall where it was.
    emulator.replug()
    t_on = time.monotonic()
    wait_for(lambda: len(tap.since("sensors/scan", t_on)) >= 3, "scans resume", stack)
    wait_for(
        lambda: any(messages.stamp_ns(m) > last_scan for m in tap.since("perception/layers", t_on)),
        "fresh layers",
        stack,
    )
    wait_for(wall_seen, "the wall again", stack)
    assert _lidar_state(stack) == "scanning"
    assert emulator.counters["plugs"] == 2


def test_a_bad_devices_profile_exits_2_naming_the_key(stack: Stack, tmp_path: Path) -> None:
    devices = tmp_path / "devices.yaml"
    devices.write_text(yaml.safe_dump({"lidar": {"baud": 115200}, "depth": "off"}))
    stack.start("router")
    proc = stack.start("sensors", "--config", str(devices))
    assert proc.wait(DEADLINE_S) == 2
    assert "bad configuration" in stack.log("sensors") and "lidar.port" in stack.log("sensors")
