"""A serial path reused by something else is never reopened nor written to.

Each serial driver (the bridge link of the joystick gateway and the motor driver, the
RPLIDAR, the depth camera) had a pty open; the pty is closed and another one is opened
under the same /dev/pts name, as a terminal given that number would be. The driver must
not open it, and not a byte may reach it. A stable name re-made for a new device (a udev
link, `forcefield bridge`'s links) is still followed: tests/test_joystick_sources.py.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from services.joystick.sources import SerialJoystick
from services.sensors.depthcam import V4L2DepthCamera
from services.sensors.rplidar import LidarDevice, RplidarDriver
from shared.bridge import encode_joystick
from shared.config import load_chair
from shared.serial_link import DeviceBusy, SerialBridge, identify, same_device
from tests.samples import POSE, box_room
from tools.emulators.rplidar import RplidarEmulator


def _drain(fd: int) -> bytes:
    out = b""
    with contextlib.suppress(BlockingIOError, OSError):
        while chunk := os.read(fd, 4096):
            out += chunk
    return out


@contextlib.contextmanager
def _same_name_again(name: str) -> Iterator[tuple[int, int]]:
    """A new pty under `name` (the kernel hands out the lowest free number: the one just
    closed, unless another process takes it first; ptys on the way are held, then closed)."""
    time.sleep(0.05)  # a node made in another clock tick than the old one
    held: list[int] = []
    try:
        for _ in range(64):
            m, s = os.openpty()
            if os.ttyname(s) == name:
                os.set_blocking(m, False)
                try:
                    yield m, s
                finally:
                    os.close(m)
                    os.close(s)
                return
            held += [m, s]
        pytest.fail(f"could not get {name} again")
    finally:
        for fd in held:
            os.close(fd)


@pytest.fixture(params=["the pty's own name", "a stale link to it"])
def port(request, tmp_path: Path) -> Iterator[tuple[str, int, int]]:  # noqa: ANN001
    """(path the driver is given, master, slave) of a fresh pty."""
    m, s = os.openpty()
    os.set_blocking(m, False)
    path = os.ttyname(s)
    if request.param == "a stale link to it":
        link = tmp_path / "ttyDEV"
        link.symlink_to(path)  # a link nobody re-makes: a killed keeper left it behind
        path = str(link)
    yield path, m, s
    for fd in (m, s):
        with contextlib.suppress(OSError):
            os.close(fd)


def _pts(path: str) -> str:
    return os.path.realpath(path)


def test_bridge_link_does_not_reopen_a_reused_pty_number(port) -> None:  # noqa: ANN001
    """The joystick gateway's and the motor driver's link (SerialBridge)."""
    path, m, s = port
    name = _pts(path)
    with SerialJoystick(path) as src:
        os.write(m, encode_joystick(1, 0.0, 0.3))
        end = time.monotonic() + 5
        while src.poll(0.05) is None:
            assert time.monotonic() < end
        os.close(m)
        os.close(s)  # the device is gone; the driver lets go of it
        end = time.monotonic() + 5
        while src.connected:
            src.poll(0.02)
            assert time.monotonic() < end, "the driver did not notice the pty closing"
        with _same_name_again(name) as (m2, _s2):
            for i in range(20):
                src.poll(0.02)
                src.send_heartbeat(i)  # the motor driver's writes, if it were open
            assert not src.connected
            assert src.counters["wrong_device"] >= 1
            assert "another device" in src.detail
            assert _drain(m2) == b"", "bytes were written into the new pty"


def test_rplidar_does_not_reopen_a_reused_pty_number(tmp_path: Path, port) -> None:  # noqa: ANN001
    path, m, s = port
    os.close(m)
    os.close(s)
    chair = load_chair(None)
    emu = RplidarEmulator.from_scenario(tmp_path / "ttyLIDAR", box_room(), chair, POSE).start()
    name = os.readlink(emu.link)
    if path.startswith("/dev/pts/"):
        path = name
    else:
        Path(path).unlink()
        Path(path).symlink_to(name)
    dev = LidarDevice(port=path, reset_settle=0.02, reopen_interval=0.05, reopen_max=0.1)
    drv = RplidarDriver(dev, stall_timeout=0.3)
    try:
        end = time.monotonic() + 10
        while not drv.poll(0.05):
            assert time.monotonic() < end, "no revolution from the emulator"
        emu.unplug()
        end = time.monotonic() + 5
        while drv.connected:
            drv.poll(0.02)
            assert time.monotonic() < end, "the driver did not notice the pty closing"
        with _same_name_again(name) as (m2, _s2):
            end = time.monotonic() + 1.5
            while time.monotonic() < end:
                drv.poll(0.05)
            assert not drv.connected
            assert drv.guard.refused >= 1
            assert "another device" in drv.status.detail
            assert _drain(m2) == b"", "LIDAR commands were written into the new pty"
    finally:
        drv.close()
        emu.close()


class _Capture:
    opened: list[object] = []

    def __init__(self, device: object, api: int) -> None:
        _Capture.opened.append(device)
        self.frames = [np.full((120, 160), 1000, np.uint16)]

    def isOpened(self) -> bool:  # noqa: N802 - cv2.VideoCapture's API
        return True

    def set(self, *_: object) -> bool:
        return True

    def get(self, prop: int) -> float:
        import cv2

        return float(int.from_bytes(b"Z16 ", "little")) if prop == cv2.CAP_PROP_FOURCC else 0.0

    def read(self) -> tuple[bool, np.ndarray | None]:
        return (True, self.frames.pop()) if self.frames else (False, None)

    def release(self) -> None:
        pass


def test_depth_camera_does_not_reopen_a_reused_node(port) -> None:  # noqa: ANN001
    path, m, s = port
    name = _pts(path)
    _Capture.opened.clear()
    cam = V4L2DepthCamera(path, 160, 120, 30.0, stale_s=0.05, reopen_interval=0.01,
                          reopen_max=0.01, capture_factory=_Capture)  # fmt: skip
    try:
        assert cam.read(0.0) is not None
        os.close(m)
        os.close(s)
        end = time.monotonic() + 5
        while cam.connected:
            cam.read(0.01)
            assert time.monotonic() < end, "the camera did not notice the silence"
        with _same_name_again(name):
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                cam.read(0.01)
            assert len(_Capture.opened) == 1, "the camera was opened again on the new node"
            assert cam.guard is not None and cam.guard.refused >= 1
    finally:
        cam.close()


def test_a_second_owner_of_a_port_is_refused(port) -> None:  # noqa: ANN001
    path, _m, _s = port
    with SerialBridge(path) as first:
        assert first.connected
        with pytest.raises(DeviceBusy, match="held by another process"):
            SerialBridge(path)


def test_same_device_rules(tmp_path: Path) -> None:
    a = tmp_path / "a"
    a.touch()
    first = identify(str(a))
    assert same_device(first, identify(str(a)))
    a.unlink()
    time.sleep(0.02)
    a.touch()  # a node made anew under the same path: not the same device
    assert not same_device(first, identify(str(a)))
    link = tmp_path / "link"
    link.symlink_to(a)
    before = identify(str(link))
    b = tmp_path / "b"
    b.touch()
    new_link = tmp_path / "link.new"
    new_link.symlink_to(b)
    os.replace(new_link, link)  # the name's keeper points it at a new device
    assert same_device(before, identify(str(link)))
    usb = identify(str(a))
    adapter = type(usb)(usb.path, usb.node, usb.born_ns, ("0403", "6001", "A1", "00"))
    other = type(usb)(usb.path, (1, 2, 3), 5, ("0403", "6001", "B7", "00"))
    replugged = type(usb)(usb.path, (1, 2, 3), 5, ("0403", "6001", "A1", "00"))
    assert same_device(adapter, replugged) and not same_device(adapter, other)
