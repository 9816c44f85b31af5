"""The RPLIDAR driver: protocol bytes worked by hand, the parser's resync, and the whole
driver against the emulator on a pty: a sim scene, corrupted bytes, lost sync, a
stalled motor, a rebooting device, an unplug and replug, an A2's PWM motor control."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.sensors.rplidar import (
    CMD_FORCE_SCAN,
    CMD_GET_HEALTH,
    CMD_GET_INFO,
    CMD_RESET,
    CMD_SCAN,
    CMD_SET_MOTOR_PWM,
    CMD_STOP,
    LOCK_NODES,
    SCAN_DESCRIPTOR,
    Descriptor,
    DeviceHealth,
    DeviceInfo,
    LidarDevice,
    NodeParser,
    Nodes,
    ProtocolError,
    Revolution,
    RplidarDriver,
    ScanAssembler,
    ScanGrid,
    encode_nodes,
    find_descriptor,
    motor_pwm_request,
    request,
    revolution_ranges,
)
from services.sim.raycast import Raycaster
from shared.config import ChairProfile, ConfigError, load_chair
from tests.samples import POSE, box_room
from tools.emulators.rplidar import RplidarEmulator, device_order

DEADLINE_S = 5.0  # generous: the tests wait for behaviour, they do not time it


@pytest.fixture(scope="module")
def chair() -> ChairProfile:
    return load_chair()


# --- requests, descriptors, info and health, worked by hand ------------------------------


def test_requests_without_payload_are_two_bytes() -> None:
    assert request(CMD_STOP) == b"\xa5\x25"
    assert request(CMD_RESET) == b"\xa5\x40"
    assert request(CMD_SCAN) == b"\xa5\x20"
    assert request(CMD_FORCE_SCAN) == b"\xa5\x21"
    assert request(CMD_GET_INFO) == b"\xa5\x50"
    assert request(CMD_GET_HEALTH) == b"\xa5\x52"


def test_motor_pwm_request_carries_size_payload_and_xor_checksum() -> None:
    # 660 = 0x0294 -> payload 94 02 (little-endian). Checksum: A5^F0 = 55; 55^02 = 57;
    # 57^94 = C3; C3^02 = C1.
    assert motor_pwm_request(660) == bytes.fromhex("a5f0029402c1")
    # 0: A5^F0^02^00^00 = 57.
    assert motor_pwm_request(0) == bytes.fromhex("a5f002000057")
    with pytest.raises(ProtocolError):
        motor_pwm_request(1024)
    with pytest.raises(ProtocolError):
        request(CMD_SCAN, b"\x01")  # bit 7 clear: no payload allowed


def test_descriptors_match_the_protocol_bytes() -> None:
    # SCAN: length 5, multiple (1 << 30): 0x40000005 little-endian = 05 00 00 40, type 81.
    assert SCAN_DESCRIPTOR.pack() == bytes.fromhex("a55a0500004081")
    assert Descriptor(20, 0, 0x04).pack() == bytes.fromhex("a55a1400000004")
    assert Descriptor(3, 0, 0x06).pack() == bytes.fromhex("a55a0300000006")
    assert Descriptor.parse(bytes.fromhex("a55a0500004081")) == SCAN_DESCRIPTOR
    with pytest.raises(ProtocolError):
        Descriptor.parse(bytes.fromhex("a55b0500004081"))
    junk = b"\x01\xa5\x5a\x03" + bytes.fromhex("a55a1400000004")
    assert find_descriptor(junk, 0x04) == 4
    assert find_descriptor(junk, 0x81) == -1


def test_device_info_and_health_parse() -> None:
    raw = bytes((0x18, 29, 1, 7)) + bytes(range(16))  # model, fw minor, fw major, hw, serial
    info = DeviceInfo.parse(raw)
    assert (info.model, info.firmware, info.hardware) == (0x18, (1, 29), 7)
    assert info.series == 1 and info.name == "A1M8"
    assert info.pack() == raw
    assert DeviceInfo.parse(bytes((0x28,)) + bytes(19)).series == 2
    h = DeviceHealth.parse(bytes.fromhex("020180"))
    assert (h.status, h.error_code) == (2, 0x8001)
    assert str(h) == "error (code 0x8001)"
    with pytest.raises(ProtocolError):
        DeviceHealth.parse(b"\x00")


def test_node_bytes_worked_by_hand() -> None:
    # quality 47, start, 90 deg, 1380 mm: angle_q6 = 5760 = 45 * 128 + 0, dist_q2 = 5520 = 0x1590.
    # byte 0 = 47 << 2 | !S << 1 | S = 188 + 0 + 1 = 0xBD; byte 1 = (5760 & 0x7F) << 1 | 1 = 0x01;
    # byte 2 = 5760 >> 7 = 45 = 0x2D; bytes 3-4 = 90 15.
    raw = encode_nodes(np.array([90.0]), np.array([1380.0]), np.array([47]), np.array([True]))
    assert raw == bytes.fromhex("bd012d9015")
    # Not a start: byte 0 = 47 << 2 | 1 << 1 | 0 = 0xBE.
    raw2 = encode_nodes(np.array([90.0]), np.array([1380.0]), np.array([47]), np.array([False]))
    assert raw2[0] == 0xBE
    nodes = NodeParser().feed(raw + raw2)
    assert nodes.start.tolist() == [True, False]
    assert nodes.angle_deg.tolist() == [90.0, 90.0]
    assert nodes.dist_mm.tolist() == [1380.0, 1380.0]
    assert nodes.quality.tolist() == [47, 47]


def test_parser_rejects_bad_check_bits() -> None:
    good = encode_nodes(np.array([10.0, 11.0]), np.array([500.0] * 2), np.array([30] * 2),
                        np.array([False] * 2))  # fmt: skip
    bad_c = bytearray(good)
    bad_c[6] &= 0xFE  # the second node's check bit C = 0
    p = NodeParser()
    assert len(p.feed(bytes(bad_c))) == 1
    assert p.counters["resyncs"] == 1
    bad_s = bytearray(good)
    bad_s[0] |= 0x03  # S and !S both 1
    p = NodeParser()
    assert len(p.feed(bytes(bad_s))) == 0


def _stream(rng: np.random.Generator, n: int, start_every: int = 0) -> tuple[bytes, np.ndarray]:
    """n nodes advancing 0.02..1.8 deg each (a turning head), and their (angle_q6, dist_q2)."""
    ang = np.mod(rng.uniform(0, 360) + np.cumsum(rng.uniform(0.02, 1.8, n)), 360.0)
    dist = rng.integers(0, 12000, n).astype(float)
    start = np.zeros(n, bool) if not start_every else (np.arange(n) % start_every == 0)
    raw = encode_nodes(ang, dist, rng.integers(0, 64, n), start)
    keys = np.column_stack(
        [np.round(ang * 64).astype(np.int64) % (360 * 64), np.round(dist * 4).astype(np.int64)]
    )
    return raw, keys


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), cuts=st.lists(st.integers(0, 1000), max_size=12))
def test_parser_is_lossless_in_any_chunking(seed: int, cuts: list[int]) -> None:
    raw, keys = _stream(np.random.default_rng(seed), 200)
    edges = sorted({min(c, len(raw)) for c in cuts})
    parts = [raw[a:b] for a, b in zip([0, *edges], [*edges, len(raw)], strict=True)]
    p = NodeParser()
    nodes = Nodes.concat([p.feed(x) for x in parts])
    got = np.column_stack([nodes.angle_q6, nodes.dist_q2])
    assert np.array_equal(got, keys)
    assert p.counters["dropped_bytes"] == 0 and p.counters["resyncs"] == 0


def test_parser_resyncs_after_garbage() -> None:
    """Random garbage inserted between nodes (300 seeded cases): every node before it and
    every node more than LOCK_NODES after it comes through; at most 3 spurious nodes."""
    rng = np.random.default_rng(2017)
    for _ in range(300):
        raw, keys = _stream(rng, 150)
        i = int(rng.integers(0, 150))
        junk = rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
        p = NodeParser()
        nodes = p.feed(raw[: 5 * i] + junk + raw[5 * i :])
        got = {tuple(k) for k in np.column_stack([nodes.angle_q6, nodes.dist_q2]).tolist()}
        want = [tuple(k) for k in keys.tolist()]
        assert all(k in got for k in want[:i])
        assert all(k in got for k in want[i + LOCK_NODES :])
        assert len(got - set(want)) <= 3
        assert p.counters["dropped_bytes"] >= 1


# --- revolutions and LaserScan ranges ----------------------------------------------------


def _nodes(angles: list[float], dists: list[float], starts: list[bool], q: int = 40) -> Nodes:
    """Nodes as decoded from their bytes (without the parser's step check: any angles)."""
    raw = encode_nodes(np.array(angles), np.array(dists), np.full(len(angles), q), np.array(starts))
    return Nodes.decode(np.frombuffer(raw, np.uint8).reshape(-1, 5))


def test_assembler_splits_at_start_flags_and_drops_partial_turns() -> None:
    n = 360
    k = np.arange(3 * n) + n // 2  # half a turn, two whole ones, half of the next
    nodes = _nodes((k % n).astype(float).tolist(), [1000.0] * len(k), (k % n == 0).tolist())
    for chunks in ([len(k)], [7] * (len(k) // 7 + 1), [100, 1, 500, 300]):
        asm = ScanAssembler()
        revs, pos = [], 0
        for i, c in enumerate(chunks):
            revs += asm.feed(nodes.take(slice(pos, pos + c)), 1000 * i)
            pos += c
        assert [len(r.nodes) for r in revs] == [n, n]  # the first half turn is not one
        assert all(r.nodes.start[0] and not r.nodes.start[1:].any() for r in revs)


def test_assembler_drops_a_turn_that_covers_too_little() -> None:
    angles = [a for a in range(360) if not 100 <= a < 200] + [0]  # 72% of the turn, then S
    starts = [a == 0 for a in angles]
    starts[0] = True
    asm = ScanAssembler(min_coverage=0.8)
    assert asm.feed(_nodes([float(a) for a in angles], [900.0] * len(angles), starts), 0) == []
    assert asm.counters["partial"] == 1


def test_revolution_ranges_worked_by_hand() -> None:
    grid = ScanGrid.from_fov(360.0, 1.0)  # 360 beams, angle_min = -pi
    assert (grid.beams, grid.angle_min) == (360, -math.pi)
    # theta (cw) -> phi = -theta (ccw): index (phi + 180) / 1.
    nodes = _nodes(
        [90.0, 0.0, 359.75, 180.0, 270.0, 45.0],
        [2000.0, 1500.0, 1400.0, 0.0, 50.0, 20000.0],
        [True, False, False, False, False, False],
    )
    r = revolution_ranges(nodes, grid, range_min=0.08, range_max=10.0)
    assert r[90] == pytest.approx(2.0)  # 90 deg cw = the right side, -90 deg ccw
    assert r[180] == pytest.approx(1.4)  # 0 and 359.75 (= +0.25 ccw) share the front beam
    assert r[0] == np.inf  # behind: distance 0, no return
    assert r[270] == -np.inf  # 270 cw = +90 ccw (left), 5 cm: nearer than range_min
    assert r[135] == np.inf  # 45 deg cw: 20 m, beyond range_max
    assert np.isnan(r[200])  # no node: not observed
    assert np.count_nonzero(~np.isnan(r)) == 5


def test_revolution_ranges_crop_to_the_profile_fov_and_offset() -> None:
    grid = ScanGrid.from_fov(270.0, 0.5)  # the sim's grid: 541 beams from -135 deg
    assert grid.beams == 541 and grid.angle_min == pytest.approx(math.radians(-135.0))
    nodes = _nodes([90.0, 180.0], [2000.0, 1000.0], [True, False])
    r = revolution_ranges(nodes, grid, 0.08, 10.0)
    assert r[90] == pytest.approx(2.0)  # phi = -90: (-90 + 135) / 0.5 = 90
    assert np.count_nonzero(np.isfinite(r)) == 1  # 180 deg (behind) is outside the fov
    # The device mounted with its 0 deg pointing left (+90 ccw): theta 90 is straight ahead.
    r = revolution_ranges(nodes, grid, 0.08, 10.0, angle_offset_deg=90.0)
    assert r[270] == pytest.approx(2.0)
    # Low quality counts as no return.
    r = revolution_ranges(nodes, grid, 0.08, 10.0, min_quality=41)
    assert r[90] == np.inf


def test_scene_round_trips_through_the_device_format(chair: ChairProfile) -> None:
    """Raycaster ranges -> device nodes -> bytes -> parser -> revolution -> the same ranges."""
    step = 1.0
    lidar = dataclasses.replace(chair.lidar, fov_deg=360.0 - step, step_deg=step)
    ray = Raycaster(box_room(), dataclasses.replace(chair, lidar=lidar), scale=0.05)
    a_min, a_inc, n = ray.scan_angles()
    want = ray.scan(POSE)
    theta, dist = device_order(want, a_min, a_inc)
    start = np.zeros(n, bool)
    start[0] = True
    nodes = NodeParser().feed(encode_nodes(theta, dist, np.full(n, 47), start))
    grid = ScanGrid(a_min, a_inc, n)
    assert grid.full_turn
    got = revolution_ranges(Revolution(nodes, 0, 1), grid, lidar.range_min, lidar.range_max)
    fin = np.isfinite(want)
    assert np.allclose(got[fin], want[fin], atol=0.001)  # mm * 4 and 1/64 deg quanta
    assert np.all(got[~fin] == np.inf)
    # Straight ahead from the LIDAR (0.62 m ahead of f1 at x = 3): the wall at 5.0 - 3.62.
    assert got[np.argmin(np.abs(a_min + np.arange(n) * a_inc))] == pytest.approx(1.38, abs=0.01)


def test_lidar_device_config_errors_name_the_key() -> None:
    dev = LidarDevice.from_mapping({"port": "/dev/forcefield-lidar", "baud": 256000})
    assert dev.baud == 256000 and dev.motor == "auto"
    with pytest.raises(ConfigError, match="port"):
        LidarDevice.from_mapping({"baud": 115200})
    with pytest.raises(ConfigError, match="motor"):
        LidarDevice.from_mapping({"port": "/dev/x", "motor": "fast"})
    with pytest.raises(ConfigError, match="pwm"):
        LidarDevice.from_mapping({"port": "/dev/x", "pwm": 5000})
    with pytest.raises(ConfigError, match="unknown key"):
        LidarDevice.from_mapping({"port": "/dev/x", "bauds": 1})


# --- the driver against the emulator on a pty -------------------------------------------


def wait_for(cond: Callable[[], bool], pump: Callable[[], object], timeout: float = DEADLINE_S):
    """Run `pump` until `cond()` holds; fail after `timeout` s."""
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "condition not reached"
        pump()


class Rig:
    """The emulator under tmp/ttyLIDAR and a driver on that link, polled by the test."""

    def __init__(self, tmp: Path, chair: ChairProfile, **emu_kw: object) -> None:
        self.link = tmp / "ttyLIDAR"
        self.emu = RplidarEmulator.from_scenario(self.link, box_room(), chair, POSE, **emu_kw)
        self.emu.start()
        dev = LidarDevice(
            port=str(self.link), reset_settle=0.02, reopen_interval=0.05, reopen_max=0.2
        )
        self.drv = RplidarDriver(dev, stall_timeout=0.3)
        self.grid = ScanGrid.from_fov(270.0, 1.0)
        self.revs: list[Revolution] = []

    def pump(self) -> None:
        self.revs += self.drv.poll(0.05)

    def more(self, k: int) -> list[Revolution]:
        """The next k revolutions."""
        n0 = len(self.revs)
        wait_for(lambda: len(self.revs) >= n0 + k, self.pump)
        return self.revs[n0 : n0 + k]

    def ranges(self, rev: Revolution) -> np.ndarray:
        return revolution_ranges(rev, self.grid, 0.08, 10.0)

    def close(self) -> None:
        self.drv.close()
        self.emu.close()


@pytest.fixture
def rig(tmp_path: Path, chair: ChairProfile) -> Iterator[Rig]:
    r = Rig(tmp_path, chair)
    yield r
    r.close()


def _front_left_right(r: np.ndarray) -> tuple[float, float, float]:
    # grid -135..135 step 1: front = index 135, left (+90) = 225, right (-90) = 45; the
    # emulator's nodes sit at half degrees, so take the beam beside each.
    return (
        float(np.nanmin(r[134:137])),
        float(np.nanmin(r[224:227])),
        float(np.nanmin(r[44:47])),
    )


def test_driver_reads_the_scene(rig: Rig) -> None:
    revs = rig.more(3)
    assert rig.drv.state == "scanning"
    assert rig.drv.status.info is not None and rig.drv.status.info.name == "A1M8"
    assert str(rig.drv.status.health) == "good"
    assert [c for c, _ in rig.emu.requests[:3]] == [CMD_STOP, CMD_GET_INFO, CMD_GET_HEALTH]
    assert (CMD_SCAN, b"") in rig.emu.requests
    for rev in revs:
        assert len(rev.nodes) == 360
        front, left, right = _front_left_right(rig.ranges(rev))
        assert front == pytest.approx(1.38, abs=0.01)  # east wall 5.0 - (3.0 + 0.62)
        assert left == pytest.approx(2.0, abs=0.01)  # north wall y = 2.0
        assert right == pytest.approx(2.0, abs=0.01)


def test_driver_resyncs_after_corrupted_bytes(rig: Rig) -> None:
    clean = rig.ranges(rig.more(2)[-1])
    for _ in range(3):
        rig.emu.corrupt(37)
        rig.more(1)
    c = rig.drv.counters
    assert c["resyncs"] >= 1 and c["dropped_bytes"] >= 1
    assert c["disconnects"] == 0
    after = rig.ranges(rig.more(2)[-1])
    assert np.array_equal(np.isnan(after), np.isnan(clean))
    assert np.allclose(after[~np.isnan(after)], clean[~np.isnan(clean)])


def test_driver_regains_lost_sync(rig: Rig) -> None:
    clean = rig.ranges(rig.more(1)[-1])
    rig.emu.inject(b"\x13\x00\xff")  # three stray bytes: every later node is misaligned
    rig.more(2)
    rig.emu.drop(2)  # and two lost ones
    rig.more(2)
    assert rig.drv.counters["resyncs"] >= 2
    after = rig.ranges(rig.more(1)[-1])
    assert np.allclose(after[~np.isnan(after)], clean[~np.isnan(clean)])
    assert rig.drv.counters["disconnects"] == 0


def test_driver_recovers_from_a_stalled_motor(rig: Rig) -> None:
    rig.more(1)
    rig.emu.stall()
    wait_for(lambda: rig.drv.state == "stalled", rig.pump)
    n = len(rig.revs)
    wait_for(lambda: rig.drv.counters["restarts"] >= 2, rig.pump)
    assert len(rig.revs) == n  # nothing while it is stalled
    c = rig.drv.counters
    assert c["stalls"] == 1 and c["health_errors"] >= 1 and c["resets"] >= 1
    assert (CMD_RESET, b"") in rig.emu.requests  # health error: the protection stop
    rig.emu.unstall()
    rev = rig.more(1)[0]
    assert rig.drv.state == "scanning"
    assert _front_left_right(rig.ranges(rev))[0] == pytest.approx(1.38, abs=0.01)


def test_driver_restarts_a_device_that_rebooted(rig: Rig) -> None:
    rig.more(1)
    rig.emu.reboot()  # banner, scan stopped: silence on a port that is still there
    rig.more(2)
    assert rig.drv.counters["stalls"] == 1 and rig.drv.counters["restarts"] >= 1
    assert rig.drv.counters["disconnects"] == 0


def test_driver_survives_unplug_and_replug(rig: Rig) -> None:
    rig.more(1)
    rig.emu.unplug()
    wait_for(lambda: rig.drv.state == "disconnected", rig.pump)
    n = len(rig.revs)
    wait_for(lambda: rig.drv.counters["open_failures"] >= 3, rig.pump)  # retrying, no raise
    assert len(rig.revs) == n and not rig.drv.connected
    rig.emu.replug()
    rev = rig.more(1)[0]
    c = rig.drv.counters
    assert c["opens"] == 2 and c["disconnects"] == 1
    assert _front_left_right(rig.ranges(rev))[0] == pytest.approx(1.38, abs=0.01)


def test_handshake_resets_a_device_in_protection_stop(tmp_path: Path, chair: ChairProfile) -> None:
    r = Rig(tmp_path, chair)
    try:
        r.emu.stall()  # health error before the driver ever connects
        wait_for(lambda: r.drv.counters["handshake_failures"] >= 1, r.pump)
        assert r.drv.counters["resets"] >= 1 and not r.revs
        r.emu.unstall()
        r.more(1)
        assert r.drv.state == "scanning"
    finally:
        r.close()


def test_a2_motor_runs_by_pwm_and_stops_on_close(tmp_path: Path, chair: ChairProfile) -> None:
    r = Rig(tmp_path, chair, model=0x28)
    try:
        r.more(1)
        assert r.drv.status.info is not None and r.drv.status.info.series == 2
        assert (CMD_SET_MOTOR_PWM, b"\x94\x02") in r.emu.requests  # 660
        assert r.emu.pwm == 660
        r.drv.close()
        end = time.monotonic() + DEADLINE_S
        while r.emu.pwm != 0 and time.monotonic() < end:
            time.sleep(0.01)
        assert r.emu.pwm == 0 and not r.emu.scanning
        assert r.emu.requests[-2:] == [(CMD_STOP, b""), (CMD_SET_MOTOR_PWM, b"\x00\x00")]
    finally:
        r.close()
