"""`forcefield up` (what `make up` runs): start the router and every service, in order.

Each service runs in its own process; a one-line status on stderr shows the services
alive, the message rate per topic, the chair's speed, the assistance mode and the
collisions so far. `--duration N` stops cleanly after N s; Ctrl-C (or SIGTERM) stops
cleanly; a service that dies is named with its exit code, the stack is stopped and the
exit code is 1. Children get SIGTERM when this process dies (PR_SET_PDEATHSIG), so no
process is left behind even if `up` itself is killed.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import datetime
import json
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from shared import messages
from shared.bus import DEFAULT_ENDPOINT, DEFAULT_ZENOH_CONFIG, BusConfig, key, topic_of
from shared.config import DEPLOY_DIR, REPO_ROOT, ConfigError, load_yaml

STACK_DIR = DEPLOY_DIR / "stacks"
START_TIMEOUT_S = 20.0
STOP_TIMEOUT_S = 3.0
MONITOR_CONNECT_S = 10.0
PR_SET_PDEATHSIG = 1


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    args: tuple[str, ...]
    ends_run: bool = False  # its clean exit (code 0) is the end of the run, not a failure


def load_stack(profile: str, values: dict[str, str]) -> list[ServiceSpec]:
    path = Path(profile) if profile.endswith(".yaml") else STACK_DIR / f"{profile}.yaml"
    if not path.exists():
        known = sorted(p.stem for p in STACK_DIR.glob("*.yaml"))
        raise ConfigError(f"PROFILE={profile}: no stack profile {path} (known: {', '.join(known)})")
    data = load_yaml(path)
    if not isinstance(data, dict) or not isinstance(data.get("services"), list):
        raise ConfigError(f"{path}: expected a mapping with a list `services`")
    specs = []
    for i, entry in enumerate(data["services"]):
        if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
            raise ConfigError(f"{path}: services[{i}]: expected {{name: ..., args: [...]}}")
        when = entry.get("when")
        if when and not values.get(when):
            continue
        need = entry.get("needs")
        if need and not values.get(need):
            raise ConfigError(
                f"PROFILE={profile}: {entry['name']} needs {need.upper()}=..."
                f" (forcefield up --{need} ...)"
            )
        try:
            args = tuple(str(a).format(**values) for a in entry.get("args", []))
        except KeyError as exc:
            raise ConfigError(
                f"{path}: services[{i}] ({entry['name']}): unknown field {exc}"
            ) from None
        specs.append(ServiceSpec(entry["name"], args, bool(entry.get("ends_run", False))))
    return specs


def monitor_zenoh(profile: str) -> Path:
    """The Zenoh config of `up`'s own status session: the profile's `monitor_zenoh`
    (an identity the secure router admits, read-only by its ACL) or the default client."""
    path = Path(profile) if profile.endswith(".yaml") else STACK_DIR / f"{profile}.yaml"
    data = load_yaml(path) if path.exists() else {}
    conf = data.get("monitor_zenoh") if isinstance(data, dict) else None
    return REPO_ROOT / conf if conf else DEFAULT_ZENOH_CONFIG


def _pdeathsig() -> None:
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


class Monitor:
    """Counts samples per topic and keeps the few values the status line shows."""

    def __init__(self, chair_id: str) -> None:
        self.chair_id = chair_id
        self.lock = threading.Lock()
        self.counts: dict[str, int] = defaultdict(int)
        self.pending: list[tuple[str, bytes]] = []
        self.speed = 0.0
        self.mode = "-"
        self.collisions = 0
        self.alive: set[str] = set()

    def on_sample(self, s: zenoh.Sample) -> None:
        t = topic_of(self.chair_id, str(s.key_expr))
        with self.lock:
            self.counts[t] += 1
            if t in ("motor/state", "arbiter/command", "sim/events"):
                self.pending.append((t, s.payload.to_bytes()))

    def on_token(self, s: zenoh.Sample) -> None:
        name = str(s.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            if s.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
            else:
                self.alive.discard(name)

    def digest(self) -> dict[str, int]:
        with self.lock:
            pending, self.pending = self.pending, []
            counts, self.counts = dict(self.counts), defaultdict(int)
        for topic, payload in pending:
            try:
                msg = messages.decode(topic, payload)
            except messages.DecodeError:
                continue
            if topic == "motor/state":
                self.speed = msg.twist.twist.linear.x
            elif topic == "arbiter/command":
                self.mode = msg.mode
            elif topic == "sim/events" and msg.kind == "collision":
                self.collisions += 1
        return counts


def status_line(mon: Monitor, counts: dict[str, int], dt: float, expected: list[str]) -> str:
    with mon.lock:
        alive = len([s for s in expected if s in mon.alive])
    short = {
        "sensors/depth": "depth",
        "sensors/scan": "scan",
        "perception/layers": "layers",
        "arbiter/command": "arb",
        "motor/command": "mot",
        "joystick": "joy",
    }
    rates = " ".join(f"{v}={counts.get(k, 0) / dt:.0f}" for k, v in short.items())
    return (
        f"[{datetime.datetime.now():%H:%M:%S}] alive {alive}/{len(expected)} | {rates} Hz |"
        f" v={mon.speed:+.2f} m/s | {mon.mode} | collisions {mon.collisions}"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="forcefield up", description=__doc__)
    p.add_argument(
        "--profile",
        default="sim",
        help="stack profile in deploy/stacks (sim, chair, replay) or a path",
    )
    p.add_argument("--scenario", default="desk-approach")
    p.add_argument("--driver", default="proficient")
    p.add_argument("--assist", default="dlaff3d")
    p.add_argument("--duration", type=float, help="stop cleanly after this many seconds")
    p.add_argument(
        "--record", help="MCAP path (default recordings/<time>.mcap); 'off' to not record"
    )
    p.add_argument(
        "--view",
        help="Rerun: a path for an .rrd file (default recordings/<time>.rrd), 'live' for a"
        " viewer here, a viewer's URL, 'off'",
    )
    p.add_argument("--file", default="", help="the recording to replay (PROFILE=replay)")
    p.add_argument("--chair-id", default="chair0")
    p.add_argument(
        "--endpoint",
        default=DEFAULT_ENDPOINT,
        help="where the router listens and every service connects (loopback)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SERVICE.KEY=VALUE",
        help="a parameter for one service, e.g. sim.depth_scale=0.5 (repeatable)",
    )
    args = p.parse_args(argv)
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    record = args.record or f"recordings/{stamp}.mcap"
    view = args.view or f"recordings/{stamp}.rrd"
    values = {
        "scenario": args.scenario,
        "driver": args.driver,
        "assist": args.assist,
        "record": "" if record == "off" else record,
        "view": "" if view == "off" else view,
        # the view service's one flag: --live, --live=URL (a remote viewer) or --out=FILE
        "view_flag": (
            ""
            if view == "off"
            else "--live"
            if view == "live"
            else f"--live={view}"
            if "://" in view
            else f"--out={view}"
        ),
        "file": args.file,
        "chair_id": args.chair_id,
    }
    try:
        specs = load_stack(args.profile, values)
    except ConfigError as exc:
        print(f"forcefield up: {exc}", file=sys.stderr)
        return 2
    from tools.cli import COMMANDS

    missing = [s.name for s in specs if s.name not in COMMANDS]
    if missing:
        print(f"forcefield up: unknown services in the profile: {missing}", file=sys.stderr)
        return 2

    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    procs: list[tuple[ServiceSpec, subprocess.Popen]] = []
    failed: list[str] = []
    mon = Monitor(args.chair_id)
    tty = sys.stderr.isatty()
    session = None
    t_start = time.monotonic()

    sets: dict[str, list[str]] = defaultdict(list)
    for item in args.set:
        svc, dot, rest = item.partition(".")
        if not dot or "=" not in rest:
            print(f"forcefield up: --set {item!r}: expected SERVICE.KEY=VALUE", file=sys.stderr)
            return 2
        sets[svc] += ["--set", rest]

    def launch(spec: ServiceSpec) -> subprocess.Popen:
        where = ["--listen" if spec.name == "router" else "--connect", args.endpoint]
        cmd = [
            sys.executable,
            "-m",
            "tools.cli",
            spec.name,
            "--chair-id",
            args.chair_id,
            *where,
            *spec.args,
            *sets.get(spec.name, []),
        ]
        return subprocess.Popen(cmd, cwd=REPO_ROOT, preexec_fn=_pdeathsig, start_new_session=True)

    def dead() -> list[str]:
        return [
            f"{s.name} exited with code {pr.returncode}"
            for s, pr in procs
            if pr.poll() is not None and not (s.ends_run and pr.returncode == 0)
        ]

    def finished() -> list[str]:
        return [s.name for s, pr in procs if s.ends_run and pr.poll() == 0]

    has_router = any(s.name == "router" for s in specs)
    try:
        if not has_router:  # the router is another host's: watch it before starting anything
            try:
                session = open_monitor(args, mon)
            except ConfigError as exc:
                failed = [str(exc)]
        for spec in specs:
            if stop.is_set() or failed:
                break
            print(f"forcefield up: starting {spec.name}", file=sys.stderr)
            procs.append((spec, launch(spec)))
            if spec.name == "router":
                try:
                    session = open_monitor(args, mon)
                except ConfigError as exc:
                    failed = [str(exc)]
                    break
            deadline = time.monotonic() + START_TIMEOUT_S
            while spec.name != "router" and not stop.is_set():
                with mon.lock:
                    if spec.name in mon.alive:
                        break
                failed = dead()
                if failed:
                    break
                if time.monotonic() > deadline:
                    failed = [f"{spec.name} did not come up within {START_TIMEOUT_S:.0f} s"]
                    break
                time.sleep(0.02)
            if failed:
                break
        if not failed and not stop.is_set():
            print(
                f"forcefield up: all {len(procs)} services up in"
                f" {time.monotonic() - t_start:.1f} s"
                + (f"; stopping after {args.duration:g} s" if args.duration else "; Ctrl-C stops"),
                file=sys.stderr,
            )
        t_run = time.monotonic()
        last = time.monotonic()
        while not failed and not stop.is_set():
            stop.wait(0.2)
            failed = dead()
            done = finished()
            if done and not failed:
                print(
                    f"\nforcefield up: {', '.join(done)} finished; stopping the stack",
                    file=sys.stderr,
                )
                break
            now = time.monotonic()
            if now - last >= 1.0 or stop.is_set() or failed:
                line = status_line(mon, mon.digest(), now - last, [s.name for s, _ in procs])
                last = now
                print(
                    ("\r" + line + "  ") if tty else line,
                    end="" if tty else "\n",
                    file=sys.stderr,
                    flush=True,
                )
            if args.duration and now - t_run >= args.duration:
                break
        if tty:
            print(file=sys.stderr)
    finally:
        for f in failed:
            print(f"forcefield up: {f}; stopping the chair and the stack", file=sys.stderr)
        if session is not None:
            session.close()
        shutdown(procs)
    return 1 if failed else 0


def open_monitor(args: argparse.Namespace, mon: Monitor) -> zenoh.Session:
    conf = BusConfig(
        chair_id=args.chair_id, zenoh_config=monitor_zenoh(args.profile), connect=(args.endpoint,)
    ).zenoh()
    conf.insert_json5("connect/timeout_ms", json.dumps(int(MONITOR_CONNECT_S * 1000)))
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise ConfigError(f"cannot reach the router at {args.endpoint}: {exc}") from None
    session.declare_subscriber(key(args.chair_id, "**"), mon.on_sample)
    session.liveliness().declare_subscriber(
        key(args.chair_id, "alive/*"), mon.on_token, history=True
    )
    return session


def shutdown(procs: list[tuple[Any, subprocess.Popen]]) -> None:
    """SIGTERM in reverse start order (the joystick first, the router last), then SIGKILL."""
    for spec, pr in reversed(procs):
        if pr.poll() is None:
            pr.send_signal(signal.SIGTERM)
            try:
                pr.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                print(
                    f"forcefield up: {spec.name} did not stop in {STOP_TIMEOUT_S:.0f} s;"
                    " killing it",
                    file=sys.stderr,
                )
                pr.kill()
                pr.wait()


if __name__ == "__main__":
    sys.exit(main())
