"""`forcefield up` (what `make up` runs): start the router and every service, in order.

Each service runs in its own process; a status line at the bottom of the terminal shows
the services alive, the message rate per topic, the chair's speed, the assistance mode,
what the field is doing (the acting quadrant, its force F, the layer and range that set
it) or why the chair is stopped, and the collisions so far; a silent source or a missing
device is marked in red with the reason. The services' log lines scroll above it.

Before starting anything, `up` refuses when a stack for the same chair id is alive at
its endpoint (or another router holds the endpoint). `--duration N` stops cleanly after
N s; Ctrl-C (or SIGTERM) stops cleanly. With a virtual driver the stack stops at the end
of the run (goal or not) unless `--stay`; with a person driving it stays up.

Supervision, per stack-profile entry (`on_exit`, deploy/stacks/*.yaml, docs/safety.md):
`stop` (the default): its death is reported, the chair and the stack are stopped and
the exit code is 1; `respawn`: it is restarted with back-off (0.5 s doubling to 8 s; after
5 deaths in a row within 10 s of their start, up gives up on it). Off the control path
(the recorder, the viewer) the chair drives on meanwhile; on it, the chair stops until
the service is back (stale data stops it: the arbiter's and the motor driver's timeouts).
Children get SIGTERM when this process dies (PR_SET_PDEATHSIG), so no process is left
behind even if `up` itself is killed.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import errno
import json
import signal
import socket
import string
import subprocess
import sys
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import zenoh
from pydantic import Field, field_validator

from shared import messages
from shared.bus import (
    DEFAULT_ENDPOINT,
    DEFAULT_ZENOH_CONFIG,
    BusConfig,
    Stopped,
    key,
    open_session,
    topic_of,
    zenoh_error_text,
)
from shared.config import DEPLOY_DIR, REPO_ROOT, ConfigError
from shared.processes import dies_with_parent
from shared.schema import Strict, did_you_mean, read_yaml, shown, validate

STACK_DIR = DEPLOY_DIR / "stacks"
START_TIMEOUT_S = 20.0
STOP_TIMEOUT_S = 1.6  # each stage; a service's own grace is 1.5 s (shared/service.py)
MONITOR_CONNECT_S = 10.0
PROBE_S = 1.0
OFF_CONTROL_PATH = frozenset({"record", "view"})  # nothing the wheels do depends on them
RESPAWN_FIRST_S = 0.5
RESPAWN_MAX_S = 8.0
RESPAWN_QUICK_S = 10.0  # a death this soon after a start counts towards giving up
RESPAWN_LIMIT = 5
RUN_END_KINDS = frozenset({"goal", "time_limit", "drop", "no_progress"})
INTERACTIVE = ("keyboard", "joystick", "js:", "serial:")
SILENT_S = 1.0  # a source with nothing for this long is marked silent


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    args: tuple[str, ...]
    ends_run: bool = False  # its clean exit (code 0) is the end of the run, not a failure
    on_exit: str = "stop"  # stop: its death stops the chair and the stack; respawn: restarted
    template: tuple[str, ...] = ()  # args before the fields were filled, for a restart

    @property
    def control(self) -> bool:
        """On the control path: while it is down the chair stops (stale data)."""
        return self.name not in OFF_CONTROL_PATH


# What `{name}` fields in a profile's args (and `when`, `needs`) may name: up's options.
VALUES = (
    "scenario",
    "driver",
    "assist",
    "record",
    "view",
    "view_flag",
    "file",
    "chair_id",
    "interactive",
)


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
        " {file}, {chair_id}, {interactive} are filled from up's options",
    )
    when: str | None = Field(None, description="start it only when this option is set")
    needs: str | None = Field(None, description="refuse to start the stack unless this is set")
    ends_run: bool = Field(False, description="its clean exit ends the run (replay)")
    on_exit: Literal["stop", "respawn"] = Field(
        "stop",
        description="when it exits: stop the chair and the stack (stop), or start it again"
        " with back-off (respawn); docs/safety.md, Supervision",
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
    """The profile's file; one that is not there is an error naming the nearest."""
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
        template = tuple(entry.args)
        try:
            args = tuple(a.format(**values) for a in template)
        except KeyError as exc:
            raise ConfigError(f"--profile {profile}: {entry.name}: no value for {exc}") from None
        specs.append(ServiceSpec(entry.name, args, entry.ends_run, entry.on_exit, template))
    return specs


def monitor_zenoh(profile: str) -> Path:
    """The Zenoh config of `up`'s own status session: the profile's `monitor_zenoh`
    (an identity the secure router admits, read-only by its ACL) or the default client."""
    conf = read_stack(profile).monitor_zenoh
    return REPO_ROOT / conf if conf else DEFAULT_ZENOH_CONFIG


def numbered(path: str, n: int) -> str:
    """The file of the n-th restart: run.mcap, run-2.mcap, run-3.mcap, ... (never the same)."""
    if n == 0 or not path:
        return path
    p = Path(path)
    return str(p.with_name(f"{p.stem}-{n + 1}{p.suffix}"))


def view_flag(view: str) -> str:
    """The view service's one flag: --live, --live=URL (a remote viewer), --web, --out=FILE."""
    if view == "off":
        return ""
    if view == "live":
        return "--live"
    if view == "web" or view.startswith("web:"):
        return "--web" + (f"={view[4:]}" if view.startswith("web:") else "")
    if "://" in view:
        return f"--live={view}"
    return f"--out={view}"


# --- watching the bus -----------------------------------------------------------------


@dataclass
class Acting:
    """What the field did last: the quadrant with the largest F and what set it."""

    quadrant: str = ""
    force: float = 0.0
    layer: str = ""
    range_m: float = float("nan")


QUADRANTS = ("FL", "FR", "RL", "RR")


def acting_of(field_msg: Any) -> Acting:
    forces = [float(f) for f in field_msg.force]
    q = max(range(4), key=lambda i: forces[i])
    if forces[q] <= 0.0:
        return Acting()
    best = None
    for layer in field_msg.layers:
        ob = layer.quadrants[q]
        if best is None or ob.force > best[0]:
            best = (float(ob.force), layer.name, float(ob.range))
    _, name, rng = best if best is not None else (0.0, "", float("nan"))
    return Acting(QUADRANTS[q], forces[q], name, rng)


class Monitor:
    """Counts samples per topic and keeps the few values the status line shows."""

    DECODED = ("motor/state", "arbiter/command", "arbiter/field", "joystick")

    def __init__(self, chair_id: str) -> None:
        self.chair_id = chair_id
        self.lock = threading.Lock()
        self.counts: dict[str, int] = defaultdict(int)
        self.last_seen: dict[str, float] = {}
        self.latest: dict[str, bytes] = {}
        self.events: list[bytes] = []
        self.speed = 0.0
        self.mode = "-"
        self.reason = ""
        self.acting = Acting()
        self.joy_neutral = ""
        self.collisions = 0
        self.run_end: Any = None
        self.alive: set[str] = set()

    def on_sample(self, s: zenoh.Sample) -> None:
        t = topic_of(self.chair_id, str(s.key_expr))
        with self.lock:
            self.counts[t] += 1
            self.last_seen[t] = time.monotonic()
            if t in self.DECODED:
                self.latest[t] = s.payload.to_bytes()
            elif t == "sim/events":
                self.events.append(s.payload.to_bytes())

    def on_token(self, s: zenoh.Sample) -> None:
        name = str(s.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            if s.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
            else:
                self.alive.discard(name)

    def digest(self) -> dict[str, int]:
        with self.lock:
            latest, self.latest = self.latest, {}
            events, self.events = self.events, []
            counts, self.counts = dict(self.counts), defaultdict(int)
        for topic, payload in latest.items():
            try:
                msg = messages.decode(topic, payload)
            except messages.DecodeError:
                continue
            if topic == "motor/state":
                self.speed = msg.twist.twist.linear.x
            elif topic == "arbiter/command":
                self.mode = msg.mode
                self.reason = msg.reason
            elif topic == "arbiter/field":
                self.acting = acting_of(msg)
            elif topic == "joystick":
                src = msg.header.frame_id
                self.joy_neutral = src.partition(" neutral: ")[2] if " neutral: " in src else ""
        for payload in events:
            try:
                msg = messages.decode("sim/events", payload)
            except messages.DecodeError:
                continue
            if msg.kind == "collision":
                self.collisions += 1
            elif msg.kind in RUN_END_KINDS and self.run_end is None:
                self.run_end = msg
        return counts

    def silent(self, topic: str) -> float | None:
        """Seconds since the last sample of `topic` when over SILENT_S (inf: never seen)."""
        with self.lock:
            seen = self.last_seen.get(topic)
        age = float("inf") if seen is None else time.monotonic() - seen
        return age if age > SILENT_S else None


SHORT = {
    "sensors/depth": "depth",
    "sensors/scan": "scan",
    "perception/layers": "layers",
    "arbiter/command": "arb",
    "motor/command": "mot",
    "joystick": "joy",
}


def short_reason(detail: str) -> str:
    """A device's state in a few words, for the status line (the log has it in full)."""
    low = detail.lower()
    if "no such file" in low or "no such device" in low:
        return "not found"
    if "another device" in low:
        return "path names another device"
    if "permission" in low:
        return "no permission"
    return detail.split(":", 1)[0] if ":" in detail else detail


def status_line(
    mon: Monitor,
    counts: dict[str, int],
    dt: float,
    expected: list[str],
    sources: dict[str, str] | None = None,
    devices: dict[str, str] | None = None,
) -> tuple[str, list[tuple[str, str]]]:
    """The status line as (plain text, its parts with a rich style each).

    `sources`: topic -> the service that should be producing it (a silent one is red);
    `devices`: a device not connected -> why (red)."""
    with mon.lock:
        alive = len([s for s in expected if s in mon.alive])
    parts: list[tuple[str, str]] = [
        (f"[{datetime.datetime.now():%H:%M:%S}] ", "dim"),
        (f"alive {alive}/{len(expected)}", "" if alive == len(expected) else "bold red"),
        (" | ", "dim"),
    ]
    for topic, short in SHORT.items():
        rate = counts.get(topic, 0) / dt
        style = ""
        if sources and topic in sources and mon.silent(topic) is not None:
            style = "bold red"
        parts.append((f"{short}={rate:.0f} ", style))
    parts.append(("Hz", ""))
    for topic, who in (sources or {}).items():
        age = mon.silent(topic)
        if age is not None:
            since = "never" if age == float("inf") else f"for {age:.0f} s"
            parts.append((f" | {SHORT.get(topic, topic)} silent {since} ({who})", "bold red"))
    if mon.joy_neutral:
        let_go = "the run ended" in mon.joy_neutral  # the virtual driver, by design
        parts.append((f" | joy neutral: {mon.joy_neutral}", "dim" if let_go else "bold red"))
    by_reason: dict[str, list[str]] = defaultdict(list)
    for dev, why in (devices or {}).items():
        by_reason[short_reason(why)].append(dev.split(" /", 1)[0].split(" serial:", 1)[0])
    for why, devs in by_reason.items():
        parts.append((f" | {', '.join(devs)}: {why}", "bold red"))
    parts.append((f" | v={mon.speed:+.2f} m/s | {mon.mode}", ""))
    a = mon.acting
    if mon.reason:
        parts.append((f" | stop: {mon.reason}", "bold yellow"))
    elif a.quadrant:
        rng = f" {a.range_m:.2f} m" if a.range_m == a.range_m else ""
        parts.append((f" | {a.quadrant} F={a.force:.2f} {a.layer}{rng}", "yellow"))
    else:
        parts.append((" | field clear", "green"))
    parts.append((f" | collisions {mon.collisions}", "bold red" if mon.collisions else ""))
    return "".join(p for p, _ in parts), parts


# --- before starting anything: one stack per chair -----------------------------------------


def _tcp(endpoint: str) -> tuple[str, int] | None:
    if not endpoint.startswith("tcp/"):
        return None
    host, _, port = endpoint[4:].rpartition(":")
    try:
        return host.strip("[]"), int(port)
    except ValueError:
        return None


def port_taken(endpoint: str) -> bool:
    """Whether something listens on a tcp/ endpoint (a router that is already there)."""
    where = _tcp(endpoint)
    if where is None:
        return False
    family = socket.AF_INET6 if ":" in where[0] else socket.AF_INET
    with socket.socket(family) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is not a router
        try:
            s.bind(where)
        except OSError as exc:
            return exc.errno == errno.EADDRINUSE
    return False


def alive_at(endpoint: str, zenoh_config: Path) -> dict[str, list[str]] | None:
    """chair id -> live services, from a router at `endpoint`; None if none answers."""
    conf = BusConfig(zenoh_config=zenoh_config, connect=(endpoint,)).zenoh()
    conf.insert_json5("connect/timeout_ms", json.dumps(int(PROBE_S * 1000)))
    try:
        session = zenoh.open(conf)
    except zenoh.ZError:
        return None
    out: dict[str, list[str]] = defaultdict(list)
    with session:
        for r in session.liveliness().get("forcefield/*/alive/*", timeout=PROBE_S):
            if r.ok is not None:
                parts = str(r.ok.key_expr).split("/")
                out[parts[1]].append(parts[-1])
    return {k: sorted(v) for k, v in out.items()}


def refuse_second_stack(
    endpoint: str, chair_id: str, specs: list[ServiceSpec], zenoh_config: Path
) -> str | None:
    """Why this stack must not start (another one for the chair, or the endpoint taken)."""
    has_router = any(s.name == "router" for s in specs)
    if has_router and not port_taken(endpoint):
        return None
    alive = alive_at(endpoint, zenoh_config)
    if alive is None:
        return (
            f"{endpoint} is in use by another program (not a Zenoh router this stack can"
            " join); choose another --endpoint"
            if has_router
            else None
        )
    mine = alive.get(chair_id, [])
    if mine and (has_router or set(mine) & {s.name for s in specs}):
        return (
            f"a stack for chair {chair_id} is already running at {endpoint}"
            f" ({', '.join(mine)}); stop it first (forcefield status --connect {endpoint}"
            f" --chair-id {chair_id} shows it), or start this one with another --chair-id"
            " and --endpoint"
        )
    if has_router:
        others = "; ".join(f"chair {c}: {', '.join(v)}" for c, v in sorted(alive.items()))
        return (
            f"another router already listens at {endpoint} ({others or 'no services'});"
            " choose another --endpoint"
        )
    return None


# --- the launcher --------------------------------------------------------------------


@dataclass
class Child:
    """One entry of the profile and its current process."""

    spec: ServiceSpec
    proc: subprocess.Popen
    started: float
    starts: int = 1
    quick_deaths: int = 0
    restart_at: float | None = None  # waiting to be restarted (respawn)
    given_up: bool = False
    log_thread: threading.Thread | None = field(default=None, repr=False)

    @property
    def running(self) -> bool:
        return self.restart_at is None and not self.given_up and self.proc.poll() is None


class Console:
    """stderr: rich's live status line at the bottom of a terminal, log lines above it;
    plain lines when stderr is not a terminal (a file, a pipe, CI)."""

    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self.live = None
        if self.tty:
            from rich.console import Console as RichConsole
            from rich.live import Live
            from rich.text import Text

            self._text = Text
            self.rich = RichConsole(stderr=True, highlight=False)
            self.live = Live(
                Text(""), console=self.rich, auto_refresh=False, transient=False,
                redirect_stdout=False, redirect_stderr=False,
            )  # fmt: skip
            self.live.start()

    def say(self, line: str, style: str = "") -> None:
        """A log line: above the status line on a terminal."""
        if self.live is not None:
            self.rich.print(self._text(line.rstrip("\n"), style=style))
        else:
            print(line.rstrip("\n"), file=sys.stderr, flush=True)

    def status(self, plain: str, parts: list[tuple[str, str]]) -> None:
        if self.live is not None:
            text = self._text()
            for p, style in parts:
                text.append(p, style=style or None)
            self.live.update(text, refresh=True)
        else:
            print(plain, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.live is not None:
            self.live.stop()
            self.live = None


def _forward(stream: Any, console: Console) -> None:
    for line in iter(stream.readline, ""):
        style = "red" if " ERROR " in line else "yellow" if " WARNING " in line else ""
        console.say(line, style)
    stream.close()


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
        "--stay",
        action="store_true",
        help="with a virtual driver, stay up after the run ended (default: stop then)",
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
        " 'web' (or web:HOST:PORT) for the web viewer served to a browser, a viewer's URL,"
        " or 'off' (default: recordings/<time>.rrd)",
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
    interactive = args.driver.startswith(INTERACTIVE)
    values = {
        "scenario": args.scenario,
        "driver": args.driver,
        "assist": args.assist,
        "record": "" if record == "off" else record,
        "view": "" if view == "off" else view,
        "view_flag": view_flag(view),
        "file": args.file,
        "chair_id": args.chair_id,
        "interactive": "true" if interactive else "false",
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

    refusal = refuse_second_stack(args.endpoint, args.chair_id, specs, monitor_zenoh(args.profile))
    if refusal:
        print(f"forcefield up: {refusal}; nothing started", file=sys.stderr)
        return 2

    console = Console()
    children: list[Child] = []
    failed: list[str] = []
    mon = Monitor(args.chair_id)
    session = None
    t_start = time.monotonic()
    virtual = not interactive and any(  # the joystick is the virtual DRIVER, not a device
        s.name == "joystick" and f"source={args.driver}" in s.args for s in specs
    )

    def launch(spec: ServiceSpec, n: int = 0) -> subprocess.Popen:
        where = ["--listen" if spec.name == "router" else "--connect", args.endpoint]
        restart_values = dict(values)
        if n:
            restart_values["record"] = numbered(values["record"], n)
            if values["view_flag"].startswith("--out="):
                restart_values["view_flag"] = "--out=" + numbered(values["view"], n)
        spec_args = [a.format(**restart_values) for a in spec.template] if n else spec.args
        cmd = [
            sys.executable,
            "-m",
            "tools.cli",
            spec.name,
            "--chair-id",
            args.chair_id,
            *where,
            *spec_args,
            *sets.get(spec.name, []),
        ]
        pr = subprocess.Popen(
            dies_with_parent(cmd),
            cwd=REPO_ROOT,
            start_new_session=True,
            stderr=subprocess.PIPE if console.tty else None,
            text=True,
        )
        if pr.stderr is not None:
            threading.Thread(target=_forward, args=(pr.stderr, console), daemon=True).start()
        return pr

    def supervise() -> list[str]:
        """Deaths: respawn what may be, the rest are failures (returned)."""
        out = []
        now = time.monotonic()
        for c in children:
            if c.given_up:
                continue
            if c.restart_at is not None:
                if now >= c.restart_at and not stop.is_set():
                    c.proc = launch(c.spec, c.starts)
                    c.starts += 1
                    c.started = now
                    c.restart_at = None
                    console.say(f"forcefield up: {c.spec.name} restarted (start {c.starts})")
                continue
            code = c.proc.poll()
            if code is None or (c.spec.ends_run and code == 0):
                continue
            what = f"{c.spec.name} exited with code {code}"
            if c.spec.on_exit != "respawn":
                out.append(what)
                continue
            c.quick_deaths = c.quick_deaths + 1 if now - c.started < RESPAWN_QUICK_S else 1
            chair = (
                "the chair drives on" if not c.spec.control else "the chair stops until it is back"
            )
            if c.quick_deaths > RESPAWN_LIMIT:
                if c.spec.control:
                    out.append(f"{what}, {RESPAWN_LIMIT} times in a row; giving up")
                    continue
                c.given_up = True
                console.say(
                    f"forcefield up: {what}, {RESPAWN_LIMIT} times in a row; not restarting"
                    f" it again ({chair})",
                    "bold red",
                )
                continue
            delay = min(RESPAWN_MAX_S, RESPAWN_FIRST_S * 2 ** (c.quick_deaths - 1))
            c.restart_at = now + delay
            mend = ""
            if c.spec.name == "record" and values["record"] and code < 0:
                cut = numbered(values["record"], c.starts - 1)
                mend = f"; its file {cut} may be cut off: forcefield record --recover {cut}"
            console.say(
                f"forcefield up: {what}; {chair}; restarting it in {delay:.1f} s (on_exit:"
                f" respawn){mend}",
                "bold red",
            )
        return out

    def finished() -> list[str]:
        return [c.spec.name for c in children if c.spec.ends_run and c.proc.poll() == 0]

    def open_monitor() -> zenoh.Session:
        conf = BusConfig(
            chair_id=args.chair_id,
            zenoh_config=monitor_zenoh(args.profile),
            connect=(args.endpoint,),
        ).zenoh()
        conf.insert_json5("connect/timeout_ms", "-1")
        try:
            s = open_session(conf, stop, give_up_s=MONITOR_CONNECT_S)
        except zenoh.ZError as exc:
            raise ConfigError(
                f"cannot reach the router at {args.endpoint}: {zenoh_error_text(exc)}"
            ) from None
        s.declare_subscriber(key(args.chair_id, "**"), mon.on_sample)
        s.liveliness().declare_subscriber(key(args.chair_id, "alive/*"), mon.on_token, history=True)
        return s

    has_router = any(s.name == "router" for s in specs)
    producers = {
        "sensors/depth": ("sim", "sensors", "replay", "ros2"),
        "sensors/scan": ("sim", "sensors", "replay", "ros2"),
        "joystick": ("joystick", "replay", "ros2"),
    }
    sources = {
        t: next(s.name for s in specs if s.name in who)
        for t, who in producers.items()
        if any(s.name in who for s in specs)
    }
    devices: dict[str, str] = {}
    try:
        try:
            if not has_router:  # the router is another host's: watch it before starting
                session = open_monitor()
            for spec in specs:
                if stop.is_set() or failed:
                    break
                console.say(f"forcefield up: starting {spec.name}")
                children.append(Child(spec, launch(spec), time.monotonic()))
                if spec.name == "router":
                    session = open_monitor()
                    continue
                deadline = time.monotonic() + START_TIMEOUT_S
                while not stop.is_set():
                    with mon.lock:
                        if spec.name in mon.alive:
                            break
                    failed = [f"{c.spec.name} exited with code {c.proc.returncode}"
                              for c in children if c.proc.poll() is not None]  # fmt: skip
                    if failed:
                        break
                    if time.monotonic() > deadline:
                        failed = [f"{spec.name} did not come up within {START_TIMEOUT_S:.0f} s"]
                        break
                    time.sleep(0.02)
        except ConfigError as exc:
            failed = [str(exc)]
        except Stopped:
            pass
        if not failed and not stop.is_set():
            web = view_flag(view).startswith("--web")
            then = (f"stopping after {args.duration:g} s" if args.duration else "Ctrl-C stops") + (
                "; the stack stops at the end of the run (--stay keeps it up)"
                if virtual and not args.stay
                else ""
            )
            console.say(
                f"forcefield up: all {len(children)} services up in"
                f" {time.monotonic() - t_start:.1f} s; {then}"
                + (f"; live view: {web_address(view)}" if web else ""),
                "bold",
            )
            if session is not None:
                devices = device_report(session, args.chair_id, wait_s=0.5)
                for dev, why in devices.items():
                    console.say(
                        f"forcefield up: device missing: {dev}: {why}; its data stays silent"
                        " and the chair does not move until it is back",
                        "bold red",
                    )
        t_run = time.monotonic()
        last = time.monotonic()
        last_devices = time.monotonic()
        while not failed and not stop.is_set():
            stop.wait(0.2)
            failed = supervise()
            done = finished()
            if done and not failed:
                console.say(f"forcefield up: {', '.join(done)} finished; stopping the stack")
                break
            now = time.monotonic()
            if now - last >= 1.0 or stop.is_set() or failed:
                counts = mon.digest()
                if session is not None and now - last_devices >= 2.0:
                    devices = device_report(session, args.chair_id, wait_s=0.0)
                    last_devices = now
                expected = [c.spec.name for c in children if not c.given_up]
                plain, parts = status_line(mon, counts, now - last, expected, sources, devices)
                console.status(plain, parts)
                last = now
                end = mon.run_end
                if end is not None:
                    mon.run_end = None
                    if announce_run_end(console, end, mon, virtual, args.stay):
                        break
            if args.duration and now - t_run >= args.duration:
                break
    finally:
        for f in failed:
            console.say(f"forcefield up: {f}; stopping the chair and the stack", "bold red")
        if session is not None:
            session.close()
        shutdown([(c.spec, c.proc) for c in children], console.say)
        console.close()
    return 1 if failed else 0


def announce_run_end(console: Console, end: Any, mon: Monitor, virtual: bool, stay: bool) -> bool:
    """Say that the run ended and what happens next; True when the stack stops now."""
    what = "goal reached" if end.kind == "goal" else f"not completed ({end.kind})"
    n = mon.collisions
    head = (
        f"forcefield up: run ended at {end.t:.1f} s: {what}, {n} collision{'s' if n != 1 else ''}"
    )
    if virtual and not stay:
        console.say(f"{head}; the virtual driver let go of the stick; stopping the stack", "bold")
        return True
    if virtual:
        console.say(
            f"{head}; the virtual driver let go of the stick; staying up (--stay), Ctrl-C stops",
            "bold",
        )
    else:
        console.say(f"{head}; drive on, Ctrl-C stops (collisions still counted)", "bold")
    return False


def device_report(session: zenoh.Session, chair_id: str, wait_s: float) -> dict[str, str]:
    """Devices the services report as not connected (their stats' `devices`): name -> why."""
    from tools.common import ask_all

    if wait_s:
        time.sleep(wait_s)  # the first open attempts of the device threads
    out: dict[str, str] = {}
    for r in ask_all(session, key(chair_id, "stats/*"), timeout=0.5):
        if r.ok is None:
            continue
        with contextlib.suppress(ValueError, AttributeError, TypeError):
            body = json.loads(r.ok.payload.to_bytes())
            for dev in body.get("devices") or []:
                if not dev.get("connected"):
                    name = f"{dev.get('role') or body.get('service', '?')} {dev.get('path')}"
                    out[" ".join(name.split())] = str(dev.get("detail") or "not connected")
    return out


def web_address(view: str) -> str:
    from services.view.web import parse_web, web_url

    try:
        return web_url(*parse_web(view[4:] if view.startswith("web:") else None))
    except ValueError as exc:
        return str(exc)


def shutdown(procs: list[tuple[Any, subprocess.Popen]], say: Any = None) -> None:
    """SIGTERM to every service at once but the router, then the router; SIGKILL whatever
    has not ended within STOP_TIMEOUT_S of its signal. Each stage is bounded, so `up`
    itself ends within about 2 s of its own SIGTERM."""
    say = say or (lambda line, *_: print(line, file=sys.stderr))
    stages = [
        [(s, pr) for s, pr in procs if s.name != "router"],
        [(s, pr) for s, pr in procs if s.name == "router"],
    ]
    for stage in stages:
        for _, pr in stage:
            if pr.poll() is None:
                pr.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_TIMEOUT_S
        for spec, pr in stage:
            try:
                pr.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                say(
                    f"forcefield up: {spec.name} did not stop in {STOP_TIMEOUT_S:.1f} s; killing it"
                )
                pr.kill()
                pr.wait()


if __name__ == "__main__":
    sys.exit(main())
