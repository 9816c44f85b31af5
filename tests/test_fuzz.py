"""Fuzzing every decoder of foreign input: bus messages, attachments, serial frames, configs.

Each decoder gets FORCEFIELD_FUZZ_EXAMPLES / 10 Hypothesis examples of 10 inputs each
(1,000 examples = 10,000 inputs in `make test`, 10,000 = 100,000 in `make fuzz`; each test
counts the inputs it tried): random bytes and mutations of valid inputs (bit
flips, cut, cut and spliced, bytes inserted, a length field overwritten), random YAML
documents and valid documents with values replaced by junk. Hypothesis draws one example
per PER inputs, and each example is a family of PER inputs (a payload and its cuts at nine
places, a stream fed in ten chunkings, ten documents), so that the engine's own cost per
example does not dominate; a failure still shrinks to a small example. The only outcomes allowed are a value or the
decoder's typed error (DecodeError, BridgeError, ConfigError); what a service does next
with a decoded message (the conversions to the cores' types) must not raise either.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import struct
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared import bridge, messages
from shared.config import DEFAULT_CHAIR, ChairProfile, ConfigError, apply_overrides, parse_chair
from shared.messages import DecodeError, Envelope
from shared.scenario import SCENARIO_DIR, Scenario, parse_scenario
from shared.types import JoystickDemand, LayeredRanges, LayerRanges, Motion, Pose2D

EXAMPLES = int(os.environ.get("FORCEFIELD_FUZZ_EXAMPLES", "10000"))  # inputs per decoder
PER = 10  # inputs per Hypothesis example
FUZZ = settings(
    max_examples=max(1, -(-EXAMPLES // PER)),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
NOW = 1_700_000_000_123_456_789


# --------------------------------------------------------------- valid seeds per topic


def _seed(topic: str) -> bytes:
    """One valid sample of every topic, small enough to mutate quickly."""
    t = NOW
    if topic == "joystick":
        msg = messages.joy(JoystickDemand(0.3, -0.2, (1, 0), "seed"), t)
    elif topic == "sensors/depth":
        msg = messages.depth_image_msg(t, np.arange(48, dtype=np.uint16).reshape(6, 8))
    elif topic == "sensors/camera_info":
        msg = messages.camera_info_msg(t, 8, 6, 5.0, 5.0, 4.0, 3.0)
    elif topic == "sensors/scan":
        msg = messages.scan_msg(t, np.linspace(0.5, 3, 16), -math.pi, math.pi / 8, 0.1, 10, 0.05)
    elif topic in ("motor/state", "sim/truth"):
        msg = messages.odometry(t, Pose2D(1.0, 2.0, 0.5), Motion(0.4, 0.1))
    elif topic == "motor/command":
        msg = messages.wheel_demand_msg(t, 0.3, 0.35, "drive")
    elif topic == "sim/events":
        msg = messages.sim_event_msg(t, "collision", 1.5, "legs", "desk", "front", True, 1, 2)
    elif topic == "perception/layers":
        n = 8
        rng = np.full(n, 2.0, np.float32)
        layers = LayeredRanges(
            t, -math.pi, 2 * math.pi / n, (LayerRanges("legs", 0.0, 0.45, rng, rng.copy()),)
        )
        msg = messages.layers_msg(layers)
    elif topic == "arbiter/command":
        msg = messages.wheel_command_msg(
            t, "dlaff3d", JoystickDemand(0.3, 0.0), 0.36, 0.36, 0.3, 0.3, (0.1, 0, 0, 0), "ok"
        )
    elif topic == "arbiter/field":
        msg = messages.field_msg(t, "dlaff3d", 1.5, 1.0, (0.0, 0.0, 0.0, 0.0), [])
    elif topic == "clock":
        tt = messages.typestore().types
        msg = messages.new(
            "rosgraph_msgs/msg/Clock", clock=tt["builtin_interfaces/msg/Time"](sec=1, nanosec=2)
        )
    else:  # a topic added to TOPICS without a seed here: fail loudly
        raise AssertionError(f"no fuzz seed for {topic}")
    return messages.encode(topic, msg)


SEEDS = {topic: _seed(topic) for topic in messages.TOPICS}


@st.composite
def mutated(draw: st.DrawFn, seed: bytes) -> bytes:
    """The seed with a few mutations: what a buggy sender or a damaged copy looks like."""
    b = bytearray(seed)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(("flip", "cut", "insert", "u32", "splice")))
        pos = draw(st.integers(0, max(0, len(b) - 1)))
        if op == "flip" and b:
            b[pos] ^= 1 << draw(st.integers(0, 7))
        elif op == "cut":
            del b[pos:]
        elif op == "insert":
            b[pos:pos] = draw(st.binary(min_size=1, max_size=8))
        elif op == "u32" and len(b) >= pos + 4:  # a length or count field gone wild
            v = draw(st.sampled_from((0, 1, 0x7FFFFFFF, 0xFFFFFFFF, len(b), 2**20)))
            b[pos : pos + 4] = struct.pack("<I", v)
        elif op == "splice":
            b[pos:] = b[: draw(st.integers(0, len(b)))]
    return bytes(b)


def payloads(topic: str) -> st.SearchStrategy[bytes]:
    return st.one_of(st.binary(max_size=600), mutated(SEEDS[topic]))


def family(data: bytes) -> list[bytes]:
    """`data` and its cuts at nine evenly spaced places: PER inputs."""
    return [data] + [data[: len(data) * k // PER] for k in range(1, PER)]


class Count:
    """Inputs actually tried, so a test can show it ran at least EXAMPLES."""

    def __init__(self) -> None:
        self.n = 0

    def check(self) -> None:
        assert self.n >= EXAMPLES, f"only {self.n} inputs"


def _use(topic: str, msg: Any) -> None:
    """What the services do with a decoded message: it must not raise."""
    if topic != "clock":
        messages.stamp_ns(msg)
    if topic == "joystick":
        messages.joystick_demand(msg)
    elif topic == "perception/layers":
        messages.layered_ranges(msg)
    elif topic == "sensors/depth":
        img = messages.depth_array(msg)
        assert img.shape == (msg.height, msg.width)
    elif topic in ("motor/state", "sim/truth"):
        messages.odometry_pose(msg)
        messages.odometry_motion(msg)


@pytest.mark.parametrize("topic", sorted(messages.TOPICS))
def test_fuzz_message_decoder(topic: str) -> None:
    messages.decode(topic, SEEDS[topic])  # the seed itself is valid
    count = Count()

    @FUZZ
    @given(payloads(topic))
    def run(payload: bytes) -> None:
        for data in family(payload):
            count.n += 1
            try:
                msg = messages.decode(topic, data)
            except DecodeError as exc:
                assert exc.topic == topic and exc.reason
                continue
            _use(topic, msg)

    run()
    count.check()


def test_fuzz_attachment() -> None:
    count = Count()
    case = st.tuples(
        st.sampled_from(sorted(messages.TOPICS)), st.one_of(st.none(), st.binary(max_size=40))
    )

    @FUZZ
    @given(st.lists(case, min_size=PER, max_size=PER))
    def run(cases: list[tuple[str, bytes | None]]) -> None:
        for topic, raw in cases:
            count.n += 1
            try:
                env = Envelope.unpack(topic, raw)
            except DecodeError:
                assert raw is None or len(raw) != messages.ATTACHMENT.size
                continue
            assert env.pack() == raw  # a 32-byte attachment always decodes, and round-trips

    run()
    count.check()


# --------------------------------------------------------------- the serial protocol


def _frames() -> st.SearchStrategy[bytes]:
    i16 = st.floats(-32.0, 32.0, allow_nan=False)
    axis = st.floats(-1.0, 1.0, allow_nan=False)
    seq = st.integers(0, 0xFFFF)
    frame = st.one_of(
        st.builds(bridge.JoystickFrame, seq, axis, axis, st.integers(0, 0xFFFF)),
        st.builds(bridge.MotorDemandFrame, seq, i16, i16, st.integers(0, 255)),
        st.builds(bridge.MotorStateFrame, seq, i16, i16, st.integers(0, 255)),
        st.builds(bridge.HeartbeatFrame, seq, st.integers(0, 2**32 - 1)),
    )
    return st.tuples(frame, st.booleans()).map(
        lambda ft: bridge.encode_text(ft[0]) if ft[1] else bridge.encode(ft[0])
    )


def test_fuzz_serial_stream_parser() -> None:
    """Any byte stream, cut anywhere: no exception, bounded memory, only valid frames out."""
    count = Count()
    part = st.one_of(
        _frames(), st.binary(max_size=40), mutated(bridge.encode_joystick(7, 0.1, 0.5))
    )

    @FUZZ
    @given(st.lists(part, max_size=12), st.lists(st.integers(1, 64), min_size=PER, max_size=PER))
    def run(parts: list[bytes], chunkings: list[int]) -> None:
        data = b"".join(parts)
        for chunk in chunkings:  # the same stream as ten different reads deliver it
            count.n += 1
            parser = bridge.FrameParser()
            out = []
            for i in range(0, len(data), chunk):
                out += parser.feed(data[i : i + chunk])
                assert parser.pending <= bridge.MAX_LINE + bridge.HEADER_LEN + bridge.MAX_PAYLOAD
            assert all(v >= 0 for v in parser.counters.values())
            for f in out:  # whatever came out is a frame that encodes again
                bridge.encode(f)

    run()
    count.check()


def test_fuzz_serial_frames_survive_garbage_between_them() -> None:
    """Valid frames separated by bytes that cannot start a message all come out, in order."""
    count = Count()

    @FUZZ
    @given(
        st.lists(_frames(), min_size=1, max_size=8),
        st.binary(max_size=30),
        st.lists(st.integers(1, 16), min_size=PER, max_size=PER),
    )
    def run(frames: list[bytes], junk: bytes, chunkings: list[int]) -> None:
        junk = bytes(b for b in junk if b not in b"\xaaJMSH")
        data = junk.join(frames) + junk
        want = []
        for f in frames:
            want += bridge.FrameParser().feed(f)
        for chunk in chunkings:
            count.n += 1
            parser = bridge.FrameParser()
            out = []
            for i in range(0, len(data), chunk):
                out += parser.feed(data[i : i + chunk])
            assert out == want

    run()
    count.check()


def test_fuzz_serial_single_frame_decoders() -> None:
    count = Count()

    @FUZZ
    @given(st.one_of(st.binary(max_size=60), mutated(bridge.encode_motor_state(3, 0.2, 0.2))))
    def run(data: bytes) -> None:
        for d in family(data):
            count.n += 1
            for decode in (bridge.decode_frame, bridge.decode_text):
                try:
                    frame = decode(d)
                except bridge.BridgeError:
                    continue
                bridge.encode(frame)

    run()
    count.check()


# --------------------------------------------------------------- scenario and chair files

BAD_VALUES = (
    None, True, False, 0, -1, 3, 1e308, -0.0, math.nan, math.inf, -math.inf, "", "x", "1.0",
    10**20, [], {}, [1], [0, 0, 0], [[1, 2]], [[0, 0], [0, 0], [0, 0]], [math.nan, 1.0],
    {"a": 1}, {"center": [1, 1]}, {"box": None}, [[1, 2], "x"],
)  # fmt: skip
JUNK_VALUE = st.sampled_from(BAD_VALUES)  # cheap to draw: most examples use these
JUNK = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(10**6), 10**6),
        st.floats(allow_nan=True, allow_infinity=True),
        st.text(max_size=8),
    ),
    lambda kids: st.one_of(
        st.lists(kids, max_size=4), st.dictionaries(st.text(max_size=6), kids, max_size=4)
    ),
    max_leaves=12,
)


def _paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*prefix, i))
    return out


@st.composite
def damaged(draw: st.DrawFn, doc: Any) -> Any:
    """A valid document with one to three values (or whole branches) replaced by junk."""
    doc = copy.deepcopy(doc)
    paths = _paths(doc)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(paths))
        junk = draw(JUNK_VALUE)
        if not path:
            return junk
        node = doc
        try:
            for p in path[:-1]:
                node = node[p]
            if draw(st.booleans()) and isinstance(node, dict):
                node.pop(path[-1], None)
            else:
                node[path[-1]] = junk
        except (KeyError, IndexError, TypeError):
            continue
    return doc


SCENARIOS = [yaml.safe_load(p.read_text()) for p in sorted(SCENARIO_DIR.glob("*.yaml"))]
CHAIR = yaml.safe_load(DEFAULT_CHAIR.read_text())


def _docs(strategy: st.SearchStrategy[Any]) -> st.SearchStrategy[list[Any]]:
    return st.lists(strategy, min_size=PER, max_size=PER)


def test_fuzz_scenario_loader() -> None:
    count = Count()

    @FUZZ
    @given(_docs(st.one_of(JUNK, st.sampled_from(SCENARIOS).flatmap(damaged))))
    def run(docs: list[Any]) -> None:
        for doc in docs:
            count.n += 1
            try:
                scn = parse_scenario(doc, "<fuzz>")
            except ConfigError as exc:
                assert str(exc).startswith("<fuzz>")
                continue
            assert isinstance(scn, Scenario)

    run()
    count.check()


def test_fuzz_chair_profile_loader() -> None:
    count = Count()

    @FUZZ
    @given(_docs(st.one_of(JUNK, damaged(CHAIR))))
    def run(docs: list[Any]) -> None:
        for doc in docs:
            count.n += 1
            try:
                chair = parse_chair(doc, "<fuzz>")
            except ConfigError as exc:
                assert str(exc).startswith("<fuzz>")
                continue
            assert isinstance(chair, ChairProfile)

    run()
    count.check()


def test_fuzz_chair_overrides() -> None:
    """`--set chair.<dotted>=<value>`: applied and validated, or a ConfigError."""
    count = Count()
    words = st.sampled_from(("drive", "layers", "0", "a", "max_speed", "x", "9", ""))
    dotted = st.lists(words, min_size=1, max_size=4).map(".".join)

    @FUZZ
    @given(_docs(st.dictionaries(dotted, JUNK_VALUE, max_size=3)))
    def run(cases: list[dict[str, Any]]) -> None:
        for overrides in cases:
            count.n += 1
            with contextlib.suppress(ConfigError):
                parse_chair(apply_overrides(CHAIR, overrides, "<fuzz>"), "<fuzz>")

    run()
    count.check()


def test_fuzz_yaml_text_of_a_scenario() -> None:
    """A scenario file's text, whatever it holds: parsed and validated, or a ConfigError."""
    count = Count()
    seed = (SCENARIO_DIR / "desk-approach.yaml").read_text()

    @FUZZ
    @given(st.one_of(st.text(max_size=200), st.integers(0, len(seed)).map(lambda k: seed[:k])))
    def run(text: str) -> None:
        for k in range(PER):  # the text and nine of its cuts
            count.n += 1
            try:
                doc = yaml.safe_load(text[: len(text) * (PER - k) // PER])
            except yaml.YAMLError:
                continue  # load_yaml turns this into a ConfigError naming the file
            with contextlib.suppress(ConfigError):
                parse_scenario(doc, "<fuzz>")

    run()
    count.check()
