"""The scene model: analytic primitives on anchors, the road surface, and labelled objects.

Every primitive hangs off an *anchor* (a pose on the ground that may move); its local ``z`` is
measured from the ground under the anchor. :mod:`dadt_ros.sim.street` generates scenes;
:meth:`Scene.snapshot` places everything in the LiDAR frame of the ego car at a given time. The ego
pitches with the road, so in its frame the ground is ``z = curvature * x**2 + tilt . (x, y) -
mount_height`` (plus the curb height on sidewalks), the same from every position along a road of
constant curvature.

Sizes of Cars, Pedestrians and Cyclists are drawn per class from normal distributions whose means
move with ``location_shift``: 0 is KITTI-like (Germany), 1 is US-like (Waymo), in between or
slightly beyond interpolates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dadt_ros.sim.errors import SimulatorError

#: Shape kinds of primitives: oriented boxes, vertical cylinders, axis-aligned ellipsoids.
KINDS: tuple[str, ...] = ("box", "cyl", "ell")

LOCATIONS: dict[str, float] = {"kitti": 0.0, "germany": 0.0, "us": 1.0, "usa": 1.0, "waymo": 1.0}

# Mean (length, width, height) per class. KITTI and Waymo means as the mean-size anchors of the
# OpenPCDet / mmdetection3d KITTI and Waymo configs (Car 3.9x1.6x1.56 vs 4.7x2.1x1.7, Pedestrian
# 0.8x0.6x1.73 vs 0.91x0.86x1.73, Cyclist 1.76x0.6x1.73 vs 1.78x0.84x1.78); Wang et al., "Train in
# Germany, Test in the USA", CVPR 2020, found car size the main KITTI -> US gap. Spreads *assumed*
# (KITTI drive 0005 Cars: length std 0.27 m, width 0.06 m, height 0.06 m).
SIZE_MEANS: dict[str, tuple[np.ndarray, np.ndarray]] = {
    "Car": (np.array([3.9, 1.6, 1.56]), np.array([4.7, 2.1, 1.7])),
    "Pedestrian": (np.array([0.8, 0.6, 1.73]), np.array([0.91, 0.86, 1.73])),
    "Cyclist": (np.array([1.76, 0.6, 1.73]), np.array([1.78, 0.84, 1.78])),
}
SIZE_STDS: dict[str, tuple[np.ndarray, np.ndarray]] = {
    "Car": (np.array([0.35, 0.08, 0.10]), np.array([0.60, 0.18, 0.25])),
    "Pedestrian": (np.array([0.15, 0.08, 0.10]), np.array([0.18, 0.12, 0.10])),
    "Cyclist": (np.array([0.12, 0.08, 0.08]), np.array([0.15, 0.10, 0.08])),
}
SIZE_LIMITS: dict[str, tuple[np.ndarray, np.ndarray]] = {
    "Car": (np.array([2.8, 1.4, 1.2]), np.array([6.5, 2.6, 2.6])),
    "Pedestrian": (np.array([0.35, 0.35, 1.1]), np.array([1.3, 1.2, 2.1])),
    "Cyclist": (np.array([1.3, 0.4, 1.4]), np.array([2.2, 1.2, 2.1])),
}


def resolve_location_shift(location: str | float) -> float:
    """``"kitti"`` -> 0, ``"us"`` -> 1, or a number (as float or string) within [-0.5, 1.5]."""
    if isinstance(location, str):
        key = location.strip().lower()
        if key in LOCATIONS:
            return LOCATIONS[key]
        try:
            value = float(key)
        except ValueError:
            raise SimulatorError(
                f"unknown location {location!r}; use one of {', '.join(LOCATIONS)} or a number"
            ) from None
    else:
        value = float(location)
    if not -0.5 <= value <= 1.5:
        raise SimulatorError(f"location_shift {value} outside [-0.5, 1.5]")
    return value


def sample_sizes(rng: np.random.Generator, name: str, shift: float, count: int) -> np.ndarray:
    """``(count, 3)`` (length, width, height) for class ``name`` at location ``shift``."""
    (mean_a, mean_b), (std_a, std_b) = SIZE_MEANS[name], SIZE_STDS[name]
    mean = mean_a + shift * (mean_b - mean_a)
    std = np.maximum(std_a + shift * (std_b - std_a), 0.01)
    low, high = SIZE_LIMITS[name]
    return np.clip(rng.normal(mean, std, size=(count, 3)), low, high)


@dataclass
class PartTable:
    """Primitives of one kind. ``size`` is half extents (box), (radius, radius, half height)
    (cylinder) or radii (ellipsoid); ``owner`` is the label index or -1 for background."""

    center: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    reflect: np.ndarray
    drop: np.ndarray
    noise: np.ndarray
    anchor: np.ndarray
    owner: np.ndarray

    def __len__(self) -> int:
        return len(self.center)

    @classmethod
    def build(
        cls,
        center: np.ndarray,
        size: np.ndarray,
        *,
        yaw: float | np.ndarray = 0.0,
        reflect: float | np.ndarray = 0.3,
        drop: float | np.ndarray = 0.0,
        noise: float | np.ndarray = 0.0,
        owner: int | np.ndarray = -1,
    ) -> PartTable:
        """A table from array-likes (scalars broadcast), for hand-made scenes."""
        center = np.asarray(center, dtype=np.float64).reshape(-1, 3)
        n = len(center)

        def col(value, dtype=np.float64) -> np.ndarray:
            return np.broadcast_to(np.asarray(value, dtype=dtype), (n,)).copy()

        return cls(
            center=center,
            size=np.asarray(size, dtype=np.float64).reshape(n, 3),
            yaw=col(yaw),
            reflect=col(reflect),
            drop=col(drop),
            noise=col(noise),
            anchor=np.full(n, -1, dtype=np.int64),
            owner=col(owner, np.int64),
        )


@dataclass
class GroundModel:
    """Road and sidewalks in the LiDAR frame: ``z = a0 + a1 x + a2 y + a3 x**2`` on the road
    (``road_y[0] <= y <= road_y[1]``, or ``cross_x[0] <= x <= cross_x[1]`` on a cross street),
    ``curb`` higher elsewhere."""

    a0: float
    a1: float
    a2: float
    a3: float
    road_y: tuple[float, float]
    curb: float
    asphalt: float
    concrete: float
    #: Lane lines: (y, half width, dashed) in the LiDAR frame.
    lines: tuple[tuple[float, float, bool], ...]
    dash_phase: float
    cross_x: tuple[float, float] | None = None

    @classmethod
    def flat(cls, mount_height: float, asphalt: float = 0.12) -> GroundModel:
        """A level road everywhere, ``mount_height`` below the sensor, no curbs or lines."""
        return cls(
            a0=-mount_height, a1=0.0, a2=0.0, a3=0.0, road_y=(-np.inf, np.inf), curb=0.0,
            asphalt=asphalt, concrete=asphalt, lines=(), dash_phase=0.0,
        )  # fmt: skip

    def on_road(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Whether each point ``(x, y)`` is on the road (or the cross street)."""
        road = (y >= self.road_y[0]) & (y <= self.road_y[1])
        if self.cross_x is not None:
            road |= (x >= self.cross_x[0]) & (x <= self.cross_x[1])
        return road

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The ground height at ``(x, y)``: the road surface, plus the curb off the road."""
        z = self.a0 + self.a1 * x + self.a2 * y + self.a3 * x * x
        return z + self.curb * ~self.on_road(x, y)


@dataclass
class Snapshot:
    """Everything at one instant, in the LiDAR frame."""

    parts: dict[str, PartTable]
    ground: GroundModel
    boxes: np.ndarray
    names: np.ndarray


@dataclass
class Scene:
    """A generated street: anchors, their parts, the ground and the ego trajectory (world frame)."""

    anchor_xy: np.ndarray
    anchor_yaw: np.ndarray
    anchor_speed: np.ndarray
    anchor_raised: np.ndarray
    label_anchor: np.ndarray
    label_names: np.ndarray
    label_dims: np.ndarray
    parts: dict[str, PartTable]
    curvature: float
    tilt: tuple[float, float]
    road_half_width: float
    curb_height: float
    asphalt: float
    concrete: float
    lane_lines: tuple[tuple[float, float, bool], ...]
    ego_xy: tuple[float, float]
    ego_speed: float
    #: World x centre and half width of a cross street, if any.
    cross: tuple[float, float] | None = None
    location_shift: float = 0.0

    def snapshot(self, time_s: float, mount_height: float) -> Snapshot:
        """The scene ``time_s`` seconds after its start, in the LiDAR frame ``mount_height`` above
        the road."""
        heading = np.stack([np.cos(self.anchor_yaw), np.sin(self.anchor_yaw)], -1)
        world = self.anchor_xy + (self.anchor_speed * time_s)[:, None] * heading
        ego = np.array([self.ego_xy[0] + self.ego_speed * time_s, self.ego_xy[1]])
        local = world - ego
        z_ground = (
            self.curvature * local[:, 0] ** 2
            + self.tilt[0] * local[:, 0]
            + self.tilt[1] * local[:, 1]
            - mount_height
            + self.curb_height * self.anchor_raised
        )
        parts = {
            kind: _place(table, local, z_ground, self.anchor_yaw)
            for kind, table in self.parts.items()
        }
        anchors = self.label_anchor
        boxes = np.zeros((len(anchors), 7))
        if len(anchors):
            boxes[:, :2] = local[anchors]
            boxes[:, 2] = z_ground[anchors] + self.label_dims[:, 2] / 2
            boxes[:, 3:6] = self.label_dims
            boxes[:, 6] = (self.anchor_yaw[anchors] + np.pi) % (2 * np.pi) - np.pi
        ground = GroundModel(
            a0=-mount_height,
            a1=self.tilt[0],
            a2=self.tilt[1],
            a3=self.curvature,
            road_y=(-self.road_half_width - ego[1], self.road_half_width - ego[1]),
            curb=self.curb_height,
            asphalt=self.asphalt,
            concrete=self.concrete,
            lines=tuple((y - ego[1], hw, dashed) for y, hw, dashed in self.lane_lines),
            dash_phase=float(ego[0]),
            cross_x=None
            if self.cross is None
            else (self.cross[0] - self.cross[1] - ego[0], self.cross[0] + self.cross[1] - ego[0]),
        )
        return Snapshot(parts=parts, ground=ground, boxes=boxes, names=self.label_names.copy())


def _place(table: PartTable, local: np.ndarray, z_ground: np.ndarray, yaw: np.ndarray) -> PartTable:
    a = table.anchor
    cos, sin = np.cos(yaw[a]), np.sin(yaw[a])
    cx, cy = table.center[:, 0], table.center[:, 1]
    center = np.stack(
        [
            local[a, 0] + cos * cx - sin * cy,
            local[a, 1] + sin * cx + cos * cy,
            z_ground[a] + table.center[:, 2],
        ],
        -1,
    )
    return PartTable(
        center=center,
        size=table.size,
        yaw=table.yaw + yaw[a],
        reflect=table.reflect,
        drop=table.drop,
        noise=table.noise,
        anchor=a,
        owner=table.owner,
    )
