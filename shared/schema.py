"""What people write (scenarios, chair, stack and device profiles), checked against declared schemas.

A file is read as YAML with the line of every key and item (PyYAML's composed nodes), then
validated by a pydantic model that refuses unknown keys. Every problem becomes one line of
a ConfigError, `<file>:<line>: <key>: <what is wrong>`, in the form editors and compilers
use, with the nearest valid name for a misspelt key or choice. The same models give the
JSON Schemas in docs/schemas/, with which an editor checks a file as it is typed.

Checks that span fields (the paper's eq. 19 bound, bands in order, points inside the world)
live in the models' after-validators and raise `Problem(path, message)`, so they name the
key and its line like any other error.
"""

from __future__ import annotations

import difflib
import json
import types
import typing
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, TypeVar

import pydantic
import yaml
from pydantic import BaseModel, ConfigDict, Field

Path_ = tuple[str | int, ...]
M = TypeVar("M", bound=BaseModel)
MAX_ERRORS = 8
MAX_DEPTH = 50  # deeper than any file of ours: a YAML alias loop, or junk


class ConfigError(ValueError):
    """A configuration value is missing, malformed or out of bounds; the message says where."""


class Problem(Exception):  # noqa: N818 - not a ValueError on purpose: pydantic lets it through
    """A check across fields failed at `path` (absolute in the document)."""

    def __init__(self, path: Sequence[str | int], message: str) -> None:
        super().__init__(message)
        self.path = tuple(path)
        self.message = message


class Strict(BaseModel):
    """Base of every file model: unknown keys refused, no NaN or inf, values immutable."""

    model_config = ConfigDict(
        extra="forbid", strict=True, allow_inf_nan=False, frozen=True, defer_build=True
    )


# Shapes people type, with the wording errors use ("expected [x, y], got ...").
Finite = float
Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Probability = Annotated[float, Field(ge=0, le=1)]
PositiveInt = Annotated[int, Field(gt=0)]
Point = Annotated[tuple[float, float], Field(description="[x, y] in metres")]
Band = Annotated[tuple[float, float], Field(description="[bottom, top] in metres")]
Span = Annotated[tuple[float, float], Field(description="[low, high]")]
Triple = Annotated[tuple[float, float, float], Field(description="three numbers")]
Polygon = Annotated[
    list[tuple[float, float]],
    Field(min_length=3, description="a polygon: at least 3 [x, y] points, in metres"),
]


def nearest(name: str, known: Iterable[str]) -> str | None:
    """The known name closest to a misspelt one, if any is close."""
    hits = difflib.get_close_matches(str(name), list(known), n=1, cutoff=0.6)
    return hits[0] if hits else None


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """' (did you mean 'x'?)' or ''."""
    hit = nearest(name, known)
    return f" (did you mean {hit!r}?)" if hit else ""


@dataclass
class Document:
    """Parsed YAML with the 1-based line of each key path (none for data built in code)."""

    data: Any
    source: str
    lines: dict[Path_, int] = field(default_factory=dict)
    overridden: dict[Path_, str] = field(default_factory=dict)  # path -> the --set item

    def line(self, path: Sequence[str | int]) -> int | None:
        path = tuple(path)
        while True:
            if path in self.lines:
                return self.lines[path]
            if not path:
                return None
            path = path[:-1]

    def where(self, path: Sequence[str | int]) -> str:
        """`file:line: key.path` (the line of the key, or of the nearest enclosing one);
        for a value given on the command line, `--set ...` instead of the line."""
        path = tuple(path)
        given = [v for k, v in self.overridden.items() if path[: len(k)] == k]
        line = self.line(path)
        if given:
            head = f"{self.source} ({given[-1]})"
        else:
            head = f"{self.source}:{line}" if line else self.source
        name = render(path, self.data)
        return f"{head}: {name}" if name else head

    def error(self, path: Sequence[str | int], message: str) -> ConfigError:
        return ConfigError(f"{self.where(path)}: {message}")


def render(path: Sequence[str | int], data: Any) -> str:
    """`layers[0] (legs).l`: list items are named by their `name` where they have one."""
    out = ""
    node = data
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
            item = node[part] if isinstance(node, list) and -len(node) <= part < len(node) else None
            name = item.get("name") if isinstance(item, dict) else None
            if isinstance(name, str) and name:
                out += f" ({name})"
            node = item
        else:
            out += ("." if out else "") + str(part)
            node = node.get(part) if isinstance(node, dict) else None
    return out


def _lines(
    node: yaml.Node, path: Path_, out: dict[Path_, int], inside: frozenset[int] = frozenset()
) -> None:
    """The line of every key and item below `node` (an alias loop is not followed)."""
    if id(node) in inside or len(path) > MAX_DEPTH:
        return
    inside = inside | {id(node)}
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            sub = (*path, str(key_node.value))
            out.setdefault(sub, key_node.start_mark.line + 1)
            _lines(value_node, sub, out, inside)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            out.setdefault((*path, i), item.start_mark.line + 1)
            _lines(item, (*path, i), out, inside)


def parse_yaml(text: str, source: str) -> Document:
    """YAML text to a Document that knows each key's line; a syntax error names file and line."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f"{source}:{mark.line + 1}" if mark is not None else source
        what = getattr(exc, "problem", None) or str(exc)
        context, cmark = getattr(exc, "context", None), getattr(exc, "context_mark", None)
        if context and cmark is not None:
            what += f" ({context} from line {cmark.line + 1})"
        raise ConfigError(f"{at}: not valid YAML: {what}") from None
    finally:
        loader.dispose()
    lines: dict[Path_, int] = {}
    if node is not None:
        lines[()] = node.start_mark.line + 1
        _lines(node, (), lines)
    return Document(data, source, lines)


def shown(path: str | Path) -> str:
    """A path as people would type it here: relative to the working folder when inside it."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve())) if p.is_absolute() else str(p)
    except ValueError:
        return str(p)


def read_yaml(path: str | Path) -> Document:
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"{shown(p)}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{shown(p)}: not a text file ({exc.reason})") from None
    return parse_yaml(text, shown(p))


def get(data: Any, path: Sequence[str | int]) -> Any:
    for part in path:
        try:
            data = data[part]
        except (KeyError, IndexError, TypeError):
            return None
    return data


def _unwrap(tp: Any) -> Any:
    """Strip Annotated, Optional and unions down to the one model or container type."""
    while True:
        origin = typing.get_origin(tp)
        if origin is Annotated:
            tp = typing.get_args(tp)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            models = [a for a in args if isinstance(a, type) and issubclass(a, BaseModel)]
            tp = models[0] if models else args[0]
        else:
            return tp


def _step(tp: Any, part: str | int) -> tuple[Any, pydantic.fields.FieldInfo | None]:
    tp = _unwrap(tp)
    if isinstance(part, int):
        args = typing.get_args(tp)
        origin = typing.get_origin(tp)
        if origin is tuple and args:
            return (args[min(part, len(args) - 1)] if args[-1] is not Ellipsis else args[0]), None
        if origin in (list, Sequence) and args:
            return args[0], None
        return None, None
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        f = tp.model_fields.get(str(part))
        if f is None:
            for info in tp.model_fields.values():
                if info.alias == part:
                    f = info
        return (f.annotation if f else None), f
    if typing.get_origin(tp) is dict:
        return typing.get_args(tp)[1], None
    return None, None


def _type_description(tp: Any) -> str:
    """The description inside an Annotated type, looking through Optional."""
    for meta in getattr(tp, "__metadata__", ()):
        d = getattr(meta, "description", None)
        if d:
            return str(d)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            d = _type_description(arg)
            if d:
                return d
    return ""


def _described(model: type[BaseModel], loc: Sequence[str | int]) -> tuple[Any, str]:
    """The type at `loc` in `model` and the description of the nearest described field."""
    tp: Any = model
    desc = ""
    for part in loc:
        tp, info = _step(tp, part)
        if info is not None:
            desc = info.description or _type_description(tp)
        elif not isinstance(part, int):
            desc = ""
        if tp is None:
            break
    return tp, desc


def known_keys(model: type[BaseModel], loc: Sequence[str | int]) -> list[str]:
    tp, _ = _described(model, loc)
    tp = _unwrap(tp) if tp is not None else None
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [f.alias or n for n, f in tp.model_fields.items()]
    return []


def _message(model: type[BaseModel], err: dict[str, Any]) -> str:
    kind, loc = err["type"], tuple(err["loc"])
    got = err.get("input")
    ctx = err.get("ctx") or {}
    _, desc = _described(model, loc)
    if kind == "extra_forbidden":
        known = known_keys(model, loc[:-1])
        return f"unknown key{did_you_mean(str(loc[-1]), known)} (known: {', '.join(known)})"
    if kind == "missing":
        return "missing" + (f" ({desc})" if desc else "")
    if kind in ("float_type", "float_parsing", "finite_number"):
        return f"expected a finite number, got {got!r}"
    if kind in ("int_type", "int_parsing", "int_from_float"):
        return f"expected a whole number, got {got!r}"
    if kind == "bool_type":
        return f"expected true or false, got {got!r}"
    if kind == "string_type":
        return f"expected a string, got {got!r}"
    if kind == "string_too_short":
        return "expected a non-empty string"
    if kind == "string_pattern_mismatch":
        return f"expected a string matching {ctx.get('pattern')}, got {got!r}"
    bounds = {
        "greater_than": (">", "gt"),
        "greater_than_equal": (">=", "ge"),
        "less_than": ("<", "lt"),
        "less_than_equal": ("<=", "le"),
    }
    if kind in bounds:
        op, k = bounds[kind]
        bound = ctx.get(k)
        shown = f"{bound:g}" if isinstance(bound, float) else str(bound)
        return f"must be {op} {shown}, got {got!r}"
    if kind in ("literal_error", "enum"):
        expected = ctx.get("expected", "")
        choices = [c.strip().strip("'\"") for c in str(expected).replace(" or ", ",").split(",")]
        hint = did_you_mean(str(got), [c for c in choices if c]) if isinstance(got, str) else ""
        return f"expected one of {expected}, got {got!r}{hint}"
    if kind in ("tuple_type", "list_type", "too_short", "too_long"):
        return f"expected {desc or 'a list'}, got {got!r}"
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        return f"expected a mapping{f' ({desc})' if desc else ''}, got {got!r}"
    if kind == "value_error":
        return str(ctx.get("error", err["msg"]))
    return str(err["msg"])


class _Loop(Exception):  # noqa: N818
    pass


def _jsonable(data: Any, depth: int = 0, inside: frozenset[int] = frozenset()) -> Any:
    """YAML data in JSON's data model (what the schema describes): keys as strings.

    A document that contains itself (YAML aliases can do that) or nests absurdly deep is
    refused, not recursed into."""
    if isinstance(data, dict | list | tuple):
        if id(data) in inside or depth > MAX_DEPTH:
            raise _Loop
        inside = inside | {id(data)}
        if isinstance(data, dict):
            return {str(k): _jsonable(v, depth + 1, inside) for k, v in data.items()}
        return [_jsonable(v, depth + 1, inside) for v in data]
    if isinstance(data, bool | int | float | str) or data is None:
        return data
    return str(data)  # a YAML date or the like: a string, which the schema then judges


def _data_loc(loc: Sequence[str | int], data: Any) -> tuple[str | int, ...]:
    """pydantic's error location as a path into the data: without the names it gives the
    members of a union ('tuple[float, float]', a tag) on the way."""
    out: list[str | int] = []
    node = data
    for i, part in enumerate(loc):
        last = i == len(loc) - 1
        if isinstance(node, dict):
            if part not in node and not last:
                continue  # a union member's name: not a key of the document
            node = node.get(part)
        elif isinstance(node, list):
            if not isinstance(part, int):
                continue
            node = node[part] if -len(node) <= part < len(node) else None
        elif not last:
            continue
        out.append(part)
    return tuple(out)


def _short_list(err: dict[str, Any], data: Any) -> dict[str, Any]:
    """A missing item of a fixed-length list ([x, y] given as [x]) is the list's error."""
    err = {**err, "loc": _data_loc(err["loc"], data)}
    loc = tuple(err["loc"])
    if err["type"] == "missing" and loc and isinstance(loc[-1], int):
        return {**err, "type": "too_short", "loc": loc[:-1], "input": get(data, loc[:-1])}
    return err


def validate(model: type[M], doc: Document, at: Sequence[str | int] = ()) -> M:
    """`doc`'s data (or its part at `at`) as `model`, or a ConfigError naming every problem."""
    at = tuple(at)
    data = get(doc.data, at) if at else doc.data
    try:
        # JSON's data model: YAML lists become tuples where the schema says so, ints floats
        text = json.dumps(_jsonable(data), allow_nan=True)
    except _Loop:
        raise doc.error(
            at, f"contains itself or nests deeper than {MAX_DEPTH} levels (a YAML alias loop?)"
        ) from None
    try:
        return model.model_validate_json(text, strict=True)
    except pydantic.ValidationError as exc:
        errs = [_short_list(e, data) for e in exc.errors(include_url=False)]
        errs.sort(key=lambda e: doc.line(at + tuple(e["loc"])) or 0)  # as they come in the file
        lines = []
        for e in errs[:MAX_ERRORS]:
            line = f"{doc.where(at + tuple(e['loc']))}: {_message(model, e)}"
            if line not in lines:
                lines.append(line)
        if len(errs) > MAX_ERRORS:
            lines.append(f"... and {len(errs) - MAX_ERRORS} more")
        raise ConfigError("\n".join(lines)) from None
    except Problem as p:
        raise doc.error(at + p.path, p.message) from None


def json_schema(model: type[BaseModel], title: str, description: str) -> dict[str, Any]:
    """The model as a JSON Schema (draft 2020-12) for editors."""
    schema = model.model_json_schema(mode="validation")
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        **{k: v for k, v in schema.items() if k not in ("title", "description")},
    }


__all__ = [
    "ConfigError",
    "Document",
    "Problem",
    "NonNegative",
    "Positive",
    "PositiveInt",
    "Probability",
    "Strict",
    "did_you_mean",
    "json_schema",
    "nearest",
    "parse_yaml",
    "read_yaml",
    "render",
    "validate",
]
