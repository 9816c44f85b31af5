"""`forcefield bench`: how fast the stack is here, each figure beside its baseline from the same run.

- perception_ms: one 640x480 depth frame + a 720-beam scan, median; beside frame_period_ms.
- arbiter_ms: one DLAFF step (3 layers + scan, 180 bins), median.
- predictive_ms: one step of the predictive mode with 20,000 remembered points over 3
  layers, the dearest of a clear path, a deflection and a block (tools/bench_predictive.py),
  median, beside the DLAFF step in the same run; memory_ms: one frame's update of the
  obstacle memory at its cap, median, beside the frame period; remembered_ms: binning
  that memory into the published layers (perception, per frame), median.
- raycast_ms: a 640x480 depth frame of a cluttered room with the chair in view, median
  (raycast_world_ms: the world alone, every row rendered).
- sim_rtf: a whole lockstep trial (paper course, novice, dlaff3d, every sensor on, the chair
  in its own sensors): simulated / wall time, median of 3 (a trial runs on one OpenCV
  thread, tools/lockstep.py).
- bus_p50_ms / bus_p99_ms: a joystick sample to the motor demand it causes, through the
  router, the arbiter and the motor driver as real processes; bare_p99_ms: the same two
  hops through two bare relays, measured in the same run.
- ros2_p50_ms / ros2_p99_ms: a geometry_msgs/Twist on cmd_vel from a ROS 2 node to the
  damped command it causes on cmd_vel_safe, through `forcefield ros2` and the arbiter as
  real processes (Fast DDS on either side, Zenoh between); beside bus_p99_ms of the same
  run (ros2_over_bus_p99). Without the ROS 2 extra: ros2_skipped with the reason.
- recorder_dropped: messages published minus messages in the MCAP file, with 30 Hz
  full-resolution depth plus every other topic at its rate for `--record-s` seconds.
Medians, not bests. JSON on stdout with --json; a summary on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from shared import messages
from shared.bus import key
from shared.config import load_chair
from shared.messages import Envelope
from shared.types import JoystickDemand, Pose2D
from tools.common import Procs, free_port, open_client, wait_alive


class RoundTrips:
    """Send samples one at a time; the time from each send to the first reply carrying it."""

    def __init__(self, matches: Callable[[bytes, int], bool]) -> None:
        self.matches = matches
        self.lock = threading.Lock()
        self.got: dict[int, float] = {}
        self.pending: list[int] = []

    def on_reply(self, data: bytes) -> None:
        """Called on the transport's thread with each reply's bytes."""
        t = time.perf_counter()
        with self.lock:
            p = self.pending
            if p and p[0] not in self.got and self.matches(data, p[0]):
                self.got[p[0]] = t

    def run(
        self,
        make: Callable[[int], bytes],
        send: Callable[[int, bytes], None],
        n: int,
        period: float,
    ) -> np.ndarray:
        sent: dict[int, float] = {}
        for i in range(n):
            payload = make(i)
            with self.lock:
                self.pending[:] = [i]
            sent[i] = time.perf_counter()
            send(i, payload)
            deadline = time.perf_counter() + 0.2
            while time.perf_counter() < deadline:
                with self.lock:
                    if i in self.got:
                        break
                time.sleep(0.0002)
            time.sleep(max(0.0, period - (time.perf_counter() - sent[i])))
        return np.asarray([(self.got[i] - sent[i]) * 1e3 for i in sent if i in self.got])


def _latency(
    s: zenoh.Session,
    put_key: str,
    reply_key: str,
    make: Callable[[int], bytes],
    matches: Callable[[bytes, int], bool],
    n: int,
    period: float,
) -> np.ndarray:
    """Put n samples; the time from each put to the first reply that carries it."""
    trips = RoundTrips(matches)
    sub = s.declare_subscriber(reply_key, lambda sample: trips.on_reply(sample.payload.to_bytes()))
    pub = s.declare_publisher(put_key, express=True)
    time.sleep(0.5)

    def send(i: int, payload: bytes) -> None:
        pub.put(payload, attachment=Envelope(i + 1, time.time_ns(), b"forcefield-bench").pack())

    lat = trips.run(make, send, n, period)
    sub.undeclare()
    pub.undeclare()
    return lat


def percentiles(prefix: str, lat: np.ndarray) -> dict[str, Any]:
    """{prefix_samples, prefix_p50_ms, prefix_p99_ms} of latencies in ms (None if none)."""
    ok = len(lat) > 0
    return {
        f"{prefix}_samples": int(len(lat)),
        f"{prefix}_p50_ms": round(float(np.percentile(lat, 50)), 3) if ok else None,
        f"{prefix}_p99_ms": round(float(np.percentile(lat, 99)), 3) if ok else None,
    }


def _speed(i: int) -> float:
    return 0.2 + 0.05 * (i % 10)  # distinct from the previous sample every time


def stack_latency(s: zenoh.Session, chair_id: str, n: int) -> np.ndarray:
    """Joystick sample -> the motor demand it causes, ms, through a running arbiter (mode
    none) and motor driver of `chair_id`."""
    chair = load_chair()

    def make(i: int) -> bytes:
        return messages.encode(
            "joystick",
            messages.joy(JoystickDemand(_speed(i), 0.0, (), "bench"), time.time_ns()),
        )

    def matches(data: bytes, i: int) -> bool:
        try:
            m = messages.decode("motor/command", data)
        except messages.DecodeError:
            return False
        return abs(m.left - _speed(i) * chair.drive.max_speed) < 1e-4

    return _latency(
        s, key(chair_id, "joystick"), key(chair_id, "motor/command"), make, matches, n, 0.02
    )


def bare_latency(s: zenoh.Session, prefix: str, n: int) -> np.ndarray:
    """The same two hops through two bare relays `prefix/in -> mid -> out`, ms."""
    return _latency(
        s,
        f"{prefix}/in",
        f"{prefix}/out",
        lambda i: i.to_bytes(4, "little") + b"\0" * 60,
        lambda data, i: data[:4] == i.to_bytes(4, "little"),
        n,
        0.02,
    )


def start_bus_path(procs: Procs) -> None:
    """The stack's path of the bus benchmark: joystick -> arbiter (mode none) -> motor
    (its ramps out of the way)."""
    procs.service("arbiter", "--set", "mode=none")
    # a chair that ramps at 1000 m/s^2: the motor's output follows each command at once (the
    # motor's own accel may not exceed its chair's: shared/config.py bounds)
    procs.service("motor", "--set", "chair.drive.accel=1000", "--set", "chair.drive.decel=1000")


def bench_bus(n: int = 400) -> dict[str, Any]:
    out: dict[str, Any] = {}
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Procs("benchbus", endpoint) as procs:
        procs.service("router")
        start_bus_path(procs)
        with open_client(endpoint) as s:
            wait_alive(s, "benchbus", {"arbiter", "motor"})
            lat = stack_latency(s, "benchbus", n)
    out.update(percentiles("bus", lat))
    # the bare baseline: the same two hops through relays that only forward bytes
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Procs("benchbare", endpoint) as procs:
        procs.service("router")
        procs.relay("bench/bare/in", "bench/bare/mid")
        procs.relay("bench/bare/mid", "bench/bare/out")
        with open_client(endpoint) as s:
            time.sleep(1.5)
            lat = bare_latency(s, "bench/bare", n)
    out.update(percentiles("bare", lat))
    if out["bus_p99_ms"] and out["bare_p99_ms"]:
        out["bus_over_bare_p99"] = round(out["bus_p99_ms"] / out["bare_p99_ms"], 2)
    return out


def bench_recorder(seconds: float = 10.0) -> dict[str, Any]:
    """Publish depth 30 Hz (640x480 16UC1) and the other topics; count what the file holds."""
    from mcap.reader import make_reader

    chair = load_chair()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rng = np.random.default_rng(0)
    depth = rng.integers(800, 4000, size=(480, 640), dtype=np.uint16)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        published = 0
        with Procs("benchrec", endpoint) as procs:
            procs.service("router")
            procs.service("record", "--out", str(path), "--set", "depth_hz=0")  # every frame
            with open_client(endpoint) as s:
                wait_alive(s, "benchrec", {"record"})
                time.sleep(0.5)
                pubs = {
                    t: s.declare_publisher(key("benchrec", t))
                    for t in (
                        "sensors/depth",
                        "sensors/camera_info",
                        "sensors/scan",
                        "joystick",
                        "motor/state",
                        "sim/truth",
                        "motor/command",
                        "arbiter/command",
                        "perception/layers",
                    )
                }
                seq: dict[str, int] = dict.fromkeys(pubs, 0)

                def put(topic: str, msg: Any) -> None:
                    nonlocal published
                    seq[topic] += 1
                    pubs[topic].put(
                        messages.encode(topic, msg),
                        attachment=Envelope(seq[topic], time.time_ns(), b"forcefield-bench").pack(),
                    )
                    published += 1

                t0 = time.monotonic()
                tick = 0
                cam = chair.depth
                layers = _bench_layers()
                while time.monotonic() - t0 < seconds:
                    now = time.time_ns()
                    if tick % 5 == 0:  # 150 Hz ticks: depth at 30 Hz
                        put("sensors/depth", messages.depth_image_msg(now, depth))
                        put(
                            "sensors/camera_info",
                            messages.camera_info_msg(
                                now, cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy
                            ),
                        )
                        layers_msg = messages.layers_msg(
                            layers.__class__(
                                now, layers.angle_min, layers.angle_increment, layers.layers
                            )
                        )
                        put("perception/layers", layers_msg)
                    if tick % 3 == 0:  # 50 Hz
                        put("joystick", messages.joy(JoystickDemand(0.3, 0.0), now))
                        odo = messages.odometry(now, Pose2D(1, 2, 0.3), _motion())
                        put("motor/state", odo)
                        put("sim/truth", odo)
                        put("motor/command", messages.wheel_demand_msg(now, 0.3, 0.3, "drive"))
                        put(
                            "arbiter/command",
                            messages.wheel_command_msg(
                                now,
                                "dlaff3d",
                                JoystickDemand(0.3, 0.0),
                                0.3,
                                0.3,
                                0.3,
                                0.3,
                                (0.0, 0.0, 0.0, 0.0),
                                "",
                            ),
                        )
                    if tick % 7 == 0:  # ~20 Hz
                        put(
                            "sensors/scan",
                            messages.scan_msg(
                                now,
                                np.full(720, 3.0, np.float32),
                                -np.pi,
                                np.pi / 360,
                                0.08,
                                10.0,
                                0.05,
                            ),
                        )
                    tick += 1
                    time.sleep(max(0.0, t0 + tick / 150.0 - time.monotonic()))
                time.sleep(1.0)
        recorded = 0
        with open(path, "rb") as f:
            for _ in make_reader(f).iter_messages():
                recorded += 1
        size_mb = path.stat().st_size / 1e6
    return {
        "recorder_published": published,
        "recorder_recorded": recorded,
        "recorder_dropped": published - recorded,
        "recorder_seconds": seconds,
        "recorder_mb_s": round(size_mb / seconds, 2),
    }


def _motion():  # type: ignore[no-untyped-def]
    from shared.types import Motion

    return Motion(0.3, 0.0)


def _bench_layers():  # type: ignore[no-untyped-def]
    from tools.bench_arbiter import corridor_layers

    return corridor_layers(load_chair())


def bench_sim(repeats: int = 3) -> dict[str, Any]:
    """The same lockstep trial `repeats` times: the median wall time (the run is deterministic)."""
    from shared.scenario import load_scenario
    from tools.lockstep import TrialSpec, run_trial

    spec = TrialSpec(load_scenario("paper-course"), load_chair(), "novice", "dlaff3d", 1)
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = run_trial(spec)
        walls.append(time.perf_counter() - t0)
    wall = float(np.median(walls))
    return {
        "sim_rtf": round(res.sim_time_s / wall, 2),
        "sim_trial_s": round(res.sim_time_s, 2),
        "sim_wall_s": round(wall, 2),
        "sim_repeats": repeats,
    }


SECTIONS = ("perception", "arbiter", "predictive", "raycast", "sim", "bus", "ros2", "recorder")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="forcefield bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument(
        "--only",
        metavar="SECTIONS",
        help=f"comma-separated, of {', '.join(SECTIONS)} (default: all)",
    )
    p.add_argument(
        "--record-s",
        type=float,
        default=10.0,
        metavar="SECONDS",
        help="how long the recorder is fed (default: %(default)s)",
    )
    p.add_argument(
        "--samples",
        type=int,
        default=400,
        help="joystick-to-motor latency samples (default: %(default)s)",
    )
    p.add_argument(
        "--scaling",
        action="store_true",
        help="instead: cost curves (raycast, perception, arbiter, bus) as JSON and a PNG;"
        " about 10 minutes",
    )
    p.add_argument(
        "--quick", action="store_true", help="with --scaling: a tiny grid (a smoke test)"
    )
    p.add_argument(
        "--plot",
        type=Path,
        default=Path("reports/scaling.png"),
        help="with --scaling: the picture (its JSON beside it) (default: %(default)s)",
    )
    args = p.parse_args(argv)
    if args.scaling:
        return scaling_main(args)
    only = set(args.only.split(",")) if args.only else set(SECTIONS)
    unknown = only - set(SECTIONS)
    if unknown:
        print(f"forcefield bench: unknown sections {sorted(unknown)}", file=sys.stderr)
        return 2
    if "ros2" in only:
        only.add("bus")  # ros2_p99_ms stands beside the bus's, from the same run
    out: dict[str, Any] = {}
    for name in SECTIONS:
        if name not in only:
            continue
        print(f"bench: {name} ...", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        if name == "perception":
            from tools.bench_perception import bench_perception

            out.update(bench_perception())
        elif name == "arbiter":
            from tools.bench_arbiter import bench_arbiter

            out.update(bench_arbiter())
        elif name == "predictive":
            from tools.bench_predictive import bench_predictive

            out.update(bench_predictive())
        elif name == "raycast":
            from tools.bench_raycast import bench_raycast

            out.update(bench_raycast())
        elif name == "sim":
            out.update(bench_sim())
        elif name == "bus":
            out.update(bench_bus(args.samples))
        elif name == "ros2":
            from tools.bench_ros2 import bench_ros2

            out.update(bench_ros2(args.samples))
            if out.get("ros2_p99_ms") and out.get("bus_p99_ms"):
                out["ros2_over_bus_p99"] = round(out["ros2_p99_ms"] / out["bus_p99_ms"], 2)
        elif name == "recorder":
            out.update(bench_recorder(args.record_s))
        print(f"bench: {name} done in {time.monotonic() - t0:.1f} s", file=sys.stderr)
    if "perception_ms" in out and "frame_period_ms" in out:
        out["perception_over_period"] = round(out["perception_ms"] / out["frame_period_ms"], 3)
    summary = ", ".join(f"{k}={v}" for k, v in out.items() if not isinstance(v, dict | list))
    print(summary, file=sys.stderr)
    if args.json:
        print(json.dumps(out))
    return 0


def scaling_main(args: argparse.Namespace) -> int:
    from tools import bench_scaling as sc

    only = set(args.only.split(",")) if args.only else set(sc.SECTIONS)
    unknown = only - set(sc.SECTIONS)
    if unknown:
        print(
            f"forcefield bench --scaling: unknown sections {sorted(unknown)}"
            f" (known: {', '.join(sc.SECTIONS)})",
            file=sys.stderr,
        )
        return 2
    result = sc.run_scaling(only, sc.QUICK if args.quick else sc.Grid(), args.plot)
    print(sc.summary(result), file=sys.stderr)
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
