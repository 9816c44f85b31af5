"""What the command-line tools share: joining the bus as a plain client."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from shared.bus import DEFAULT_CHAIR_ID, DEFAULT_ZENOH_CONFIG, BusConfig


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--chair-id", default=DEFAULT_CHAIR_ID, help="chair id (default chair0)")
    p.add_argument("--zenoh", type=Path, default=DEFAULT_ZENOH_CONFIG, help="Zenoh config file")
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="router endpoint (default from the Zenoh config: tcp/127.0.0.1:7447)",
    )


def bus_config(args: argparse.Namespace) -> BusConfig:
    return BusConfig(chair_id=args.chair_id, zenoh_config=args.zenoh, connect=tuple(args.connect))


def tool_zenoh_config(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """A client config that fails fast instead of waiting for a router that is not there."""
    conf = bus_config(args).zenoh()
    conf.insert_json5("connect/timeout_ms", json.dumps(3000))
    return conf
