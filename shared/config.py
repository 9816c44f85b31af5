"""Configuration as data: chair profiles and service parameters, validated once at load.

Every error names the file, the entry and the field, and for a bound the bound itself,
so that a set-up person can fix a profile without reading the code.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

REPO_ROOT = Path(__file__).resolve().parent.parent
DEPLOY_DIR = REPO_ROOT / "deploy"
DEFAULT_CHAIR = DEPLOY_DIR / "chairs" / "default.yaml"


class ConfigError(ValueError):
    """A configuration value is missing, malformed or out of bounds."""


def _where(source: str, *path: object) -> str:
    parts = ".".join(str(p) for p in path if p != "")
    return f"{source}: {parts}" if parts else source


def _num(
    d: Mapping[str, Any],
    key: str,
    source: str,
    *path: object,
    positive: bool = False,
    non_negative: bool = False,
    default: float | None = None,
) -> float:
    if key not in d:
        if default is not None:
            return float(default)
        raise ConfigError(f"{_where(source, *path, key)}: missing")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ConfigError(f"{_where(source, *path, key)}: expected a finite number, got {v!r}")
    if positive and v <= 0:
        raise ConfigError(f"{_where(source, *path, key)}: must be > 0, got {v}")
    if non_negative and v < 0:
        raise ConfigError(f"{_where(source, *path, key)}: must be >= 0, got {v}")
    return float(v)


def _pair(d: Mapping[str, Any], key: str, source: str, *path: object) -> tuple[float, float]:
    v = d.get(key)
    if not isinstance(v, list | tuple) or len(v) != 2:
        raise ConfigError(f"{_where(source, *path, key)}: expected [low, high], got {v!r}")
    lo, hi = (_num({"v": x}, "v", source, *path, key) for x in v)
    if not lo < hi:
        raise ConfigError(f"{_where(source, *path, key)}: low {lo} must be below high {hi}")
    return lo, hi


def _mapping(v: Any, source: str, *path: object) -> Mapping[str, Any]:
    if not isinstance(v, Mapping):
        raise ConfigError(f"{_where(source, *path)}: expected a mapping, got {type(v).__name__}")
    return v


def _polygon(v: Any, source: str, *path: object) -> tuple[tuple[float, float], ...]:
    if not isinstance(v, list | tuple) or len(v) < 3:
        raise ConfigError(f"{_where(source, *path)}: a polygon needs at least 3 [x, y] points")
    pts = []
    for i, p in enumerate(v):
        if not isinstance(p, list | tuple) or len(p) != 2:
            raise ConfigError(f"{_where(source, *path, i)}: expected [x, y], got {p!r}")
        pts.append(tuple(_num({"v": c}, "v", source, *path, i) for c in p))
    return tuple(pts)  # type: ignore[return-value]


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


def _mount(d: Any, source: str, *path: object) -> Mount:
    d = _mapping(d, source, *path)
    xyz = d.get("xyz")
    rpy = d.get("rpy_deg", [0.0, 0.0, 0.0])
    for key, v in (("xyz", xyz), ("rpy_deg", rpy)):
        if not isinstance(v, list | tuple) or len(v) != 3:
            raise ConfigError(f"{_where(source, *path, key)}: expected three numbers, got {v!r}")
    xyz_t = tuple(_num({"v": c}, "v", source, *path, "xyz") for c in xyz)
    rpy_t = tuple(_num({"v": c}, "v", source, *path, "rpy_deg") for c in rpy)
    return Mount(xyz_t, rpy_t)  # type: ignore[arg-type]


def validate_layer(lp: LayerProfile, source: str, index: int) -> None:
    """Check one layer against the paper's bounds (eq 9 and eq 19)."""
    where = f"{source}: layers[{index}] ({lp.name})"
    for fname in ("a", "l", "friction", "x", "k_f"):
        v = getattr(lp, fname)
        if not v > 0:
            raise ConfigError(f"{where}.{fname}: must be > 0, got {v}")
    if not (lp.a <= lp.l < 2 * lp.a):
        raise ConfigError(
            f"{where}.l: {lp.l} is outside [a, 2a) = [{lp.a}, {2 * lp.a}) (eq 9 needs 0 <= e < 1)"
        )
    if lp.x < lp.x_min:
        raise ConfigError(
            f"{where}.x: {lp.x} is below the eq 19 bound 10*speed_coeff/((a-b)+speed_coeff)"
            f" = {lp.x_min:.4f}"
        )


def parse_chair(data: Any, source: str = "<chair profile>") -> ChairProfile:
    """Build and validate a chair profile from parsed YAML."""
    d = _mapping(data, source)
    name = d.get("name", Path(source).stem)
    dr = _mapping(d.get("drive"), source, "drive")
    drive = DriveProfile(
        track=_num(dr, "track", source, "drive", positive=True),
        max_speed=_num(dr, "max_speed", source, "drive", positive=True),
        max_turn=_num(dr, "max_turn", source, "drive", positive=True),
        accel=_num(dr, "accel", source, "drive", positive=True),
        decel=_num(dr, "decel", source, "drive", positive=True),
        motor_lag=_num(dr, "motor_lag", source, "drive", non_negative=True),
        mass=_num(dr, "mass", source, "drive", positive=True, default=150.0),
    )
    raw_layers = d.get("layers")
    if not isinstance(raw_layers, list) or not raw_layers:
        raise ConfigError(f"{_where(source, 'layers')}: expected a non-empty list of layers")
    layers = []
    for i, raw in enumerate(raw_layers):
        ld = _mapping(raw, source, f"layers[{i}]")
        lname = ld.get("name")
        if not isinstance(lname, str) or not lname:
            raise ConfigError(f"{source}: layers[{i}].name: expected a non-empty string")
        path = f"layers[{i}] ({lname})"
        z_min, z_max = _pair(ld, "z", source, path)
        fp_raw = ld.get("footprint", [])
        if not isinstance(fp_raw, list):
            raise ConfigError(f"{_where(source, path, 'footprint')}: expected a list of polygons")
        footprint = tuple(_polygon(p, source, path, "footprint", j) for j, p in enumerate(fp_raw))
        lp = LayerProfile(
            name=lname,
            z_min=z_min,
            z_max=z_max,
            a=_num(ld, "a", source, path),
            l=_num(ld, "l", source, path),
            friction=_num(ld, "friction", source, path),
            x=_num(ld, "x", source, path),
            k_f=_num(ld, "k_f", source, path),
            footprint=footprint,
        )
        validate_layer(lp, source, i)
        layers.append(lp)
    names = [lp.name for lp in layers]
    if len(set(names)) != len(names):
        raise ConfigError(f"{source}: layers: duplicate layer names {names}")
    for i in range(1, len(layers)):
        prev, cur = layers[i - 1], layers[i]
        if cur.z_min < prev.z_max:
            raise ConfigError(
                f"{source}: layers[{i}] ({cur.name}).z: band [{cur.z_min}, {cur.z_max}] overlaps"
                f" or is below layers[{i - 1}] ({prev.name}) [{prev.z_min}, {prev.z_max}];"
                " bands must be ordered bottom to top without overlap"
            )
    sensors = _mapping(d.get("sensors"), source, "sensors")
    raw_depth = sensors.get("depth")
    if isinstance(raw_depth, list):
        if not raw_depth:
            raise ConfigError(f"{_where(source, 'sensors', 'depth')}: an empty list of cameras")
        cameras = tuple(
            _depth_camera(c, source, f"sensors.depth[{i}]", f"depth{i}")
            for i, c in enumerate(raw_depth)
        )
    else:
        cameras = (_depth_camera(raw_depth, source, "sensors.depth", "depth"),)
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise ConfigError(f"{source}: sensors.depth: duplicate camera names {names}")
    lc = _mapping(sensors.get("lidar"), source, "sensors", "lidar")
    lnoise = _mapping(lc.get("noise", {}), source, "sensors", "lidar", "noise")
    lmin, lmax = _pair(lc, "range", source, "sensors", "lidar")
    lidar = LidarProfile(
        fov_deg=_num(lc, "fov_deg", source, "sensors", "lidar", positive=True),
        step_deg=_num(lc, "step_deg", source, "sensors", "lidar", positive=True),
        range_min=lmin,
        range_max=lmax,
        rate_hz=_num(lc, "rate_hz", source, "sensors", "lidar", positive=True),
        mount=_mount(lc.get("mount"), source, "sensors", "lidar", "mount"),
        noise_sigma=_num(
            lnoise, "sigma", source, "sensors.lidar.noise", non_negative=True, default=0.0
        ),
        dropout=_num(
            lnoise, "dropout", source, "sensors.lidar.noise", non_negative=True, default=0.0
        ),
    )
    pc = _mapping(d.get("perception", {}), source, "perception")
    perception = PerceptionProfile(
        bins=int(_num(pc, "bins", source, "perception", positive=True, default=180)),
        floor_clearance=_num(
            pc, "floor_clearance", source, "perception", non_negative=True, default=0.05
        ),
        max_range=_num(pc, "max_range", source, "perception", positive=True, default=6.0),
        drop_threshold=_num(
            pc, "drop_threshold", source, "perception", positive=True, default=0.04
        ),
        despeckle=int(_num(pc, "despeckle", source, "perception", non_negative=True, default=3)),
        downsample=int(_num(pc, "downsample", source, "perception", positive=True, default=1)),
    )
    if perception.despeckle not in (0, 1, 3, 5):
        raise ConfigError(
            f"{source}: perception.despeckle: must be 0, 1, 3 or 5, got {perception.despeckle}"
        )
    od = _mapping(d.get("odometry", {}), source, "odometry")
    _known(od, ("scale_sigma", "noise_sigma", "noise_tau", "slip"), source, "odometry")
    odometry = OdometryProfile(
        scale_sigma=_num(od, "scale_sigma", source, "odometry", non_negative=True, default=0.0),
        noise_sigma=_num(od, "noise_sigma", source, "odometry", non_negative=True, default=0.0),
        noise_tau=_num(od, "noise_tau", source, "odometry", positive=True, default=0.2),
        slip=_num(od, "slip", source, "odometry", non_negative=True, default=0.0),
    )
    if odometry.slip > 1.0:
        raise ConfigError(f"{source}: odometry.slip: must be in [0, 1], got {odometry.slip}")
    if odometry.scale_sigma > 0.2 or odometry.noise_sigma > 0.5:
        raise ConfigError(
            f"{source}: odometry: scale_sigma must be <= 0.2 and noise_sigma <= 0.5"
            f" (fractions of the wheel speed), got {odometry.scale_sigma}, {odometry.noise_sigma}"
        )
    return ChairProfile(
        str(name), drive, tuple(layers), cameras, lidar, perception, source, odometry
    )


def _known(d: Mapping[str, Any], keys: tuple[str, ...], source: str, where: str) -> None:
    unknown = sorted(set(d) - set(keys))
    if unknown:
        raise ConfigError(
            f"{source}: {where}: unknown key {unknown[0]!r} (known: {', '.join(keys)})"
        )


def _depth_camera(raw: Any, source: str, where: str, default_name: str) -> DepthCameraProfile:
    """One `sensors.depth` entry (`where` names it in errors: sensors.depth[1])."""
    dc = _mapping(raw, source, where)
    name = dc.get("name", default_name)
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "_-" for c in name):
        raise ConfigError(
            f"{source}: {where}.name: expected a name of letters, digits, _ or -, got {name!r}"
        )
    dnoise = _mapping(dc.get("noise", {}), source, where, "noise")
    dmin, dmax = _pair(dc, "range", source, where)
    mount = _mount(dc.get("mount"), source, where, "mount")
    mast = None
    if dc.get("mast") is not None:
        md = _mapping(dc["mast"], source, where, "mast")
        _known(md, ("radius", "z"), source, f"{where}.mast")
        z0, z1 = _pair(md, "z", source, where, "mast")
        mast = Mast(_num(md, "radius", source, where, "mast", positive=True), z0, z1)
    return DepthCameraProfile(
        width=int(_num(dc, "width", source, where, positive=True)),
        height=int(_num(dc, "height", source, where, positive=True)),
        hfov_deg=_num(dc, "hfov_deg", source, where, positive=True),
        vfov_deg=_num(dc, "vfov_deg", source, where, positive=True),
        range_min=dmin,
        range_max=dmax,
        rate_hz=_num(dc, "rate_hz", source, where, positive=True),
        mount=mount,
        noise_sigma_at_1m=_num(
            dnoise, "sigma_at_1m", source, f"{where}.noise", non_negative=True, default=0.0
        ),
        dropout=_num(dnoise, "dropout", source, f"{where}.noise", non_negative=True, default=0.0),
        name=name,
        mast=mast,
    )


def load_yaml(path: str | Path) -> Any:
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from exc


def load_chair(
    path: str | Path | None = None, overrides: Mapping[str, Any] | None = None
) -> ChairProfile:
    """Load a chair profile file (default: deploy/chairs/default.yaml) and validate it."""
    p = Path(path) if path else DEFAULT_CHAIR
    data = load_yaml(p)
    if overrides:
        data = apply_overrides(data, overrides, str(p))
    return parse_chair(data, str(p))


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


def apply_overrides(data: Any, overrides: Mapping[str, Any], source: str) -> Any:
    """Set dotted keys (`drive.max_speed`, `layers.0.a`) in a parsed document."""
    data = copy.deepcopy(data)
    for dotted, value in overrides.items():
        node = data
        parts = dotted.split(".")
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            if isinstance(node, list):
                try:
                    idx = int(part)
                    node[idx]  # noqa: B018
                except (ValueError, IndexError):
                    raise ConfigError(f"{source}: override {dotted}: no item {part!r}") from None
                if last:
                    node[idx] = value
                else:
                    node = node[idx]
            elif isinstance(node, dict):
                if last:
                    node[part] = value
                else:
                    if part not in node:
                        raise ConfigError(f"{source}: override {dotted}: no key {part!r}")
                    node = node[part]
            else:
                raise ConfigError(f"{source}: override {dotted}: {part!r} is not a container")
    return data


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
                raise ConfigError(f"{key}: unknown parameter (known: {', '.join(sorted(fields))})")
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
    "parse_chair",
    "parse_sets",
    "require",
]
