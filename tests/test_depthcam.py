"""The depth path: 16-bit frames as cameras and OpenCV hand them over, intrinsics, recorded
frames, the V4L2 camera against a fake capture, and recorded frames of a sim scene through
the published messages into perception, which must find the wall where it is."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from services.perception.core import CameraModel, Perception
from services.sensors.depthcam import (
    DepthDevice,
    DepthFrame,
    Intrinsics,
    RecordedDepth,
    V4L2DepthCamera,
    as_depth_mm,
    depth_messages,
    intrinsics_for,
    load_frames,
    open_depth_source,
    save_frames,
)
from services.sim.raycast import Raycaster
from shared import messages
from shared.config import ChairProfile, ConfigError, load_chair
from tests.samples import POSE, box_room


@pytest.fixture(scope="module")
def chair() -> ChairProfile:
    return load_chair()


@pytest.fixture(scope="module")
def frames(chair: ChairProfile) -> np.ndarray:
    """Two 160x120 16UC1 frames of the box room, as a camera would record them."""
    ray = Raycaster(box_room(), chair, scale=0.25)
    return np.stack([ray.depth_mm(POSE), ray.depth_mm(POSE, np.random.default_rng(1))])


# --- frames and intrinsics -----------------------------------------------------------------


def test_raw_bytes_and_16bit_images_decode_the_same() -> None:
    img = np.array([[0, 258, 1000], [65535, 1, 4000]], dtype=np.uint16)
    assert np.array_equal(as_depth_mm(img, 3, 2), img)
    raw = np.frombuffer(img.astype("<u2").tobytes(), np.uint8)
    assert raw[2:4].tolist() == [0x02, 0x01]  # 258 = 0x0102, little-endian
    for shape in ((1, 12), (2, 6), (2, 3, 2), (12,)):
        assert np.array_equal(as_depth_mm(raw.reshape(shape), 3, 2), img)
    with pytest.raises(ValueError, match="16-bit format"):
        as_depth_mm(np.zeros((2, 3, 3), np.uint8), 3, 2)  # a BGR frame: CONVERT_RGB was on
    with pytest.raises(ValueError, match="dtype"):
        as_depth_mm(img.astype(np.float32), 3, 2)


def test_depth_scale_converts_counts_to_millimetres() -> None:
    counts = np.array([[0, 4000, 65000]], dtype=np.uint16)
    mm = as_depth_mm(counts, 3, 1, scale_mm=0.25)  # 0.25 mm per count (a RealSense L515)
    assert mm.dtype == np.uint16
    assert mm.tolist() == [[0, 1000, 16250]]
    assert as_depth_mm(counts, 3, 1, scale_mm=2.0).tolist() == [[0, 8000, 65535]]  # saturates


def test_intrinsics_from_the_profile_fov_worked_by_hand(chair: ChairProfile) -> None:
    # hfov 57: fx = (160 / 2) / tan(28.5 deg) = 80 / 0.542956 = 147.34; vfov 43:
    # fy = 60 / tan(21.5 deg) = 60 / 0.393910 = 152.32; cx = (160 - 1) / 2 = 79.5.
    i = Intrinsics.from_profile(chair.depth, 160, 120)
    assert (i.fx, i.fy) == (pytest.approx(147.34, abs=0.01), pytest.approx(152.32, abs=0.01))
    assert (i.cx, i.cy) == (79.5, 59.5)
    # The same lens at 640x480 scaled to 160x120: the same numbers.
    big = Intrinsics.from_profile(chair.depth, 640, 480).scaled(160, 120)
    assert big.fx == pytest.approx(i.fx) and big.cx == pytest.approx(i.cx)


def test_explicit_intrinsics_win_and_scale_with_the_frame(chair: ChairProfile) -> None:
    dev = DepthDevice.from_mapping(
        {
            "width": 640,
            "height": 480,
            "intrinsics": {"fx": 385.0, "fy": 384.0, "cx": 321.5, "cy": 239.5},
        }
    )
    i = intrinsics_for(dev, chair.depth, None, 320, 240)
    # fx * 0.5; cx' = (321.5 + 0.5) * 0.5 - 0.5 = 160.5
    assert (i.fx, i.fy, i.cx, i.cy) == (192.5, 192.0, 160.5, 119.5)
    own = Intrinsics(320, 240, 200.0, 200.0, 160.0, 120.0)
    assert intrinsics_for(DepthDevice(), chair.depth, own, 320, 240) == own
    assert intrinsics_for(DepthDevice(), chair.depth, None, 160, 120) == Intrinsics.from_profile(
        chair.depth, 160, 120
    )


def test_depth_device_config_errors_name_the_key() -> None:
    d = DepthDevice.from_mapping({"driver": "file", "path": "x.npy", "rate_hz": 10})
    assert (d.driver, d.device, d.fps) == ("file", "x.npy", 10.0)
    with pytest.raises(ConfigError, match="driver"):
        DepthDevice.from_mapping({"driver": "kinect"})
    with pytest.raises(ConfigError, match="device"):
        DepthDevice.from_mapping({"driver": "file"})
    with pytest.raises(ConfigError, match="width and height"):
        DepthDevice.from_mapping({"intrinsics": {"fx": 1.0, "fy": 1.0, "cx": 0.0, "cy": 0.0}})
    with pytest.raises(ConfigError, match="fourcc"):
        DepthDevice.from_mapping({"fourcc": "Z16XX"})
    with pytest.raises(ConfigError, match="unknown key"):
        DepthDevice.from_mapping({"widht": 640})


def test_realsense_without_pyrealsense2_is_a_clear_config_error(chair: ChairProfile) -> None:
    try:
        import pyrealsense2  # type: ignore[import-not-found]  # noqa: F401
    except ImportError:
        with pytest.raises(ConfigError, match="pyrealsense2"):
            open_depth_source(DepthDevice(driver="realsense", device=""), chair.depth)
    else:  # pragma: no cover - only where the optional extra is installed
        pytest.skip("pyrealsense2 is installed")


# --- recorded frames -----------------------------------------------------------------------


@pytest.mark.parametrize("name", ["frames.npy", "frames_png"])
def test_recorded_frames_round_trip_16_bits(tmp_path: Path, frames: np.ndarray, name: str) -> None:
    assert frames.max() > 255  # values that need the high byte
    path = save_frames(tmp_path / name, frames)
    back = load_frames(path)
    assert back.dtype == np.uint16 and np.array_equal(back, frames)


def test_load_frames_refuses_8_bit_images(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "eight.png"), np.zeros((4, 4), np.uint8))
    with pytest.raises(ConfigError, match="16-bit"):
        load_frames(tmp_path / "eight.png")
    with pytest.raises(ConfigError, match="no such file"):
        load_frames(tmp_path / "missing.npy")


def test_recorded_depth_plays_in_order_and_loops(tmp_path: Path, frames: np.ndarray) -> None:
    path = save_frames(tmp_path / "f.npy", frames)
    src = RecordedDepth(path, rate_hz=1000.0)
    got = []
    while len(got) < 5:
        f = src.read(0.05)
        if f is not None:
            got.append(f)
    assert [int(np.array_equal(f.depth, frames[1])) for f in got] == [0, 1, 0, 1, 0]
    assert src.counters["loops"] == 2
    assert all(b.stamp_ns >= a.stamp_ns for a, b in zip(got, got[1:], strict=False))
    once = RecordedDepth(path, rate_hz=1000.0, loop=False)
    played = [once.read(0.01) for _ in range(6)]
    assert sum(f is not None for f in played) == 2


# --- the V4L2 camera against a fake capture ------------------------------------------------


class FakeCapture:
    """What cv2.VideoCapture(path, CAP_V4L2) does for a Z16 camera, with CONVERT_RGB off."""

    instances: list[FakeCapture] = []

    def __init__(self, device: Any, api: int, *, fourcc: str = "Z16 ", frames: list | None = None):
        self.device, self.api = device, api
        self.props: dict[int, float] = {cv2.CAP_PROP_FOURCC: _code(fourcc)}
        self.sets: list[tuple[int, float]] = []
        self.frames = list(frames or [])
        self.released = False
        FakeCapture.instances.append(self)

    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return True

    def set(self, prop: int, value: float) -> bool:
        self.sets.append((prop, value))
        if prop != cv2.CAP_PROP_FOURCC:
            self.props[prop] = value
        return True

    def get(self, prop: int) -> float:
        return self.props.get(prop, 0.0)

    def read(self) -> tuple[bool, np.ndarray | None]:
        if not self.frames:
            return False, None
        return True, self.frames.pop(0)

    def release(self) -> None:
        self.released = True


def _code(fourcc: str) -> float:
    return float(cv2.VideoWriter.fourcc(*fourcc))


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_v4l2_camera_asks_for_raw_z16_and_decodes_frames(
    tmp_path: Path, frames: np.ndarray
) -> None:
    dev = tmp_path / "video0"
    dev.touch()
    raw = [np.frombuffer(f.tobytes(), np.uint8).reshape(1, -1) for f in frames]  # raw buffers
    FakeCapture.instances.clear()
    cam = V4L2DepthCamera(
        str(dev), 160, 120, 30.0, capture_factory=lambda d, api: FakeCapture(d, api, frames=raw)
    )
    f = cam.read(0.01)
    assert f is not None and np.array_equal(f.depth, frames[0])
    cap = FakeCapture.instances[0]
    assert cap.device == str(dev) and cap.api == cv2.CAP_V4L2
    props = dict(cap.sets)
    assert props[cv2.CAP_PROP_FOURCC] == _code("Z16 ")
    assert props[cv2.CAP_PROP_CONVERT_RGB] == 0
    order = [p for p, _ in cap.sets]
    last_rgb = max(i for i, p in enumerate(order) if p == cv2.CAP_PROP_CONVERT_RGB)
    assert last_rgb > order.index(cv2.CAP_PROP_FOURCC)  # off again after the format change
    assert (props[cv2.CAP_PROP_FRAME_WIDTH], props[cv2.CAP_PROP_FRAME_HEIGHT]) == (160, 120)
    assert props[cv2.CAP_PROP_FPS] == 30.0
    assert cam.counters["frames"] == 1


def test_v4l2_camera_refuses_a_non_depth_format(tmp_path: Path) -> None:
    dev = tmp_path / "video0"
    dev.touch()
    FakeCapture.instances.clear()
    cam = V4L2DepthCamera(
        str(dev), 160, 120, 30.0, capture_factory=lambda d, api: FakeCapture(d, api, fourcc="YUYV")
    )
    assert cam.read(0.0) is None
    assert cam.counters["open_failures"] == 1 and not cam.connected
    assert FakeCapture.instances[0].released


def test_v4l2_camera_reopens_after_going_silent_or_away(tmp_path: Path, frames: np.ndarray) -> None:
    dev = tmp_path / "video0"  # the udev link, to a node that a replug makes anew
    (tmp_path / "node1").touch()
    dev.symlink_to(tmp_path / "node1")
    clock = Clock()
    feed = [[frames[0]], [frames[1]]]  # first open: one frame; second open: another
    FakeCapture.instances.clear()
    cam = V4L2DepthCamera(
        str(dev),
        160,
        120,
        30.0,
        stale_s=1.0,
        reopen_interval=0.5,
        capture_factory=lambda d, api: FakeCapture(d, api, frames=feed.pop(0)),
        clock=clock,
    )
    assert cam.read(0.0) is not None
    assert cam.read(0.0) is None and cam.connected  # one miss: not yet stale
    clock.t += 1.5
    assert cam.read(0.0) is None and not cam.connected  # silent 1.5 s: released
    assert FakeCapture.instances[0].released
    dev.unlink()  # unplugged: the udev link is gone
    clock.t += 1.0
    assert cam.read(0.0) is None and cam.counters["open_failures"] == 1
    (tmp_path / "node2").touch()
    dev.symlink_to(tmp_path / "node2")  # plugged in again: udev makes the link anew
    clock.t += 2.0
    f = cam.read(0.0)
    assert f is not None and np.array_equal(f.depth, frames[1])
    assert cam.counters["opens"] == 2 and cam.counters["disconnects"] == 1


# --- recorded frames through the published messages into perception ------------------------


def test_published_depth_gives_perception_the_wall(
    tmp_path: Path, frames: np.ndarray, chair: ChairProfile
) -> None:
    """Frames recorded as 16-bit PNGs, played, published as sensors/depth + camera_info,
    decoded as perception decodes them: the east wall is 2.0 m ahead of f1 (x = 5 - 3) in
    every layer the camera sees it in. The user's head hides everything below the ray over
    its front edge (0.22, 1.5) from the camera at (-0.25, 1.80): slope 0.30 / 0.47, which
    meets the wall (2.25 m from the camera) at z = 1.80 - 2.25 * 0.638 = 0.36. So all three
    layers hold the wall, the legs layer (0-0.45) its top 9 cm; from 1.65 m (the mount
    before) the same ray met the wall at z = 0.93 and the legs layer did not see it."""
    src = RecordedDepth(save_frames(tmp_path / "rec", frames), rate_hz=1000.0)
    frame = None
    while frame is None:
        frame = src.read(0.05)
    intr = intrinsics_for(DepthDevice(), chair.depth, None, 160, 120)
    img_msg, info_msg = depth_messages(frame, intr)
    img = messages.decode("sensors/depth", messages.encode("sensors/depth", img_msg))
    info = messages.decode("sensors/camera_info", messages.encode("sensors/camera_info", info_msg))
    assert (img.encoding, img.width, img.height) == ("16UC1", 160, 120)
    assert list(info.k) == pytest.approx([intr.fx, 0, intr.cx, 0, intr.fy, intr.cy, 0, 0, 1])
    cam = CameraModel.from_k(
        info.width,
        info.height,
        list(info.k),
        chair.depth.range_min,
        chair.depth.range_max,
        chair.depth.mount,
    )
    out = Perception(chair).process(messages.depth_array(img), cam, None, frame.stamp_ns)
    ahead = int((0.0 - out.angle_min) / out.angle_increment)  # the bin starting at bearing 0
    for name in ("legs", "body", "head"):
        assert out.layer(name).ranges[ahead] == pytest.approx(2.0, abs=0.03), name
    assert math.isnan(out.layer("legs").ranges[0])  # behind: the camera looks forward only


def test_depth_frame_of_another_size_rescales_the_intrinsics(chair: ChairProfile) -> None:
    intr = Intrinsics.from_profile(chair.depth, 640, 480)
    frame = DepthFrame(np.zeros((120, 160), np.uint16), 5)
    _, info = depth_messages(frame, intr)
    assert (info.width, info.height) == (160, 120)
    assert info.k[0] == pytest.approx(intr.fx / 4)
