"""The Rerun scene of the stack, as in the paper's Fig. 7: decoded messages -> log calls.

Pure of the bus and the clock: `Scene` logs onto the `RecordingStream` it is given, on a
`stamp` timestamp timeline set from each message's own header, so a replayed recording
lays out in its own time; rate limits (3D scene, depth image) are decided on those
stamps too. Time series keep every sample and go out in columns on `flush()`. Geometry follows the arbiter: body frame with f1 (the drive axle's centre)
at the origin, each layer's inner and outer ellipse with its rear focus on f1 and its
centre a*e ahead of it (eq 8), drawn as an elliptical cylinder over the layer's z band.

Entity tree (constants below, used by the test and the blueprint):
  world                          z-up world frame (from sim/truth; identity without it)
  world/chair                    Transform3D body -> world
  world/chair/footprint/<layer>  the chair's outline in each layer's band (static)
  world/chair/field/<layer>/inner, .../outer   the layer's ellipses as cylinders
  world/chair/obstacles/<layer>  perception's nearest range per bin, at the band's middle
  world/chair/acting/<layer>     the obstacle acting in each quadrant (labelled with F)
  world/chair/acting/<layer>/crossings, .../rays  its bearing's inner and outer crossings
  world/chair/camera[/depth]     the depth camera's mount, pinhole and image
  world/path, world/collisions   the chair's track and the collisions' contact points
  series/{joystick,wheels,force,motion,motor}  time series
  events                         sim/events as a text log
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from shared import messages
from shared.config import ChairProfile, DepthCameraProfile
from shared.palette import DROP_COLOUR, LAYER_COLOURS, layer_colour, remembered_colour
from shared.types import QUADRANTS

TIMELINE = "stamp"
WORLD = "world"
CHAIR = "world/chair"
FOOTPRINT = "world/chair/footprint"
FIELD = "world/chair/field"
OBSTACLES = "world/chair/obstacles"
SEEN = "world/chair/seen"  # per layer, where its band starts to be seen (seen_from)
REMEMBERED = "world/chair/remembered"  # per layer (and drop): remembered, not seen now
ACTING = "world/chair/acting"
CAMERA = "world/chair/camera"
DEPTH = "world/chair/camera/depth"
PATH = "world/path"
COLLISIONS = "world/collisions"
EVENTS = "events"
SERIES = "series"
JOYSTICK_SERIES = "series/joystick"
WHEELS_SERIES = "series/wheels"
FORCE_SERIES = "series/force"
MOTION_SERIES = "series/motion"
MOTOR_SERIES = "series/motor"

# the assistance modes that publish arbiter/field (none has no field; predictive sweeps the
# footprint instead, docs/assist.md): on a command in any other mode the field is cleared
FIELD_MODES = ("dlaff2d", "dlaff3d")
CYLINDER_VERTICALS = 8
ELLIPSE_POINTS = 72
PATH_STEP_M = 0.05  # a new track point once the chair has moved this far
PATH_MAX_POINTS = 5000

# a remembered bin is drawn where the memory holds something nearer than what is seen
# now by more than this (the memory's cell), or where nothing is seen now
REMEMBERED_NEARER_M = 0.05

_LINE = rr.Radius.ui_points(1.5)
_THIN = rr.Radius.ui_points(0.75)


# --- geometry (pure numpy) ------------------------------------------------------------


def ellipse_radius(a: float, e: float, bearing: np.ndarray | float) -> np.ndarray:
    """Range from the focus f1 to the ellipse at `bearing`: a(1-e^2)/(1-e cos t) (eq 8)."""
    return a * (1.0 - e * e) / (1.0 - e * np.cos(np.asarray(bearing, dtype=float)))


def ellipse_points(a: float, e: float, n: int = ELLIPSE_POINTS) -> np.ndarray:
    """(n+1, 2) closed outline of the ellipse with semi-major axis `a` and eccentricity
    `e` whose rear focus is f1 = (0, 0): centre (a*e, 0), semi-minor b = a*sqrt(1-e^2)
    (eq 7 read backwards). Evenly spaced in the eccentric anomaly, so even at e near 1
    the outline stays smooth."""
    u = np.linspace(0.0, 2.0 * math.pi, n + 1)
    b = a * math.sqrt(max(0.0, 1.0 - e * e))
    return np.stack([a * e + a * np.cos(u), b * np.sin(u)], axis=-1)


def cylinder_strips(
    outline: np.ndarray, z_min: float, z_max: float, verticals: int = CYLINDER_VERTICALS
) -> list[np.ndarray]:
    """A closed 2D outline swept over [z_min, z_max]: the bottom and top rings and
    `verticals` evenly spaced uprights (0 for none), each strip an (k, 3) array."""
    ring = np.asarray(outline, dtype=float)
    n = len(ring)
    bottom = np.column_stack([ring, np.full(n, z_min)])
    top = np.column_stack([ring, np.full(n, z_max)])
    strips = [bottom, top]
    if verticals > 0:
        idx = np.linspace(0, n - 1, verticals, endpoint=False).astype(int)
        strips += [np.stack([bottom[i], top[i]]) for i in idx]
    return strips


def closed(poly: Sequence[Sequence[float]]) -> np.ndarray:
    p = np.asarray(poly, dtype=float)
    return np.vstack([p, p[:1]])


def polar_points(ranges: np.ndarray, bearings: np.ndarray, z: float) -> np.ndarray:
    """(k, 3) points of the finite ranges at their bearings, at height z; +inf (free)
    and NaN (not observed) bins give no point."""
    r = np.asarray(ranges, dtype=float)
    t = np.asarray(bearings, dtype=float)
    ok = np.isfinite(r)
    r, t = r[ok], t[ok]
    return np.column_stack([r * np.cos(t), r * np.sin(t), np.full(len(r), z)])


def remembered_only(ranges: np.ndarray, remembered: np.ndarray) -> np.ndarray:
    """The remembered ranges of the bins that act by memory alone: where nothing is seen
    now (+inf, NaN) or the memory holds something nearer than what is seen now by more
    than REMEMBERED_NEARER_M; NaN elsewhere (what is seen now is remembered too)."""
    r = np.asarray(ranges, dtype=float)
    m = np.asarray(remembered, dtype=float)
    with np.errstate(invalid="ignore"):
        only = np.isfinite(m) & (~np.isfinite(r) | (m < r - REMEMBERED_NEARER_M))
    return np.where(only, m, np.nan)


def rpy_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll), the ROS convention of `Mount`."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def scaled_intrinsics(
    fx: float, fy: float, cx: float, cy: float, sx: float, sy: float
) -> tuple[float, float, float, float]:
    """Pinhole intrinsics of the same camera sampled at sx, sy times the pixel count
    (pixel centres: the principal point scales about -0.5)."""
    return fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5


@dataclass(frozen=True)
class Acting:
    """The obstacles acting on one layer, one row per quadrant that has one, at the
    band's middle height: the obstacle, the inner and outer ellipse's crossings of its
    bearing (r_inner, r_outer from the arbiter), and the far end of the ray from f1."""

    quadrants: tuple[str, ...]
    force: tuple[float, ...]
    obstacle: np.ndarray  # (k, 3)
    inner: np.ndarray
    outer: np.ndarray
    far: np.ndarray


def acting_points(lf: Any) -> Acting:
    """From one LayerField of arbiter/field; quadrants without an obstacle (NaN) drop out."""
    q = lf.quadrants
    cols = np.array([[o.range, o.bearing, o.r_inner, o.r_outer] for o in q], dtype=float)
    ok = np.isfinite(cols).all(axis=1)
    rng, brg, r_in, r_out = cols[ok].T
    z = np.full(len(rng), 0.5 * (lf.z_min + lf.z_max))
    c, s = np.cos(brg), np.sin(brg)

    def at(r: np.ndarray) -> np.ndarray:
        return np.column_stack([r * c, r * s, z])

    idx = np.flatnonzero(ok)
    return Acting(
        tuple(QUADRANTS[i] for i in idx),
        tuple(float(q[i].force) for i in idx),
        at(rng),
        at(r_in),
        at(r_out),
        at(np.maximum(rng, r_out)),
    )


def blueprint() -> rrb.Blueprint:
    """3D scene on the left; depth, time series and events on the right."""
    window = rrb.VisibleTimeRange(
        TIMELINE,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-20.0),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin=WORLD, name="chair, layers and field"),
            rrb.Vertical(
                rrb.Spatial2DView(origin=CAMERA, name="depth"),
                rrb.TimeSeriesView(origin=JOYSTICK_SERIES, name="joystick", time_ranges=window),
                rrb.TimeSeriesView(
                    origin=WHEELS_SERIES, name="wheel demand vs damped (m/s)", time_ranges=window
                ),
                rrb.TimeSeriesView(origin=FORCE_SERIES, name="F per quadrant", time_ranges=window),
                rrb.TimeSeriesView(
                    origin=SERIES,
                    contents=[f"{MOTION_SERIES}/**", f"{MOTOR_SERIES}/**"],
                    name="speed",
                    time_ranges=window,
                ),
                rrb.TextLogView(origin=EVENTS, name="events"),
                row_shares=[3, 2, 2, 2, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


# --- the scene --------------------------------------------------------------------------


class Scene:
    """Turns decoded bus messages into Rerun log calls on `rec`."""

    def __init__(
        self,
        rec: rr.RecordingStream,
        chair: ChairProfile,
        scene_hz: float = 10.0,
        depth_hz: float = 5.0,
        depth_step: int = 2,
    ) -> None:
        self.rec = rec
        self.chair = chair
        self.set_rates(scene_hz, depth_hz, depth_step)
        self._next: dict[str, int] = {}  # next due stamp per rate-limited kind
        self._inner: dict[str, tuple[float, ...]] = {}  # last logged inner ellipse per layer
        self._field_layers: set[str] = set()
        self._obstacle_layers: set[str] = set()
        self._remembered_layers: set[str] = set()
        self._intrinsics: tuple[float, float, float, float, int, int] | None = None
        self._pinhole: tuple[float, ...] | None = None
        self._path: list[tuple[float, float]] = []
        self._collisions: list[tuple[float, float, float]] = []
        self._series: dict[str, tuple[list[int], list[list[float]]]] = {}
        self.logged = 0  # log calls made, for the service's stats
        self._handlers = {
            "arbiter/field": self.on_field,
            "arbiter/command": self.on_command,
            "perception/layers": self.on_layers,
            "sim/truth": self.on_truth,
            "sensors/depth": self.on_depth,
            "sensors/camera_info": self.on_camera_info,
            "joystick": self.on_joystick,
            "motor/state": self.on_motor_state,
            "motor/command": self.on_motor_command,
            "sim/events": self.on_event,
        }

    def set_rates(self, scene_hz: float, depth_hz: float, depth_step: int) -> None:
        self.scene_period_ns = int(1e9 / scene_hz)
        self.depth_period_ns = int(1e9 / depth_hz)
        self.depth_step = max(1, int(depth_step))

    # --- plumbing ---------------------------------------------------------------------
    def _log(self, path: str, *entity: Any, static: bool = False) -> None:
        self.rec.log(path, *entity, static=static)
        self.logged += 1

    def _at(self, msg: Any) -> int:
        ns = messages.stamp_ns(msg)
        self.rec.set_time(TIMELINE, timestamp=np.datetime64(ns, "ns"))
        return ns

    def _due(self, what: str, ns: int, period_ns: int) -> bool:
        """About one `what` per period of message time: on a grid of the period, with a
        quarter period of slack so that jitter does not halve the rate. A stamp that goes
        back (a replay started again) or skips ahead (a gap) starts the grid again."""
        nxt = self._next.get(what)
        if nxt is not None and nxt - period_ns <= ns < nxt - period_ns // 4:
            return False
        if nxt is None or ns < nxt - period_ns or ns > nxt + period_ns:
            self._next[what] = ns + period_ns
        else:
            self._next[what] = nxt + period_ns
        return True

    def on(self, topic: str, msg: Any) -> None:
        handler = self._handlers.get(topic)
        if handler is not None:
            handler(msg)

    def _sample(self, path: str, msg: Any, values: list[float]) -> None:
        """Buffer one time-series sample; `flush` sends each series as columns."""
        stamps, rows = self._series.setdefault(path, ([], []))
        stamps.append(messages.stamp_ns(msg))
        rows.append(values)

    def flush(self) -> None:
        """Send the buffered time series, every sample at its own stamp, one call per
        series (a log call per sample would cost ten times as much)."""
        for path, (stamps, rows) in self._series.items():
            if not stamps:
                continue
            self.rec.send_columns(
                path,
                indexes=[rr.TimeColumn(TIMELINE, timestamp=np.array(stamps, "datetime64[ns]"))],
                columns=rr.Scalars.columns(scalars=np.array(rows, dtype=float)),
            )
            self.logged += 1
            stamps.clear()
            rows.clear()

    # --- static parts -----------------------------------------------------------------
    def setup(self) -> None:
        """What does not change over a run: axes, the chair's footprints, the camera
        mount, the series' names and colours."""
        self._log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for lp in self.chair.layers:
            strips: list[np.ndarray] = []
            for poly in lp.footprint:
                strips += cylinder_strips(closed(poly), lp.z_min, lp.z_max, verticals=0)
                strips += [np.array([[x, y, lp.z_min], [x, y, lp.z_max]]) for x, y in poly]
            if strips:
                self._log(
                    f"{FOOTPRINT}/{lp.name}",
                    rr.LineStrips3D(strips, colors=layer_colour(lp.name), radii=_THIN),
                    static=True,
                )
        m = self.chair.depth.mount
        self._log(
            CAMERA,
            rr.Transform3D(
                translation=m.xyz,
                quaternion=rpy_quaternion(*(math.radians(d) for d in m.rpy_deg)),
            ),
            static=True,
        )
        series = {
            JOYSTICK_SERIES: (["speed", "turn"], [(40, 40, 40), (150, 80, 200)]),
            WHEELS_SERIES: (
                ["demand left", "demand right", "damped left", "damped right"],
                [(120, 170, 255), (255, 170, 120), (0, 60, 200), (200, 60, 0)],
            ),
            FORCE_SERIES: (
                list(QUADRANTS),
                [(230, 30, 30), (0, 180, 60), (30, 90, 255), (0, 0, 0)],
            ),
            MOTION_SERIES: (["v actual (m/s)", "w actual (rad/s)"], [(0, 0, 0), (150, 80, 200)]),
            MOTOR_SERIES: (["motor left", "motor right"], [(0, 150, 150), (150, 150, 0)]),
        }
        for path, (names, colours) in series.items():
            self._log(path, rr.SeriesLines(names=names, colors=colours), static=True)

    # --- 3D scene -----------------------------------------------------------------------
    def on_truth(self, msg: Any) -> None:
        ns = self._at(msg)
        pose = messages.odometry_pose(msg)
        if not self._due("truth", ns, self.scene_period_ns):
            return
        self._log(
            CHAIR,
            rr.Transform3D(
                translation=(pose.x, pose.y, 0.0),
                quaternion=(0.0, 0.0, math.sin(pose.yaw / 2), math.cos(pose.yaw / 2)),
            ),
        )
        if self._path and len(self._path) >= PATH_MAX_POINTS:
            self._path = self._path[len(self._path) // 2 :: 2] + self._path[-1:]
        if not self._path or math.dist(self._path[-1], (pose.x, pose.y)) >= PATH_STEP_M:
            self._path.append((pose.x, pose.y))
            if len(self._path) >= 2:
                pts = np.column_stack([np.asarray(self._path), np.zeros(len(self._path))])
                self._log(PATH, rr.LineStrips3D([pts], colors=(90, 90, 90), radii=_THIN))

    def on_layers(self, msg: Any) -> None:
        ns = self._at(msg)
        if not self._due("layers", ns, self.scene_period_ns):
            return
        names = set()
        remembered: set[str] = set()
        for lr in msg.layers:
            n = len(lr.ranges)
            bearings = msg.angle_min + (np.arange(n) + 0.5) * msg.angle_increment
            z = 0.5 * (lr.z_min + lr.z_max)
            pts = polar_points(lr.ranges, bearings, z)
            self._log(
                f"{OBSTACLES}/{lr.name}",
                rr.Points3D(pts, colors=layer_colour(lr.name), radii=rr.Radius.ui_points(3.0)),
            )
            if len(lr.seen_from) == n:  # nearer than these the layer's band was not seen
                self._log(
                    f"{SEEN}/{lr.name}",
                    rr.Points3D(
                        polar_points(lr.seen_from, bearings, z),
                        colors=(*layer_colour(lr.name), 90),
                        radii=rr.Radius.ui_points(1.5),
                    ),
                )
            names.add(lr.name)
            if len(lr.remembered) == n:
                self._log_remembered(
                    lr.name, remembered_only(lr.ranges, lr.remembered), bearings, z,
                    remembered_colour(lr.name),
                )  # fmt: skip
                remembered.add(lr.name)
            if len(lr.remembered_drop) == n:
                drop_now = lr.drop_range if len(lr.drop_range) == n else np.full(n, np.nan)
                self._log_remembered(
                    "drop", remembered_only(drop_now, lr.remembered_drop), bearings, 0.0,
                    DROP_COLOUR,
                )  # fmt: skip
                remembered.add("drop")
        for gone in self._obstacle_layers - names:
            self._log(f"{OBSTACLES}/{gone}", rr.Clear(recursive=True))
            self._log(f"{SEEN}/{gone}", rr.Clear(recursive=True))
        for gone in self._remembered_layers - remembered:  # no memory (no odometry)
            self._log(f"{REMEMBERED}/{gone}", rr.Clear(recursive=True))
        self._obstacle_layers = names
        self._remembered_layers = remembered

    def _log_remembered(
        self, name: str, ranges: np.ndarray, bearings: np.ndarray, z: float, colour: tuple
    ) -> None:
        """Remembered points, larger and paler than what is seen now, with one label for
        the entity (Rerun puts a single label at the points' centre): the legend."""
        pts = polar_points(ranges, bearings, z)
        self._log(
            f"{REMEMBERED}/{name}",
            rr.Points3D(
                pts,
                colors=colour,
                radii=rr.Radius.ui_points(5.0),
                labels=[f"remembered {name}"] if len(pts) else None,
                show_labels=True,
            ),
        )

    def on_field(self, msg: Any) -> None:
        ns = self._at(msg)
        if not self._due("field", ns, self.scene_period_ns):
            return
        names = set()
        for lf in msg.layers:
            name = lf.name
            names.add(name)
            colour = layer_colour(name)
            base = f"{FIELD}/{name}"
            inner_key = (lf.a, lf.e, lf.z_min, lf.z_max)
            if self._inner.get(name) != inner_key:  # the inner ellipse is fixed per profile
                self._log(
                    f"{base}/inner",
                    rr.LineStrips3D(
                        cylinder_strips(ellipse_points(lf.a, lf.e), lf.z_min, lf.z_max),
                        colors=colour,
                        radii=_LINE,
                    ),
                )
                self._inner[name] = inner_key
            self._log(
                f"{base}/outer",
                rr.LineStrips3D(
                    cylinder_strips(ellipse_points(lf.a_out, lf.e_out), lf.z_min, lf.z_max),
                    colors=(*colour, 140),
                    radii=_THIN,
                ),
            )
            self._log_acting(name, lf)
        for gone in self._field_layers - names:
            self._clear_field(gone)
        self._field_layers = names

    def _log_acting(self, name: str, lf: Any) -> None:
        colour = layer_colour(name)
        act = acting_points(lf)
        n = len(act.quadrants)
        labels = [f"{q} F={f:.2f}" for q, f in zip(act.quadrants, act.force, strict=True)]
        base = f"{ACTING}/{name}"
        self._log(
            base,
            rr.Points3D(act.obstacle, colors=colour, radii=rr.Radius.ui_points(8.0), labels=labels),
        )
        self._log(
            f"{base}/crossings",
            rr.Points3D(
                np.vstack([act.inner, act.outer]),
                colors=[(*colour, 255)] * n + [(*colour, 140)] * n,
                radii=rr.Radius.ui_points(5.0),
            ),
        )
        origin = act.obstacle * np.array([0.0, 0.0, 1.0])  # f1 at the band's middle
        self._log(
            f"{base}/rays",
            rr.LineStrips3D(
                [np.stack(p) for p in zip(origin, act.far, strict=True)]
                + [np.stack(p) for p in zip(act.inner, act.outer, strict=True)],
                colors=[(*colour, 90)] * n + [(*colour, 255)] * n,
                radii=[_THIN] * n + [_LINE] * n,
            ),
        )

    def _clear_field(self, name: str) -> None:
        self._log(f"{FIELD}/{name}", rr.Clear(recursive=True))
        self._log(f"{ACTING}/{name}", rr.Clear(recursive=True))
        self._inner.pop(name, None)

    def on_camera_info(self, msg: Any) -> None:
        k = msg.k
        self._intrinsics = (
            float(k[0]),
            float(k[4]),
            float(k[2]),
            float(k[5]),
            int(msg.width),
            int(msg.height),
        )

    def _camera(self, cam: DepthCameraProfile, width: int, height: int) -> tuple[float, ...]:
        """Intrinsics for an image of width x height: camera_info when it matches, else
        the chair profile's camera scaled to the image (the sim's depth_scale)."""
        if self._intrinsics is not None and self._intrinsics[4:] == (width, height):
            fx, fy, cx, cy = self._intrinsics[:4]
        else:
            fx, fy, cx, cy = scaled_intrinsics(
                cam.fx, cam.fy, cam.cx, cam.cy, width / cam.width, height / cam.height
            )
        return fx, fy, cx, cy

    def on_depth(self, msg: Any) -> None:
        ns = self._at(msg)
        if not self._due("depth", ns, self.depth_period_ns):
            return
        img = messages.depth_array(msg)
        st = self.depth_step
        full_h, full_w = img.shape
        img = np.ascontiguousarray(img[::st, ::st])
        h, w = img.shape
        fx, fy, cx, cy = self._camera(self.chair.depth, full_w, full_h)
        pin = (*scaled_intrinsics(fx, fy, cx, cy, w / full_w, h / full_h), w, h)
        if pin != self._pinhole:
            self._log(
                CAMERA,
                rr.Pinhole(
                    focal_length=[pin[0], pin[1]],
                    principal_point=[pin[2], pin[3]],
                    width=w,
                    height=h,
                    camera_xyz=rr.ViewCoordinates.FLU,
                    image_plane_distance=0.3,
                ),
            )
            self._pinhole = pin
        meter = 1000.0 if img.dtype == np.uint16 else 1.0
        self._log(DEPTH, rr.DepthImage(img, meter=meter))

    # --- time series --------------------------------------------------------------------
    def on_joystick(self, msg: Any) -> None:
        self._sample(JOYSTICK_SERIES, msg, [float(msg.axes[1]), float(msg.axes[0])])

    def on_command(self, msg: Any) -> None:
        """arbiter/command: the joystick's wheel demand against the damped one, and F."""
        self._sample(WHEELS_SERIES, msg, [msg.demand_left, msg.demand_right, msg.left, msg.right])
        self._sample(FORCE_SERIES, msg, [float(f) for f in msg.force])
        if msg.mode not in FIELD_MODES and self._field_layers:  # no field to show now
            self._at(msg)
            for name in self._field_layers:
                self._clear_field(name)
            self._field_layers = set()

    def on_motor_state(self, msg: Any) -> None:
        m = messages.odometry_motion(msg)
        self._sample(MOTION_SERIES, msg, [m.v, m.w])

    def on_motor_command(self, msg: Any) -> None:
        self._sample(MOTOR_SERIES, msg, [msg.left, msg.right])

    # --- events -------------------------------------------------------------------------
    def on_event(self, msg: Any) -> None:
        self._at(msg)
        collision = msg.kind == "collision"
        text = f"t={msg.t:.2f} s {msg.kind}"
        if msg.layer or msg.obstacle:
            text += f": {msg.layer} hit {msg.obstacle} ({msg.where}"
            text += ", in view)" if msg.in_view else ", out of view)"
        self._log(EVENTS, rr.TextLog(text, level="WARN" if collision else "INFO"))
        if collision:
            z = 0.0
            for lp in self.chair.layers:
                if lp.name == msg.layer:
                    z = 0.5 * (lp.z_min + lp.z_max)
            self._collisions.append((float(msg.x), float(msg.y), z))
            self._log(
                COLLISIONS,
                rr.Points3D(
                    self._collisions,
                    colors=(255, 0, 255),
                    radii=rr.Radius.ui_points(10.0),
                    labels=[f"collision {i + 1}" for i in range(len(self._collisions))],
                ),
            )


__all__ = [
    "ACTING",
    "Acting",
    "CAMERA",
    "CHAIR",
    "COLLISIONS",
    "DEPTH",
    "EVENTS",
    "FIELD",
    "FOOTPRINT",
    "FORCE_SERIES",
    "JOYSTICK_SERIES",
    "LAYER_COLOURS",
    "MOTION_SERIES",
    "MOTOR_SERIES",
    "OBSTACLES",
    "PATH",
    "TIMELINE",
    "WHEELS_SERIES",
    "Scene",
    "acting_points",
    "blueprint",
    "cylinder_strips",
    "ellipse_points",
    "ellipse_radius",
    "polar_points",
    "rpy_quaternion",
    "scaled_intrinsics",
]
