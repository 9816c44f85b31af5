"""Sample values shared by several tests: the project's own types, a small scene."""

from __future__ import annotations

from pathlib import Path

from services.arbiter.dlaff import LayerField, QuadrantObstacle
from shared.scenario import Scenario, parse_scenario
from shared.types import QUADRANTS, Pose2D

# The hand-worked camera cases put the depth camera 1.65 m up, where the default chair had
# it before it moved to 1.80 m (to see the floor over the user's head): their numbers stay
# worked by hand. load_chair(overrides=HAND_CAMERA).
HAND_CAMERA = {"sensors.depth.mount.xyz": [-0.25, 0.0, 1.65], "sensors.depth.mast.z": [0.45, 1.62]}

POSE = Pose2D(3.0, 0.0, 0.0)  # in the box room, 2 m from the east wall, facing it


def legs_field(force: float = 0.5) -> list[LayerField]:
    """One layer's field as the arbiter reports it (arbiter/field), with `force` per quadrant."""
    quads = tuple(QuadrantObstacle(q, force, 1.0, 0.1, 0.8, 1.4) for q in QUADRANTS)
    return [LayerField("legs", 0.0, 0.45, 0.5, 0.4, 0.6, 1.0, 0.5, 0.8, quads)]


def box_room() -> Scenario:
    """A 5 m x 4 m walled room; the chair at (3, 0) facing the east wall (inner face x = 5)."""
    return parse_scenario(
        {
            "name": "box-room",
            "world": {"size": [5.0, 4.0], "walls": True},
            "start": [3.0, 0.0, 0.0],
            "route": [[3.0, 0.0], [4.0, 0.0]],
            "goal": {"center": [4.0, 0.0], "radius": 0.3},
        }
    )


def hall(tmp: Path, length: float) -> str:
    """A straight hall with a low box and a shelf edge at body height beside the route:
    short runs in which the modes differ (a novice unassisted hits them, not with 3D)."""
    path = tmp / f"hall-{length:g}.yaml"
    path.write_text(
        f"""name: hall
world: {{size: [{length + 1.5}, 3.0], walls: true}}
obstacles:
  - {{name: box, box: {{center: [1.9, 0.62], size: [0.3, 0.3], yaw: 0.3}}, z: [0.0, 0.4]}}
  - {{name: shelf, box: {{center: [2.6, -0.6], size: [0.6, 0.4]}}, z: [0.6, 0.9]}}
start: [0.8, 0.0, 0.0]
route: [[0.8, 0.0], [{length}, 0.0]]
goal: {{center: [{length}, 0.0], radius: 0.3}}
time_limit: 60
"""
    )
    return str(path)
