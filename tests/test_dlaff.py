"""DLAFF arbiter core: the paper's equations, damping by quadrant, modes and staleness."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from services.arbiter.dlaff import (
    FIELD_MODES,
    MODES,
    ArbiterParams,
    arbitrate,
    damp,
    force,
    inner_radius,
    kinematics,
    outer_ellipse,
    outer_radius,
    quadrant_index,
    speed_turn_actual,
    step,
)
from shared.config import ConfigError, LayerProfile, load_chair
from shared.types import QUADRANTS, JoystickDemand, LayeredRanges, LayerRanges, Motion, WheelDemand

CHAIR = load_chair()
LEGS = CHAIR.layer("legs")
# The worked examples use the brief's tuning fact for a legs layer (a = 0.515, l = 0.85,
# friction 10, x 5, k_F 0.12), fixed here so they stay true whatever the default profile.
WORKED = dataclasses.replace(LEGS, a=0.515, l=0.85, friction=10.0, x=5.0, k_f=0.12)
BINS = 180
INC = 2.0 * math.pi / BINS
ANGLE_MIN = -math.pi
BEARINGS = ANGLE_MIN + (np.arange(BINS) + 0.5) * INC
QUAD_BINS = {q: np.flatnonzero(quadrant_index(BEARINGS) == i) for i, q in enumerate(QUADRANTS)}
NAMES = ("legs", "body", "head", "scan")
FAST = settings(max_examples=150, deadline=None)

unit = st.floats(-1.0, 1.0, allow_nan=False)
range_value = st.one_of(st.floats(0.0, 8.0, allow_nan=False), st.just(math.inf), st.just(math.nan))


@st.composite
def sparse_ranges(draw, names: tuple[str, ...] = NAMES, only: np.ndarray | None = None):
    """Ranges per layer: a background of free, unseen or both, with obstacles in some bins
    (only among the bins `only` when given)."""
    background = draw(st.sampled_from(("inf", "nan", "mixed")))
    out = {}
    for n in NAMES:
        if background == "mixed":
            arr = np.where(np.arange(BINS) % 3 == 0, np.nan, np.inf)
        else:
            arr = np.full(BINS, float(background))
        out[n] = arr
    choices = np.arange(BINS) if only is None else np.flatnonzero(only)
    hits = draw(
        st.lists(
            st.tuples(st.sampled_from(names), st.integers(0, len(choices) - 1), range_value),
            max_size=40,
        )
    )
    for n, j, r in hits:
        out[n][choices[j]] = r
    return out


def free_ranges() -> dict[str, np.ndarray]:
    return {n: np.full(BINS, np.inf, dtype=np.float32) for n in NAMES}


def layered(ranges: dict[str, np.ndarray], stamp_ns: int = 0) -> LayeredRanges:
    layers = tuple(LayerRanges(n, 0.0, 1.0, np.asarray(ranges[n], dtype=np.float32)) for n in NAMES)
    return LayeredRanges(stamp_ns, ANGLE_MIN, INC, layers)


def body_velocity(speed: float, turn: float) -> tuple[float, float]:
    return speed * CHAIR.drive.max_speed, turn * CHAIR.drive.max_turn


# --- equations against hand-worked values ---------------------------------------------


def test_legs_layer_inner_ellipse_matches_hand_values():
    # e = l/a - 1 = 0.85/0.515 - 1 = 1.650485 - 1 = 0.650485                      (eq 9)
    # b = sqrt(2*0.515*0.85 - 0.85^2) = sqrt(0.8755 - 0.7225) = sqrt(0.153) = 0.391152 (eq 10)
    assert WORKED.e == pytest.approx(0.650485, abs=1e-6)
    assert WORKED.b == pytest.approx(0.391152, abs=1e-6)
    # eq 8: r(0) = a(1-e^2)/(1-e) = a(1+e) = l = 0.85
    #       r(90) = a(1-e^2) = b^2/a = 0.153/0.515 = 0.297087
    #       r(180) = a(1-e^2)/(1+e) = a(1-e) = 2a - l = 1.03 - 0.85 = 0.18
    r = inner_radius(WORKED, np.radians([0.0, 90.0, 180.0]))
    assert r == pytest.approx([0.85, 0.297087, 0.18], abs=1e-6)


def test_legs_layer_outer_ellipse_and_force_match_hand_values():
    # v = 0.6 m/s of v_max 1.2 -> speed_actual = 1 + 9*0.5 = 5.5                   (remap)
    # w = 0.4 rad/s of w_max 1.6 -> turn_actual = 1 + 9*0.25 = 3.25
    sa, ta = speed_turn_actual(0.6, -0.4, CHAIR.drive)
    assert (sa, ta) == pytest.approx((5.5, 3.25))
    # speed_coeff = 1/friction = 1/10 = 0.1; turn_coeff = 0.1/x = 0.1/5 = 0.02    (eqs 11, 18)
    # a_out = 0.515 + 5.5*0.1 = 1.065                                             (eq 13)
    # b_out = 0.391152 + 3.25*0.02 = 0.456152                                     (eq 14)
    # e_out = sqrt(1 - 0.456152^2/1.065^2) = sqrt(1 - 0.208075/1.134225)
    #       = sqrt(1 - 0.183451) = sqrt(0.816549) = 0.903631                     (eq 7)
    oe = outer_ellipse(WORKED, sa, ta)
    assert oe.a_out == pytest.approx(1.065, abs=1e-9)
    assert oe.b_out == pytest.approx(0.456152, abs=1e-6)
    assert oe.e_out == pytest.approx(0.903631, abs=1e-6)
    # r_out(0) = a_out(1 + e_out) = 1.065*1.903631 = 2.027367                      (eq 8)
    # r_out(90) = a_out(1 - e_out^2) = b_out^2/a_out = 0.208075/1.065 = 0.195375
    r_out = outer_radius(WORKED, np.radians([0.0, 90.0]), sa, ta)
    assert r_out == pytest.approx([2.027367, 0.195375], abs=1e-6)
    # at bearing 0, d = 1.9 lies between r_in = 0.85 and r_out = 2.027367:
    # F = 1 - exp(-(2.027367 - 1.9)/0.12) = 1 - exp(-1.061392) = 1 - 0.345974 = 0.654026 (eq 5)
    # d = 0.5 <= r_in -> 1; d = 2.1 >= r_out -> 0; +inf -> 0; NaN (unseen) -> 0
    f = force(np.array([1.9, 0.5, 2.1, np.inf, np.nan]), np.zeros(5), WORKED, sa, ta)
    assert f == pytest.approx([0.654026, 1.0, 0.0, 0.0, 0.0], abs=1e-6)


def test_kinematics_matches_hand_values():
    # v = 0.6, w = 0.4, W = 0.54: W*w/2 = 0.54*0.4/2 = 0.108
    # v_mr = 0.6 + 0.108 = 0.708 (eq 3); v_ml = 0.6 - 0.108 = 0.492 (eq 4)
    wd = kinematics(0.6, 0.4, 0.54)
    assert wd.right == pytest.approx(0.708)
    assert wd.left == pytest.approx(0.492)


def test_quadrants_follow_the_body_axes():
    t = np.radians([45.0, -45.0, 135.0, -135.0, 0.0, 90.0, -90.0])
    # x >= 0 is front; y > 0 is left, y <= 0 right (bearing 0 has y = 0 -> FR)
    assert [QUADRANTS[i] for i in quadrant_index(t)] == ["FL", "FR", "RL", "RR", "FR", "FL", "FR"]


def test_damping_picks_the_quadrant_each_wheel_drives_into():
    fq = (0.5, 0.25, 0.75, 0.1)  # FL, FR, RL, RR
    # forward: right by FL, left by FR
    assert damp(WheelDemand(1.0, 1.0), fq) == WheelDemand(left=0.75, right=0.5)
    # backward: right by RL, left by RR
    assert damp(WheelDemand(-1.0, -1.0), fq) == WheelDemand(left=-0.9, right=-0.25)
    # spin ccw: right forward (FL 0.5), left backward (RR 0.1): both by max = 0.5
    assert damp(WheelDemand(-1.0, 1.0), fq) == WheelDemand(left=-0.5, right=0.5)
    # a zero wheel stays zero, the other by its own quadrant
    assert damp(WheelDemand(0.0, 1.0), fq) == WheelDemand(left=0.0, right=0.5)


# --- properties -----------------------------------------------------------------------


@FAST
@given(
    d=st.lists(range_value, min_size=1, max_size=30),
    bearing=st.floats(-4.0, 4.0),
    layer=st.sampled_from(CHAIR.layers),
    sa=st.floats(1.0, 10.0),
    ta=st.floats(1.0, 10.0),
)
def test_force_stays_within_zero_and_one(d, bearing, layer, sa, ta):
    f = force(np.array(d), np.full(len(d), bearing), layer, sa, ta)
    assert np.all((f >= 0.0) & (f <= 1.0))


@FAST
@given(
    d1=st.floats(0.0, 5.0),
    d2=st.floats(0.0, 5.0),
    bearing=st.floats(-math.pi, math.pi),
    layer=st.sampled_from(CHAIR.layers),
    sa=st.floats(1.0, 10.0),
    ta=st.floats(1.0, 10.0),
)
def test_force_never_increases_with_range(d1, d2, bearing, layer, sa, ta):
    near, far = sorted((d1, d2))
    f = force(np.array([near, far, np.inf]), np.full(3, bearing), layer, sa, ta)
    assert f[0] >= f[1] >= f[2]


# any joystick, mode, perception and measured motion
arbitration_cases = given(
    speed=unit,
    turn=unit,
    mode=st.sampled_from(MODES),
    ranges=sparse_ranges(),
    mv=st.one_of(st.none(), st.floats(-2.0, 2.0)),
)


def _arbitrate(speed, turn, mode, ranges, mv, **kw):  # noqa: ANN001, ANN202
    motion = None if mv is None else Motion(mv, -mv)
    return arbitrate(JoystickDemand(speed, turn), layered(ranges), motion, CHAIR, mode, **kw)


@FAST
@arbitration_cases
def test_without_detail_the_wheels_and_forces_are_the_same(speed, turn, mode, ranges, mv):
    full = _arbitrate(speed, turn, mode, ranges, mv)
    bare = _arbitrate(speed, turn, mode, ranges, mv, detail=False)
    assert (bare.wheels, bare.demand, bare.force, bare.reason) == (
        full.wheels,
        full.demand,
        full.force,
        full.reason,
    )
    assert bare.layers == () and (mode not in FIELD_MODES or len(full.layers) > 0)


@FAST
@arbitration_cases
def test_damping_never_raises_a_wheel_demand_nor_flips_its_sign(speed, turn, mode, ranges, mv):
    res = _arbitrate(speed, turn, mode, ranges, mv)
    for got, want in ((res.wheels.left, res.demand.left), (res.wheels.right, res.demand.right)):
        assert abs(got) <= abs(want)
        assert got * want >= 0.0


@FAST
@given(
    speed=unit,
    turn=unit,
    wheel=st.sampled_from(("left", "right")),
    layer=st.sampled_from(CHAIR.layers),
    pick=st.integers(0, 10_000),
    depth=st.floats(0.0, 0.999),  # strictly inside, with room for the float32 ranges
)
def test_obstacle_inside_inner_ellipse_stops_the_wheel_driving_into_it(
    speed, turn, wheel, layer, pick, depth
):
    wd = kinematics(*body_velocity(speed, turn), CHAIR.drive.track)
    vm = getattr(wd, wheel)
    assume(abs(vm) > 1e-6)
    quadrant = {
        ("right", True): "FL",
        ("left", True): "FR",
        ("right", False): "RL",
        ("left", False): "RR",
    }[(wheel, vm > 0)]
    bins = QUAD_BINS[quadrant]
    i = bins[pick % len(bins)]
    ranges = free_ranges()
    ranges[layer.name][i] = float(inner_radius(layer, BEARINGS[i])) * depth
    res = arbitrate(JoystickDemand(speed, turn), layered(ranges), None, CHAIR, "dlaff3d")
    assert res.force[QUADRANTS.index(quadrant)] == 1.0
    assert getattr(res.wheels, wheel) == 0.0


@settings(max_examples=300, deadline=None)
@given(
    a=st.floats(0.1, 1.5),
    reach=st.floats(0.0, 0.99),
    friction=st.floats(0.5, 100.0),
    slack=st.floats(0.0, 5.0),
    sa=st.floats(1.0, 10.0),
    ta=st.floats(1.0, 10.0),
)
def test_eq19_bound_keeps_outer_ellipse_real_eq15(a, reach, friction, slack, sa, ta):
    lp = LayerProfile("t", 0.0, 1.0, a=a, l=a * (1.0 + reach), friction=friction, x=1.0, k_f=0.1)
    lp = LayerProfile(
        "t", 0.0, 1.0, a=lp.a, l=lp.l, friction=friction, x=lp.x_min * (1.0 + slack), k_f=0.1
    )
    assert lp.x >= lp.x_min
    oe = outer_ellipse(lp, sa, ta)
    # eq 15: b_out <= a_out, up to rounding at the bound itself
    assert oe.b_out <= oe.a_out * (1.0 + 1e-12)
    assert 1.0 - oe.b_out**2 / oe.a_out**2 >= -1e-12
    assert 0.0 <= oe.e_out < 1.0


@FAST
@given(
    speed=st.floats(0.05, 1.0),
    turn=unit,
    ranges=sparse_ranges(only=np.cos(BEARINGS) < 0),
)
def test_obstacle_behind_never_damps_forward_motion(speed, turn, ranges):
    wd = kinematics(*body_velocity(speed, turn), CHAIR.drive.track)
    assume(wd.left > 0 and wd.right > 0)
    # obstacles in rear bins only, at any range, even inside the inner ellipse
    for mode in ("dlaff2d", "dlaff3d"):
        res = arbitrate(JoystickDemand(speed, turn), layered(ranges), None, CHAIR, mode)
        assert res.wheels == res.demand


@FAST
@given(
    speed=unit,
    turn=unit,
    ranges=st.one_of(st.none(), sparse_ranges()),
)
def test_mode_none_passes_the_joystick_through_kinematics(speed, turn, ranges):
    lr = None if ranges is None else layered(ranges)
    res = arbitrate(JoystickDemand(speed, turn), lr, None, CHAIR, "none")
    assert res.wheels == kinematics(*body_velocity(speed, turn), CHAIR.drive.track)
    assert res.reason == ""


@FAST
@given(
    turn=st.one_of(st.floats(0.01, 1.0), st.floats(-1.0, -0.01)),
    layer=st.sampled_from(CHAIR.layers),
    pick=st.integers(0, 10_000),
    frac=st.floats(0.0, 0.99),
)
def test_turning_on_the_spot_with_obstacle_front_left_damps_both_wheels_equally(
    turn, layer, pick, frac
):
    bins = QUAD_BINS["FL"]
    i = bins[pick % len(bins)]
    sa, ta = speed_turn_actual(0.0, turn * CHAIR.drive.max_turn, CHAIR.drive)
    ranges = free_ranges()
    ranges[layer.name][i] = float(outer_radius(layer, BEARINGS[i], sa, ta)) * frac
    res = arbitrate(JoystickDemand(0.0, turn), layered(ranges), None, CHAIR, "dlaff3d")
    assert res.wheels.left == -res.wheels.right
    if turn > 0:  # ccw: the front swings into FL, so the obstacle acts on both wheels
        assert abs(res.wheels.right) < abs(res.demand.right)
    else:  # cw: the front swings into FR, the rear into RL; FL does not act
        assert res.wheels == res.demand


# --- modes and the viewer field -------------------------------------------------------


def test_dlaff3d_stops_for_a_desk_at_body_height_that_dlaff2d_cannot_see():
    ranges = free_ranges()
    front = np.abs(BEARINGS) < np.radians(20)
    ranges["body"][front] = 0.5  # inside the body layer's inner ellipse (r_in(0) = 0.62)
    demand = JoystickDemand(0.5, 0.0)
    res3 = arbitrate(demand, layered(ranges), None, CHAIR, "dlaff3d")
    res2 = arbitrate(demand, layered(ranges), None, CHAIR, "dlaff2d")
    assert res3.wheels == WheelDemand(0.0, 0.0)
    assert res2.wheels == res2.demand
    ranges["scan"][front] = 0.5
    assert arbitrate(demand, layered(ranges), None, CHAIR, "dlaff2d").wheels == WheelDemand(0, 0)


def test_field_reports_the_acting_obstacle_per_layer_and_quadrant():
    i = int(QUAD_BINS["FL"][10])
    ranges = free_ranges()
    ranges["legs"][i] = 0.6
    ranges["legs"][i + 1] = 0.7  # farther, same quadrant: not the acting one
    res = arbitrate(JoystickDemand(0.5, 0.0), layered(ranges), Motion(0.6, 0.0), CHAIR, "dlaff3d")
    legs = res.layers[0]
    assert [lf.name for lf in res.layers] == ["legs", "body", "head"]
    fl = legs.quadrants[0]
    sa, ta = speed_turn_actual(0.6, 0.0, CHAIR.drive)
    assert fl.quadrant == "FL"
    assert fl.range == pytest.approx(0.6)
    assert fl.bearing == pytest.approx(BEARINGS[i])
    assert fl.r_in == pytest.approx(float(inner_radius(LEGS, BEARINGS[i])))
    assert fl.r_out == pytest.approx(float(outer_radius(LEGS, BEARINGS[i], sa, ta)))
    assert fl.F == res.force[0] > 0.0
    assert legs.a_out == pytest.approx(outer_ellipse(LEGS, sa, ta).a_out)
    for q in legs.quadrants[1:]:
        assert q.F == 0.0 and math.isnan(q.range) and math.isnan(q.r_out)


def test_missing_perception_or_layer_gives_zero_with_the_reason():
    demand = JoystickDemand(0.5, 0.0)
    res = arbitrate(demand, None, None, CHAIR, "dlaff3d")
    assert res.wheels == WheelDemand(0.0, 0.0) and res.reason == "no perception"
    only_scan = LayeredRanges(
        0, ANGLE_MIN, INC, (LayerRanges("scan", 0, 1, np.full(BINS, np.inf)),)
    )
    res = arbitrate(demand, only_scan, None, CHAIR, "dlaff3d")
    assert res.wheels == WheelDemand(0.0, 0.0) and "legs" in res.reason
    assert arbitrate(demand, only_scan, None, CHAIR, "dlaff2d").wheels == res.demand
    ragged = dict(free_ranges(), body=np.full(BINS - 1, np.inf))
    res = arbitrate(demand, layered(ragged), None, CHAIR, "dlaff3d")
    assert res.wheels == WheelDemand(0.0, 0.0) and res.reason == "perception malformed"


# --- step(): the safety wrapper -------------------------------------------------------

MS = 1_000_000
NOW = 10_000 * MS


def test_stale_joystick_commands_zero_with_the_reason():
    params = ArbiterParams()
    lr = layered(free_ranges(), stamp_ns=NOW)
    demand = JoystickDemand(0.5, 0.0)
    fresh = step(NOW, demand, NOW - 140 * MS, lr, None, None, CHAIR, params)
    assert fresh.wheels.left > 0 and fresh.reason == ""
    stale = step(NOW, demand, NOW - 160 * MS, lr, None, None, CHAIR, params)
    assert stale.wheels == WheelDemand(0.0, 0.0) and stale.reason == "joystick stale"
    missing = step(NOW, None, None, lr, None, None, CHAIR, params)
    assert missing.wheels == WheelDemand(0.0, 0.0) and missing.reason == "no joystick"


def test_stale_perception_commands_zero_with_the_reason():
    params = ArbiterParams(mode="dlaff2d")
    demand = JoystickDemand(0.5, 0.0)
    fresh = step(
        NOW, demand, NOW, layered(free_ranges(), NOW - 190 * MS), None, None, CHAIR, params
    )
    assert fresh.wheels.left > 0
    stale = step(
        NOW, demand, NOW, layered(free_ranges(), NOW - 210 * MS), None, None, CHAIR, params
    )
    assert stale.wheels == WheelDemand(0.0, 0.0) and stale.reason == "perception stale"
    none = step(NOW, demand, NOW, None, None, None, CHAIR, params)
    assert none.wheels == WheelDemand(0.0, 0.0) and none.reason == "no perception"


def test_mode_none_ignores_perception_staleness():
    params = ArbiterParams(mode="none")
    demand = JoystickDemand(0.5, 0.3)
    want = kinematics(*body_velocity(0.5, 0.3), CHAIR.drive.track)
    for lr in (None, layered(free_ranges(), NOW - 5_000 * MS)):
        assert step(NOW, demand, NOW, lr, None, None, CHAIR, params).wheels == want
    # but it still needs a fresh joystick
    assert step(NOW, demand, NOW - 200 * MS, None, None, None, CHAIR, params).wheels == WheelDemand(
        0.0, 0.0
    )


def test_stale_motion_is_ignored_for_the_outer_ellipse():
    params = ArbiterParams()
    lr = layered(free_ranges(), NOW)
    demand = JoystickDemand(0.1, 0.0)
    full = Motion(CHAIR.drive.max_speed, 0.0)
    fresh = step(NOW, demand, NOW, lr, full, NOW - 100 * MS, CHAIR, params)
    stale = step(NOW, demand, NOW, lr, full, NOW - 300 * MS, CHAIR, params)
    # measured full speed: a_out = a + 10*0.1 = a + 1.0; command 0.1: a + 1.9*0.1 = a + 0.19
    assert fresh.layers[0].a_out == pytest.approx(LEGS.a + 1.0)
    assert stale.layers[0].a_out == pytest.approx(LEGS.a + 0.19)


def test_unknown_mode_refused_naming_the_key():
    params = ArbiterParams()
    with pytest.raises(ConfigError, match=r"^mode: .*dlaff4d.*none, dlaff2d, dlaff3d"):
        params.update({"mode": "dlaff4d"})
    assert params.mode == "dlaff3d"
    params.update({"mode": "dlaff2d"})
    assert params.mode == "dlaff2d"
    with pytest.raises(ConfigError, match="^joystick_timeout"):
        params.update({"joystick_timeout": 0})


def test_the_predictive_mode_and_its_bounds_are_parameters() -> None:
    p = ArbiterParams()
    p.update({"mode": "predictive", "reaction_time": 0.3, "margin": 0.05})
    assert (p.mode, p.predict_params().reaction_time, p.predict_params().margin) == (
        "predictive",
        0.3,
        0.05,
    )
    # below the motor driver's watchdog the stopping trajectory would not cover a dead
    # arbiter: refused, naming the key and the bound (and nothing changed)
    with pytest.raises(ConfigError, match=r"reaction_time: 0.05 refused: must be >= 0.1"):
        p.update({"reaction_time": 0.05})
    with pytest.raises(ConfigError, match=r"margin: -0.01 refused: must be >= 0"):
        p.update({"margin": -0.01})
    assert p.reaction_time == 0.3 and p.margin == 0.05


@FAST
@given(
    sparse_ranges(),
    unit,
    unit,
    st.floats(-2.0, 2.0, allow_nan=False),
    st.floats(-3.0, 3.0, allow_nan=False),
    st.sampled_from(FIELD_MODES),
    st.sampled_from([(ANGLE_MIN, BINS), (-math.pi / 3, BINS), (ANGLE_MIN, 7)]),
)
def test_the_wheels_alone_are_the_detailed_arbitration_exactly(
    ranges, speed, turn, v, w, mode, geometry
) -> None:
    """detail=False takes each quadrant's force over its run of bins; the detailed path
    multiplies by the quadrant masks: the same forces and wheels, bit for bit, also
    where a quadrant wraps around the first bin (the masks' path again)."""
    angle_min, bins = geometry
    layers = tuple(
        LayerRanges(n, 0.0, 1.0, np.resize(np.asarray(ranges[n], dtype=np.float32), bins))
        for n in NAMES
    )
    lr = LayeredRanges(0, angle_min, 2.0 * math.pi / bins, layers)
    demand, motion = JoystickDemand(speed, turn), Motion(v, w)
    fast = arbitrate(demand, lr, motion, CHAIR, mode, False)
    full = arbitrate(demand, lr, motion, CHAIR, mode, True)
    assert np.array_equal(np.array(fast.force), np.array(full.force))
    assert (fast.wheels.left, fast.wheels.right) == (full.wheels.left, full.wheels.right)


def _quadrant_force_numpy(d, cos_t, r_in, a_out, e_out2, k_f, first, place):  # noqa: ANN001, ANN202
    """The numpy expressions `kernels.quadrant_force` replaced (dlaff.arbitrate before it,
    detail=False), kept as its reference."""
    from services.arbiter.dlaff import _force

    e_out = np.sqrt(e_out2)
    r_out = (a_out * (1.0 - e_out2))[:, None] / (1.0 - e_out[:, None] * cos_t)
    d = d.astype(float, copy=False)
    with np.errstate(invalid="ignore"):
        f = _force(d, r_in, r_out, k_f)
    return tuple(np.maximum.reduceat(f, first, axis=1).max(axis=0)[place].tolist())


@pytest.mark.parametrize("mode", FIELD_MODES)
@pytest.mark.parametrize("seed", range(4))
def test_quadrant_force_kernel_is_the_numpy_reference_bit_for_bit(mode, seed) -> None:
    """The field step's kernel against the numpy it replaced, on ranges near the inner and
    outer radii, at and beyond them, +-inf and NaN, over the chair's speeds and turns."""
    from services.arbiter import kernels
    from services.arbiter.dlaff import _field, _layer_key, _outer, _profiles

    rng = np.random.default_rng(seed)
    profiles, _ = _profiles(CHAIR, mode)
    fld = _field(tuple(_layer_key(lp) for lp in profiles), ANGLE_MIN, INC, BINS)
    first, place = fld.runs
    for _ in range(50):
        sa, ta = rng.uniform(1.0, 10.0, 2)
        a_out, _, e_out2 = _outer(fld, sa, ta)
        scale = rng.uniform(0.0, 1.3 * float(a_out.max()), (len(profiles), BINS))
        d = np.where(rng.random(scale.shape) < 0.5, scale, np.inf).astype(np.float32)
        d[rng.random(d.shape) < 0.1] = np.nan
        d[rng.random(d.shape) < 0.02] = -np.inf
        near = rng.random(d.shape) < 0.05
        d[near] = fld.r_in[near]  # the inner radius, to float32
        got = kernels.quadrant_force(d, fld.cos_t, fld.r_in, a_out, e_out2, fld.k_f, first, place)
        want = _quadrant_force_numpy(d, fld.cos_t, fld.r_in, a_out, e_out2, fld.k_f, first, place)
        assert np.array(got).tobytes() == np.array(want).tobytes()
