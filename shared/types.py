"""The few value types that the cores share (no I/O, no bus, no clock).

Conventions: body frame with origin f1 at the centre of the drive axle, x forward,
y left, z up; bearings in radians, counter-clockwise from +x; joystick `turn` > 0
turns the chair counter-clockwise (left), `speed` > 0 drives forward; wheel speeds in
m/s; stamps in integer nanoseconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

QUADRANTS = ("FL", "FR", "RL", "RR")
DROP_LAYER = "drop"  # remembered drop edges: obstacles at the lowest layer's level


@dataclass(frozen=True)
class JoystickDemand:
    speed: float  # [-1, 1], forward > 0
    turn: float  # [-1, 1], counter-clockwise (left) > 0
    buttons: tuple[int, ...] = ()
    source: str = ""


@dataclass(frozen=True)
class Motion:
    """Measured body motion (from `motor/state`), eq 1-2."""

    v: float  # m/s
    w: float  # rad/s


@dataclass(frozen=True)
class WheelDemand:
    left: float  # v_ml, m/s
    right: float  # v_mr, m/s


@dataclass(frozen=True)
class LayerRanges:
    """Nearest obstacle range per polar bin around f1 for one height layer.

    The meaning of every field is in shared/msg/LayerRanges.msg (docs/perception.md):
    `ranges` the nearest obstacle seen, `+inf` = none, and the band was seen from the
    chair's outline outwards, `NaN` = none, and the band next to the chair was not seen.
    `seen_from`/`seen_to` (optional, same length): the nearest and farthest range from
    f1 at which a sensor saw the band in the bin, NaN = not at all. `floor_drop`
    (optional, same length): how far the floor lies below z = 0 in the bin (m, > 0 is
    lower), NaN where the floor was not seen. `drop_range` (optional, same length): the
    range of the nearest drop edge in the bin (floor lower than the drop threshold),
    NaN none. `remembered` (optional, same length): the nearest obstacle of the layer
    that perception's memory holds in the bin, NaN none; `remembered_drop` (optional, the
    lowest layer): the nearest remembered drop edge, NaN none. None = not carried (an
    older producer, or no memory: no odometry pose to place it by).
    """

    name: str
    z_min: float
    z_max: float
    ranges: np.ndarray  # float32 (bins,)
    floor_drop: np.ndarray | None = None
    seen_from: np.ndarray | None = None
    seen_to: np.ndarray | None = None
    drop_range: np.ndarray | None = None
    remembered: np.ndarray | None = None
    remembered_drop: np.ndarray | None = None
    # (bins, cells) bool, in-process only: the band seen whole at that range (cells of
    # services/perception/wholeview.CELL from f1), what may clear the obstacle memory
    seen_whole: np.ndarray | None = None
    # (bins, cells) bool, in-process only, the lowest layer: the floor seen level in that
    # cell and nothing deeper, what may forget a remembered drop edge
    floor_level: np.ndarray | None = None
    # in-process only: the stamp of the newest frame of the sensors that see this row (the
    # cameras for the chair's layers, the LIDAR for its slice; -1 none): the memory takes
    # a row once per frame, not again at the pose of a later frame of another sensor
    source_ns: int | None = None
    # in-process only, the LIDAR's slice: its obstacle returns (K, 2), body frame, in beam
    # order, as measured (not at a bin's centre): what the memory aligns itself with
    returns: np.ndarray | None = None


@dataclass(frozen=True)
class LayeredRanges:
    """What perception publishes on `perception/layers`: bins of equal width over 360 deg.

    Bin i covers bearings [angle_min + i*angle_increment, angle_min + (i+1)*angle_increment).
    `stamp_ns` is the stamp of the oldest sensor input that went into it.
    """

    stamp_ns: int
    angle_min: float
    angle_increment: float
    layers: tuple[LayerRanges, ...]

    @property
    def bins(self) -> int:
        return len(self.layers[0].ranges) if self.layers else 0

    def bearings(self) -> np.ndarray:
        """Centre bearing of every bin."""
        return self.angle_min + (np.arange(self.bins) + 0.5) * self.angle_increment

    def layer(self, name: str) -> LayerRanges:
        for lr in self.layers:
            if lr.name == name:
                return lr
        raise KeyError(name)


@dataclass(frozen=True)
class Pose2D:
    x: float
    y: float
    yaw: float


@dataclass(frozen=True)
class CollisionEvent:
    """A collision as the brief defines it (contacts with one obstacle within 1 s merge)."""

    t: float  # s since the run started
    layer: str
    obstacle: str
    where: str  # front, side, rear
    in_view: bool
    point: tuple[float, float] = (0.0, 0.0)  # world frame contact point


@dataclass
class Counters:
    """Per-topic counters kept by the bus layer and the services."""

    received: int = 0
    decode_errors: int = 0
    stale: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    extra: dict[str, int] = field(default_factory=dict)
