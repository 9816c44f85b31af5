"""Sample values of the project's own types, shared by the message and recorder tests."""

from __future__ import annotations

from services.arbiter.dlaff import LayerField, QuadrantObstacle
from shared.types import QUADRANTS


def legs_field(force: float = 0.5) -> list[LayerField]:
    """One layer's field as the arbiter reports it (arbiter/field), with `force` per quadrant."""
    quads = tuple(QuadrantObstacle(q, force, 1.0, 0.1, 0.8, 1.4) for q in QUADRANTS)
    return [LayerField("legs", 0.0, 0.45, 0.5, 0.4, 0.6, 1.0, 0.5, 0.8, quads)]
