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
import string
import subprocess
import sys
import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import zenoh
from pydantic import Field, field_validator

from shared import messages
from shared.bus import DEFAULT_ENDPOINT, DEFAULT_ZENOH_CONFIG, BusConfig, key, topic_of
from shared.config import DEPLOY_DIR, REPO_ROOT, ConfigError
from shared.schema import Strict, did_you_mean, read_yaml, shown, validate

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
    on_exit: str | None = None  # the profile's policy when it exits (see StackEntry)


# What `{name}` fields in a profile's args (and `when`, `needs`) may name: up's options.
VALUES = ("scenario", "driver", "assist", "record", "view", "view_flag", "file", "chair_id")


def _services() -> list[str]:
    from tools.cli import services

    return services()


class StackEntry(Strict):
    """One service of a stack profile, started in the order listed."""

    name: str = Field(
        description="the service: a forcefield command",
        json_schema_extra={"enum": _services()},
    )
    args: list[str] = Field(
        default_factory=list,
        description="its arguments; {scenario}, {driver}, {assist}, {record}, {view_flag},"
        " {file}, {chair_id} are filled from up's options",
    )
    when: str | None = Field(None, description="start it only when this option is set")
    needs: str | None = Field(None, description="refuse to start the stack unless this is set")
    ends_run: bool = Field(False, description="its clean exit ends the run (replay)")
    on_exit: Literal["stop", "restart", "respawn"] | None = Field(
        None,
        description="when it exits: stop the stack, or start it again (restart, respawn)",
    )

    @field_validator("name")
    @classmethod
    def _service(cls, v: str) -> str:
        names = _services()
        if v not in names:
            raise ValueError(
                f"no service {v!r}{did_you_mean(v, names)} (services: {', '.join(names)})"
            )
        return v

    @field_validator("when", "needs")
    @classmethod
    def _option(cls, v: str | None) -> str | None:
        if v is not None and v not in VALUES:
            raise ValueError(
                f"{v!r} is not an option of up{did_you_mean(v, VALUES)} ({', '.join(VALUES)})"
            )
        return v

    @field_validator("args")
    @classmethod
    def _fields(cls, v: list[str]) -> list[str]:
        for a in v:
            for _, name, _, _ in string.Formatter().parse(a):
                if name is not None and name not in VALUES:
                    raise ValueError(
                        f"unknown field {{{name}}} in {a!r}{did_you_mean(name, VALUES)}"
                        f" ({', '.join(VALUES)})"
                    )
        return v


class StackProfile(Strict):
    """A stack profile (deploy/stacks/*.yaml): which services `forcefield up` starts."""

    name: str | None = Field(None, description="the profile's name (default: the file's stem)")
    monitor_zenoh: str | None = Field(
        None, description="Zenoh config of up's own status session (secure profiles)"
    )
    services: list[StackEntry] = Field(min_length=1, description="started in this order")


def stack_path(profile: str) -> Path:
    path = Path(profile) if profile.endswith(".yaml") else STACK_DIR / f"{profile}.yaml"
    if not path.exists():
        known = sorted(p.stem for p in STACK_DIR.glob("*.yaml"))
        raise ConfigError(
            f"--profile {profile}: no stack profile {shown(path)}{did_you_mean(profile, known)}"
            f" (known: {', '.join(known)})"
        )
    return path


def read_stack(profile: str) -> StackProfile:
    return validate(StackProfile, read_yaml(stack_path(profile)))


def load_stack(profile: str, values: dict[str, str]) -> list[ServiceSpec]:
    stack = read_stack(profile)
    specs = []
    for entry in stack.services:
        if entry.when and not values.get(entry.when):
            continue
        if entry.needs and not values.get(entry.needs):
            raise ConfigError(
                f"--profile {profile}: {entry.name} needs {entry.needs.upper()}=..."
                f" (forcefield up --{entry.needs} ...)"
            )
        args = tuple(a.format(**values) for a in entry.args)
        specs.append(ServiceSpec(entry.name, args, entry.ends_run, entry.on_exit))
    return specs


def monitor_zenoh(profile: str) -> Path:
    """The Zenoh config of `up`'s own status session: the profile's `monitor_zenoh`
    (an identity the secure router admits, read-only by its ACL) or the default client."""
    conf = read_stack(profile).monitor_zenoh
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


def parser() -> argparse.ArgumentParser:
    from services.arbiter.dlaff import MODES
    from services.joystick.virtual import PROFILES
    from shared.scenario import list_scenarios

    p = argparse.ArgumentParser(
        prog="forcefield up",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    stacks = sorted(q.stem for q in STACK_DIR.glob("*.yaml"))
    p.add_argument(
        "--profile",
        default="sim",
        metavar="PROFILE",
        help=f"which stack: {', '.join(stacks)} (deploy/stacks/), or a stack profile's path"
        " (default: %(default)s)",
    )
    p.add_argument(
        "--scenario",
        default="desk-approach",
        help=f"the course: {', '.join(list_scenarios())}, or a scenario file's path"
        " (default: %(default)s)",
    )
    p.add_argument(
        "--driver",
        default="proficient",
        help=f"who drives: a virtual driver ({', '.join(PROFILES)}), keyboard, joystick,"
        " js:/dev/input/js0 or serial:/dev/ttyUSB0 (default: %(default)s)",
    )
    p.add_argument(
        "--assist",
        default="dlaff3d",
        choices=MODES,
        help="assistance mode: none (the joystick straight to the motors), dlaff2d (the"
        " original 2D method), dlaff3d (three height layers) (default: %(default)s)",
    )
    p.add_argument(
        "--duration",
        type=float,
        metavar="SECONDS",
        help="stop cleanly after this many seconds (default: run until Ctrl-C)",
    )
    p.add_argument(
        "--record",
        metavar="FILE",
        help="record everything to this MCAP file, or 'off' (default: recordings/<time>.mcap)",
    )
    p.add_argument(
        "--view",
        metavar="WHERE",
        help="the Rerun view: an .rrd file to write, 'live' for a viewer on this computer,"
        " a viewer's URL, or 'off' (default: recordings/<time>.rrd)",
    )
    p.add_argument("--file", default="", help="the recording to play back (with --profile replay)")
    p.add_argument(
        "--chair-id",
        default="chair0",
        help="the chair's name on the network; one stack per chair (default: %(default)s)",
    )
    p.add_argument(
        "--endpoint",
        default=DEFAULT_ENDPOINT,
        help="where the router listens and every service connects (default: %(default)s,"
        " this computer only)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SERVICE.KEY=VALUE",
        help="a setting for one service, e.g. --set sim.depth_scale=0.5 or"
        " --set arbiter.chair.drive.max_speed=0.8 (repeatable; `forcefield SERVICE --help`"
        " and `forcefield params SERVICE` list them)",
    )
    return p


def service_sets(items: list[str], specs: list[ServiceSpec]) -> dict[str, list[str]]:
    """`--set SERVICE.KEY=VALUE` items as each service's own `--set KEY=VALUE` arguments;
    a service that is not in the stack is refused, with the nearest one."""
    names = [s.name for s in specs]
    sets: dict[str, list[str]] = defaultdict(list)
    for item in items:
        svc, dot, rest = item.partition(".")
        if not dot or "=" not in rest:
            raise ConfigError(f"--set {item}: expected SERVICE.KEY=VALUE, e.g. arbiter.mode=none")
        if svc not in names:
            raise ConfigError(
                f"--set {item}: no service {svc!r} in this stack{did_you_mean(svc, names)}"
                f" (services: {', '.join(names)})"
            )
        sets[svc] += ["--set", rest]
    return sets


def preflight(specs: list[ServiceSpec], sets: dict[str, list[str]]) -> bool:
    """Every service's configuration checked (`forcefield SERVICE --check`, in this process)
    before anything starts; each one's errors go to stderr. True when all are good."""
    import importlib

    from tools.cli import COMMANDS

    good = True
    for spec in specs:
        module = importlib.import_module(COMMANDS[spec.name][0])
        try:
            rc = module.main([*spec.args, *sets.get(spec.name, []), "--check"])
        except SystemExit as exc:  # argparse: a bad argument, already explained on stderr
            rc = exc.code if isinstance(exc.code, int) else 2
        good = good and rc == 0
    return good


def main(argv: list[str] | None = None) -> int:
    p = parser()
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
        sets = service_sets(args.set, specs)
    except ConfigError as exc:
        print(f"forcefield up: {exc}", file=sys.stderr)
        return 2
    if not preflight(specs, sets):
        print("forcefield up: not starting the stack (the errors above)", file=sys.stderr)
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
