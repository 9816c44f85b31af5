"""Every topic's type round-trips through CDR; no bytes crash a decoder."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared import messages
from shared.messages import TOPICS, DecodeError, Envelope
from shared.types import JoystickDemand, LayeredRanges, LayerRanges, Motion, Pose2D
from tests.samples import legs_field

FUZZ = int(os.environ.get("FORCEFIELD_FUZZ_EXAMPLES", "10000"))
unit = st.floats(-1.0, 1.0, allow_nan=False, width=32)
finite = st.floats(-1e3, 1e3, allow_nan=False, width=32)
speed = st.floats(-messages.PLAUSIBLE_SPEED, messages.PLAUSIBLE_SPEED, width=32)  # m/s, rad/s
stamps = st.integers(0, 2**31 * 10**9 - 1)  # builtin_interfaces/Time.sec is int32


@st.composite
def joy(draw):
    d = JoystickDemand(
        draw(unit),
        draw(unit),
        tuple(draw(st.lists(st.integers(0, 1), max_size=8))),
        draw(st.text(max_size=20)),
    )
    return messages.joy(d, draw(stamps))


@st.composite
def image(draw):
    w, h = draw(st.integers(1, 32)), draw(st.integers(1, 24))
    enc = draw(st.sampled_from(["16UC1", "32FC1"]))
    bpp = 2 if enc == "16UC1" else 4
    data = np.frombuffer(draw(st.binary(min_size=w * h * bpp, max_size=w * h * bpp)), np.uint8)
    return messages.new(
        "sensor_msgs/msg/Image",
        header=messages.header(draw(stamps), "depth"),
        height=h,
        width=w,
        encoding=enc,
        is_bigendian=0,
        step=w * bpp,
        data=data.copy(),
    )


@st.composite
def camera_info(draw):
    t = messages.typestore().types
    return messages.new(
        "sensor_msgs/msg/CameraInfo",
        header=messages.header(draw(stamps), "depth"),
        height=480,
        width=640,
        distortion_model="plumb_bob",
        d=np.array(draw(st.lists(finite, min_size=5, max_size=5)), np.float64),
        k=np.array(  # a field of view of 1 to 179 deg, the principal point in the image
            [
                draw(st.floats(10.0, 5000.0)),
                0.0,
                draw(st.floats(0.0, 639.0)),
                0.0,
                draw(st.floats(10.0, 5000.0)),
                draw(st.floats(0.0, 479.0)),
                0.0,
                0.0,
                1.0,
            ],
            np.float64,
        ),
        r=np.eye(3).ravel(),
        p=np.zeros(12),
        binning_x=0,
        binning_y=0,
        roi=t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )


@st.composite
def scan(draw):
    n = draw(st.integers(1, 64))
    return messages.new(
        "sensor_msgs/msg/LaserScan",
        header=messages.header(draw(stamps), "laser"),
        angle_min=-2.35,
        angle_max=2.35,
        angle_increment=draw(st.floats(0.001, 0.09)),  # 64 of them: under one turn
        time_increment=0.0,
        scan_time=0.05,
        range_min=0.08,
        range_max=10.0,
        ranges=np.array(
            draw(st.lists(st.floats(0, 20, width=32), min_size=n, max_size=n)), np.float32
        ),
        intensities=np.zeros(0, np.float32),
    )


@st.composite
def odometry(draw):
    return messages.odometry(
        draw(stamps),
        Pose2D(draw(finite), draw(finite), draw(st.floats(-3.1, 3.1))),
        Motion(draw(speed), draw(speed)),
    )


@st.composite
def layers(draw):
    n = draw(st.sampled_from([8, 36, 180]))
    rng_vals = st.one_of(st.floats(0, 10, width=32), st.just(math.inf), st.just(math.nan))
    out = []
    for name in draw(
        st.lists(
            st.sampled_from(["legs", "body", "head", "scan"]), min_size=1, max_size=4, unique=True
        )
    ):
        r = np.array(draw(st.lists(rng_vals, min_size=n, max_size=n)), np.float32)
        fd = draw(st.one_of(st.none(), st.just(np.zeros(n, np.float32))))
        seen = draw(st.one_of(st.none(), st.lists(rng_vals, min_size=n, max_size=n)))
        seen = None if seen is None else np.array(seen, np.float32)
        out.append(LayerRanges(name, 0.0, 0.5, r, fd, seen, None if seen is None else seen * 2))
    return messages.layers_msg(LayeredRanges(draw(stamps), -math.pi, 2 * math.pi / n, tuple(out)))


@st.composite
def wheel_command(draw):
    return messages.wheel_command_msg(
        draw(stamps),
        draw(st.sampled_from(["none", "dlaff3d"])),
        JoystickDemand(draw(unit), draw(unit)),
        draw(finite),
        draw(finite),
        draw(speed),
        draw(speed),
        tuple(draw(st.lists(unit, min_size=4, max_size=4))),
        draw(st.text(max_size=30)),
    )


@st.composite
def wheel_demand(draw):
    return messages.wheel_demand_msg(
        draw(stamps),
        draw(speed),
        draw(speed),
        draw(st.sampled_from(["drive", "watchdog", "stopped"])),
    )


@st.composite
def sim_event(draw):
    return messages.sim_event_msg(
        draw(stamps),
        draw(st.sampled_from(["collision", "drop"])),
        draw(st.floats(0, 1e4)),
        layer=draw(st.text(max_size=10)),
        obstacle=draw(st.text(max_size=10)),
        where="front",
        in_view=draw(st.booleans()),
        x=draw(finite),
        y=draw(finite),
    )


@st.composite
def field(draw):
    lf = legs_field(draw(unit))
    return messages.field_msg(draw(stamps), "dlaff3d", 1.0, 1.0, (0.0, 0.1, 0.2, 0.3), lf)


@st.composite
def clock(draw):
    t = messages.typestore().types
    sec, ns = divmod(draw(stamps), 10**9)
    return messages.new(
        "rosgraph_msgs/msg/Clock", clock=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns)
    )


STRATEGIES = {
    "joystick": joy(),
    "sensors/depth": image(),
    "sensors/camera_info": camera_info(),
    "sensors/scan": scan(),
    "motor/state": odometry(),
    "sim/truth": odometry(),
    "perception/layers": layers(),
    "arbiter/command": wheel_command(),
    "motor/command": wheel_demand(),
    "sim/events": sim_event(),
    "arbiter/field": field(),
    "clock": clock(),
}


def test_every_topic_has_a_strategy() -> None:
    assert set(STRATEGIES) == set(TOPICS)


def _same(a, b) -> bool:  # noqa: ANN001
    if isinstance(a, np.ndarray):
        return a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
    if hasattr(a, "__dataclass_fields__"):
        return all(_same(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float):
        if math.isnan(a):
            return math.isnan(b)
        return a == b or np.float32(a) == np.float32(b)  # float32 fields keep 24 bits
    return a == b


@pytest.mark.parametrize("topic", sorted(TOPICS))
def test_round_trip(topic: str) -> None:
    @settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
    @given(STRATEGIES[topic])
    def check(msg) -> None:  # noqa: ANN001
        back = messages.decode(topic, messages.encode(topic, msg))
        assert _same(msg, back)

    check()


@pytest.mark.parametrize("topic", sorted(TOPICS))
def test_random_bytes_never_crash_a_decoder(topic: str) -> None:
    @settings(
        max_examples=max(200, FUZZ // len(TOPICS)),
        deadline=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(st.binary(max_size=256))
    def check(raw: bytes) -> None:
        try:
            messages.decode(topic, raw)
        except DecodeError as exc:
            assert exc.topic == topic

    check()


@pytest.mark.parametrize("topic", sorted(TOPICS))
def test_mutated_valid_payloads_never_crash_a_decoder(topic: str) -> None:
    @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
    @given(STRATEGIES[topic], st.data())
    def check(msg, data) -> None:  # noqa: ANN001
        raw = bytearray(messages.encode(topic, msg))
        for _ in range(data.draw(st.integers(1, 4))):
            i = data.draw(st.integers(0, len(raw) - 1))
            raw[i] = data.draw(st.integers(0, 255))
        cut = data.draw(st.integers(0, len(raw)))
        with contextlib.suppress(DecodeError):
            messages.decode(topic, bytes(raw[:cut]))

    check()


def test_values_no_consumer_may_act_on_are_rejected() -> None:
    bad = messages.joy(JoystickDemand(0.0, 0.0), 1)
    bad.axes[1] = np.nan
    with pytest.raises(DecodeError, match="not finite"):
        messages.decode("joystick", messages.encode("joystick", bad))
    bad.axes[1] = 3.0
    with pytest.raises(DecodeError, match=r"outside \[-1, 1\]"):
        messages.decode("joystick", messages.encode("joystick", bad))
    cmd = messages.wheel_demand_msg(1, np.inf, 0.0, "drive")
    with pytest.raises(DecodeError, match="wheel demand"):
        messages.decode("motor/command", messages.encode("motor/command", cmd))


def test_layers_seen_ranges_round_trip_and_are_checked() -> None:
    n = 36
    r = np.full(n, np.inf, np.float32)
    seen_from, seen_to = np.full(n, 0.8, np.float32), np.full(n, 3.0, np.float32)
    seen_from[:4] = seen_to[:4] = np.nan  # not seen at all
    lr = LayeredRanges(
        5, -math.pi, 2 * math.pi / n, (LayerRanges("legs", 0, 0.45, r, None, seen_from, seen_to),)
    )
    back = messages.layered_ranges(
        messages.decode(
            "perception/layers", messages.encode("perception/layers", messages.layers_msg(lr))
        )
    )
    np.testing.assert_array_equal(back.layers[0].seen_from, seen_from)
    np.testing.assert_array_equal(back.layers[0].seen_to, seen_to)
    # an older producer without them: empty on the wire, None here
    old = dataclasses.replace(lr, layers=(LayerRanges("legs", 0, 0.45, r),))
    back = messages.layered_ranges(
        messages.decode(
            "perception/layers", messages.encode("perception/layers", messages.layers_msg(old))
        )
    )
    assert back.layers[0].seen_from is None and back.layers[0].seen_to is None
    for bad, why in (
        (LayerRanges("legs", 0, 0.45, r, None, seen_from[:5], seen_to), "bin count"),
        (LayerRanges("legs", 0, 0.45, r, None, -seen_from, seen_to), "negative"),
    ):
        msg = messages.layers_msg(dataclasses.replace(lr, layers=(bad,)))
        with pytest.raises(DecodeError, match=why):
            messages.decode("perception/layers", messages.encode("perception/layers", msg))


def test_layers_drop_and_remembered_ranges_round_trip_and_are_checked() -> None:
    n = 36
    r = np.full(n, np.inf, np.float32)
    drop = np.full(n, np.nan, np.float32)
    drop[3] = 1.2
    rem = np.full(n, np.nan, np.float32)
    rem[[0, 17]] = (0.9, 2.5)  # two bins act by memory, the rest remember nothing
    rem_drop = np.full(n, np.nan, np.float32)
    rem_drop[5] = 1.4
    legs = LayerRanges("legs", 0, 0.45, r, None, None, None, drop, rem, rem_drop)
    head = LayerRanges("head", 1.1, 1.6, r, remembered=rem[::-1].copy())
    lr = LayeredRanges(5, -math.pi, 2 * math.pi / n, (legs, head))
    wire = messages.encode("perception/layers", messages.layers_msg(lr))
    back = messages.layered_ranges(messages.decode("perception/layers", wire))
    got = back.layer("legs")
    np.testing.assert_array_equal(got.drop_range, drop)
    np.testing.assert_array_equal(got.remembered, rem)
    np.testing.assert_array_equal(got.remembered_drop, rem_drop)
    np.testing.assert_array_equal(back.layer("head").remembered, rem[::-1])
    assert back.layer("head").drop_range is None and back.layer("head").remembered_drop is None
    for bad, why in (
        (dataclasses.replace(legs, remembered=rem[:5]), "bin count"),
        (dataclasses.replace(legs, remembered=-rem), "negative"),
        (dataclasses.replace(legs, remembered=np.full(n, np.inf, np.float32)), "infinite"),
        (dataclasses.replace(legs, drop_range=np.full(n, -1.0, np.float32)), "negative"),
        (dataclasses.replace(legs, remembered_drop=np.full(n, np.inf, np.float32)), "infinite"),
    ):
        msg = messages.layers_msg(dataclasses.replace(lr, layers=(bad,)))
        with pytest.raises(DecodeError, match=why):
            messages.decode("perception/layers", messages.encode("perception/layers", msg))


@pytest.mark.parametrize("legacy", messages.LEGACY_LAYERS)
def test_layers_of_an_earlier_layout_still_decode_the_new_fields_empty(legacy: str) -> None:
    # bytes as a producer from before drop_range/remembered (or seen_from/seen_to) wrote
    # them, e.g. in an older recording: the current layout cannot read them, the earlier
    # one can, and the fields it lacked come out empty (None in the core's types)
    n = 180
    types = messages.typestore().types
    layer_type = types[legacy.replace("/Layers", "/LayerRanges")]
    has = set(layer_type.__dataclass_fields__)
    layers = [
        layer_type(
            name=name,
            z_min=0.0,
            z_max=0.5,
            ranges=np.full(n, 1.5 + i, np.float32),
            **{
                a: np.full(n, 0.3, np.float32)
                for a in ("floor_drop", "seen_from", "seen_to")
                if a in has
            },
        )
        for i, name in enumerate(("legs", "body", "head", "scan"))
    ]
    for count in (1, 4):
        old = types[legacy](
            header=messages.header(7), angle_min=-math.pi, angle_increment=2 * math.pi / n,
            layers=layers[:count],
        )  # fmt: skip
        wire = bytes(messages.typestore().serialize_cdr(old, legacy))
        with pytest.raises(DecodeError):  # not as the current layout
            messages._decode_as("perception/layers", TOPICS["perception/layers"], wire)
        msg = messages.decode("perception/layers", wire)
        assert msg.__msgtype__ == TOPICS["perception/layers"]
        back = messages.layered_ranges(msg)
        assert [lr.name for lr in back.layers] == ["legs", "body", "head", "scan"][:count]
        assert back.stamp_ns == 7
        for i, lr in enumerate(back.layers):
            np.testing.assert_array_equal(lr.ranges, np.full(n, 1.5 + i, np.float32))
            assert lr.drop_range is None and lr.remembered is None and lr.remembered_drop is None
            assert (lr.seen_from is not None) == ("seen_from" in has)
        # and re-encoded, it is a message of today's layout
        again = messages.encode("perception/layers", msg)
        assert messages.layered_ranges(messages.decode("perception/layers", again)) is not None
    # a bad earlier message is still refused, naming what is wrong
    bad = types[legacy](
        header=messages.header(7), angle_min=-math.pi, angle_increment=2 * math.pi / n,
        layers=[dataclasses.replace(layers[0], ranges=np.full(n - 1, 1.0, np.float32)), layers[1]],
    )  # fmt: skip
    with pytest.raises(DecodeError):
        messages.decode("perception/layers", bytes(messages.typestore().serialize_cdr(bad, legacy)))


def test_further_cameras_have_their_own_topics() -> None:
    assert messages.depth_topics(0, "head") == ("sensors/depth", "sensors/camera_info")
    assert messages.depth_topics(2, "right") == ("sensors/depth/right", "sensors/camera_info/right")
    assert messages.msg_type("sensors/depth/right") == "sensor_msgs/msg/Image"
    assert messages.msg_type("sensors/camera_info/right") == "sensor_msgs/msg/CameraInfo"
    for topic in ("sensors/depth/", "sensors/depth/a/b", "sensors/depthx"):
        assert not messages.known_topic(topic)
    with pytest.raises(messages.UnknownTopic, match="sensors/depth/<camera>"):
        messages.msg_type("sensors/depth/")


def test_envelope_round_trip_and_rejects_wrong_sizes() -> None:
    env = Envelope(42, 123456789, b"0123456789abcdef")
    assert Envelope.unpack("joystick", env.pack()) == env
    with pytest.raises(DecodeError, match="attachment"):
        Envelope.unpack("joystick", b"123")
    with pytest.raises(DecodeError, match="no attachment"):
        Envelope.unpack("joystick", None)


def test_schemas_are_ros2msg_with_type_hashes() -> None:
    text, h = messages.schema(TOPICS["perception/layers"])
    assert "LayerRanges[] layers" in text and "MSG: forcefield_msgs/LayerRanges" in text
    assert h.startswith("RIHS01_")
