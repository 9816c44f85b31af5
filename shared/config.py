"""Configuration as data: chair profiles and service parameters, validated once at load.

A chair profile file is checked against `ChairSpec` (pydantic, unknown keys refused, see
shared/schema.py) and then against the paper's bounds; it becomes the frozen
`ChairProfile` that the code reads. Every error names the file, the line and the key, and
for a bound the bound itself, so that a set-up person can fix a profile without reading
the code.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Discriminator, Field, Tag, model_validator

from shared.schema import (
    Band,
    ConfigError,
    Document,
    NonNegative,
    Polygon,
    Positive,
    PositiveInt,
    Probability,
    Problem,
    Span,
    Strict,
    Triple,
    did_you_mean,
    read_yaml,
    validate,
)

REPO_ROOT = Path(__file__).resolve().parent.parent
DEPLOY_DIR = REPO_ROOT / "deploy"
DEFAULT_CHAIR = DEPLOY_DIR / "chairs" / "default.yaml"


@dataclass(frozen=True)
class LayerProfile:
    """One DLAFF height layer: its z band, inner-ellipse tuning and footprint."""

    name: str
    z_min: float
    z_max: float
    a: float  # half length of the inner ellipse
    l: float  # noqa: E741  forward reach r(0) of the inner ellipse (eq 9)
    friction: float
    x: float  # turn_coeff = speed_coeff / x (eq 18)
    k_f: float  # steepness of the force, eq 5
    footprint: tuple[tuple[tuple[float, float], ...], ...] = ()

    @property
    def e(self) -> float:
        return self.l / self.a - 1.0  # eq 9

    @property
    def b(self) -> float:
        return math.sqrt(2.0 * self.a * self.l - self.l**2)  # eq 10

    @property
    def speed_coeff(self) -> float:
        return 1.0 / self.friction  # eq 11: speed_coeff = 1/friction

    @property
    def turn_coeff(self) -> float:
        return self.speed_coeff / self.x  # eq 18

    @property
    def x_min(self) -> float:
        """The eq 19 bound on x: 10*speed_coeff / ((a - b) + speed_coeff)."""
        return 10.0 * self.speed_coeff / ((self.a - self.b) + self.speed_coeff)


@dataclass(frozen=True)
class DriveProfile:
    track: float  # W, eqs 3-4
    max_speed: float
    max_turn: float
    accel: float
    decel: float
    motor_lag: float
    mass: float

    @property
    def wheel_limit(self) -> float:
        """The fastest wheel demand the joystick can give: full speed with full turn
        through eqs 3-4, max_speed + track * max_turn / 2 (m/s)."""
        return self.max_speed + self.track * self.max_turn / 2.0


@dataclass(frozen=True)
class Mount:
    xyz: tuple[float, float, float]
    rpy_deg: tuple[float, float, float]


@dataclass(frozen=True)
class Mast:
    """A vertical pole under a sensor (a cylinder of `radius` at the mount's x, y over
    [z_min, z_max]): part of the chair its sensors see, not a collision shape."""

    radius: float
    z_min: float
    z_max: float


@dataclass(frozen=True)
class DepthCameraProfile:
    width: int
    height: int
    hfov_deg: float
    vfov_deg: float
    range_min: float
    range_max: float
    rate_hz: float
    mount: Mount
    noise_sigma_at_1m: float
    dropout: float
    name: str = "depth"  # the camera's name: its topics and frame id (README, docs/perception.md)
    mast: Mast | None = None

    @property
    def fx(self) -> float:
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def fy(self) -> float:
        return (self.height / 2.0) / math.tan(math.radians(self.vfov_deg) / 2.0)

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0


@dataclass(frozen=True)
class LidarProfile:
    fov_deg: float
    step_deg: float
    range_min: float
    range_max: float
    rate_hz: float
    mount: Mount
    noise_sigma: float
    dropout: float

    @property
    def beams(self) -> int:
        return int(round(self.fov_deg / self.step_deg)) + 1


@dataclass(frozen=True)
class PerceptionProfile:
    bins: int
    floor_clearance: float
    max_range: float
    drop_threshold: float
    despeckle: int
    downsample: int


@dataclass(frozen=True)
class OdometryProfile:
    """The sim's wheel encoders (what `motor/state` reads): all zero = exact odometry.

    Per wheel, encoder speed = (1 + k) * (rolling + slip * (motor - rolling)) * (1 + n(t)):
    k ~ N(0, scale_sigma) once per run (the wheel's radius error), n a first-order
    Gauss-Markov noise of standard deviation noise_sigma and correlation time noise_tau,
    `slip` the part of the motor's speed beyond the chair's actual motion that the
    encoder reads (a wheel spinning against a wall). docs/odometry.md.
    """

    scale_sigma: float = 0.0
    noise_sigma: float = 0.0
    noise_tau: float = 0.2
    slip: float = 0.0

    @property
    def exact(self) -> bool:
        return self.scale_sigma == 0.0 and self.noise_sigma == 0.0 and self.slip == 0.0


@dataclass(frozen=True)
class ChairProfile:
    name: str
    drive: DriveProfile
    layers: tuple[LayerProfile, ...]
    cameras: tuple[DepthCameraProfile, ...]  # the depth cameras, the first is `depth`
    lidar: LidarProfile
    perception: PerceptionProfile
    source: str = ""
    odometry: OdometryProfile = OdometryProfile()

    @property
    def depth(self) -> DepthCameraProfile:
        """The first depth camera (the one on `sensors/depth`)."""
        return self.cameras[0]

    def layer(self, name: str) -> LayerProfile:
        for lp in self.layers:
            if lp.name == name:
                return lp
        raise KeyError(name)

    def single_layer(self) -> LayerProfile:
        """The whole chair as one layer, for the original 2D method (`dlaff2d`).

        Its ellipse is the legs layer's (the LIDAR slice sees the base), its band spans
        every layer, and its footprint is the union of theirs.
        """
        base = self.layers[0]
        return dataclasses.replace(
            base,
            name="chair",
            z_min=self.layers[0].z_min,
            z_max=self.layers[-1].z_max,
            footprint=tuple(p for lp in self.layers for p in lp.footprint),
        )


# --- the chair profile file (deploy/chairs/*.yaml), as people write it ---------------------


class DriveSpec(Strict):
    """The drive: wheel track and the chair's own limits, which no parameter may exceed."""

    track: Positive = Field(description="W, distance between the drive wheels, m (eqs 3-4)")
    max_speed: Positive = Field(description="v_max at full joystick, m/s")
    max_turn: Positive = Field(description="w_max at full joystick, rad/s")
    accel: Positive = Field(description="m/s^2, per wheel")
    decel: Positive = Field(description="m/s^2, per wheel; also the watchdog's stop ramp")
    motor_lag: NonNegative = Field(description="s, first-order lag of each drive motor")
    mass: Positive = Field(150.0, description="kg, chair and user")


class LayerSpec(Strict):
    """One DLAFF height layer: its band, its inner ellipse (eqs 9-10) and its footprint."""

    name: str = Field(min_length=1, description="the layer's name, e.g. legs, body, head")
    z: Band = Field(description="[bottom, top] of the band above the floor, m")
    a: Positive = Field(description="half length of the inner ellipse, m")
    l: Positive = Field(description="forward reach r(0) of the inner ellipse, m; a <= l < 2a")  # noqa: E741
    friction: Positive = Field(description="speed_coeff = 1/friction (eq 11)")
    x: Positive = Field(
        description="turn_coeff = speed_coeff/x (eq 18); at least"
        " 10*speed_coeff/((a-b)+speed_coeff) (eq 19)"
    )
    k_f: Positive = Field(description="steepness of the force, m (eq 5)")
    footprint: list[Polygon] = Field(
        default_factory=list, description="the chair's outline in this band: body-frame polygons"
    )

    def profile(self) -> LayerProfile:
        return LayerProfile(
            self.name,
            self.z[0],
            self.z[1],
            self.a,
            self.l,
            self.friction,
            self.x,
            self.k_f,
            tuple(tuple(p) for p in self.footprint),
        )


class MountSpec(Strict):
    xyz: Triple = Field(description="[x, y, z] of the sensor in the body frame, m")
    rpy_deg: Triple = Field((0.0, 0.0, 0.0), description="[roll, pitch, yaw] in degrees")

    def mount(self) -> Mount:
        return Mount(self.xyz, self.rpy_deg)


class DepthNoiseSpec(Strict):
    sigma_at_1m: NonNegative = Field(0.0, description="m at 1 m; grows with range squared")
    dropout: Probability = Field(0.0, description="share of pixels with no return")


class MastSpec(Strict):
    """The pole under a camera: in its own (and the other sensors') view, not a collision."""

    radius: Positive = Field(description="m")
    z: Band = Field(description="[bottom, top] of the pole above the floor, m")

    def mast(self) -> Mast:
        return Mast(self.radius, self.z[0], self.z[1])


CameraName = Annotated[
    str, Field(pattern=r"^[A-Za-z0-9_-]+$", description="letters, digits, _ or -")
]


class DepthSpec(Strict):
    """A depth camera: image size, field of view, range, rate and where it sits."""

    name: CameraName | None = Field(
        None,
        description="its topics and frame id (default: depth; in a list depth<i>); the first"
        " camera is on sensors/depth, a further one on sensors/depth/<name>",
    )
    width: PositiveInt = Field(description="pixels")
    height: PositiveInt = Field(description="pixels")
    hfov_deg: Positive = Field(description="horizontal field of view, degrees")
    vfov_deg: Positive = Field(description="vertical field of view, degrees")
    range: Span = Field(description="[min, max] range, m")
    rate_hz: Positive = Field(description="frames per second")
    mount: MountSpec
    mast: MastSpec | None = Field(None, description="the pole it stands on, if any")
    noise: DepthNoiseSpec = Field(default_factory=DepthNoiseSpec)

    def profile(self, default_name: str = "depth") -> DepthCameraProfile:
        return DepthCameraProfile(
            self.width,
            self.height,
            self.hfov_deg,
            self.vfov_deg,
            self.range[0],
            self.range[1],
            self.rate_hz,
            self.mount.mount(),
            self.noise.sigma_at_1m,
            self.noise.dropout,
            self.name if self.name is not None else default_name,
            self.mast.mast() if self.mast is not None else None,
        )


class LidarNoiseSpec(Strict):
    sigma: NonNegative = Field(0.0, description="range noise, m")
    dropout: Probability = Field(0.0, description="share of beams with no return")


class LidarSpec(Strict):
    """The LIDAR: its scan (field of view and step), range, rate and where it sits."""

    fov_deg: Positive = Field(description="degrees of the scan, centred ahead")
    step_deg: Positive = Field(description="degrees between beams")
    range: Span = Field(description="[min, max] range, m")
    rate_hz: Positive = Field(description="scans per second")
    mount: MountSpec
    noise: LidarNoiseSpec = Field(default_factory=LidarNoiseSpec)

    def profile(self) -> LidarProfile:
        return LidarProfile(
            self.fov_deg,
            self.step_deg,
            self.range[0],
            self.range[1],
            self.rate_hz,
            self.mount.mount(),
            self.noise.sigma,
            self.noise.dropout,
        )


class SensorsSpec(Strict):
    depth: Annotated[
        Annotated[DepthSpec, Tag("one")] | Annotated[list[DepthSpec], Tag("list")],
        Discriminator(lambda v: "list" if isinstance(v, list) else "one"),
    ] = Field(description="the depth camera, or a list of them (the first on sensors/depth)")
    lidar: LidarSpec = Field(description="the LIDAR")

    def cameras(self) -> tuple[DepthCameraProfile, ...]:
        if isinstance(self.depth, list):
            return tuple(c.profile(f"depth{i}") for i, c in enumerate(self.depth))
        return (self.depth.profile(),)


class OdometrySpec(Strict):
    """The sim's wheel encoders (docs/odometry.md); all zero = exact odometry."""

    scale_sigma: Annotated[float, Field(ge=0, le=0.2)] = Field(
        0.0, description="each wheel's radius error, fraction (1 sigma), drawn once per run"
    )
    noise_sigma: Annotated[float, Field(ge=0, le=0.5)] = Field(
        0.0, description="wheel-speed noise, fraction of the wheel's speed (1 sigma)"
    )
    noise_tau: Positive = Field(0.2, description="s, the noise's correlation time")
    slip: Probability = Field(
        0.0, description="part of the motor's speed beyond the chair's motion the encoder reads"
    )

    def profile(self) -> OdometryProfile:
        return OdometryProfile(self.scale_sigma, self.noise_sigma, self.noise_tau, self.slip)


class PerceptionSpec(Strict):
    bins: PositiveInt = Field(180, description="polar bins over 360 degrees around f1")
    floor_clearance: NonNegative = Field(
        0.05, description="points lower than this above the floor are floor, m"
    )
    max_range: Positive = Field(6.0, description="points further than this from f1 are ignored, m")
    drop_threshold: Positive = Field(
        0.04, description="floor more than this below z = 0 counts as a drop, m"
    )
    despeckle: Literal[0, 1, 3, 5] = Field(
        3, description="median filter aperture on the depth image (0 = off)"
    )
    downsample: PositiveInt = Field(
        1, description="keep every n-th pixel in each direction after filtering"
    )

    def profile(self) -> PerceptionProfile:
        return PerceptionProfile(
            self.bins,
            self.floor_clearance,
            self.max_range,
            self.drop_threshold,
            self.despeckle,
            self.downsample,
        )


class ChairSpec(Strict):
    """A chair profile: the drive, the DLAFF layers (lowest first), the sensors, perception."""

    name: str | None = Field(None, description="the profile's name (default: the file's stem)")
    drive: DriveSpec = Field(description="track, max_speed, max_turn, accel, decel, motor_lag")
    layers: list[LayerSpec] = Field(min_length=1, description="one entry per layer, lowest first")
    sensors: SensorsSpec = Field(description="the depth camera(s) and the LIDAR")
    perception: PerceptionSpec = Field(default_factory=PerceptionSpec)
    odometry: OdometrySpec = Field(
        default_factory=OdometrySpec, description="the sim's wheel encoders (motor/state)"
    )

    @model_validator(mode="after")
    def _bounds(self) -> ChairSpec:
        for i, spec in enumerate(self.layers):
            check_layer(spec.profile(), ("layers", i))
            if not spec.z[0] < spec.z[1]:
                raise Problem(
                    ("layers", i, "z"), f"bottom {spec.z[0]} must be below top {spec.z[1]}"
                )
        names = [lp.name for lp in self.layers]
        if len(set(names)) != len(names):
            raise Problem(("layers",), f"duplicate layer names {names}")
        for i in range(1, len(self.layers)):
            prev, cur = self.layers[i - 1], self.layers[i]
            if cur.z[0] < prev.z[1]:
                raise Problem(
                    ("layers", i, "z"),
                    f"band [{cur.z[0]}, {cur.z[1]}] overlaps or is below layers[{i - 1}]"
                    f" ({prev.name}) [{prev.z[0]}, {prev.z[1]}]; bands must be ordered bottom"
                    " to top without overlap",
                )
        depth = self.sensors.depth
        cams: list[tuple[tuple[str | int, ...], DepthSpec]] = (
            [(("sensors", "depth", i), c) for i, c in enumerate(depth)]
            if isinstance(depth, list)
            else [(("sensors", "depth"), depth)]
        )
        if not cams:
            raise Problem(("sensors", "depth"), "an empty list of cameras")
        for at, spec in [*cams, (("sensors", "lidar"), self.sensors.lidar)]:
            lo, hi = spec.range
            if not lo < hi:
                raise Problem((*at, "range"), f"low {lo} must be below high {hi}")
        for at, cam in cams:
            if cam.mast is not None and not cam.mast.z[0] < cam.mast.z[1]:
                raise Problem(
                    (*at, "mast", "z"), f"bottom {cam.mast.z[0]} must be below top {cam.mast.z[1]}"
                )
        names = [c.name for c in self.sensors.cameras()]
        if len(set(names)) != len(names):
            raise Problem(("sensors", "depth"), f"duplicate camera names {names}")
        return self

    def profile(self, source: str) -> ChairProfile:
        return ChairProfile(
            self.name if self.name is not None else Path(source).stem,
            DriveProfile(**self.drive.model_dump()),
            tuple(lp.profile() for lp in self.layers),
            self.sensors.cameras(),
            self.sensors.lidar.profile(),
            self.perception.profile(),
            source,
            self.odometry.profile(),
        )


def check_layer(lp: LayerProfile, path: Sequence[str | int]) -> None:
    """The paper's bounds on one layer: 0 <= e < 1 (eq 9) and x at least the eq 19 bound."""
    path = tuple(path)
    if not (lp.a <= lp.l < 2 * lp.a):
        raise Problem(
            (*path, "l"),
            f"{lp.l} is outside [a, 2a) = [{lp.a}, {2 * lp.a}) (eq 9 needs 0 <= e < 1)",
        )
    if lp.x < lp.x_min:
        raise Problem(
            (*path, "x"),
            f"{lp.x} is below the eq 19 bound 10*speed_coeff/((a-b)+speed_coeff) = {lp.x_min:.4f}",
        )


def validate_layer(lp: LayerProfile, source: str, index: int) -> None:
    """Check one layer built in code (not read from a file) against the paper's bounds."""
    for fname in ("a", "l", "friction", "x", "k_f"):
        v = getattr(lp, fname)
        if not v > 0:
            raise ConfigError(
                f"{source}: layers[{index}] ({lp.name}).{fname}: must be > 0, got {v}"
            )
    try:
        check_layer(lp, ("layers", index))
    except Problem as p:
        doc = Document({"layers": [{"name": lp.name}] * (index + 1)}, source)
        raise doc.error(p.path, p.message) from None


def parse_chair(data: Any, source: str = "<chair profile>") -> ChairProfile:
    """Build and validate a chair profile from parsed YAML (no line numbers)."""
    return chair_from(Document(data, source))


def chair_from(doc: Document) -> ChairProfile:
    if not isinstance(doc.data, dict):
        raise ConfigError(
            f"{doc.source}: expected a mapping (a chair profile), got {doc.data!r:.60}"
        )
    return validate(ChairSpec, doc).profile(doc.source)


def load_yaml(path: str | Path) -> Any:
    """A YAML file's data; a file that cannot be read or parsed is a ConfigError naming it."""
    return read_yaml(path).data


def load_chair(
    path: str | Path | None = None, overrides: Mapping[str, Any] | None = None
) -> ChairProfile:
    """Load a chair profile file (default: deploy/chairs/default.yaml) and validate it.

    `overrides` are `--set chair.<key>=<value>` items without the `chair.` prefix."""
    doc = read_yaml(Path(path) if path else DEFAULT_CHAIR)
    if overrides:
        doc = override(doc, overrides)
    return chair_from(doc)


def parse_value(text: str) -> Any:
    """A `--set` value: JSON when it parses (numbers, lists, true), else the bare string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_sets(items: list[str] | None) -> dict[str, Any]:
    """Turn ['a.b=1', 'mode=dlaff3d'] into {'a.b': 1, 'mode': 'dlaff3d'}."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: expected key=value")
        out[key.strip()] = parse_value(value)
    return out


def _override_path(data: Any, dotted: str, source: str) -> tuple[str | int, ...]:
    """`layers.0.a` as a path into `data`: list items by index, every parent must exist."""
    path: list[str | int] = []
    node = data
    parts = dotted.split(".")
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, list):
            try:
                idx = int(part)
                node[idx]  # noqa: B018
            except (ValueError, IndexError):
                raise ConfigError(
                    f"{source}: --set {dotted}: no item {part!r} (items 0 to {len(node) - 1})"
                ) from None
            path.append(idx)
            node = node[idx]
        elif isinstance(node, dict):
            if not last and part not in node:
                raise ConfigError(
                    f"{source}: --set {dotted}: no key {part!r}"
                    f"{did_you_mean(part, [str(k) for k in node])}"
                )
            path.append(part)
            node = node.get(part)
        else:
            raise ConfigError(f"{source}: --set {dotted}: {parts[i - 1]!r} is not a container")
    return tuple(path)


def _set(data: Any, path: tuple[str | int, ...], value: Any) -> None:
    node = data
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value


def override(doc: Document, overrides: Mapping[str, Any], prefix: str = "chair.") -> Document:
    """A copy of `doc` with dotted keys set (`drive.max_speed`, `layers.0.a`); errors in
    what was set name the `--set` item rather than a line of the file."""
    data = copy.deepcopy(doc.data)
    out = Document(data, doc.source, dict(doc.lines), dict(doc.overridden))
    for dotted, value in overrides.items():
        path = _override_path(data, dotted, doc.source)
        _set(data, path, value)
        try:
            shown_value = json.dumps(value)
        except (TypeError, ValueError):  # not JSON (a value that contains itself): as Python
            shown_value = repr(value)
        out.overridden[path] = f"--set {prefix}{dotted}={shown_value}"
    return out


def apply_overrides(data: Any, overrides: Mapping[str, Any], source: str) -> Any:
    """Set dotted keys (`drive.max_speed`, `layers.0.a`) in a copy of a parsed document."""
    return override(Document(data, source), overrides).data


@dataclass(frozen=True)
class Limit:
    """One end of a parameter's range: a number, or a value read from the chair profile,
    with where it comes from (named in a refusal)."""

    value: float | Callable[[ChairProfile], float]
    source: str

    def resolve(self, chair: ChairProfile | None) -> float | None:
        """The number, or None for a chair value while no chair profile is bound."""
        if callable(self.value):
            return None if chair is None else float(self.value(chair))
        return float(self.value)


def contract_limit(value: float, what: str) -> Limit:
    """A figure of the safety contract (`shared.contract`)."""
    return Limit(value, f"the safety contract's {what}")


def chair_limit(path: str, fn: Callable[[ChairProfile], float] | None = None) -> Limit:
    """A value of the chair profile, `path` like 'drive.accel' (or `fn` computing it)."""

    def read(chair: ChairProfile) -> float:
        node: Any = chair
        for part in path.split("."):
            node = getattr(node, part)
        return float(node)

    return Limit(fn or read, f"the chair profile's {path}")


LimitLike = Limit | float | None


@dataclass(frozen=True)
class Bound:
    """A parameter's range, in pydantic's terms (gt, ge, le, lt), so that a schema of the
    user files can carry the same bounds as the run-time mechanism."""

    gt: LimitLike = None
    ge: LimitLike = None
    le: LimitLike = None
    lt: LimitLike = None

    def check(self, key: str, value: float, chair: ChairProfile | None) -> None:
        for op, lim in (("gt", self.gt), ("ge", self.ge), ("le", self.le), ("lt", self.lt)):
            if lim is None:
                continue
            limit = lim if isinstance(lim, Limit) else Limit(float(lim), "")
            bound = limit.resolve(chair)
            if bound is None:
                continue
            ok = {
                "gt": value > bound,
                "ge": value >= bound,
                "le": value <= bound,
                "lt": value < bound,
            }
            if not ok[op]:
                rel = {"gt": "must be >", "ge": "must be >=", "le": "may not exceed",
                       "lt": "must be <"}[op]  # fmt: skip
                why = f" ({limit.source})" if limit.source else ""
                raise ConfigError(f"{key}: {value:g} refused: {rel} {bound:g}{why}")


def bounded(
    default: float,
    *,
    gt: LimitLike = None,
    ge: LimitLike = None,
    le: LimitLike = None,
    lt: LimitLike = None,
) -> Any:
    """A numeric parameter field with a declared range (checked by `Params.update`)."""
    return dataclasses.field(default=default, metadata={"bound": Bound(gt, ge, le, lt)})


def contract_bounded(
    figure: float, what: str, *, gt: float | None = 0.0, ge: float | None = None
) -> Any:
    """A parameter that defaults to a figure of the safety contract and may only be lowered
    (to above `gt`, or to `ge` and above)."""
    return bounded(figure, gt=gt, ge=ge, le=contract_limit(figure, what))


@dataclass
class Params:
    """Run-time parameters of a service: typed fields, set by name with validation.

    Subclasses declare dataclass fields with defaults (`bounded(...)` for a declared
    range); `validate` may add cross-field checks. `update` applies a dict atomically:
    either every key is accepted or none. Once bound to a chair profile (`bind`, which
    the service shell does), ranges read from the profile apply too.
    """

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def validate(self) -> None:  # pragma: no cover - overridden where needed
        return None

    def bind(self, chair: ChairProfile) -> None:
        """Check every later change against this chair profile's limits too."""
        self.__dict__["_chair"] = chair

    @property
    def chair(self) -> ChairProfile | None:
        return self.__dict__.get("_chair")

    @classmethod
    def bounds(cls) -> dict[str, Bound]:
        return {
            f.name: f.metadata["bound"] for f in dataclasses.fields(cls) if "bound" in f.metadata
        }

    def check_bounds(self) -> None:
        for key, bound in self.bounds().items():
            bound.check(key, float(getattr(self, key)), self.chair)

    def update(self, changes: Mapping[str, Any]) -> None:
        fields = {f.name: f for f in dataclasses.fields(self)}
        trial = copy.copy(self)
        for key, value in changes.items():
            if key not in fields:
                raise ConfigError(
                    f"{key}: unknown parameter{did_you_mean(key, fields)}"
                    f" (known: {', '.join(sorted(fields))})"
                )
            current = getattr(self, key)
            setattr(trial, key, _coerce(key, value, current))
        trial.check_bounds()
        trial.validate()
        for key in changes:
            setattr(self, key, getattr(trial, key))


def _coerce(key: str, value: Any, current: Any) -> Any:
    if isinstance(current, bool):
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    if isinstance(current, int | float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
        if isinstance(current, int) and not float(value).is_integer():
            raise ConfigError(f"{key}: expected a whole number, got {value!r}")
        return type(current)(value)
    if isinstance(current, str):
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    return value


def require(cond: bool, key: str, message: str) -> None:
    """Raise a ConfigError naming `key` unless `cond` holds."""
    if not cond:
        raise ConfigError(f"{key}: {message}")


__all__ = [
    "Bound",
    "ChairProfile",
    "ChairSpec",
    "ConfigError",
    "DepthCameraProfile",
    "DriveProfile",
    "LayerProfile",
    "LidarProfile",
    "Limit",
    "Mast",
    "Mount",
    "OdometryProfile",
    "Params",
    "PerceptionProfile",
    "apply_overrides",
    "bounded",
    "chair_limit",
    "contract_bounded",
    "contract_limit",
    "load_chair",
    "load_yaml",
    "override",
    "parse_chair",
    "parse_sets",
    "require",
]
