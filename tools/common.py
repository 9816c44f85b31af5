"""What the command-line tools share: joining the bus as a plain client."""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import zenoh

from shared.bus import (
    DEFAULT_CHAIR_ID,
    DEFAULT_ZENOH_CONFIG,
    BusConfig,
    identity_key,
    key,
    open_session,
    zenoh_error_text,
)
from shared.config import REPO_ROOT


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--chair-id",
        default=DEFAULT_CHAIR_ID,
        metavar="ID",
        help="the chair's name on the network (default: %(default)s)",
    )
    p.add_argument(
        "--zenoh",
        type=Path,
        default=DEFAULT_ZENOH_CONFIG,
        metavar="FILE",
        help=f"Zenoh config file (default: {DEFAULT_ZENOH_CONFIG.relative_to(REPO_ROOT)})",
    )
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="where the router is (default: the Zenoh config's, tcp/127.0.0.1:7447)",
    )


def bus_config(args: argparse.Namespace) -> BusConfig:
    return BusConfig(chair_id=args.chair_id, zenoh_config=args.zenoh, connect=tuple(args.connect))


TOOL_CONNECT_S = 3.0
START_WAIT_S = 30.0


def tool_session(args: argparse.Namespace) -> zenoh.Session:
    """A client session that gives up after TOOL_CONNECT_S instead of waiting for a router
    that is not there, in bounded attempts so that Ctrl-C is honoured at once."""
    conf = bus_config(args).zenoh()
    conf.insert_json5("connect/timeout_ms", "-1")
    return open_session(conf, give_up_s=TOOL_CONNECT_S)


def unreachable(args: argparse.Namespace, exc: BaseException) -> str:
    """ "cannot reach the router at <endpoint>: <why>", without the library's source paths."""
    where = ", ".join(bus_config(args).connect_endpoints()) or "the configured endpoint"
    return f"cannot reach the router at {where}: {zenoh_error_text(exc)}"


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ask_all(
    session: zenoh.Session, key_expr: str, timeout: float, payload: str | None = None
) -> list[zenoh.Reply]:
    """A query every matching queryable answers (a default, best-matching query may reach
    only one of several), with no reply merged away."""
    return list(
        session.get(
            key_expr,
            payload=payload,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=timeout,
        )
    )


class ReplyRefused(Exception):
    """A reply on a service's params or stats key that cannot be trusted; says why."""


def replier(reply: zenoh.Reply) -> str:
    """The session (Zenoh id) that sent `reply`, '' when Zenoh does not say."""
    rid = reply.replier_id
    return str(rid.zid) if rid is not None else ""


def identities(session: zenoh.Session, chair_id: str, timeout: float = 1.0) -> dict[str, set[str]]:
    """{service: the sessions holding its identity token alive/<service>/<zid>}."""
    out: dict[str, set[str]] = {}
    for r in session.liveliness().get(identity_key(chair_id), timeout=timeout):
        if r.ok is not None:
            service, zid = str(r.ok.key_expr).split("/")[-2:]
            out.setdefault(service, set()).add(zid)
    return out


def the_one_holder(service: str, holders: set[str]) -> str:
    """The session that is `service`; ReplyRefused unless exactly one claims it."""
    if not holders:
        raise ReplyRefused(
            f"no session holds {service}'s identity token (alive/{service}/<zid>):"
            f" {service} is not running, or what answers is not {service}"
        )
    if len(holders) > 1:
        raise ReplyRefused(
            f"{len(holders)} sessions claim to be {service} ({', '.join(sorted(holders))}):"
            " a second stack with this chair id, or a spoof; refusing to talk to either"
        )
    return next(iter(holders))


def check_replies(service: str, kind: str, replies: list[zenoh.Reply], owner: str) -> zenoh.Reply:
    """The one reply from `owner`; ReplyRefused when several sessions answered or the
    answer comes from a session other than the one holding the service's identity."""
    senders = sorted({replier(r) for r in replies})
    if len(senders) > 1:
        raise ReplyRefused(
            f"{len(senders)} sessions answered on {kind}/{service} ({', '.join(senders)});"
            f" only {service} itself may: refusing every answer"
        )
    if senders != [owner]:
        who = senders[0] or "a session Zenoh does not name (no replier_id)"
        raise ReplyRefused(
            f"the answer on {kind}/{service} comes from {who}, not from the session that"
            f" holds {service}'s identity token ({owner}): refusing it"
        )
    if len(replies) > 1:
        raise ReplyRefused(f"{service} answered {len(replies)} times on {kind}/{service}")
    return replies[0]


def ask_service(
    session: zenoh.Session,
    chair_id: str,
    kind: str,
    service: str,
    payload: str | None = None,
    timeout: float = 2.0,
) -> zenoh.Reply | None:
    """Ask `service`'s own `kind` ('params' or 'stats') queryable; None when it does not
    answer. Every answer is collected: more than one replier, or one that is not the
    session holding `service`'s identity token, raises ReplyRefused. A change (payload)
    is sent only once exactly one session is `service`."""
    owner = the_one_holder(service, identities(session, chair_id).get(service, set()))
    replies = ask_all(session, key(chair_id, f"{kind}/{service}"), timeout, payload)
    return check_replies(service, kind, replies, owner) if replies else None


def terminate(procs: Iterable[subprocess.Popen], timeout: float = 3.0) -> None:
    """SIGTERM every process still running, in the given order, then wait; SIGKILL what
    has not ended after `timeout` s."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


class Procs:
    """Real processes for one tool run (bench, bus trials), all stopped at the end."""

    def __init__(self, chair_id: str, endpoint: str) -> None:
        self.chair_id, self.endpoint = chair_id, endpoint
        self.procs: list[subprocess.Popen] = []

    def service(self, name: str, *args: str, chair_id: str | None = None) -> None:
        """A forcefield service under this run's chair id (or `chair_id`)."""
        where = ["--listen" if name == "router" else "--connect", self.endpoint]
        self.procs.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "tools.cli",
                    name,
                    "--chair-id",
                    chair_id or self.chair_id,
                    *where,
                    "--log-level",
                    "WARNING",
                    *args,
                ],
                cwd=REPO_ROOT,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
            )
        )

    def relay(self, source: str, target: str) -> None:
        self.module("tools.relay", source, target, "--connect", self.endpoint)

    def module(self, module: str, *args: str) -> subprocess.Popen:
        """`python -m module args` (a tool's helper process), stopped with the others."""
        proc = subprocess.Popen(
            [sys.executable, "-m", module, *args], cwd=REPO_ROOT, start_new_session=True
        )
        self.procs.append(proc)
        return proc

    def close(self) -> None:
        terminate(reversed(self.procs), timeout=5.0)

    def __enter__(self) -> Procs:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_client(endpoint: str) -> zenoh.Session:
    """A client of the tool's own router: waits for it (it is starting), in bounded
    attempts so that Ctrl-C is honoured at once; gives up after START_WAIT_S."""
    return open_session(BusConfig(connect=(endpoint,)).zenoh(), give_up_s=START_WAIT_S)


def wait_alive(s: zenoh.Session, chair_id: str, names: set[str], timeout: float = 20) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        alive = {
            str(r.ok.key_expr).rsplit("/", 1)[-1]
            for r in s.liveliness().get(key(chair_id, "alive/*"), timeout=1.0)
            if r.ok
        }
        if names <= alive:
            return
        time.sleep(0.1)
    raise RuntimeError(f"bench: services not up: {names}")


def tidy(value: Any) -> Any:  # noqa: ANN401
    """Floats without binary noise (1.6320000000000001 -> 1.632), in nested data too."""
    if isinstance(value, float):
        return float(f"{value:.12g}")
    if isinstance(value, dict):
        return {k: tidy(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [tidy(v) for v in value]
    return value


def plural(n: int, word: str, words: str | None = None) -> str:
    """`1 collision`, `0 collisions`, `2 runs`."""
    return f"{n} {word if n == 1 else (words or word + 's')}"


def mean_sd(mean: float | None, sd: float | None, digits: int = 1, unit: str = "") -> str:
    """`22.0 ± 24.4 s`, rounded to what the figure means; `-` when there is none."""
    if mean is None:
        return "-"
    text = f"{mean:.{digits}f}" + (f" ± {sd:.{digits}f}" if sd is not None else "")
    return text + (f" {unit}" if unit else "")


def save_figure(fig: Any, path: Path) -> Path:
    """Write a matplotlib figure (its folder made first) and let it go: pyplot keeps every
    figure it made open until closed, which a sweep of many pictures would pile up."""
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
