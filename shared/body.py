"""The chair's own solids in the body frame: what its sensors see of it.

Each layer's footprint polygons extruded over the layer's z band (the base, footrests,
armrests, the user's legs, body and head), and each depth camera's mast, a vertical
cylinder under the camera. They are fixed in the body frame, so every sensor sees them
the same in every frame: the sim renders them once per sensor and takes the nearer of
them and the world (services/sim/raycast.py), perception removes the returns that land
on them (services/perception/core.py), and the visibility tests let them occlude
(shared/visibility.py, `forcefield coverage`).

A sensor mounted inside one of them (the LIDAR between the footrests) looks out of it:
that solid is left out of what the sensor sees, as if cut open where the sensor sits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from shared.config import ChairProfile
from shared.geometry import points_in_polygon, polygon_area
from shared.scenario import Obstacle, circle_polygon


def _ccw(poly: Sequence[Sequence[float]]) -> tuple[tuple[float, float], ...]:
    pts = [(float(x), float(y)) for x, y in poly]
    return tuple(pts if polygon_area(pts) > 0 else pts[::-1])


def chair_solids(chair: ChairProfile) -> tuple[Obstacle, ...]:
    """Every layer's footprint over its band and every camera's mast, as body-frame obstacles.

    Names: `chair/<layer>/<i>` for the i-th footprint polygon of a layer,
    `chair/mast/<camera>` for a mast.
    """
    out: list[Obstacle] = []
    for lp in chair.layers:
        for i, poly in enumerate(lp.footprint):
            out.append(Obstacle(f"chair/{lp.name}/{i}", "polygon", lp.z_min, lp.z_max, _ccw(poly)))
    for cam in chair.cameras:
        if cam.mast is None:
            continue
        centre = (float(cam.mount.xyz[0]), float(cam.mount.xyz[1]))
        r = cam.mast.radius
        out.append(
            Obstacle(
                f"chair/mast/{cam.name}",
                "circle",
                cam.mast.z_min,
                cam.mast.z_max,
                circle_polygon(centre, r),
                center=centre,
                radius=r,
            )
        )
    return tuple(out)


def contains(solid: Obstacle, xyz: Sequence[float]) -> bool:
    """Whether the point lies inside the solid (its outline and its band, bounds included)."""
    x, y, z = (float(v) for v in xyz)
    if not (solid.z_min <= z <= solid.z_max):
        return False
    if solid.kind == "circle":
        return math.hypot(x - solid.center[0], y - solid.center[1]) <= solid.radius
    return bool(points_in_polygon(np.array([[x, y]]), np.asarray(solid.polygon))[0])


def seen_by(solids: Sequence[Obstacle], origin: Sequence[float]) -> tuple[Obstacle, ...]:
    """The solids a sensor at `origin` sees: all but those it sits inside."""
    return tuple(s for s in solids if not contains(s, origin))


__all__ = ["chair_solids", "contains", "seen_by"]
