"""The scenario format of the brief (YAML under `scenarios/`), loaded and validated.

Errors name the file, the obstacle (by name or index) and the field. Every shape is
kept as given (boxes and circles too, so the raycaster can be exact) and also as a
polygon outline in world coordinates for code that only wants polygons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import ConfigDict, Field, model_validator

from shared.config import REPO_ROOT
from shared.schema import (
    Band,
    ConfigError,
    Document,
    Finite,
    Point,
    Polygon,
    Positive,
    Problem,
    Strict,
    Triple,
    did_you_mean,
    read_yaml,
    validate,
)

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


def _ccw(pts: list[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
    return tuple(pts if _area(pts) > 0 else pts[::-1])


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


# --- the scenario file (scenarios/*.yaml), as people write it ---------------------------


class WorldSpec(Strict):
    size: Point = Field(
        description="[x, y] in metres: x from 0 to size x, y from -size y/2 to size y/2"
    )
    walls: bool = Field(True, description="a 2 m high wall around the world")


class BoxSpec(Strict):
    center: Point = Field(description="[x, y] of the centre, m")
    size: Point = Field(description="[x, y] side lengths, m")
    yaw: Finite = Field(0.0, description="rotation, rad")


class CircleSpec(Strict):
    center: Point = Field(description="[x, y] of the centre, m")
    radius: Positive = Field(description="the circle's radius, m")


class ObstacleSpec(Strict):
    """A footprint (exactly one of box, circle, polygon) and its z band above the floor."""

    model_config = ConfigDict(
        json_schema_extra={"oneOf": [{"required": [k]} for k in ("box", "circle", "polygon")]}
    )

    name: str | None = Field(None, min_length=1, description="unique; default obstacle<index>")
    box: BoxSpec | None = None
    circle: CircleSpec | None = None
    polygon: Polygon | None = None
    z: Band = Field(description="[bottom, top] above the floor, m")


class FloorSpec(Strict):
    """A region whose floor is lower than z = 0 (a kerb, a step down)."""

    polygon: Polygon
    height: Finite = Field(description="m below the floor: negative, e.g. -0.15")


class GoalSpec(Strict):
    center: Point = Field(description="[x, y] that the axle centre f1 must reach, m")
    radius: Positive = Field(description="how near f1 must come to the centre, m")


RouteLeg = Annotated[
    tuple[float, float, Literal["reverse", "forward"]],
    Field(description="[x, y, reverse|forward]: the segment to this point, driven that way"),
]


class ScenarioSpec(Strict):
    """A scenario: the world, its obstacles and floor, where the chair starts and must go."""

    name: str | None = Field(None, description="default: the file's stem")
    description: str = ""
    world: WorldSpec
    obstacles: list[ObstacleSpec] | None = Field(None, description="footprints with z bands")
    floor: list[FloorSpec] | None = Field(None, description="regions of lower floor")
    start: Triple = Field(description="[x, y, yaw] of the chair at the start (m, m, rad)")
    route: list[Point | RouteLeg] = Field(
        min_length=2,
        description="[x, y] points that a virtual driver follows, at least two; "
        "[x, y, reverse] drives the segment to that point backwards",
    )
    goal: GoalSpec
    time_limit: Positive = Field(120.0, description="s; past it the run is not completed")

    @model_validator(mode="after")
    def _checks(self) -> ScenarioSpec:
        if self.world.size[0] <= 0 or self.world.size[1] <= 0:
            raise Problem(("world", "size"), f"sizes must be > 0, got {list(self.world.size)}")
        names: list[str] = []
        for i, ob in enumerate(self.obstacles or []):
            names.append(ob.name or f"obstacle{i}")
            kinds = [k for k in ("box", "circle", "polygon") if getattr(ob, k) is not None]
            if len(kinds) != 1:
                raise Problem(("obstacles", i), "needs exactly one of box, circle, polygon")
            if not (0.0 <= ob.z[0] < ob.z[1]):
                raise Problem(
                    ("obstacles", i, "z"), f"need 0 <= bottom < top, got [{ob.z[0]}, {ob.z[1]}]"
                )
            if ob.box is not None and (ob.box.size[0] <= 0 or ob.box.size[1] <= 0):
                raise Problem(
                    ("obstacles", i, "box", "size"), f"sizes must be > 0, got {list(ob.box.size)}"
                )
            if ob.polygon is not None:
                _area_check(ob.polygon, ("obstacles", i, "polygon"))
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise Problem(("obstacles",), f"duplicate obstacle names {dup}")
        for i, fr in enumerate(self.floor or []):
            if fr.height >= 0:
                raise Problem(
                    ("floor", i, "height"), f"must be below the floor (< 0), got {fr.height}"
                )
            _area_check(fr.polygon, ("floor", i, "polygon"))
        sx, sy = self.world.size
        x0, y0, x1, y1 = 0.0, -sy / 2, sx, sy / 2
        points: list[tuple[tuple[str | int, ...], tuple[float, float]]] = [
            (("start",), self.start[:2]),
            (("goal", "center"), self.goal.center),
        ]
        points += [(("route", i), (p[0], p[1])) for i, p in enumerate(self.route)]
        if len(self.route[0]) == 3:
            raise Problem(("route", 0), "the first point starts the route: no direction on it")
        for path, (px, py) in points:
            if not (x0 <= px <= x1 and y0 <= py <= y1):
                raise Problem(
                    path, f"point ({px}, {py}) is outside the world [{x0}, {x1}] x [{y0}, {y1}]"
                )
        return self

    def scenario(self, source: str) -> Scenario:
        obstacles = [_obstacle(ob, i) for i, ob in enumerate(self.obstacles or [])]
        if self.world.walls:
            obstacles.extend(_walls(self.world.size))
        return Scenario(
            self.name if self.name is not None else Path(source).stem,
            self.description,
            self.world.size,
            self.world.walls,
            tuple(obstacles),
            tuple(FloorRegion(_ccw(list(fr.polygon)), fr.height) for fr in self.floor or []),
            self.start,
            tuple((p[0], p[1]) for p in self.route),
            Goal(self.goal.center, self.goal.radius),
            self.time_limit,
            source,
            _directions(self.route),
        )


def _directions(route: list[tuple[float, ...]]) -> tuple[int, ...]:
    """+1 / -1 per segment from the route's third elements; () when all are forward."""
    dirs = tuple(-1 if len(p) == 3 and p[2] == "reverse" else 1 for p in route[1:])
    return dirs if -1 in dirs else ()


def _area(pts: list[tuple[float, float]]) -> float:
    return sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1], strict=True))


def _area_check(pts: list[tuple[float, float]], path: tuple[str | int, ...]) -> None:
    if abs(_area(list(pts))) < 1e-9:
        raise Problem(path, "polygon has zero area")


def _obstacle(ob: ObstacleSpec, index: int) -> Obstacle:
    name = ob.name or f"obstacle{index}"
    z_min, z_max = ob.z
    if ob.box is not None:
        b = ob.box
        return Obstacle(
            name,
            "box",
            z_min,
            z_max,
            box_polygon(b.center, b.size, b.yaw),
            center=b.center,
            size=b.size,
            yaw=b.yaw,
        )
    if ob.circle is not None:
        c = ob.circle
        return Obstacle(
            name,
            "circle",
            z_min,
            z_max,
            circle_polygon(c.center, c.radius),
            center=c.center,
            radius=c.radius,
        )
    assert ob.polygon is not None
    return Obstacle(name, "polygon", z_min, z_max, _ccw(list(ob.polygon)))


def parse_scenario(data: Any, source: str = "<scenario>") -> Scenario:
    """Build and validate a scenario from parsed YAML (no line numbers)."""
    return scenario_from(Document(data, source))


def scenario_from(doc: Document) -> Scenario:
    if not isinstance(doc.data, dict):
        raise ConfigError(f"{doc.source}: expected a mapping at the top level")
    return validate(ScenarioSpec, doc).scenario(doc.source)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load by path, or by name from `scenarios/` (`desk-approach` -> scenarios/desk-approach.yaml)."""
    p = Path(name_or_path)
    if not p.suffix:
        p = SCENARIO_DIR / f"{name_or_path}.yaml"
    if not p.exists():
        known = list_scenarios()
        raise ConfigError(
            f"{name_or_path}: no such scenario{did_you_mean(str(name_or_path), known)}"
            f" (known: {', '.join(known)})"
        )
    return scenario_from(read_yaml(p))


def list_scenarios() -> list[str]:
    return sorted(q.stem for q in SCENARIO_DIR.glob("*.yaml"))
