"""Depth cameras that stream 16-bit depth (Z16), published as the sim's sensors/depth.

Every source yields a `DepthFrame`: uint16 millimetres (H, W), 0 = no return, and the
time it was read. The sources:

- `V4L2DepthCamera`: a UVC depth camera through OpenCV's V4L2 backend (RealSense D4xx,
  Orbbec and others expose their depth stream as FOURCC 'Z16 ' or 'Y16 '). CONVERT_RGB
  is turned off so the raw 16-bit buffer comes through untouched; OpenCV returns it
  either as a (H, W) uint16 image or as the raw bytes, and `as_depth_mm` takes both.
  A camera that stops delivering for `stale_s`, or whose path vanishes, is reopened.
- `RecordedDepth`: frames recorded earlier (a .npy stack, a 16-bit PNG or a directory
  of them, see `save_frames`) played at a fixed rate: tests and bench rigs.
- `RealSenseDepth`: librealsense's pyrealsense2, only when it is installed; it brings
  the factory intrinsics and depth scale, which plain UVC does not.

Intrinsics (`Intrinsics`, what sensors/camera_info carries): explicit in the devices
profile (a calibration), else the source's own (RealSense), else the chair profile's
hfov/vfov at the frame's size. The mount pose is the chair profile's: perception reads
it from there, for the sim and the real camera alike.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import cv2
import numpy as np
from pydantic import Field, model_validator

from shared import messages
from shared.config import ConfigError, DepthCameraProfile
from shared.schema import Document, Positive, PositiveInt, Problem, Strict, validate
from shared.serial_link import DeviceGuard, lock_device

log = logging.getLogger("forcefield.depthcam")

DRIVERS = ("v4l2", "file", "realsense")
FOURCCS_16BIT = ("Z16 ", "Y16 ")


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a depth image of `width` x `height` pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_profile(cls, p: DepthCameraProfile, width: int, height: int) -> Intrinsics:
        """From the chair profile's fields of view, for the frame's actual size."""
        q = dataclasses.replace(p, width=width, height=height)
        return cls(width, height, q.fx, q.fy, q.cx, q.cy)

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same lens at another resolution (a camera mode scaled from the calibrated one).

        Pixel centres: u' + 0.5 = (u + 0.5) * s, so cx' = (cx + 0.5) * s - 0.5.
        """
        if (width, height) == (self.width, self.height):
            return self
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            width,
            height,
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
        )


@dataclass(frozen=True)
class DepthFrame:
    depth: np.ndarray  # uint16 mm, (H, W), 0 = no return
    stamp_ns: int


def as_depth_mm(raw: np.ndarray, width: int, height: int, scale_mm: float = 1.0) -> np.ndarray:
    """A 16-bit depth frame as OpenCV or a driver hands it over, to uint16 mm (H, W).

    Takes a (H, W) uint16 image, or the raw little-endian bytes as uint8 in any shape
    ((1, 2WH), (H, 2W), (H, W, 2)). `scale_mm` is millimetres per count (1.0 for most
    Z16 cameras; RealSense L515 0.25); 0 stays 0, and depths past 65535 mm saturate.
    """
    a = np.asarray(raw)
    if a.dtype == np.uint16:
        if a.ndim == 3 and a.shape[2] == 1:
            a = a[:, :, 0]
        if a.ndim != 2:
            raise ValueError(f"16-bit depth frame of shape {a.shape}, expected (H, W)")
        img = a
    elif a.dtype == np.uint8:
        if a.size != width * height * 2:
            raise ValueError(
                f"raw depth frame of {a.size} bytes, expected {width}x{height}x2 = "
                f"{width * height * 2} (is the camera streaming a 16-bit format?)"
            )
        img = np.ascontiguousarray(a).reshape(-1).view("<u2").reshape(height, width)
    else:
        raise ValueError(f"depth frame of dtype {a.dtype}, expected uint16 or raw uint8 bytes")
    if scale_mm != 1.0:
        return np.clip(np.rint(img.astype(np.float32) * np.float32(scale_mm)), 0, 65535).astype(
            np.uint16
        )
    return img.astype(np.uint16, copy=False)


def depth_messages(frame: DepthFrame, intr: Intrinsics, frame_id: str = "depth_optical") -> tuple:
    """(sensors/depth 16UC1 Image, sensors/camera_info), as the sim publishes them."""
    h, w = frame.depth.shape
    if (w, h) != (intr.width, intr.height):
        intr = intr.scaled(w, h)
    return (
        messages.depth_image_msg(frame.stamp_ns, frame.depth, frame_id),
        messages.camera_info_msg(
            frame.stamp_ns, w, h, intr.fx, intr.fy, intr.cx, intr.cy, frame_id
        ),
    )


# --- configuration ------------------------------------------------------------------


@dataclass(frozen=True)
class DepthDevice:
    """The `depth:` entry of a devices profile (deploy/devices/chair.yaml)."""

    driver: str = "v4l2"
    device: str = "/dev/forcefield-depth"  # v4l2: path or index; file: path; realsense: serial
    fourcc: str = "Z16 "
    width: int | None = None  # None: the chair profile's
    height: int | None = None
    fps: float | None = None
    depth_scale_mm: float = 1.0
    intrinsics: Intrinsics | None = None
    loop: bool = True  # file: play the frames again from the start
    stale_s: float = 1.0
    reopen_interval: float = 0.5
    reopen_max: float = 5.0
    frame_id: str = ""  # "" = <camera>_optical
    camera: str = ""  # the chair profile's camera it is ("" = by position)

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any], source: str = "depth") -> DepthDevice:
        return cls.from_doc(Document(d, source))

    @classmethod
    def from_doc(cls, doc: Document, at: Sequence[str | int] = ()) -> DepthDevice:
        """The entry at `at` in a devices profile, checked against DepthSpec."""
        s = validate(DepthSpec, doc, at)
        kw: dict[str, Any] = {"driver": s.driver, "fourcc": s.fourcc.ljust(4)}
        dev = s.device if s.device is not None else s.path
        if dev is not None:
            kw["device"] = str(dev)
        elif s.driver == "realsense":
            kw["device"] = ""
        fps = s.fps if s.fps is not None else s.rate_hz
        for name, v in (("width", s.width), ("height", s.height), ("fps", fps)):
            if v is not None:
                kw[name] = v
        for name in ("depth_scale_mm", "stale_s", "reopen_interval", "reopen_max", "loop"):
            kw[name] = getattr(s, name)
        kw["frame_id"] = s.frame_id
        kw["camera"] = s.camera
        if s.intrinsics is not None and s.width is not None and s.height is not None:
            kw["intrinsics"] = Intrinsics(s.width, s.height, **s.intrinsics.model_dump())
        return cls(**kw)

    def size(self, profile: DepthCameraProfile) -> tuple[int, int, float]:
        """(width, height, fps) asked of the camera: these fields, else the chair profile's."""
        return (
            self.width or profile.width,
            self.height or profile.height,
            self.fps or profile.rate_hz,
        )


class IntrinsicsSpec(Strict):
    fx: Positive = Field(description="focal length in pixels")
    fy: Positive = Field(description="focal length in pixels")
    cx: float = Field(description="principal point, pixels")
    cy: float = Field(description="principal point, pixels")


class DepthSpec(Strict):
    """The `depth:` entry of a devices profile, as people write it."""

    driver: Literal["v4l2", "file", "realsense"] = Field(
        "v4l2", description="v4l2 (OpenCV), realsense (needs pyrealsense2), file (recorded frames)"
    )
    device: str | int | None = Field(
        None,
        description="v4l2: a path or an index; file: .npy, .png or a folder; realsense: serial",
    )
    path: str | None = Field(None, description="the same as device")
    fourcc: str = Field("Z16 ", min_length=1, max_length=4, description="a 16-bit depth stream")
    width: PositiveInt | None = Field(None, description="pixels (default: the chair profile's)")
    height: PositiveInt | None = Field(None, description="pixels (default: the chair profile's)")
    fps: Positive | None = Field(None, description="frames per second (default: chair profile's)")
    rate_hz: Positive | None = Field(None, description="the same as fps")
    depth_scale_mm: Positive = Field(1.0, description="millimetres per count")
    intrinsics: IntrinsicsSpec | None = Field(
        None, description="a calibration at width x height; without it the chair profile's fov"
    )
    loop: bool = Field(True, description="file: play the frames again from the start")
    stale_s: Positive = Field(1.0, description="s without a frame before the camera is reopened")
    reopen_interval: Positive = Field(0.5, description="s before the first reopen")
    reopen_max: Positive = Field(5.0, description="s, the longest wait between reopens")
    frame_id: str = Field("", description="the frame id (default: <camera>_optical)")
    camera: str = Field(
        "", description="the chair profile's camera it is (default: by position in the list)"
    )

    @model_validator(mode="after")
    def _needs(self) -> DepthSpec:
        if self.device == "":
            raise Problem(("device",), "expected a path or an index, got ''")
        if self.driver == "file" and self.device is None and self.path is None:
            raise Problem(("device",), "missing: the recorded frames (.npy, .png or a directory)")
        if self.intrinsics is not None and (self.width is None or self.height is None):
            raise Problem(("intrinsics",), "give width and height they belong to")
        return self


def intrinsics_for(
    dev: DepthDevice, profile: DepthCameraProfile, source: Intrinsics | None, w: int, h: int
) -> Intrinsics:
    """Explicit (devices profile) > the source's own (RealSense) > the chair profile's fov."""
    if dev.intrinsics is not None:
        return dev.intrinsics.scaled(w, h)
    if source is not None:
        return source.scaled(w, h)
    return Intrinsics.from_profile(profile, w, h)


# --- sources --------------------------------------------------------------------------


class DepthSource(Protocol):
    name: str
    intrinsics: Intrinsics | None
    counters: dict[str, int]

    def read(self, timeout: float) -> DepthFrame | None: ...

    def close(self) -> None: ...


def load_frames(path: str | Path) -> np.ndarray:
    """(N, H, W) uint16 frames from a .npy stack, a 16-bit PNG or a directory of PNGs."""
    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob("*.png"))
        if not files:
            raise ConfigError(f"{p}: no .png frames in this directory")
        frames = [_read_png(f) for f in files]
        if len({f.shape for f in frames}) != 1:
            raise ConfigError(f"{p}: frames of different sizes")
        return np.stack(frames)
    if not p.exists():
        raise ConfigError(f"{p}: no such file of recorded depth frames")
    if p.suffix == ".npy":
        a = np.load(p)
        if a.ndim == 2:
            a = a[None]
        if a.dtype != np.uint16 or a.ndim != 3:
            raise ConfigError(
                f"{p}: expected uint16 (N, H, W) millimetres, got {a.dtype} {a.shape}"
            )
        return a
    return _read_png(p)[None]


def _read_png(p: Path) -> np.ndarray:
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        got = "unreadable" if img is None else f"{img.dtype} {img.shape}"
        raise ConfigError(f"{p}: expected a 16-bit single-channel image (mm), got {got}")
    return img


def save_frames(path: str | Path, frames: np.ndarray) -> Path:
    """Write uint16 frames (N, H, W) as a .npy stack, or as 16-bit PNGs into a directory."""
    a = np.asarray(frames)
    if a.ndim == 2:
        a = a[None]
    if a.dtype != np.uint16:
        raise ValueError(f"frames must be uint16 millimetres, got {a.dtype}")
    p = Path(path)
    if p.suffix == ".npy":
        np.save(p, a)
        return p
    p.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(a):
        if not cv2.imwrite(str(p / f"depth_{i:05d}.png"), f):
            raise OSError(f"{p}: cannot write frame {i}")
    return p


class RecordedDepth:
    """Recorded 16-bit frames played at `rate_hz` (looping by default), stamped when read."""

    def __init__(
        self,
        path: str | Path,
        rate_hz: float = 30.0,
        *,
        loop: bool = True,
        scale_mm: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        wall_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.name = f"file:{path}"
        raw = load_frames(path)
        self.frames = np.stack([as_depth_mm(f, f.shape[1], f.shape[0], scale_mm) for f in raw])
        self.period = 1.0 / rate_hz
        self.loop = loop
        self.intrinsics: Intrinsics | None = None
        self.counters = dict.fromkeys(("frames", "loops"), 0)
        self._clock = clock
        self._wall_ns = wall_ns
        self._index = 0
        self._next = clock()

    def read(self, timeout: float) -> DepthFrame | None:
        now = self._clock()
        if now < self._next:
            time.sleep(min(max(0.0, timeout), self._next - now))
            if self._clock() < self._next:
                return None
        if self._index >= len(self.frames):
            if not self.loop:
                time.sleep(max(0.0, timeout))
                return None
            self._index = 0
            self.counters["loops"] += 1
        img = self.frames[self._index]
        self._index += 1
        self._next = max(self._next + self.period, self._clock() - self.period)
        self.counters["frames"] += 1
        return DepthFrame(img, self._wall_ns())

    def close(self) -> None:
        return None


def _fourcc_str(code: float) -> str:
    c = int(code)
    return "".join(chr((c >> (8 * i)) & 0xFF) for i in range(4))


class V4L2DepthCamera:
    """A UVC depth camera through OpenCV's V4L2 backend, reopened when it goes away.

    `capture_factory(device, cv2.CAP_V4L2)` makes the capture (cv2.VideoCapture; a fake
    in tests). A camera that reports a FOURCC other than a 16-bit one is refused at open
    with the format it offered; one that delivers no frame for `stale_s`, or whose path
    vanished, is released and reopened with back-off.
    """

    def __init__(
        self,
        device: str | int,
        width: int,
        height: int,
        fps: float,
        *,
        fourcc: str = "Z16 ",
        scale_mm: float = 1.0,
        stale_s: float = 1.0,
        reopen_interval: float = 0.5,
        reopen_max: float = 5.0,
        capture_factory: Callable[..., Any] = cv2.VideoCapture,
        clock: Callable[[], float] = time.monotonic,
        wall_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.device: str | int = int(device) if str(device).isdigit() else str(device)
        self.name = f"v4l2:{self.device}"
        self.want = (width, height, fps)
        self.width, self.height = width, height
        self.fourcc = fourcc.ljust(4)
        self.scale_mm = scale_mm
        self.stale_s = stale_s
        self.reopen_interval, self.reopen_max = reopen_interval, reopen_max
        self.intrinsics: Intrinsics | None = None
        self._factory = capture_factory
        self._clock = clock
        self._wall_ns = wall_ns
        self._cap: Any = None
        self.guard = DeviceGuard(self.device) if isinstance(self.device, str) else None
        self._hold: int | None = None  # our own fd on the node, exclusively locked
        self._delay = 0.0
        self._next_open = 0.0
        self._last_frame = 0.0
        self._outage_logged = False
        self.detail = "not opened yet"
        self.counters = dict.fromkeys(
            ("opens", "open_failures", "disconnects", "frames", "read_failures", "bad_frames"), 0
        )

    @property
    def connected(self) -> bool:
        return self._cap is not None

    def _fail_open(self, now: float, why: str) -> None:
        self.detail = f"cannot open: {why}"
        self.counters["open_failures"] += 1
        self._delay = (
            self.reopen_interval if not self._delay else min(self.reopen_max, 2 * self._delay)
        )
        self._next_open = now + self._delay
        if not self._outage_logged:
            log.warning("%s: cannot open (%s); retrying", self.name, why)
            self._outage_logged = True

    def _open(self, now: float) -> bool:
        if now < self._next_open:
            return False
        if isinstance(self.device, str) and not os.path.exists(self.device):
            self._fail_open(now, "no such device")
            return False
        if not self._hold_device(now):
            return False
        try:
            cap = self._factory(self.device, cv2.CAP_V4L2)
        except (cv2.error, OSError) as exc:
            self._release_hold()
            self._fail_open(now, str(exc))
            return False
        if not cap.isOpened():
            self._release_hold()
            self._fail_open(now, "VideoCapture did not open")
            return False
        w, h, fps = self.want
        cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)  # no BGR conversion: the raw 16 bits
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*self.fourcc))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, w)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, h)
        cap.set(cv2.CAP_PROP_FPS, fps)
        cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)  # a format change may turn it back on
        if hasattr(cv2, "CAP_PROP_READ_TIMEOUT_MSEC"):
            cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, 1000)
        got = _fourcc_str(cap.get(cv2.CAP_PROP_FOURCC))
        if got not in FOURCCS_16BIT and got != "\0\0\0\0":
            cap.release()
            self._release_hold()
            self._fail_open(now, f"it streams {got!r}, not a 16-bit depth format {FOURCCS_16BIT}")
            return False
        self.width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) or w
        self.height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)) or h
        self._cap = cap
        self.detail = ""
        self._delay = 0.0
        self._last_frame = now
        self.counters["opens"] += 1
        msg = f"{self.width}x{self.height} {got.strip() or self.fourcc.strip()} at {fps:g} Hz"
        if self._outage_logged:
            log.warning("%s: open again: %s", self.name, msg)
        else:
            log.info("%s: %s", self.name, msg)
        self._outage_logged = False
        return True

    def _hold_device(self, now: float) -> bool:
        """Open and lock the node ourselves (a second owner gets DeviceBusy) after checking
        that the path still names the camera we had (a reused /dev/video number does not)."""
        if self.guard is None:
            return True
        try:
            refused = self.guard.check()
            if refused is None:
                fd = os.open(self.device, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
                try:
                    lock_device(fd, str(self.device))
                    refused = self.guard.opened(fd)
                except BaseException:
                    os.close(fd)
                    raise
                if refused is not None:
                    os.close(fd)
                else:
                    self._hold = fd
        except OSError as exc:
            refused = str(exc)
        if refused is not None:
            self._fail_open(now, refused)
            return False
        return True

    def _release_hold(self) -> None:
        fd, self._hold = self._hold, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)

    def _drop(self, why: str) -> None:
        cap, self._cap = self._cap, None
        self._release_hold()
        if cap is not None:
            with contextlib.suppress(cv2.error):
                cap.release()
            self.counters["disconnects"] += 1
        self._delay = self.reopen_interval
        self._next_open = self._clock() + self._delay
        self.detail = f"lost: {why}"
        if not self._outage_logged:
            log.warning("%s: lost (%s); reopening", self.name, why)
            self._outage_logged = True

    def read(self, timeout: float) -> DepthFrame | None:
        now = self._clock()
        if self._cap is None and not self._open(now):
            time.sleep(max(0.0, min(timeout, self._next_open - now)))
            return None
        try:
            ok, raw = self._cap.read()
        except cv2.error as exc:
            ok, raw = False, None
            log.debug("%s: read: %s", self.name, exc)
        now = self._clock()
        if not ok or raw is None:
            self.counters["read_failures"] += 1
            if isinstance(self.device, str) and not os.path.exists(self.device):
                self._drop("device vanished")
            elif now - self._last_frame > self.stale_s:
                self._drop(f"no frame for {now - self._last_frame:.1f} s")
            else:
                time.sleep(min(max(0.0, timeout), 0.01))
            return None
        try:
            img = as_depth_mm(raw, self.width, self.height, self.scale_mm)
        except ValueError as exc:
            self.counters["bad_frames"] += 1
            if self.counters["bad_frames"] in (1, 100, 10000):
                log.warning("%s: dropped a frame: %s", self.name, exc)
            return None
        self._last_frame = now
        self.counters["frames"] += 1
        return DepthFrame(img, self._wall_ns())

    def close(self) -> None:
        cap, self._cap = self._cap, None
        if cap is not None:
            cap.release()
        self._release_hold()


class RealSenseDepth:
    """An Intel RealSense through pyrealsense2 (optional): factory intrinsics, depth scale.

    Untested here (no camera, and pyrealsense2 is not a dependency); restarted when the
    pipeline fails or is silent for `stale_s`.
    """

    def __init__(
        self,
        width: int,
        height: int,
        fps: float,
        *,
        serial: str = "",
        stale_s: float = 1.0,
        wall_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        try:
            import pyrealsense2 as rs  # type: ignore[import-not-found]
        except ImportError:
            raise ConfigError(
                "depth.driver realsense: pyrealsense2 is not installed"
                " (pip install pyrealsense2), or use driver: v4l2"
            ) from None
        self._rs = rs
        self.name = f"realsense:{serial or 'any'}"
        self.want = (width, height, int(round(fps)))
        self.serial = serial
        self.stale_s = stale_s
        self.intrinsics: Intrinsics | None = None
        self.scale_mm = 1.0
        self._wall_ns = wall_ns
        self._pipe: Any = None
        self._last = time.monotonic()
        self.counters = dict.fromkeys(("opens", "open_failures", "frames", "timeouts"), 0)

    def _open(self) -> bool:
        rs = self._rs
        try:
            cfg = rs.config()
            if self.serial:
                cfg.enable_device(self.serial)
            w, h, fps = self.want
            cfg.enable_stream(rs.stream.depth, w, h, rs.format.z16, fps)
            pipe = rs.pipeline()
            prof = pipe.start(cfg)
            self.scale_mm = prof.get_device().first_depth_sensor().get_depth_scale() * 1000.0
            i = prof.get_stream(rs.stream.depth).as_video_stream_profile().get_intrinsics()
            self.intrinsics = Intrinsics(i.width, i.height, i.fx, i.fy, i.ppx, i.ppy)
        except RuntimeError as exc:
            self.counters["open_failures"] += 1
            log.warning("%s: cannot start: %s", self.name, exc)
            return False
        self._pipe = pipe
        self._last = time.monotonic()
        self.counters["opens"] += 1
        return True

    def read(self, timeout: float) -> DepthFrame | None:
        if self._pipe is None and not self._open():
            time.sleep(max(0.0, timeout))
            return None
        ok, frames = self._pipe.try_wait_for_frames(int(max(1.0, timeout * 1000)))
        if not ok:
            self.counters["timeouts"] += 1
            if time.monotonic() - self._last > self.stale_s:
                self.close()
            return None
        d = frames.get_depth_frame()
        img = as_depth_mm(np.asanyarray(d.get_data()), d.get_width(), d.get_height(), self.scale_mm)
        self._last = time.monotonic()
        self.counters["frames"] += 1
        return DepthFrame(img, self._wall_ns())

    def close(self) -> None:
        pipe, self._pipe = self._pipe, None
        if pipe is not None:
            with contextlib.suppress(RuntimeError):
                pipe.stop()


def open_depth_source(dev: DepthDevice, profile: DepthCameraProfile) -> DepthSource:
    """The source a devices profile names (a ConfigError says what is wrong with it)."""
    w, h, fps = dev.size(profile)
    if dev.driver == "file":
        return RecordedDepth(dev.device, fps, loop=dev.loop, scale_mm=dev.depth_scale_mm)
    if dev.driver == "realsense":
        return RealSenseDepth(w, h, fps, serial=dev.device, stale_s=dev.stale_s)
    return V4L2DepthCamera(
        dev.device,
        w,
        h,
        fps,
        fourcc=dev.fourcc,
        scale_mm=dev.depth_scale_mm,
        stale_s=dev.stale_s,
        reopen_interval=dev.reopen_interval,
        reopen_max=dev.reopen_max,
    )


__all__ = [
    "DepthDevice",
    "DepthFrame",
    "DepthSource",
    "Intrinsics",
    "RealSenseDepth",
    "RecordedDepth",
    "V4L2DepthCamera",
    "as_depth_mm",
    "depth_messages",
    "intrinsics_for",
    "load_frames",
    "open_depth_source",
    "save_frames",
]
