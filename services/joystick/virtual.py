"""Virtual drivers: stand-ins for the paper's participants (Table I: proficient, novice).

A virtual driver holds the joystick as a person following a route would. It sees only
the route and its own pose, never the obstacles, so the assistance has something to do.
The model, in the order `step` applies it:

- pure pursuit: steer for a point `look_ahead` metres further along the route polyline,
  curvature 2 sin(alpha) / d; a long look-ahead cuts inside corners;
- speed: `preferred_speed` on straights, less for a corner within `corner_preview`, for a
  large heading error, and near the end; beyond `turn_in_place_deg` stop and turn;
- steering noise: an Ornstein-Uhlenbeck process (smooth, seeded) added to the turn;
- reaction delay: the joystick shows the decision taken `reaction_time` seconds ago;
- stuck: commanded forward but moved < 5 cm in 1.5 s -> back up with a turn for about
  1 s, then try again (alternating the turn side on repeated attempts);
- reversing: a route may have legs driven backwards (`directions`, the scenario's
  `[x, y, reverse]` points); the driver drives each leg to within 0.2 m of its end, then
  the next one, and on a reverse leg does all of the above looking over its shoulder
  (pursuit in the frame of the chair's rear, speed negative, "stuck" and "back up" mirrored);
- end: neutral once within 0.2 m of the last route point (and from then on).

Pure given t: no clock, no I/O; the same seed and the same calls give the same output.
docs/drivers.md gives the profiles' parameters and why.
"""

from __future__ import annotations

import bisect
import collections
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from shared.config import DriveProfile
from shared.scenario import Scenario
from shared.types import JoystickDemand, Motion, Pose2D

ARRIVE_RADIUS = 0.2  # m from the last route point
STUCK_WINDOW = 1.5  # s
STUCK_DISTANCE = 0.05  # m
STUCK_TURN = math.radians(5.0)  # rad: turned less than this in the window, and moved less

FORWARD_MIN = 0.05  # joystick speed above which the driver "commands forward"
NOISE_DT = 0.02  # s, grid of the steering noise
_NOISE_CHUNK = 1024
MAX_DRIVE_S = 2 * 3600.0  # a virtual run longer than two hours is refused, not computed


@dataclass(frozen=True)
class DriverProfile:
    """How one kind of driver holds the joystick (units: joystick fractions, m, s)."""

    name: str
    preferred_speed: float = 0.7  # joystick speed on a straight
    look_ahead: float = 0.9  # m, pure-pursuit look-ahead along the route
    reaction_time: float = 0.25  # s, joystick lags the decision
    steer_gain: float = 1.0  # x the pure-pursuit turn: > 1 over-steers
    noise_sigma: float = 0.03  # stationary std of the OU turn noise (joystick units)
    noise_tau: float = 0.6  # s, correlation time of the noise
    corner_slowdown: float = 0.5  # fraction of speed shed for a 90 deg corner ahead
    corner_preview: float = 1.5  # m of route ahead scanned for corners
    min_speed: float = 0.3  # fraction of preferred_speed kept in the sharpest turn
    approach: float = 1.0  # m from the end over which the driver eases off
    turn_in_place_deg: float = 70.0  # heading error beyond which they stop and turn
    turn_in_place: float = 0.5  # joystick turn used when turning on the spot
    backup_time: float = 1.0  # s of backing up once stuck
    backup_speed: float = 0.35  # joystick speed (backwards) when backing up
    backup_turn: float = 0.5  # joystick turn while backing up

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "name":
                continue
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"driver profile {self.name!r}: {f.name} must be >= 0, got {v!r}")
        for key in ("preferred_speed", "min_speed", "turn_in_place", "backup_speed", "backup_turn"):
            if getattr(self, key) > 1.0:
                raise ValueError(f"driver profile {self.name!r}: {key} must be <= 1")
        if self.look_ahead <= 0 or self.noise_tau <= 0:
            raise ValueError(f"driver profile {self.name!r}: look_ahead and noise_tau must be > 0")


PROFILES: dict[str, DriverProfile] = {
    # Table I's proficient user (A): early, small corrections, smooth line, steady speed.
    "proficient": DriverProfile(
        "proficient",
        preferred_speed=0.75,
        look_ahead=0.9,
        reaction_time=0.25,
        steer_gain=1.0,
        noise_sigma=0.03,
        noise_tau=0.6,
        corner_slowdown=0.5,
        min_speed=0.3,
    ),
    # Novice: late reactions and over-steering (weaving), a jittery hand, cuts corners
    # by aiming far ahead, and barely slows for corners.
    "novice": DriverProfile(
        "novice",
        preferred_speed=0.65,
        look_ahead=1.4,
        reaction_time=0.55,
        steer_gain=1.6,
        noise_sigma=0.12,
        noise_tau=0.8,
        corner_slowdown=0.2,
        min_speed=0.5,
    ),
    # Cautious: slow, close to the line, slows down a lot for corners.
    "cautious": DriverProfile(
        "cautious",
        preferred_speed=0.4,
        look_ahead=0.7,
        reaction_time=0.35,
        steer_gain=0.9,
        noise_sigma=0.04,
        noise_tau=0.6,
        corner_slowdown=0.7,
        min_speed=0.25,
    ),
}


def profile_for(spec: str) -> DriverProfile:
    """The profile for a DRIVER spec: "novice" or "virtual:novice"."""
    name = spec.split(":", 1)[1] if spec.startswith("virtual:") else spec
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(
            f"driver {spec!r}: unknown virtual driver (known: {', '.join(sorted(PROFILES))})"
        ) from None


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _clip(v: float, lo: float, hi: float) -> float:
    """np.minimum(np.maximum(v, lo), hi) on floats (NaN propagates)."""
    v = v if (v >= lo or v != v) else lo
    return v if (v <= hi or v != v) else hi


class _Route:
    """A polyline with arc length: projection, point at s, headings ahead."""

    def __init__(self, points: Sequence[tuple[float, float]]) -> None:
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(pts) == 0 or not np.isfinite(pts).all():
            raise ValueError("virtual driver: the route needs at least one finite (x, y) point")
        keep = np.ones(len(pts), bool)
        keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9
        self.pts = pts[keep]
        d = np.diff(self.pts, axis=0)
        self.seg_len = np.linalg.norm(d, axis=1)
        self.s0 = np.concatenate(([0.0], np.cumsum(self.seg_len)))  # arc length at each vertex
        self.length = float(self.s0[-1])
        self.heading = np.arctan2(d[:, 1], d[:, 0]) if len(d) else np.zeros(0)
        # the same as Python floats, for the scalar look-ups
        self._s0 = self.s0.tolist()
        self._seg_len = self.seg_len.tolist()
        self._pts = self.pts.tolist()
        self._heading = self.heading.tolist()

    @property
    def end(self) -> tuple[float, float]:
        return float(self.pts[-1, 0]), float(self.pts[-1, 1])

    def project(self, x: float, y: float, s_min: float, s_max: float) -> tuple[float, float]:
        """(arc length, distance) of the nearest route point with arc length in [s_min, s_max]."""
        if len(self.seg_len) == 0:
            return 0.0, math.hypot(x - self.pts[0, 0], y - self.pts[0, 1])
        # the vectorised projection in Python floats, operation for operation (a few
        # dozen segments: numpy's calls cost more than the arithmetic); the distances
        # by np.hypot, whose rounding the nearest is picked by. A segment wholly before
        # s_min (after s_max) projects to s_min (s_max) whatever the point: s0 is a
        # running sum, so a segment's projections lie within its own arc length. Equal
        # arc lengths are equal points, so each is measured once, in the order they first
        # come: np.argmin's first nearest is the same.
        s0, seg_len, pts, n = self._s0, self._seg_len, self._pts, len(self._seg_len)
        before, after = 0, n
        if s_min <= s_max and x == x and y == y:
            before = bisect.bisect_right(s0, s_min, 1) - 1  # s0[i + 1] <= s_min
            after = max(bisect.bisect_left(s0, s_max, 0, n), before)  # s0[i] >= s_max
        ends: dict[float, tuple[float, float]] = {}
        if before:
            ends[s_min] = self._offset(s_min, x, y)
        for i in range(before, after):
            (ax, ay), (bx, by) = pts[i], pts[i + 1]
            length = seg_len[i]
            u = ((x - ax) * (bx - ax) + (y - ay) * (by - ay)) / (length * length)
            si = _clip(s0[i] + _clip(u, 0.0, 1.0) * length, s_min, s_max)
            if si not in ends:
                ends[si] = self._offset(si, x, y)
        if after < n and s_max not in ends:
            ends[s_max] = self._offset(s_max, x, y)
        ss = list(ends)
        dist = np.hypot([o[0] for o in ends.values()], [o[1] for o in ends.values()])
        k = int(np.argmin(dist))
        return ss[k], float(dist[k])

    def _offset(self, s: float, x: float, y: float) -> tuple[float, float]:
        """The route point at arc length s (s in the route's range, or NaN) less (x, y)."""
        s0 = self._s0
        seg = min(max(bisect.bisect_right(s0, s) - 1, 0), len(self._seg_len) - 1)
        (px, py), (qx, qy) = self._pts[seg], self._pts[seg + 1]
        f = (s - s0[seg]) / self._seg_len[seg]
        return px + f * (qx - px) - x, py + f * (qy - py) - y

    def point_at(self, s: float) -> tuple[float, float]:
        if len(self.seg_len) == 0:
            return self.end
        s = min(max(s, 0.0), self.length)
        seg = min(bisect.bisect_right(self._s0, s) - 1, len(self.seg_len) - 1)
        (ax, ay), (bx, by) = self._pts[seg], self._pts[seg + 1]
        f = (s - self._s0[seg]) / self._seg_len[seg]  # as project does
        return ax + f * (bx - ax), ay + f * (by - ay)

    def turn_ahead(self, s: float, preview: float) -> float:
        """Largest heading change (rad) between here and `preview` metres ahead."""
        if len(self.seg_len) < 2:
            return 0.0
        i0 = min(bisect.bisect_right(self._s0, s) - 1, len(self.seg_len) - 1)
        i1 = min(bisect.bisect_right(self._s0, s + preview) - 1, len(self.seg_len) - 1)
        h = self._heading[i0 : i1 + 1]
        if not h:
            return float(self.heading[i0 : i1 + 1].max())  # numpy's error
        # numpy's expression in floats (the same remainder); headings are finite
        return max(abs((hi - h[0] + math.pi) % (2 * math.pi) - math.pi) for hi in h)


def _legs(
    route: Sequence[tuple[float, float]], directions: Sequence[int]
) -> list[tuple[list[tuple[float, float]], int]]:
    """The route cut at every change of direction: (points, +1 forward or -1 reverse)."""
    pts = [tuple(p) for p in route]
    dirs = list(directions) or [1] * max(1, len(pts) - 1)
    if len(pts) > 1 and len(dirs) != len(pts) - 1:
        raise ValueError(
            f"virtual driver: {len(dirs)} directions for {len(pts) - 1} route segments"
        )
    if any(d not in (1, -1) for d in dirs):
        raise ValueError(f"virtual driver: directions must be +1 or -1, got {dirs}")
    legs, start = [], 0
    for i in range(1, len(dirs) + 1):
        if i == len(dirs) or dirs[i] != dirs[start]:
            legs.append((pts[start : i + 1], dirs[start]))
            start = i
    return legs


class VirtualDriver:
    """A person following `route` with the habits of `profile`; see the module docstring.

    `max_speed` and `max_turn` are the chair's full-joystick speed (m/s) and turn rate
    (rad/s): the driver's feel for how far to push the stick for a given curvature.
    """

    def __init__(
        self,
        route: Sequence[tuple[float, float]],
        profile: DriverProfile,
        seed: int,
        *,
        max_speed: float = 1.2,
        max_turn: float = 1.6,
        directions: Sequence[int] = (),
    ) -> None:
        if not (max_speed > 0 and max_turn > 0):
            raise ValueError("virtual driver: max_speed and max_turn must be > 0")
        self._legs = [(_Route(pts), d) for pts, d in _legs(route, directions)]
        self._leg = 0
        self.route, self.direction = self._legs[0]
        self.profile = profile
        self.seed = seed
        self.name = f"virtual:{profile.name}"
        self.max_speed = max_speed
        self.max_turn = max_turn
        self.arrived = False
        self.backups = 0  # times it found itself stuck and backed up
        self._progress = 0.0
        self._rng = np.random.default_rng([seed, 0])
        self._jitter = np.random.default_rng([seed, 1])
        self._noise = np.zeros(1)
        self._noise[0] = self._rng.standard_normal() * profile.noise_sigma
        self._decisions: collections.deque[tuple[float, float, float]] = collections.deque()
        self._history: collections.deque[tuple[float, float, float, float, bool]] = (
            collections.deque()
        )
        self._idle = 0  # samples in _history that were not pushing
        self._backup_until = -math.inf
        self._backup_sign = 1.0

    @classmethod
    def for_scenario(
        cls, scenario: Scenario, spec: str, seed: int, drive: DriveProfile
    ) -> VirtualDriver:
        """The driver `spec` (a profile name) on a scenario's route, with its reverse legs,
        feeling the chair's full-joystick speed and turn."""
        return cls(
            scenario.route,
            profile_for(spec),
            seed,
            max_speed=drive.max_speed,
            max_turn=drive.max_turn,
            directions=scenario.directions,
        )

    # -- noise: an OU path on a fixed grid, so its value depends on t, not on the call rate

    def noise(self, t: float) -> float:
        """Steering noise at time t (joystick turn units)."""
        p = self.profile
        if p.noise_sigma == 0.0:
            return 0.0
        if not t <= MAX_DRIVE_S:  # the path is made up to t: a hostile t must not grow it
            raise ValueError(f"virtual driver: t = {t} s is past {MAX_DRIVE_S:.0f} s of driving")
        k = max(0.0, t) / NOISE_DT
        i = int(k)
        while i + 1 >= len(self._noise):
            a = math.exp(-NOISE_DT / p.noise_tau)
            b = p.noise_sigma * math.sqrt(1.0 - a * a)
            z = self._rng.standard_normal(_NOISE_CHUNK)
            ext = np.empty(_NOISE_CHUNK)
            x = self._noise[-1]
            for j in range(_NOISE_CHUNK):  # exact OU discretisation, sequential by nature
                x = a * x + b * z[j]
                ext[j] = x
            self._noise = np.concatenate((self._noise, ext))
        f = k - i
        return float((1.0 - f) * self._noise[i] + f * self._noise[i + 1])

    # -- the decision, before the reaction delay

    def _target(self, pose: Pose2D) -> tuple[float, float]:
        """(distance, bearing alpha) of the look-ahead point from the chair."""
        p = self.profile
        r = self.route
        s, _ = r.project(pose.x, pose.y, self._progress - 0.5, self._progress + p.look_ahead + 1.0)
        self._progress = max(self._progress, s)
        tx, ty = r.point_at(self._progress + p.look_ahead)
        dx, dy = tx - pose.x, ty - pose.y
        heading = pose.yaw if self.direction > 0 else pose.yaw + math.pi  # reverse: the rear
        c, sn = math.cos(heading), math.sin(heading)
        bx, by = c * dx + sn * dy, -sn * dx + c * dy  # target in the body frame
        return max(math.hypot(bx, by), 1e-6), math.atan2(by, bx)

    def _pursuit(self, t: float, pose: Pose2D) -> tuple[float, float]:
        p = self.profile
        r = self.route
        dist, alpha = self._target(pose)
        if abs(alpha) > math.radians(p.turn_in_place_deg):
            return 0.0, math.copysign(p.turn_in_place, alpha)
        # In the rear's frame a reversing chair drives forward at -v and turns at the same
        # w, so the pursuit's turn keeps its sign and only the speed flips.
        corner = min(1.0, r.turn_ahead(self._progress, p.corner_preview) / (math.pi / 2))
        factor = min(1.0 - p.corner_slowdown * corner, math.cos(alpha))
        ex, ey = r.end
        to_end = math.hypot(ex - pose.x, ey - pose.y)
        factor = min(factor, to_end / p.approach) if p.approach > 0 else factor
        speed = p.preferred_speed * max(p.min_speed, factor)
        curvature = 2.0 * math.sin(alpha) / dist  # pure pursuit
        turn = p.steer_gain * curvature * speed * self.max_speed / self.max_turn
        turn += self.noise(t)
        return self.direction * speed, max(-1.0, min(1.0, turn))

    def _stuck(self, t: float, pose: Pose2D) -> bool:
        h = self._history
        while len(h) >= 2 and h[1][0] <= t - STUCK_WINDOW:
            self._idle -= not h.popleft()[4]  # keep one sample at or before the window's start
        if not h or h[0][0] > t - STUCK_WINDOW:
            return False
        if self._idle:  # not pushing all along
            return False
        moved = math.hypot(pose.x - h[0][1], pose.y - h[0][2])
        turned = abs(_wrap(pose.yaw - h[0][3]))
        return moved < STUCK_DISTANCE and turned < STUCK_TURN

    def step(self, t: float, pose: Pose2D, motion: Motion | None = None) -> JoystickDemand:
        """The joystick at time t (s) for the chair at `pose` (world frame, f1).

        `motion` is accepted for the driver interface; this model judges progress from
        the pose alone, as a person does from the view.
        """
        p = self.profile
        ex, ey = self.route.end
        at_end = math.hypot(ex - pose.x, ey - pose.y) < ARRIVE_RADIUS
        if at_end and not self.arrived and self._leg + 1 < len(self._legs):
            self._leg += 1  # a cusp: on to the next leg, the other way
            self.route, self.direction = self._legs[self._leg]
            self._progress = 0.0
            self._history.clear()
            self._idle = 0
            self._backup_until = -math.inf
            at_end = False
        if self.arrived or at_end:
            self.arrived = True
            self._decisions.clear()
            return JoystickDemand(0.0, 0.0, (), self.name)
        if t >= self._backup_until and self._stuck(t, pose):
            jitter = 1.0 + 0.2 * (2.0 * float(self._jitter.random()) - 1.0)
            self._backup_until = t + p.backup_time * jitter
            # back up turning so that the front swings toward the route point
            side = 1.0 if self._target(pose)[1] >= 0 else -1.0
            self._backup_sign = side if self.backups % 2 == 0 else -side
            self.backups += 1
            self._history.clear()
            self._idle = 0
        if t < self._backup_until:
            decision = (-self.direction * p.backup_speed, self._backup_sign * p.backup_turn)
        else:
            decision = self._pursuit(t, pose)
        self._decisions.append((t, *decision))
        # reaction delay: show the newest decision taken at least reaction_time ago
        d = self._decisions
        while len(d) >= 2 and d[1][0] <= t - p.reaction_time:
            d.popleft()
        if d[0][0] <= t - p.reaction_time:
            speed, turn = d[0][1], d[0][2]
        else:
            speed, turn = 0.0, 0.0
        # pushing: along the leg, or turning on the spot (a person blocked mid-turn backs up too)
        along = self.direction * speed
        pushing = along > FORWARD_MIN or (abs(speed) <= FORWARD_MIN and abs(turn) > FORWARD_MIN)
        self._history.append((t, pose.x, pose.y, pose.yaw, pushing))
        self._idle += not pushing
        return JoystickDemand(speed=speed, turn=turn, buttons=(), source=self.name)


__all__ = ["ARRIVE_RADIUS", "PROFILES", "DriverProfile", "VirtualDriver", "profile_for"]
