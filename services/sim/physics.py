"""The sim world's physics: a differential-drive chair among static obstacles, in pymunk.

The chair is one dynamic body (origin f1 = centre of the drive axle) carrying one set of
footprint shapes per layer. Each obstacle collides only with the layers whose z band
overlaps its own (pymunk ShapeFilter categories and masks), so the legs pass under a desk
top while the body meets its edge.

Driving (the standard top-down pymunk pattern): a kinematic control body is joined to the
chair at f1 by a pivot joint and a gear joint, both velocity-only (max_bias = 0) with a
bounded force and torque, the traction the wheels can give. Each substep the control body
gets the velocity the wheels command (eqs 1-4: v = (v_r + v_l)/2 along the heading, no
lateral slip at the axle, w = (v_r - v_l)/W); the joints pull the chair toward it and
the contact solver, which is hard, pushes back, so nothing passes through an obstacle.

Wheel demands go through the motor model first: a rate limit per wheel (drive.accel when
the wheel speeds up, drive.decel when it slows down) and a first-order lag
(drive.motor_lag). `wheel_speeds` are the rolling speeds the chair's actual motion gives
(zero when it is pinned against a wall). The encoders (`Encoders`, the chair profile's
`odometry`) read them with a per-wheel scale error, correlated noise and wheel spin;
odometry (`odometry`, `odometry_motion`: what `motor/state` carries) integrates what the
encoders read. With all of that zero it matches the truth unless a contact shoves the
chair sideways. The truth (`pose`, `motion`) stays exact: runs are scored on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pymunk
from pymunk._chipmunk import lib as _cp

from services.sim.events import RunEvent, RunMonitor, RunOutcome, bands_overlap
from shared.config import ChairProfile, OdometryProfile
from shared.geometry import polygon_area, transform_points, triangulate, wrap_angle
from shared.scenario import Obstacle, Scenario
from shared.types import CollisionEvent, Motion, Pose2D, WheelDemand

PHYSICS_HZ = 200.0
CLEARANCE_HZ = 50.0
GRAVITY = 9.81
TRACTION_MU = 0.8  # wheel-floor friction: bounds the drive force and torque
CONTACT_FRICTION = 0.4
COLLISION_SLOP = 0.0005  # m of overlap pymunk tolerates (its default, 0.1, is in pixels)
SOLVER_ITERATIONS = 20
CHAIR_TYPE = 1
OBSTACLE_TYPE = 2
OBSTACLE_CATEGORY = 1 << 31
MAX_LAYERS = 31

Event = CollisionEvent | RunEvent


def ramp_toward(current: float, target: float, accel: float, decel: float, h: float) -> float:
    """One rate-limited step toward `target`: `accel` when speeding up, `decel` when slowing.

    A wheel reversing first slows to zero (at `decel`), then speeds up the other way.
    """
    if target == current:
        return current
    speeding_up = (current >= 0.0 and target > current) or (current <= 0.0 and target < current)
    limit = (accel if speeding_up else decel) * h
    new = current + max(-limit, min(limit, target - current))
    if current * new < 0.0:
        return 0.0
    return new


@dataclass
class MotorModel:
    """Per-wheel rate limit then first-order lag: demand -> ramped -> wheel speed (m/s)."""

    accel: float
    decel: float
    lag: float
    ramp_left: float = 0.0
    ramp_right: float = 0.0
    left: float = 0.0
    right: float = 0.0
    _h: float = field(default=-1.0, repr=False, compare=False)  # the substep alpha is for
    _alpha: float = field(default=1.0, repr=False, compare=False)

    def step(self, demand_left: float, demand_right: float, h: float) -> tuple[float, float]:
        # ramp_toward leaves a wheel at its demand where it is: most substeps, not called
        if demand_left != self.ramp_left:
            self.ramp_left = ramp_toward(self.ramp_left, demand_left, self.accel, self.decel, h)
        if demand_right != self.ramp_right:
            self.ramp_right = ramp_toward(self.ramp_right, demand_right, self.accel, self.decel, h)
        if h != self._h:
            self._h = h
            self._alpha = 1.0 - math.exp(-h / self.lag) if self.lag > 0.0 else 1.0
        alpha = self._alpha
        self.left += (self.ramp_left - self.left) * alpha
        self.right += (self.ramp_right - self.right) * alpha
        return self.left, self.right

    def stop(self) -> None:
        self.ramp_left = self.ramp_right = self.left = self.right = 0.0


class Encoders:
    """What the wheel encoders read (docs/odometry.md), seeded.

    Per wheel: read = (1 + k) * (rolling + slip * (motor - rolling)) * (1 + n), with k the
    wheel's radius error drawn once (sd scale_sigma), n a first-order Gauss-Markov noise
    (sd noise_sigma, correlation time noise_tau: independent of the physics rate), and
    `slip` the part of the motor's speed beyond the chair's actual motion that shows up
    (a wheel spinning on the floor when the chair is pinned).
    """

    BLOCK = 512  # normals drawn at a time

    def __init__(self, profile: OdometryProfile, rng: np.random.Generator) -> None:
        self.profile = profile
        self.rng = rng
        k = rng.normal(0.0, profile.scale_sigma, 2) if profile.scale_sigma > 0.0 else (0.0, 0.0)
        self.scale_left, self.scale_right = 1.0 + float(k[0]), 1.0 + float(k[1])
        self.noise_left = self.noise_right = 0.0
        self._normals = np.zeros(0)
        self._i = 0
        self._h = -1.0
        self._phi = self._gain = 0.0

    def read(self, rolling: WheelDemand, motor: WheelDemand, h: float) -> tuple[float, float]:
        """(left, right) encoder speeds (m/s) over a substep of h seconds."""
        return self.read_speeds(rolling.left, rolling.right, motor.left, motor.right, h)

    def read_speeds(
        self, roll_left: float, roll_right: float, motor_left: float, motor_right: float, h: float
    ) -> tuple[float, float]:
        """`read` on plain floats: the physics calls it every substep."""
        p = self.profile
        left = roll_left + p.slip * (motor_left - roll_left)
        right = roll_right + p.slip * (motor_right - roll_right)
        if p.noise_sigma > 0.0:
            if h != self._h:
                self._h = h
                self._phi = math.exp(-h / p.noise_tau)
                self._gain = p.noise_sigma * math.sqrt(1.0 - self._phi * self._phi)
            if self._i + 2 > len(self._normals):
                self._normals = self.rng.standard_normal(2 * self.BLOCK)
                self._i = 0
            n = self._normals
            i = self._i
            self.noise_left = self.noise_left * self._phi + self._gain * float(n[i])
            self.noise_right = self.noise_right * self._phi + self._gain * float(n[i + 1])
            self._i = i + 2
        return (
            self.scale_left * left * (1.0 + self.noise_left),
            self.scale_right * right * (1.0 + self.noise_right),
        )


def _space_step(space: pymunk.Space, h: float) -> None:
    """`space.step(h)`: chipmunk's step with the space locked, as pymunk's wrapper does it,
    without the wrapper's passes over its deferred work when there is none (a sim world
    adds, removes and posts nothing while it steps): a few us a substep."""
    if (
        space.threaded
        or space._bodies_to_check
        or space._add_later
        or space._remove_later
        or space._post_step_callbacks
    ):
        space.step(h)
        return
    try:
        space._locked = True
        _cp.cpSpaceStep(space._space, h)
        space._removed_shapes.clear()
    finally:
        space._locked = False


def _layer_bit(i: int) -> int:
    return 1 << i


class SimWorld:
    """One run of one scenario with one chair: step it with wheel demands, read its state.

    `seed` seeds `self.rng`, kept for sensor and slip noise; the physics itself is
    deterministic, so a world built with the same arguments and stepped with the same
    demands gives the same run. Once the run has ended (`ended`, see `outcome()`) the
    world keeps stepping but the outcome no longer changes; after a drop the chair is
    down and no longer moves.
    """

    def __init__(
        self,
        scenario: Scenario,
        chair: ChairProfile,
        seed: int = 0,
        *,
        physics_hz: float = PHYSICS_HZ,
        clearance_hz: float = CLEARANCE_HZ,
    ) -> None:
        if len(chair.layers) > MAX_LAYERS:
            raise ValueError(
                f"{chair.source}: at most {MAX_LAYERS} layers, got {len(chair.layers)}"
            )
        if not physics_hz > 0:
            raise ValueError(f"physics_hz must be > 0, got {physics_hz}")
        self.scenario = scenario
        self.chair = chair
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.physics_hz = float(physics_hz)
        self._clearance_every = max(1, round(physics_hz / clearance_hz))
        self.monitor = RunMonitor(scenario, chair)
        d = chair.drive
        self.motor = MotorModel(d.accel, d.decel, d.motor_lag)
        self._track = d.track

        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.iterations = SOLVER_ITERATIONS
        space.collision_slop = COLLISION_SLOP
        self.space = space

        body = pymunk.Body(d.mass, self._moment(chair, d.mass))
        x0, y0, yaw0 = scenario.start
        body.position = (x0, y0)
        body.angle = yaw0
        self.body = body
        self._shape_layer: dict[pymunk.Shape, str] = {}
        self._layer_index = {lp.name: i for i, lp in enumerate(chair.layers)}
        shapes: list[pymunk.Shape] = []
        for i, lp in enumerate(chair.layers):
            for poly in lp.footprint:
                for piece in triangulate(poly):
                    s = pymunk.Poly(body, [tuple(p) for p in piece])
                    s.filter = pymunk.ShapeFilter(categories=_layer_bit(i), mask=OBSTACLE_CATEGORY)
                    s.collision_type = CHAIR_TYPE
                    s.friction = 1.0
                    s.elasticity = 0.0
                    self._shape_layer[s] = lp.name
                    shapes.append(s)
        self._shape_obstacle: dict[pymunk.Shape, str] = {}
        for ob in scenario.obstacles:
            mask = 0
            for i, lp in enumerate(chair.layers):
                if bands_overlap(lp.z_min, lp.z_max, ob.z_min, ob.z_max):
                    mask |= _layer_bit(i)
            if not mask:
                continue  # above every layer (or between them): nothing can touch it
            for s in self._obstacle_shapes(space.static_body, ob):
                s.filter = pymunk.ShapeFilter(categories=OBSTACLE_CATEGORY, mask=mask)
                s.collision_type = OBSTACLE_TYPE
                s.friction = CONTACT_FRICTION
                s.elasticity = 0.0
                self._shape_obstacle[s] = ob.name
                shapes.append(s)

        control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        control.position = body.position
        control.angle = body.angle
        traction = TRACTION_MU * d.mass * GRAVITY
        pivot = pymunk.PivotJoint(control, body, (0.0, 0.0), (0.0, 0.0))
        pivot.max_bias = 0.0
        pivot.max_force = traction
        gear = pymunk.GearJoint(control, body, 0.0, 1.0)
        gear.max_bias = 0.0
        gear.max_force = traction * d.track / 2.0
        self.control = control
        # chipmunk's own bodies, for the per-substep reads and writes: pymunk's properties
        # around the same calls cost more than the step itself (a few us each)
        self._body_ptr, self._control_ptr = body._body, control._body
        self._contacts = 0  # chair-obstacle pairs begun and not yet separated
        space.add(body, control, pivot, gear, *shapes)
        space.on_collision(
            CHAIR_TYPE, OBSTACLE_TYPE, begin=self._on_begin, separate=self._on_separate
        )

        self._t = 0.0
        self._t_next = 0.0
        self._substeps = 0
        self._pending: list[tuple[str, str, str, tuple[float, float]]] = []
        self._pair_count: dict[tuple[str, str], int] = {}
        self._halted = False
        self._odom = [float(x0), float(y0), float(yaw0)]
        self._odom_v_w = (0.0, 0.0)  # `odometry_motion`, made a Motion when asked
        self.encoders = (
            None
            if chair.odometry.exact
            else Encoders(chair.odometry, np.random.default_rng([seed, 11]))
        )
        self.max_penetration = 0.0
        self.penetration = 0.0
        self.events: list[Event] = []
        self._read_state()
        self.monitor.update(0.0, self.pose)

    # ----------------------------------------------------------------- construction
    @staticmethod
    def _moment(chair: ChairProfile, mass: float) -> float:
        """Moment about f1 (the centre of gravity is put at the axle) from the base footprint."""
        polys = [np.asarray(p) for p in chair.layers[0].footprint]
        if not polys:
            return mass * 0.1
        areas = np.array([abs(polygon_area(p)) for p in polys])
        return float(
            sum(
                pymunk.moment_for_poly(mass * a / areas.sum(), [tuple(v) for v in p])
                for a, p in zip(areas, polys, strict=True)
            )
        )

    @staticmethod
    def _obstacle_shapes(static: pymunk.Body, ob: Obstacle) -> list[pymunk.Shape]:
        if ob.kind == "circle":
            return [pymunk.Circle(static, ob.radius, offset=ob.center)]
        return [pymunk.Poly(static, [tuple(p) for p in piece]) for piece in triangulate(ob.polygon)]

    # ----------------------------------------------------------------- callbacks
    def _on_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._contacts += 1
        a, b = arbiter.shapes
        pts = arbiter.contact_point_set.points
        if pts:
            p = pts[0]
            point = ((p.point_a.x + p.point_b.x) / 2.0, (p.point_a.y + p.point_b.y) / 2.0)
        else:
            point = (float(self.body.position.x), float(self.body.position.y))
        self._pending.append(("begin", self._shape_layer[a], self._shape_obstacle[b], point))

    def _on_separate(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._contacts -= 1
        a, b = arbiter.shapes
        if a in self._shape_layer and b in self._shape_obstacle:
            self._pending.append(("end", self._shape_layer[a], self._shape_obstacle[b], (0.0, 0.0)))

    def _arbiter_depth(self, arbiter: pymunk.Arbiter) -> None:
        for p in arbiter.contact_point_set.points:
            self.penetration = max(self.penetration, -p.distance)

    # ----------------------------------------------------------------- stepping
    def step(self, dt: float, demand: WheelDemand) -> list[Event]:
        """Advance `dt` seconds with the given wheel demands; returns the new events."""
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
        if not (math.isfinite(demand.left) and math.isfinite(demand.right)):
            raise ValueError(f"wheel demand must be finite, got {demand!r}")
        n = max(1, round(dt * self.physics_hz))
        h = dt / n
        out: list[Event] = []
        for _ in range(n):
            out.extend(self._substep(h, demand))
        self.events.extend(out)
        return out

    def _read_state(self) -> None:
        """The body's state, read from pymunk once per substep (nothing else moves it):
        the velocity and heading the next substep starts from, and `pose` and `motion`."""
        b = self._body_ptr  # pymunk's position, velocity, ... properties, without them
        p, vel, hd = _cp.cpBodyGetPosition(b), _cp.cpBodyGetVelocity(b), _cp.cpBodyGetRotation(b)
        vx, vy, w = float(vel.x), float(vel.y), float(_cp.cpBodyGetAngularVelocity(b))
        self._vel = (vx, vy, w)
        self._heading = (hd.x, hd.y)
        self._pose = Pose2D(float(p.x), float(p.y), wrap_angle(float(_cp.cpBodyGetAngle(b))))
        self._motion = Motion(float(vx * hd.x + vy * hd.y), w)

    def _substep(self, h: float, demand: WheelDemand) -> list[Event]:
        body = self.body
        if self._halted:
            self.motor.stop()
            body.velocity = (0.0, 0.0)
            body.angular_velocity = 0.0
            self._read_state()
        vl, vr = self.motor.step(
            0.0 if self._halted else demand.left, 0.0 if self._halted else demand.right, h
        )
        v = (vr + vl) / 2.0  # eq 1
        w = (vr - vl) / self._track  # eq 2 with eqs 3-4
        hx, hy = self._heading
        _cp.cpBodySetVelocity(self._control_ptr, (hx * v, hy * v))  # control.velocity
        _cp.cpBodySetAngularVelocity(self._control_ptr, w)
        # odometry: pymunk moves the body this step with the velocity it has now (`motion`,
        # with the heading already at hand)
        mv, mw = self._motion.v, self._motion.w
        if self.encoders is not None:
            half = self._track * mw / 2.0
            el, er = self.encoders.read_speeds(mv - half, mv + half, vl, vr, h)
            mv, mw = (er + el) / 2.0, (er - el) / self._track  # eqs 1-2
        self._odom_v_w = (mv, mw)
        ox, oy, oyaw = self._odom
        self._odom = [ox + mv * h * math.cos(oyaw), oy + mv * h * math.sin(oyaw), oyaw + mw * h]
        self._t_next = self._t + h
        _space_step(self.space, h)
        self._t = self._t_next
        self._substeps += 1
        self._read_state()
        self.penetration = 0.0
        if self._contacts > 0:  # the body's arbiters are the pairs begun and not separated
            body.each_arbiter(self._arbiter_depth)
        self.max_penetration = max(self.max_penetration, self.penetration)

        out: list[Event] = []
        pose = self._pose
        if self._pending:
            # ends first, then starts lowest layer first: a run reads the same whatever
            # order pymunk reports simultaneous contacts in
            self._pending.sort(key=lambda e: (e[0] == "begin", self._layer_index[e[1]]))
            for kind, layer, obstacle, point in self._pending:
                key = (layer, obstacle)
                if kind == "begin":
                    self._pair_count[key] = self._pair_count.get(key, 0) + 1
                    if self._pair_count[key] == 1:
                        ev = self.monitor.contact_begin(self._t, layer, obstacle, point, pose)
                        if ev is not None:
                            out.append(ev)
                else:
                    self._pair_count[key] = max(0, self._pair_count.get(key, 0) - 1)
                    if self._pair_count[key] == 0:
                        self.monitor.contact_end(self._t, layer, obstacle)
            self._pending.clear()
        run_events = self.monitor.update(
            self._t,
            pose,
            measure_clearance=self._substeps % self._clearance_every == 0,
            motion=self._motion,
        )
        for ev in run_events:
            if ev.kind == "drop":
                self._halted = True  # a drive wheel went over the kerb: the chair is down
        out.extend(run_events)
        return out

    # ----------------------------------------------------------------- state
    @property
    def t(self) -> float:
        return self._t

    @property
    def pose(self) -> Pose2D:
        return self._pose

    @property
    def motion(self) -> Motion:
        """Body speed along the heading and turn rate (eqs 1-2), from the chair's actual motion."""
        return self._motion

    @property
    def wheel_speeds(self) -> WheelDemand:
        """Actual rolling speed of each drive wheel (eqs 3-4 from `motion`)."""
        m = self.motion
        half = self._track * m.w / 2.0
        return WheelDemand(left=m.v - half, right=m.v + half)

    @property
    def motor_speeds(self) -> WheelDemand:
        """What the motors drive at (after ramp and lag), whether or not the chair can follow."""
        return WheelDemand(left=self.motor.left, right=self.motor.right)

    @property
    def odometry(self) -> Pose2D:
        """The pose integrated from the encoders (drifts; `pose` is the truth)."""
        x, y, yaw = self._odom
        return Pose2D(x, y, wrap_angle(yaw))

    @property
    def odometry_motion(self) -> Motion:
        """Body speed and turn rate as the encoders read them (what `motor/state` carries)."""
        return Motion(*self._odom_v_w)

    @property
    def lateral_speed(self) -> float:
        """Sideways speed of f1 (m/s, left > 0): nonzero only when a contact shoves the chair."""
        vel = self.body.velocity
        hd = self.body.rotation_vector
        return float(-vel.x * hd.y + vel.y * hd.x)

    @property
    def ended(self) -> bool:
        return self.monitor.ended

    @property
    def halted(self) -> bool:
        """True after a drop: the chair no longer moves."""
        return self._halted

    def outcome(self) -> RunOutcome:
        return self.monitor.outcome()

    def footprint_world(self, layer: str) -> list[np.ndarray]:
        """The layer's footprint polygons at the current pose, world frame."""
        lp = self.chair.layer(layer)
        pose = self.pose
        return [transform_points(pose, p) for p in lp.footprint]


__all__ = ["Encoders", "Event", "MotorModel", "SimWorld", "ramp_toward"]
