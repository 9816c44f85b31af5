"""DLAFF arbiter core: joystick demand + layered ranges -> damped wheel demand.

Pure: no I/O, no clock, no bus; the caller passes the time in (`step`). Implements
section II of Chatzidimitriadis et al. 2017 with the readings of the design brief:
per layer an inner ellipse (the chair's body, eqs 8-10) and an outer ellipse that
grows with speed and turn (eqs 11-14); the force of eq 5 per polar bin; the largest
force per quadrant around f1 damps the wheel that drives the chair into it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from services.arbiter import kernels
from services.arbiter.predictive import PredictParams, points_from_ranges, predict
from shared import contract
from shared.config import (
    ChairProfile,
    ConfigError,
    DriveProfile,
    LayerProfile,
    Params,
    bounded,
    contract_bounded,
    require,
)
from shared.types import (
    DROP_LAYER,
    QUADRANTS,
    JoystickDemand,
    LayeredRanges,
    Motion,
    WheelDemand,
)

# the paper's three, then this project's own (docs/assist.md); improvements come as
# further modes, never by changing these
MODES = ("none", "dlaff2d", "dlaff3d", "predictive")
FIELD_MODES = ("dlaff2d", "dlaff3d")  # the modes with a force field to show (arbiter/field)
SCAN_LAYER = "scan"  # the perception layer that carries the LIDAR slice alone (dlaff2d)

_NAN = float("nan")
_ZERO = WheelDemand(0.0, 0.0)
_NO_FORCE = (0.0, 0.0, 0.0, 0.0)


# --- kinematics (eqs 1-4) -------------------------------------------------------------


def kinematics(v: float, w: float, track: float) -> WheelDemand:
    """Body speed v and turn rate w to wheel demands (eqs 3-4)."""
    half = track * w / 2.0
    return WheelDemand(left=v - half, right=v + half)  # eq 4, eq 3


def joystick_to_body(demand: JoystickDemand, drive: DriveProfile) -> tuple[float, float]:
    """Joystick speed/turn in [-1, 1] (clipped) to body v (m/s) and w (rad/s)."""
    speed = min(1.0, max(-1.0, demand.speed))
    turn = min(1.0, max(-1.0, demand.turn))
    return speed * drive.max_speed, turn * drive.max_turn


# --- ellipses (eqs 8-14) --------------------------------------------------------------


def _polar(a: float | np.ndarray, e: float | np.ndarray, cos_t: np.ndarray) -> np.ndarray:
    return a * (1.0 - e * e) / (1.0 - e * cos_t)  # eq 8, origin at the focus f1


def inner_radius(layer: LayerProfile, bearing: np.ndarray | float) -> np.ndarray:
    """Range from f1 to the inner ellipse at `bearing` (eq 8 with e, b of eqs 9-10)."""
    return _polar(layer.a, layer.e, np.cos(np.asarray(bearing, dtype=float)))


@dataclass(frozen=True)
class OuterEllipse:
    a_out: float
    b_out: float
    e_out: float


def speed_turn_actual(v: float, w: float, drive: DriveProfile) -> tuple[float, float]:
    """|v|, |w| remapped to [1, 10] (the remap before eq 17); clipped at full scale
    so that a measured overshoot cannot break the eq 19 guarantee."""
    sv = min(1.0, abs(v) / drive.max_speed)
    sw = min(1.0, abs(w) / drive.max_turn)
    if not math.isfinite(sv):
        sv = 1.0
    if not math.isfinite(sw):
        sw = 1.0
    return 1.0 + 9.0 * sv, 1.0 + 9.0 * sw


def outer_ellipse(layer: LayerProfile, speed_actual: float, turn_actual: float) -> OuterEllipse:
    """The layer's outer ellipse at this speed and turn (eqs 11-14, e from eq 7)."""
    a_out = layer.a + speed_actual * layer.speed_coeff  # eqs 11, 13
    b_out = layer.b + turn_actual * layer.turn_coeff  # eqs 12, 14
    # eq 15 keeps the root real for a validated layer (x >= x_min, eq 19); the clamp
    # only guards rounding at the bound.
    e_out = math.sqrt(max(0.0, 1.0 - (b_out * b_out) / (a_out * a_out)))
    return OuterEllipse(a_out, b_out, e_out)


def outer_radius(
    layer: LayerProfile, bearing: np.ndarray | float, speed_actual: float, turn_actual: float
) -> np.ndarray:
    """Range from f1 to the outer ellipse at `bearing` (eq 8 on the eq 13-14 ellipse)."""
    oe = outer_ellipse(layer, speed_actual, turn_actual)
    return _polar(oe.a_out, oe.e_out, np.cos(np.asarray(bearing, dtype=float)))


# --- force (eq 5) ---------------------------------------------------------------------


def _force(
    d: np.ndarray, r_in: np.ndarray, r_out: np.ndarray, k_f: float | np.ndarray
) -> np.ndarray:
    # 1 - exp(-(R - p)/k), eq 5; the max() keeps exp from overflowing far outside, where
    # the result is discarded anyway. NaN and +inf fail both comparisons: F = 0.
    mid = -np.expm1(-np.maximum((r_out - d) / k_f, 0.0))
    return np.where(d <= r_in, 1.0, np.where(d < r_out, mid, 0.0))


def force(
    ranges: np.ndarray,
    bearings: np.ndarray,
    layer: LayerProfile,
    speed_actual: float,
    turn_actual: float,
) -> np.ndarray:
    """Eq 5 per bin: 1 inside the inner ellipse, 0 on or beyond the outer, else
    1 - exp(-(r_out - d)/k_F). +inf (free) and NaN (not observed) give 0."""
    d = np.asarray(ranges, dtype=float)
    cos_t = np.cos(np.asarray(bearings, dtype=float))
    oe = outer_ellipse(layer, speed_actual, turn_actual)
    r_in = _polar(layer.a, layer.e, cos_t)
    r_out = _polar(oe.a_out, oe.e_out, cos_t)
    with np.errstate(invalid="ignore"):
        return _force(d, r_in, r_out, layer.k_f)


# --- damping --------------------------------------------------------------------------


def quadrant_index(bearings: np.ndarray) -> np.ndarray:
    """Quadrant of each bearing, as an index into QUADRANTS: FL (x >= 0, y > 0),
    FR (x >= 0, y <= 0), RL (x < 0, y > 0), RR (x < 0, y <= 0)."""
    t = np.asarray(bearings, dtype=float)
    rear = np.cos(t) < 0.0
    right = np.sin(t) <= 0.0
    return rear.astype(np.int64) * 2 + right.astype(np.int64)


_FL, _FR, _RL, _RR = range(4)


def damp(demand: WheelDemand, force_q: tuple[float, float, float, float]) -> WheelDemand:
    """v'_m = v_m (1 - F_Q), each wheel by the quadrant its motion drives into.

    Right forward -> FL, left forward -> FR, right backward -> RL, left backward -> RR.
    Opposite signs (turning on the spot) swing the front and the diagonal rear: both
    wheels then take the larger of the two forces so the swing stops, not pivots.
    """
    vr, vl = demand.right, demand.left
    fr = force_q[_FL] if vr > 0 else force_q[_RL] if vr < 0 else 0.0
    fl = force_q[_FR] if vl > 0 else force_q[_RR] if vl < 0 else 0.0
    if vr * vl < 0:
        fr = fl = max(fr, fl)
    return WheelDemand(left=vl * (1.0 - fl) + 0.0, right=vr * (1.0 - fr) + 0.0)


# --- parameters and results -----------------------------------------------------------


@dataclass
class ArbiterParams(Params):
    """Timeouts may be lowered, never raised past the safety contract's."""

    mode: str = "dlaff3d"
    joystick_timeout: float = contract_bounded(  # s, older joystick -> zero
        contract.JOYSTICK_TIMEOUT_S, "joystick timeout"
    )
    perception_timeout: float = contract_bounded(  # s, older layers -> zero (assisted)
        contract.PERCEPTION_TIMEOUT_S, "perception timeout"
    )
    state_timeout: float = contract_bounded(  # s, older motor state -> use the command
        contract.PERCEPTION_TIMEOUT_S, "perception timeout"
    )
    future_tolerance: float = contract_bounded(  # s, a stamp further ahead is not trusted
        contract.FUTURE_TOLERANCE_S, "future tolerance"
    )
    # predictive mode (docs/assist.md): the stopping trajectory's hold and its margin;
    # lowering either weakens the prediction's guarantee, so both are bounded below
    reaction_time: float = bounded(0.15, ge=0.1, le=1.0)  # s, at least the watchdog's 150 ms
    margin: float = bounded(0.02, ge=0.0, le=0.3)  # m of clearance the stopping trajectory keeps

    def validate(self) -> None:
        require(
            self.mode in MODES,
            "mode",
            f"unknown mode {self.mode!r} (allowed: {', '.join(MODES)})",
        )

    def predict_params(self) -> PredictParams:
        return PredictParams(reaction_time=self.reaction_time, margin=self.margin)


@dataclass(frozen=True)
class QuadrantObstacle:
    """The obstacle that sets a layer's force in one quadrant (NaN when none)."""

    quadrant: str
    F: float  # the paper's symbol
    range: float
    bearing: float
    r_in: float
    r_out: float


@dataclass(frozen=True)
class LayerField:
    """One layer's inner and outer ellipse and its acting obstacles, for the viewer."""

    name: str
    z_min: float
    z_max: float
    a: float
    b: float
    e: float
    a_out: float
    b_out: float
    e_out: float
    quadrants: tuple[QuadrantObstacle, ...]  # FL, FR, RL, RR


@dataclass(frozen=True)
class ArbiterResult:
    wheels: WheelDemand  # damped, what goes to the motors
    demand: WheelDemand  # undamped joystick demand (eqs 3-4)
    force: tuple[float, float, float, float]  # F_Q in QUADRANTS order
    layers: tuple[LayerField, ...] = ()
    reason: str = ""  # why the wheels are zero when the field did not decide it


# --- the step -------------------------------------------------------------------------


@dataclass(frozen=True)
class _Field:
    """Per-layer constants stacked for one chair, mode and bin geometry."""

    a: np.ndarray  # (L,)
    b: np.ndarray
    speed_coeff: np.ndarray
    turn_coeff: np.ndarray
    k_f: np.ndarray  # (L, 1)
    bearings: np.ndarray  # (N,)
    cos_t: np.ndarray  # (N,)
    r_in: np.ndarray  # (L, N)
    masks: np.ndarray  # (4, N) bool
    masks_f: np.ndarray  # (4, N) float
    ellipses: tuple[tuple[float, float, float, float], ...]  # per layer a, b, speed, turn coeff
    # the quadrants as runs of bins (their first bins ascending, and each one's place in
    # QUADRANTS), when each is one run; None: the masks
    runs: tuple[np.ndarray, np.ndarray] | None


def _layer_key(lp: LayerProfile) -> tuple:
    return (lp.name, lp.z_min, lp.z_max, lp.a, lp.l, lp.friction, lp.x, lp.k_f)


@lru_cache(maxsize=32)
def _field(layer_keys: tuple, angle_min: float, angle_increment: float, bins: int) -> _Field:
    layers = tuple(
        LayerProfile(name, z0, z1, a, reach, fr, x, k)
        for name, z0, z1, a, reach, fr, x, k in layer_keys
    )
    bearings = angle_min + (np.arange(bins) + 0.5) * angle_increment
    cos_t = np.cos(bearings)
    a = np.array([lp.a for lp in layers])
    e = np.array([lp.e for lp in layers])
    quad = quadrant_index(bearings)
    masks = quad[None, :] == np.arange(4)[:, None]
    arrays = dict(
        a=a,
        b=np.array([lp.b for lp in layers]),
        speed_coeff=np.array([lp.speed_coeff for lp in layers]),
        turn_coeff=np.array([lp.turn_coeff for lp in layers]),
        k_f=np.array([[lp.k_f] for lp in layers]),
        bearings=bearings,
        cos_t=cos_t,
        r_in=_polar(a[:, None], e[:, None], cos_t[None, :]),
        masks=masks,
        masks_f=masks.astype(float),
    )
    for arr in arrays.values():
        arr.setflags(write=False)
    ellipses = tuple(
        (float(a), float(b), float(sc), float(tc))
        for a, b, sc, tc in zip(
            arrays["a"], arrays["b"], arrays["speed_coeff"], arrays["turn_coeff"], strict=True
        )
    )
    bins_of = [np.flatnonzero(m) for m in masks]
    runs = None
    if all(len(i) and i[-1] - i[0] + 1 == len(i) for i in bins_of):  # they tile the bins
        firsts = np.array([i[0] for i in bins_of])
        order = np.argsort(firsts)
        runs = (firsts[order].astype(np.intp), np.argsort(order))
    return _Field(**arrays, ellipses=ellipses, runs=runs)


def _profiles(chair: ChairProfile, mode: str) -> tuple[tuple[LayerProfile, ...], tuple[str, ...]]:
    """The layer profiles a mode uses and the perception layer that feeds each."""
    if mode == "dlaff2d":
        return (chair.single_layer(),), (SCAN_LAYER,)
    return chair.layers, tuple(lp.name for lp in chair.layers)


def arbitrate(
    demand: JoystickDemand,
    layers: LayeredRanges | None,
    motion: Motion | None,
    chair: ChairProfile,
    mode: str,
    detail: bool = True,
    remembered: Mapping[str, np.ndarray] | None = None,
    predict_params: PredictParams | None = None,
) -> ArbiterResult:
    """One pure arbitration: the joystick demand damped by the field of `mode`.

    `detail` False leaves out `layers` (each layer's ellipses and acting obstacles, for
    the viewer), which the wheels do not depend on: a lockstep trial saves the time.
    `remembered` (predictive mode only): the obstacle memory's points per layer, (K, 2)
    in the body frame now, and the drop edges under `DROP_LAYER`; None (as on the bus):
    what the layers carry, `remembered` and `remembered_drop` per bin.
    """
    if mode not in MODES:
        raise ConfigError(f"mode: unknown mode {mode!r} (allowed: {', '.join(MODES)})")
    drive = chair.drive
    if not (math.isfinite(demand.speed) and math.isfinite(demand.turn)):
        return ArbiterResult(_ZERO, _ZERO, _NO_FORCE, (), "joystick invalid")
    v, w = joystick_to_body(demand, drive)
    wheel_demand = kinematics(v, w, drive.track)
    if mode == "none":
        return ArbiterResult(wheel_demand, wheel_demand, _NO_FORCE)
    if layers is None or layers.bins == 0:
        return ArbiterResult(_ZERO, wheel_demand, _NO_FORCE, (), "no perception")

    profiles, sources = _profiles(chair, mode)
    by_name = {lr.name: lr for lr in layers.layers}
    missing = [s for s in sources if s not in by_name]
    if missing:
        return ArbiterResult(
            _ZERO, wheel_demand, _NO_FORCE, (), f"perception lacks layer {', '.join(missing)}"
        )
    if any(by_name[s].ranges.shape != (layers.bins,) for s in sources):
        return ArbiterResult(_ZERO, wheel_demand, _NO_FORCE, (), "perception malformed")
    if mode == "predictive":
        return _predictive(wheel_demand, layers, motion, chair, remembered, predict_params)
    fld = _field(
        tuple(_layer_key(lp) for lp in profiles),
        float(layers.angle_min),
        float(layers.angle_increment),
        layers.bins,
    )
    if motion is not None and math.isfinite(motion.v) and math.isfinite(motion.w):
        v, w = motion.v, motion.w
    speed_actual, turn_actual = speed_turn_actual(v, w, drive)

    # outer ellipses of every layer (eqs 11-14, 7), radii per bin (eq 8)
    a_out, b_out, e_out2 = _outer(fld, speed_actual, turn_actual)
    if not detail and fld.runs is not None:
        # F per quadrant: the largest over its run of bins and the layers, in one kernel
        # (the numpy below, bin by bin: tests/test_dlaff.py compares them)
        ranges = [by_name[s].ranges for s in sources]
        d32 = np.stack(ranges) if all(r.dtype == np.float32 for r in ranges) else None
        if d32 is not None:
            first, place = fld.runs
            force = kernels.quadrant_force(
                d32, fld.cos_t, fld.r_in, a_out, e_out2, fld.k_f, first, place
            )
            return ArbiterResult(damp(wheel_demand, force), wheel_demand, force)
    e_out = np.sqrt(e_out2)
    r_out = (a_out * (1.0 - e_out2))[:, None] / (1.0 - e_out[:, None] * fld.cos_t)
    d = np.stack([by_name[s].ranges for s in sources]).astype(float, copy=False)
    with np.errstate(invalid="ignore"):
        f = _force(d, fld.r_in, r_out, fld.k_f)  # (L, N), eq 5

    if not detail and fld.runs is not None:
        # F per quadrant: the largest over its run of bins and the layers (F is in
        # [0, 1], never NaN, so the masks' zeros elsewhere never won)
        first, place = fld.runs
        force_q = np.maximum.reduceat(f, first, axis=1).max(axis=0)[place]
        force = tuple(force_q.tolist())
        return ArbiterResult(damp(wheel_demand, force), wheel_demand, force)
    # F per layer and quadrant, and the bin that sets it (ties: the nearest one)
    fq = f[:, None, :] * fld.masks_f  # (L, 4, N)
    fmax = fq.max(axis=2)  # (L, 4)
    force_q = fmax.max(axis=0)
    wheels = damp(wheel_demand, tuple(force_q.tolist()))
    if not detail:
        return ArbiterResult(wheels, wheel_demand, tuple(force_q.tolist()))
    cand = (fq == fmax[:, :, None]) & fld.masks
    idx = np.where(cand, d[:, None, :], np.inf).argmin(axis=2)  # (L, 4)

    rows = np.arange(len(profiles))[:, None]
    present = fmax > 0.0
    pick = np.stack(
        [
            d[rows, idx],
            fld.bearings[idx],
            fld.r_in[rows, idx],
            r_out[rows, idx],
        ]
    )
    pick[:, ~present] = np.nan
    fmax_l, pick_l = fmax.tolist(), pick.tolist()
    a_out_l, b_out_l, e_out_l = a_out.tolist(), b_out.tolist(), e_out.tolist()
    fields = []
    for i, lp in enumerate(profiles):
        quads = tuple(
            QuadrantObstacle(
                q, fmax_l[i][j], pick_l[0][i][j], pick_l[1][i][j], pick_l[2][i][j], pick_l[3][i][j]
            )
            for j, q in enumerate(QUADRANTS)
        )
        fields.append(
            LayerField(
                lp.name,
                lp.z_min,
                lp.z_max,
                lp.a,
                lp.b,
                lp.e,
                a_out_l[i],
                b_out_l[i],
                e_out_l[i],
                quads,
            )
        )
    return ArbiterResult(wheels, wheel_demand, tuple(force_q.tolist()), tuple(fields))


def _outer(
    fld: _Field, speed_actual: float, turn_actual: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """a_out, b_out and e_out^2 per layer (eqs 11-14, 7): the numpy expressions on a
    few layers, in floats (a zero a_out, never for a valid layer, takes numpy's path)."""
    a_l, b_l, e_l = [], [], []
    for a, b, sc, tc in fld.ellipses:
        a_o = a + speed_actual * sc
        b_o = b + turn_actual * tc
        if a_o == 0.0:
            a_out = fld.a + speed_actual * fld.speed_coeff
            b_out = fld.b + turn_actual * fld.turn_coeff
            with np.errstate(divide="ignore", invalid="ignore"):
                return a_out, b_out, np.maximum(1.0 - (b_out * b_out) / (a_out * a_out), 0.0)
        e2 = 1.0 - (b_o * b_o) / (a_o * a_o)
        a_l.append(a_o)
        b_l.append(b_o)
        e_l.append(e2 if (e2 >= 0.0 or e2 != e2) else 0.0)  # np.maximum(e2, 0.0)
    return np.array(a_l), np.array(b_l), np.array(e_l)


def _predictive(
    wheel_demand: WheelDemand,
    layers: LayeredRanges,
    motion: Motion | None,
    chair: ChairProfile,
    remembered: Mapping[str, np.ndarray] | None,
    params: PredictParams | None,
) -> ArbiterResult:
    """The predictive mode (docs/assist.md): each layer's points are what perception sees
    now and what its memory holds, per bin the nearer of `ranges` and `remembered` at the
    bin's centre bearing; drop edges (`drop_range`, `remembered_drop`) act on the lowest
    layer. An explicit `remembered` (points per layer, body frame) replaces the layers'
    own memory. The force reported per quadrant is 1 - the scale of the wheel whose
    motion drives into it, DLAFF's reading of a damping."""
    bearings = layers.bearings()
    lowest = chair.layers[0].name
    obstacles: dict[str, np.ndarray] = {}
    for lp in chair.layers:
        lr = layers.layer(lp.name)
        if remembered is None:
            obstacles[lp.name] = points_from_ranges(
                _nearer(layers.bins, lr.ranges, lr.remembered), bearings
            )
            continue
        parts = [points_from_ranges(lr.ranges, bearings)]
        if lp.name in remembered:
            parts.append(np.asarray(remembered[lp.name], dtype=np.float64).reshape(-1, 2))
        obstacles[lp.name] = np.concatenate(parts)
    low = layers.layer(lowest)
    drops = [np.zeros((0, 2))]
    if remembered is None:  # what perception remembers, in the layers' bins
        drops.append(
            points_from_ranges(_nearer(layers.bins, low.drop_range, low.remembered_drop), bearings)
        )
        if SCAN_LAYER in [lr.name for lr in layers.layers]:  # the LIDAR's remembered slice
            slice_ = layers.layer(SCAN_LAYER).remembered
            if slice_ is not None and len(slice_) == layers.bins:
                drops.append(points_from_ranges(slice_, bearings))
    else:
        drops.append(points_from_ranges(_nearer(layers.bins, low.drop_range), bearings))
        for extra in (DROP_LAYER, SCAN_LAYER):  # drop edges and the LIDAR's slice: at the legs
            if extra in remembered:
                drops.append(np.asarray(remembered[extra], dtype=np.float64).reshape(-1, 2))
    obstacles[lowest] = np.concatenate([obstacles[lowest], *drops])
    drive = chair.drive
    if motion is not None and math.isfinite(motion.v) and math.isfinite(motion.w):
        start = kinematics(motion.v, motion.w, drive.track)
    else:
        start = wheel_demand  # unknown: as fast as asked, the longer stop
    got = predict(wheel_demand, start, obstacles, chair, params)
    sl, sr = got.scale
    vl, vr = wheel_demand.left, wheel_demand.right
    force = [0.0, 0.0, 0.0, 0.0]
    if vr:
        force[_FL if vr > 0 else _RL] = 1.0 - sr
    if vl:
        force[_FR if vl > 0 else _RR] = 1.0 - sl
    return ArbiterResult(got.wheels, wheel_demand, (force[0], force[1], force[2], force[3]))


def _nearer(bins: int, *ranges: np.ndarray | None) -> np.ndarray:
    """Per bin the nearest of what is seen now and what is remembered (NaN and +inf: no
    obstacle there); an array of another length than `bins` (or None) is not used."""
    out = np.full(bins, np.nan)
    for a in ranges:
        if a is not None and len(a) == bins:
            a = np.asarray(a, dtype=np.float64)
            out = np.fmin(out, np.where(np.isfinite(a), a, np.nan))
    return out


def _stale(now_ns: int, stamp_ns: int | None, timeout_s: float, future_s: float) -> bool:
    """Too old, or stamped further in the future than clocks can disagree."""
    if stamp_ns is None:
        return True
    age = now_ns - stamp_ns
    return age > timeout_s * 1e9 or age < -future_s * 1e9


def step(
    now_ns: int,
    demand: JoystickDemand | None,
    demand_stamp_ns: int | None,
    layers: LayeredRanges | None,
    motion: Motion | None,
    motion_stamp_ns: int | None,
    chair: ChairProfile,
    params: ArbiterParams,
    detail: bool = True,
    remembered: Mapping[str, np.ndarray] | None = None,
) -> ArbiterResult:
    """`arbitrate` behind the safety contract: zero unless the joystick (and, when
    assisted, the perception) is fresh; a stale motor state falls back to the command.
    `remembered`: explicit memory points for the predictive mode, else the layers'
    own (`arbitrate`)."""
    if demand is None or demand_stamp_ns is None:
        return ArbiterResult(_ZERO, _ZERO, _NO_FORCE, (), "no joystick")
    if _stale(now_ns, demand_stamp_ns, params.joystick_timeout, params.future_tolerance):
        return ArbiterResult(_ZERO, _ZERO, _NO_FORCE, (), "joystick stale")
    if motion is not None and _stale(
        now_ns, motion_stamp_ns, params.state_timeout, params.future_tolerance
    ):
        motion = None
    if (
        params.mode != "none"
        and layers is not None
        and _stale(now_ns, layers.stamp_ns, params.perception_timeout, params.future_tolerance)
    ):
        res = arbitrate(demand, None, motion, chair, "none")
        return ArbiterResult(_ZERO, res.demand, _NO_FORCE, (), "perception stale")
    return arbitrate(
        demand,
        layers,
        motion,
        chair,
        params.mode,
        detail,
        remembered,
        params.predict_params() if params.mode == "predictive" else None,
    )


__all__ = [
    "FIELD_MODES",
    "MODES",
    "SCAN_LAYER",
    "ArbiterParams",
    "ArbiterResult",
    "LayerField",
    "OuterEllipse",
    "QuadrantObstacle",
    "arbitrate",
    "damp",
    "force",
    "inner_radius",
    "joystick_to_body",
    "kinematics",
    "outer_ellipse",
    "outer_radius",
    "quadrant_index",
    "speed_turn_actual",
    "step",
]
