"""Imports flow one way: `shared` at the bottom, `services` on it, `tools` on top.

- `shared/` imports nothing from `services/` or `tools/`;
- a service (`services/<name>/`) imports `shared` and itself, never another service or a tool;
- `tools/` may import both; nothing below imports `tools`.

Read from every module's syntax tree (`ast`): `import x`, `from x import y`, relative
imports and `importlib.import_module("x")` with a literal name, wherever they stand
(a function-local import counts as much as one at the top).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("shared", "services", "tools")


@dataclass(frozen=True)
class Import:
    path: Path  # the importing file, relative to the repository
    line: int
    target: str  # the module imported, absolute ("services.sim.raycast")


def module_name(path: Path) -> str:
    parts = list(path.with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(rel: Path, text: str) -> list[Import]:
    """Every import in the module at `rel` (a path relative to the repository)."""
    tree = ast.parse(text, filename=str(rel))
    package = module_name(rel).split(".")
    if rel.name != "__init__.py":
        package = package[:-1]
    found: list[Import] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [Import(rel, node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if node.module is None or node.level:
                found += [Import(rel, node.lineno, f"{target}.{a.name}") for a in node.names]
            else:
                found.append(Import(rel, node.lineno, target))
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute | ast.Name)
            and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            found.append(Import(rel, node.lineno, node.args[0].value))
    return found


def violation(imp: Import) -> str | None:
    """Why this import runs the wrong way, or None when it runs downward (or sideways
    within one service)."""
    src = module_name(imp.path).split(".")
    dst = imp.target.split(".")
    if dst[0] not in PACKAGES:
        return None
    if src[0] == "shared" and dst[0] != "shared":
        return f"shared/ must not import {dst[0]}/"
    if src[0] == "services":
        if dst[0] == "tools":
            return "a service must not import the tools"
        if dst[0] == "services" and len(dst) > 1 and (len(src) < 2 or dst[1] != src[1]):
            return f"service {src[1]!r} must not import another service ({dst[1]!r})"
    return None


def all_modules() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def test_every_import_runs_downward() -> None:
    wrong = [
        f"{imp.path}:{imp.line}: imports {imp.target} ({why})"
        for path in all_modules()
        for imp in imports_of(path.relative_to(ROOT), path.read_text())
        if (why := violation(imp))
    ]
    assert not wrong, "imports that run the wrong way:\n" + "\n".join(wrong)


def test_the_checker_sees_wrong_imports() -> None:
    """The rule itself: each kind of wrong import is named, the right ones pass."""
    cases = {
        ("shared/x.py", "services.sim.raycast"): "shared/ must not import services/",
        ("shared/x.py", "tools.trial"): "shared/ must not import tools/",
        ("services/sim/x.py", "services.arbiter.dlaff"): "must not import another service",
        ("services/sim/x.py", "tools.lockstep"): "a service must not import the tools",
        ("services/sim/x.py", "services.sim.raycast"): None,
        ("services/sim/x.py", "shared.scenario"): None,
        ("tools/x.py", "services.sim.raycast"): None,
        ("shared/x.py", "numpy"): None,
    }
    for (path, target), expected in cases.items():
        why = violation(Import(Path(path), 1, target))
        if expected is None:
            assert why is None, (path, target, why)
        else:
            assert why is not None and expected in why, (path, target, why)


@pytest.mark.parametrize(
    "source, target",
    [
        ("from services.sim import raycast\n", "services.sim"),
        ("def f():\n    from ..sim.raycast import Raycaster\n", "services.sim.raycast.Raycaster"),
        (
            "import importlib\nimportlib.import_module('services.sim.physics')\n",
            "services.sim.physics",
        ),
        ("from . import core\n", "services.arbiter.core"),
    ],
)
def test_imports_are_read_in_every_form(source: str, target: str) -> None:
    found = imports_of(Path("services/arbiter/probe.py"), source)
    assert target in [i.target for i in found]
