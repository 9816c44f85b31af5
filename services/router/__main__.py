"""`forcefield router`: the Zenoh router every service connects to by default.

Router mode in a Python process (the same core as zenohd), listening on the endpoints
of `deploy/zenoh/router.json5` (loopback only) unless `--listen` says otherwise.
"""

from __future__ import annotations

import argparse
import sys

from shared.bus import ROUTER_ZENOH_CONFIG
from shared.schema import shown
from shared.service import NoParams, ServiceContext, run_service


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.set_defaults(zenoh=ROUTER_ZENOH_CONFIG)
    for action in p._actions:
        if action.dest == "zenoh":
            action.help = f"Zenoh config file (default: {shown(ROUTER_ZENOH_CONFIG)})"


def serve(ctx: ServiceContext) -> None:
    while not ctx.stopping:
        ctx.bus.poll(0.1)


def main(argv: list[str] | None = None) -> int:
    return run_service("router", serve, NoParams(), argv, __doc__, add_arguments)


if __name__ == "__main__":
    sys.exit(main())
