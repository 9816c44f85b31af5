"""The scenario format of the brief (YAML under `scenarios/`), loaded and validated.

Errors name the file, the obstacle (by name or index) and the field. Every shape is
kept as given (boxes and circles too, so the raycaster can be exact) and also as a
polygon outline in world coordinates for code that only wants polygons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shared.config import REPO_ROOT, ConfigError, load_yaml

SCENARIO_DIR = REPO_ROOT / "scenarios"
WALL_HEIGHT = 2.0
WALL_THICKNESS = 0.1
CIRCLE_SEGMENTS = 16


@dataclass(frozen=True)
class Obstacle:
    """A footprint with a z band [z_min, z_max] in metres above the floor."""

    name: str
    kind: str  # "box", "circle" or "polygon"
    z_min: float
    z_max: float
    polygon: tuple[tuple[float, float], ...]  # world outline, counter-clockwise
    center: tuple[float, float] = (0.0, 0.0)  # box and circle
    size: tuple[float, float] = (0.0, 0.0)  # box
    yaw: float = 0.0  # box
    radius: float = 0.0  # circle


@dataclass(frozen=True)
class FloorRegion:
    """A region whose floor lies `height` below (negative) the nominal floor z = 0."""

    polygon: tuple[tuple[float, float], ...]
    height: float


@dataclass(frozen=True)
class Goal:
    center: tuple[float, float]
    radius: float


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    size: tuple[float, float]  # x from 0 to size[0], y from -size[1]/2 to size[1]/2
    walls: bool
    obstacles: tuple[Obstacle, ...]  # includes the border walls when `walls` is true
    floor: tuple[FloorRegion, ...]
    start: tuple[float, float, float]  # x, y, yaw
    route: tuple[tuple[float, float], ...]
    goal: Goal
    time_limit: float
    source: str = ""
    # per route segment (len(route) - 1), +1 driven forward, -1 in reverse; () = all forward
    directions: tuple[int, ...] = ()

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the world."""
        return (0.0, -self.size[1] / 2.0, self.size[0], self.size[1] / 2.0)


def _err(source: str, where: str, msg: str) -> ConfigError:
    return ConfigError(f"{source}: {where}: {msg}")


def _number(v: Any, source: str, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise _err(source, where, f"expected a finite number, got {v!r}")
    return float(v)


def _point(v: Any, source: str, where: str) -> tuple[float, float]:
    if not isinstance(v, list | tuple) or len(v) != 2:
        raise _err(source, where, f"expected [x, y], got {v!r}")
    return (_number(v[0], source, where), _number(v[1], source, where))


def _ccw(pts: list[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
    area = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1], strict=True))
    return tuple(pts if area > 0 else pts[::-1])


def _polygon(v: Any, source: str, where: str) -> tuple[tuple[float, float], ...]:
    if not isinstance(v, list | tuple) or len(v) < 3:
        raise _err(source, where, "a polygon needs at least 3 [x, y] points")
    pts = [_point(p, source, f"{where}[{i}]") for i, p in enumerate(v)]
    area = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1], strict=True))
    if abs(area) < 1e-9:
        raise _err(source, where, "polygon has zero area")
    return _ccw(pts)


def box_polygon(
    center: tuple[float, float], size: tuple[float, float], yaw: float
) -> tuple[tuple[float, float], ...]:
    cx, cy = center
    hx, hy = size[0] / 2.0, size[1] / 2.0
    c, s = math.cos(yaw), math.sin(yaw)
    corners = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
    return tuple((cx + c * x - s * y, cy + s * x + c * y) for x, y in corners)


def circle_polygon(
    center: tuple[float, float], radius: float, n: int = CIRCLE_SEGMENTS
) -> tuple[tuple[float, float], ...]:
    return tuple(
        (
            center[0] + radius * math.cos(2 * math.pi * i / n),
            center[1] + radius * math.sin(2 * math.pi * i / n),
        )
        for i in range(n)
    )


def _obstacle(raw: Any, index: int, source: str) -> Obstacle:
    if not isinstance(raw, dict):
        raise _err(source, f"obstacles[{index}]", "expected a mapping")
    name = raw.get("name", f"obstacle{index}")
    if not isinstance(name, str) or not name:
        raise _err(source, f"obstacles[{index}].name", "expected a non-empty string")
    where = f"obstacles[{index}] ({name})"
    z = raw.get("z")
    if not isinstance(z, list | tuple) or len(z) != 2:
        raise _err(source, f"{where}.z", f"expected [bottom, top], got {z!r}")
    z_min, z_max = _number(z[0], source, f"{where}.z"), _number(z[1], source, f"{where}.z")
    if not (0.0 <= z_min < z_max):
        raise _err(source, f"{where}.z", f"need 0 <= bottom < top, got [{z_min}, {z_max}]")
    kinds = [k for k in ("box", "circle", "polygon") if k in raw]
    if len(kinds) != 1:
        raise _err(source, where, "needs exactly one of box, circle, polygon")
    kind = kinds[0]
    spec = raw[kind]
    if kind == "box":
        if not isinstance(spec, dict):
            raise _err(source, f"{where}.box", "expected {center, size, yaw}")
        center = _point(spec.get("center"), source, f"{where}.box.center")
        size = _point(spec.get("size"), source, f"{where}.box.size")
        if size[0] <= 0 or size[1] <= 0:
            raise _err(source, f"{where}.box.size", f"sizes must be > 0, got {list(size)}")
        yaw = _number(spec.get("yaw", 0.0), source, f"{where}.box.yaw")
        return Obstacle(
            name,
            kind,
            z_min,
            z_max,
            box_polygon(center, size, yaw),
            center=center,
            size=size,
            yaw=yaw,
        )
    if kind == "circle":
        if not isinstance(spec, dict):
            raise _err(source, f"{where}.circle", "expected {center, radius}")
        center = _point(spec.get("center"), source, f"{where}.circle.center")
        radius = _number(spec.get("radius"), source, f"{where}.circle.radius")
        if radius <= 0:
            raise _err(source, f"{where}.circle.radius", f"must be > 0, got {radius}")
        return Obstacle(
            name, kind, z_min, z_max, circle_polygon(center, radius), center=center, radius=radius
        )
    return Obstacle(name, kind, z_min, z_max, _polygon(spec, source, f"{where}.polygon"))


def _route(raw: list[Any], source: str) -> tuple[tuple[tuple[float, float], ...], tuple[int, ...]]:
    """Route points [x, y], or [x, y, reverse] for a segment driven backwards to that point
    (the first point starts the route and takes no direction)."""
    points, directions = [], []
    for i, p in enumerate(raw):
        where = f"route[{i}]"
        if isinstance(p, list | tuple) and len(p) == 3:
            if i == 0 or p[2] not in ("reverse", "forward"):
                allowed = "no direction on the first point" if i == 0 else "reverse or forward"
                raise _err(source, where, f"third element {p[2]!r}: expected {allowed}")
            directions.append(-1 if p[2] == "reverse" else 1)
            p = p[:2]
        elif i > 0:
            directions.append(1)
        points.append(_point(p, source, where))
    return tuple(points), (tuple(directions) if -1 in directions else ())


def _walls(size: tuple[float, float]) -> tuple[Obstacle, ...]:
    sx, sy = size
    t = WALL_THICKNESS
    specs = {
        "wall-south": ((sx / 2, -sy / 2 - t / 2), (sx + 2 * t, t)),
        "wall-north": ((sx / 2, sy / 2 + t / 2), (sx + 2 * t, t)),
        "wall-west": ((-t / 2, 0.0), (t, sy)),
        "wall-east": ((sx + t / 2, 0.0), (t, sy)),
    }
    return tuple(
        Obstacle(n, "box", 0.0, WALL_HEIGHT, box_polygon(c, s, 0.0), center=c, size=s)
        for n, (c, s) in specs.items()
    )


def parse_scenario(data: Any, source: str = "<scenario>") -> Scenario:
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise _err(source, "name", "expected a string")
    world = data.get("world")
    if not isinstance(world, dict):
        raise _err(source, "world", "expected {size: [x, y], walls: bool}")
    size = _point(world.get("size"), source, "world.size")
    if size[0] <= 0 or size[1] <= 0:
        raise _err(source, "world.size", f"sizes must be > 0, got {list(size)}")
    walls = world.get("walls", True)
    if not isinstance(walls, bool):
        raise _err(source, "world.walls", f"expected true or false, got {walls!r}")
    raw_obs = data.get("obstacles", []) or []
    if not isinstance(raw_obs, list):
        raise _err(source, "obstacles", "expected a list")
    obstacles = [_obstacle(o, i, source) for i, o in enumerate(raw_obs)]
    names = [o.name for o in obstacles]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise _err(source, "obstacles", f"duplicate obstacle names {dup}")
    if walls:
        obstacles.extend(_walls(size))
    raw_floor = data.get("floor", []) or []
    if not isinstance(raw_floor, list):
        raise _err(source, "floor", "expected a list")
    floor = []
    for i, fr in enumerate(raw_floor):
        if not isinstance(fr, dict):
            raise _err(source, f"floor[{i}]", "expected {polygon, height}")
        h = _number(fr.get("height"), source, f"floor[{i}].height")
        if h >= 0:
            raise _err(source, f"floor[{i}].height", f"must be below the floor (< 0), got {h}")
        floor.append(FloorRegion(_polygon(fr.get("polygon"), source, f"floor[{i}].polygon"), h))
    start = data.get("start")
    if not isinstance(start, list | tuple) or len(start) != 3:
        raise _err(source, "start", f"expected [x, y, yaw], got {start!r}")
    start_t = tuple(_number(v, source, "start") for v in start)
    raw_route = data.get("route")
    if not isinstance(raw_route, list) or len(raw_route) < 2:
        raise _err(source, "route", "expected a list of at least two [x, y] points")
    route, directions = _route(raw_route, source)
    g = data.get("goal")
    if not isinstance(g, dict):
        raise _err(source, "goal", "expected {center: [x, y], radius: r}")
    goal = Goal(
        _point(g.get("center"), source, "goal.center"),
        _number(g.get("radius"), source, "goal.radius"),
    )
    if goal.radius <= 0:
        raise _err(source, "goal.radius", f"must be > 0, got {goal.radius}")
    time_limit = _number(data.get("time_limit", 120), source, "time_limit")
    if time_limit <= 0:
        raise _err(source, "time_limit", f"must be > 0, got {time_limit}")
    x0, y0, x1, y1 = 0.0, -size[1] / 2, size[0], size[1] / 2
    for label, (px, py) in [("start", start_t[:2]), ("goal.center", goal.center)] + [
        (f"route[{i}]", p) for i, p in enumerate(route)
    ]:
        if not (x0 <= px <= x1 and y0 <= py <= y1):
            raise _err(
                source,
                label,
                f"point ({px}, {py}) is outside the world [{x0}, {x1}] x [{y0}, {y1}]",
            )
    desc = data.get("description", "")
    return Scenario(
        name,
        str(desc),
        size,
        walls,
        tuple(obstacles),
        tuple(floor),
        start_t,
        route,
        goal,
        time_limit,
        source,
        directions,
    )  # type: ignore[arg-type]


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load by path, or by name from `scenarios/` (`desk-approach` -> scenarios/desk-approach.yaml)."""
    p = Path(name_or_path)
    if not p.suffix:
        p = SCENARIO_DIR / f"{name_or_path}.yaml"
    if not p.exists():
        known = sorted(q.stem for q in SCENARIO_DIR.glob("*.yaml"))
        raise ConfigError(f"{name_or_path}: no such scenario file (known: {', '.join(known)})")
    return parse_scenario(load_yaml(p), str(p))


def list_scenarios() -> list[str]:
    return sorted(q.stem for q in SCENARIO_DIR.glob("*.yaml"))
