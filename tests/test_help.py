"""Every command's --help in users' words: each option says what it does, its choices and
its default; `forcefield --version` answers."""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

import pytest

from shared.config import REPO_ROOT
from tests.procs import forcefield
from tools.cli import COMMANDS


class _Captured(Exception):  # noqa: N818
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self.parser = parser


def _parser_of(command: str, monkeypatch: pytest.MonkeyPatch) -> argparse.ArgumentParser:
    """The parser a command builds, caught as it starts to parse."""

    def catch(self: argparse.ArgumentParser, *_a: object, **_k: object) -> None:
        raise _Captured(self)

    for name in ("parse_args", "parse_intermixed_args", "parse_known_args"):
        monkeypatch.setattr(argparse.ArgumentParser, name, catch)
    module = importlib.import_module(COMMANDS[command][0])
    with pytest.raises(_Captured) as got:
        module.main(["--help"])  # caught before it prints; --help passes ros2's extra check
    return got.value.parser


def _shown(value: object) -> list[str]:
    text = str(value)
    forms = [text, f"{value:g}" if isinstance(value, float) else text]
    if isinstance(value, Path) and value.is_absolute():
        forms.append(str(value.relative_to(REPO_ROOT)))
    return forms


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_option_says_what_it_does_its_choices_and_its_default(
    command: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    parser = _parser_of(command, monkeypatch)
    text = parser.format_help()
    assert "brief" not in text.lower(), f"{command}: --help speaks of the brief"
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction | argparse._VersionAction):
            continue
        name = "/".join(action.option_strings) or action.dest
        assert action.help and action.help != argparse.SUPPRESS, f"{command} {name}: no help"
        helptext = parser._get_formatter()._expand_help(action)
        shown = helptext + " " + (str(action.metavar) if action.metavar else "")
        for choice in action.choices or ():
            assert str(choice) in shown or str(choice) in text, f"{command} {name}: {choice}"
        default = action.default
        if action.option_strings and default not in (None, False, [], "", argparse.SUPPRESS):
            assert "default" in helptext, f"{command} {name}: default {default!r} not shown"
            assert any(f in helptext for f in _shown(default)), (
                f"{command} {name}: default {default!r} not in {helptext!r}"
            )


def test_version_and_a_misspelt_command() -> None:
    r = forcefield("--version")
    assert (
        r.returncode == 0
        and r.stdout.startswith("forcefield ")
        and r.stdout.split()[1][0].isdigit()
    )
    r = forcefield("tral")
    assert r.returncode == 2 and "unknown command 'tral' (did you mean 'trial'?)" in r.stderr


def test_a_service_lists_its_parameters_with_their_defaults() -> None:
    r = forcefield("arbiter", "--help")
    assert r.returncode == 0
    assert "parameters and options (--set KEY=VALUE" in r.stdout
    assert 'mode                "dlaff3d"' in r.stdout
