"""`forcefield schema`: the JSON Schemas of the files people write, for editors.

An editor with a YAML language server (VS Code's YAML extension, Neovim, Emacs' lsp-mode)
checks a scenario or a profile as it is typed, given a first line such as
`# yaml-language-server: $schema=../docs/schemas/scenario.schema.json`
(docs/schemas/README.md). The schemas are made from the same models that check the files
at load time; `forcefield schema --write` rewrites docs/schemas/ from them.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from shared.config import REPO_ROOT
from shared.schema import json_schema

SCHEMA_DIR = REPO_ROOT / "docs" / "schemas"


def _scenario() -> dict[str, Any]:
    from shared.scenario import ScenarioSpec

    return json_schema(ScenarioSpec, "forcefield scenario", "A course: scenarios/*.yaml")


def _chair() -> dict[str, Any]:
    from shared.config import ChairSpec

    return json_schema(ChairSpec, "forcefield chair profile", "A chair: deploy/chairs/*.yaml")


def _stack() -> dict[str, Any]:
    from tools.up import StackProfile

    return json_schema(
        StackProfile,
        "forcefield stack profile",
        "What `forcefield up` starts: deploy/stacks/*.yaml",
    )


def _devices() -> dict[str, Any]:
    from services.sensors.__main__ import DevicesProfile

    return json_schema(
        DevicesProfile,
        "forcefield devices profile",
        "The chair computer's sensors: deploy/devices/*.yaml",
    )


def _ros2() -> dict[str, Any]:
    """`forcefield ros2 --config FILE`: the service file's keys and the bridge's options,
    typed by their defaults (core.BridgeSettings checks the values at start)."""
    from pydantic import Field, create_model

    from services.ros2.core import OPTIONS
    from shared.schema import Strict
    from shared.service import ServiceFile

    fields: dict[str, Any] = {
        k: (type(v) | None, Field(None, description=f"default: {v!r}")) for k, v in OPTIONS.items()
    }
    model = create_model("Ros2Settings", __base__=Strict, **fields)
    common = {k: (f.annotation, f) for k, f in ServiceFile.model_fields.items()}
    model = create_model("Ros2Settings", __base__=model, **common)
    return json_schema(
        model,
        "forcefield ros2 settings",
        "ROS 2 topics in place of the sensors, for `forcefield ros2 --config`: deploy/devices/ros2.yaml",
    )


SCHEMAS: dict[str, Callable[[], dict[str, Any]]] = {
    "scenario": _scenario,
    "chair": _chair,
    "stack": _stack,
    "devices": _devices,
    "ros2": _ros2,
}


def text(name: str) -> str:
    return json.dumps(SCHEMAS[name](), indent=2, sort_keys=False) + "\n"


def path_of(name: str) -> Path:
    return SCHEMA_DIR / f"{name}.schema.json"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="forcefield schema",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "kind",
        nargs="?",
        choices=list(SCHEMAS),
        help="which file format to print (default: all, with --write)",
    )
    p.add_argument(
        "--write", action="store_true", help=f"write them into {SCHEMA_DIR.relative_to(REPO_ROOT)}/"
    )
    args = p.parse_args(argv)
    if args.write:
        SCHEMA_DIR.mkdir(parents=True, exist_ok=True)
        for name in [args.kind] if args.kind else SCHEMAS:
            path_of(name).write_text(text(name))
            print(f"wrote {path_of(name).relative_to(REPO_ROOT)}", file=sys.stderr)
        return 0
    if not args.kind:
        p.error("name a kind (scenario, chair, stack, devices) or give --write")
    sys.stdout.write(text(args.kind))
    return 0


if __name__ == "__main__":
    sys.exit(main())
