"""The colours every view of the stack shares, so Rerun and RViz look alike.

Fig. 7 of the paper: head blue, body green, legs red; the 2D method's single layer is
red as well, and the LIDAR slice orange. RGB, 0-255.
"""

from __future__ import annotations

LAYER_COLOURS: dict[str, tuple[int, int, int]] = {
    "head": (30, 90, 255),
    "body": (0, 180, 60),
    "legs": (230, 30, 30),
    "chair": (230, 30, 30),
    "scan": (255, 150, 0),
}
OTHER_COLOUR = (160, 160, 160)


def layer_colour(name: str) -> tuple[int, int, int]:
    return LAYER_COLOURS.get(name, OTHER_COLOUR)


# What perception remembers but does not see now (perception/layers `remembered`): the
# layer's colour halfway to white, drawn larger than what is seen now; remembered drop
# edges (`remembered_drop`) violet, on the floor.
REMEMBERED_TINT = 0.5
DROP_COLOUR = (150, 60, 200)


def remembered_colour(name: str) -> tuple[int, int, int]:
    r, g, b = layer_colour(name)
    return tuple(round(c + (255 - c) * REMEMBERED_TINT) for c in (r, g, b))  # type: ignore[return-value]
