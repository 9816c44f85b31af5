"""The thin shell every service shares: arguments, config, logging, signals, the bus.

`forcefield <service> [--config FILE] [--set key=value ...]` and
`python -m services.<service>` both end in `run_service`. A service is a function
`main(ctx)` that loops on `ctx.bus.poll()` until `ctx.stopping`; its parameters are a
`Params` dataclass that the bus serves at `forcefield/<chair>/params/<service>`.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh
from pydantic import ConfigDict, Field

from shared.bus import (
    DEFAULT_CHAIR_ID,
    DEFAULT_ZENOH_CONFIG,
    Bus,
    BusConfig,
    OwnershipError,
    Stopped,
    zenoh_error_text,
)
from shared.config import (
    DEFAULT_CHAIR,
    REPO_ROOT,
    ChairProfile,
    ConfigError,
    Params,
    load_chair,
    parse_sets,
)
from shared.schema import Document, Strict, did_you_mean, read_yaml, validate
from shared.serial_link import DeviceBusy

LOG_FORMAT = "%(asctime)s.%(msecs)03d %(levelname)-7s %(name)s: %(message)s"
LOG_DATEFMT = "%Y-%m-%dT%H:%M:%S"


def setup_logging(name: str, chair_id: str, level: str = "INFO") -> logging.Logger:
    """One format for every process: time, level, service[chair], message."""
    root = logging.getLogger()
    if not any(getattr(h, "_forcefield", False) for h in root.handlers):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter(LOG_FORMAT, LOG_DATEFMT))
        handler._forcefield = True  # type: ignore[attr-defined]
        root.addHandler(handler)
    root.setLevel(level)
    return logging.getLogger(f"{name}[{chair_id}]")


@dataclass
class ServiceContext:
    name: str
    chair_id: str
    chair: ChairProfile
    params: Params
    bus: Bus
    log: logging.Logger
    options: dict[str, Any]
    args: argparse.Namespace
    stop: threading.Event = field(default_factory=threading.Event)

    @property
    def stopping(self) -> bool:
        return self.stop.is_set()

    def sleep(self, seconds: float) -> None:
        self.stop.wait(seconds)


def common_parser(name: str, description: str, epilog: str = "") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=f"forcefield {name}",
        description=description,
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="a YAML file of settings: chair_id, chair, zenoh, connect, listen, params"
        " (parameters by name) and the service's options (default: none)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set a parameter or option (repeatable; the list is below); chair.<key> changes"
        " the chair profile, e.g. --set chair.drive.max_speed=0.8",
    )
    p.add_argument(
        "--chair-id",
        metavar="ID",
        help=f"the chair's name on the network (default: {DEFAULT_CHAIR_ID})",
    )
    p.add_argument(
        "--chair",
        type=Path,
        metavar="FILE",
        help=f"chair profile (default: {DEFAULT_CHAIR.relative_to(REPO_ROOT)})",
    )
    p.add_argument(
        "--zenoh",
        type=Path,
        metavar="FILE",
        help=f"Zenoh config file (default: {DEFAULT_ZENOH_CONFIG.relative_to(REPO_ROOT)})",
    )
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="where the router is, e.g. tcp/192.168.1.10:7447 (repeatable; default: the Zenoh"
        " config's, tcp/127.0.0.1:7447)",
    )
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="an endpoint to listen on, e.g. tcp/192.168.1.10:7447 (repeatable; default: the"
        " Zenoh config's; the router's is tcp/127.0.0.1:7447)",
    )
    p.add_argument(
        "--log-level",
        default="INFO",
        choices=["DEBUG", "INFO", "WARNING", "ERROR"],
        help="least severe log messages shown (default: %(default)s)",
    )
    p.add_argument(
        "--check",
        action="store_true",
        help="check the configuration (files, --set keys and values) and exit: 0 if good",
    )
    return p


@dataclass
class Settings:
    chair_id: str
    chair: ChairProfile
    bus: BusConfig
    options: dict[str, Any]
    param_sets: dict[str, Any]
    config: Document | None = None  # the --config file, with its lines


ParamsSource = Params | Callable[[ChairProfile], Params]
FILE_KEYS = ("params", "chair_id", "chair", "zenoh", "connect", "listen")


class ServiceFile(Strict):
    """A service's `--config` file: these keys, plus the service's own options."""

    model_config = ConfigDict(extra="allow")
    chair_id: str | None = Field(None, description="chair id in every key (default chair0)")
    chair: str | None = Field(None, description="chair profile file")
    zenoh: str | None = Field(None, description="Zenoh config file")
    connect: list[str] | None = Field(None, description="Zenoh endpoints to connect to")
    listen: list[str] | None = Field(None, description="Zenoh endpoints to listen on")
    params: dict[str, Any] | None = Field(None, description="run-time parameters by name")


def service_file(doc: Document, options: set[str]) -> dict[str, Any]:
    """A `--config` file's keys, checked: the common ones typed, others must be options."""
    if doc.data is None:
        return {}
    if not isinstance(doc.data, dict):
        raise doc.error((), "expected a mapping at the top level")
    known = [*FILE_KEYS, *sorted(options)]
    for k in doc.data:
        if k not in known:
            raise doc.error(
                (k,), f"unknown key{did_you_mean(str(k), known)} (known: {', '.join(known)})"
            )
    validate(ServiceFile, doc)
    return dict(doc.data)


def resolve(
    args: argparse.Namespace,
    params_source: ParamsSource,
    defaults: dict[str, Any] | None = None,
) -> tuple[Settings, Params]:
    """Merge config file, --set and flags (later wins) and validate everything once."""
    sets = parse_sets(args.set)
    chair_sets = {k[len("chair.") :]: v for k, v in sets.items() if k.startswith("chair.")}
    options: dict[str, Any] = dict(defaults or {})
    doc = read_yaml(args.config) if args.config else None
    file_cfg = service_file(doc, set(options)) if doc else {}
    chair = load_chair(args.chair or file_cfg.get("chair"), chair_sets)
    params = params_source if isinstance(params_source, Params) else params_source(chair)
    params.bind(chair)  # the chair profile's limits apply to every later change too
    fields = set(params.as_dict())
    param_sets: dict[str, Any] = dict(file_cfg.get("params") or {})
    if doc is not None:
        for k in param_sets:
            if k not in fields:
                raise doc.error(
                    ("params", k),
                    f"unknown parameter{did_you_mean(k, fields)} (known: {', '.join(sorted(fields))})",
                )
    options.update({k: v for k, v in file_cfg.items() if k not in FILE_KEYS})
    for k, v in sets.items():
        if k.startswith("chair."):
            continue
        if k in fields:
            param_sets[k] = v
        elif k in options or k in ("chair_id",):
            options[k] = v
        else:
            known = sorted(fields | set(options))
            raise ConfigError(
                f"--set {k}: unknown key{did_you_mean(k, known)} (parameters and options: "
                f"{', '.join(known) or 'none'}; chair.* for the chair profile)"
            )
    params.update(param_sets)
    chair_id = (
        args.chair_id
        or options.pop("chair_id", None)
        or file_cfg.get("chair_id")
        or DEFAULT_CHAIR_ID
    )
    bus = BusConfig(
        chair_id=str(chair_id),
        zenoh_config=Path(args.zenoh or file_cfg.get("zenoh") or DEFAULT_ZENOH_CONFIG),
        connect=tuple(args.connect or file_cfg.get("connect") or ()),
        listen=tuple(args.listen or file_cfg.get("listen") or ()),
    )
    return Settings(str(chair_id), chair, bus, options, param_sets, doc), params


STOP_GRACE_S = 1.5  # every process ends within 2 s of SIGINT/SIGTERM, whatever hangs


def _force_exit(name: str) -> None:
    sys.stderr.write(
        f"{name}: did not stop within {STOP_GRACE_S:.0f} s of the signal; exiting now\n"
    )
    sys.stderr.flush()
    os._exit(0)


def install_signal_handlers(stop: threading.Event, name: str = "service") -> None:
    """SIGINT/SIGTERM ask the loop to stop; should closing hang (a session whose router is
    gone, say), a timer ends the process after STOP_GRACE_S so nothing is left behind."""

    def handler(signum: int, _frame: object) -> None:
        if not stop.is_set():
            t = threading.Timer(STOP_GRACE_S, _force_exit, args=(name,))
            t.daemon = True
            t.start()
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def settings_help(params: ParamsSource, options: dict[str, Any] | None) -> str:
    """The epilog of a service's --help: its parameters and options with their defaults."""
    if not isinstance(params, Params):
        try:
            params = params(load_chair())
        except ConfigError:
            return ""
    values = {**params.as_dict(), **{k: v for k, v in (options or {}).items()}}
    if not values:
        return "This service has no parameters."
    width = max(len(k) for k in values)
    lines = ["parameters and options (--set KEY=VALUE; default shown):"]
    lines += [
        f"  {k:<{width}}  {f'{v:.6g}' if isinstance(v, float) else json.dumps(v)}"
        for k, v in values.items()
    ]
    lines.append("A running service's are read and set with `forcefield params <service>`.")
    return "\n".join(lines)


def run_service(
    name: str,
    main: Callable[[ServiceContext], None],
    params: ParamsSource,
    argv: list[str] | None = None,
    description: str = "",
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None,
    options: dict[str, Any] | None = None,
    check: Callable[[Settings, Params], None] | None = None,
) -> int:
    """Parse, validate, join the bus, run `main(ctx)`, close cleanly. Returns the exit code.

    `check(settings, params)` validates what the service reads at start (a scenario, a
    devices profile), so that `--check` and `forcefield up` refuse it before anything runs.
    """
    parser = common_parser(name, description, settings_help(params, options))
    if add_arguments:
        add_arguments(parser)
    args = parser.parse_args(argv)
    if args.check:
        try:
            settings, params = resolve(args, params, options)
            if check:
                check(settings, params)
        except ConfigError as exc:
            print(f"forcefield {name}: {exc}", file=sys.stderr)
            return 2
        return 0
    stop = threading.Event()
    install_signal_handlers(stop, name)
    log = setup_logging(name, args.chair_id or DEFAULT_CHAIR_ID, args.log_level)
    try:
        settings, params = resolve(args, params, options)
        if check:
            check(settings, params)
    except ConfigError as exc:
        log.error("bad configuration: %s", exc)
        return 2
    log = logging.getLogger(f"{name}[{settings.chair_id}]")
    bus = Bus(name, settings.bus, params, log, stop=stop)
    log.info(
        "%s starting: chair %s, profile %s (%s), zenoh %s",
        name,
        settings.chair_id,
        settings.chair.name,
        settings.chair.source,
        settings.bus.endpoints(),
    )
    t0 = time.monotonic()
    try:
        with bus:
            ctx = ServiceContext(
                name,
                settings.chair_id,
                settings.chair,
                params,
                bus,
                log,
                settings.options,
                args,
                stop,
            )
            main(ctx)
    except ConfigError as exc:
        log.error("bad configuration: %s", exc)
        return 2
    except (OwnershipError, DeviceBusy) as exc:
        log.error("%s", exc)
        return 3
    except zenoh.ZError as exc:
        log.error("zenoh: %s (%s)", zenoh_error_text(exc), settings.bus.endpoints())
        return 1
    except Stopped:
        log.info("%s stopped before it reached the router", name)
        return 0
    except KeyboardInterrupt:
        pass
    log.info("%s stopped after %.1f s", name, time.monotonic() - t0)
    return 0


@dataclass
class NoParams(Params):
    """For services without run-time parameters."""
