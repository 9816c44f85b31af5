"""`forcefield params <service> [key=value ...]`: read or set a running service's parameters.

Prints the service's parameters as JSON on stdout. A refused value prints the service's
error on stderr and exits 1; no reply (service not running) exits 1 too, and so does an
answer that cannot be trusted: from more than one session, or from a session other than
the one holding the service's identity token (`alive/<service>/<zid>`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys

import zenoh

from shared.config import ConfigError, parse_sets
from tools.common import (
    ReplyRefused,
    add_bus_arguments,
    ask_service,
    tidy,
    tool_session,
    unreachable,
)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="forcefield params", description=__doc__)
    p.add_argument("service", help="a running service: arbiter, motor, sim, perception, ...")
    p.add_argument("sets", nargs="*", metavar="key=value", help="parameters to set (none: read)")
    p.add_argument(
        "--timeout",
        type=float,
        default=2.0,
        metavar="SECONDS",
        help="how long to wait for the service's answer (default: %(default)s)",
    )
    add_bus_arguments(p)
    args = p.parse_intermixed_args(argv)
    try:
        changes = parse_sets(args.sets)
    except ConfigError as exc:
        print(f"forcefield params: {exc}", file=sys.stderr)
        return 2
    payload = json.dumps(changes) if changes else None
    try:
        session = tool_session(args)
    except ConfigError as exc:
        print(f"forcefield params: {exc}", file=sys.stderr)
        return 2
    except zenoh.ZError as exc:
        print(f"forcefield params: {unreachable(args, exc)}", file=sys.stderr)
        return 1
    with session:
        try:
            rep = ask_service(session, args.chair_id, "params", args.service, payload, args.timeout)
        except ReplyRefused as exc:
            print(f"forcefield params: {exc}", file=sys.stderr)
            return 1
    if rep is None:
        print(
            f"forcefield params: no reply from {args.service!r} on chair {args.chair_id}"
            f" within {args.timeout} s (is it running? see `forcefield status`)",
            file=sys.stderr,
        )
        return 1
    if rep.ok is not None:
        print(json.dumps(tidy(json.loads(rep.ok.payload.to_bytes())), indent=2, sort_keys=True))
        return 0
    body = rep.err.payload.to_bytes().decode(errors="replace")
    with contextlib.suppress(json.JSONDecodeError, AttributeError):
        body = json.loads(body).get("error", body)
    print(f"forcefield params: {args.service} refused: {body}", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
