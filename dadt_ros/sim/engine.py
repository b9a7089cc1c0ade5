"""The simulator's front door: labelled frames of a chosen sensor in procedural street scenes."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from dadt_ros.data.frame import LabelledFrame
from dadt_ros.sensors import SensorProfile, get_profile
from dadt_ros.sim.errors import SimulatorError
from dadt_ros.sim.labels import count_points_by_rays, difficulty_levels, occlusion_levels
from dadt_ros.sim.raycast import RayGrid, cast
from dadt_ros.sim.scene import Snapshot, resolve_location_shift
from dadt_ros.sim.street import SceneConfig, generate_scene


def simulate(
    sensor: str | SensorProfile,
    frames: int,
    seed: int,
    *,
    location_shift: str | float = "kitti",
    frames_per_scene: int = 10,
    fov_deg: float | None = None,
    mount_height: float | None = None,
    scene_config: SceneConfig | None = None,
) -> Iterator[LabelledFrame]:
    """Yield ``frames`` labelled scans of ``sensor`` (a name in :data:`PROFILES` or a profile).

    Scenes change every ``frames_per_scene`` frames; within a scene the ego and the moving objects
    advance one sensor revolution per frame. ``fov_deg`` crops points and labels to a horizontal
    field of view centred on +x (e.g. 81 for KITTI's camera) and sets truncation; ``mount_height``
    overrides the profile's. Output depends only on the arguments (scene ``k`` is drawn from
    ``np.random.default_rng([seed, k])``).
    """
    profile = get_profile(sensor)
    shift = resolve_location_shift(location_shift)
    if int(frames) != frames or frames < 0:
        raise SimulatorError(f"frames must be a non-negative integer, got {frames!r}")
    if int(frames_per_scene) != frames_per_scene or frames_per_scene < 1:
        raise SimulatorError(
            f"frames_per_scene must be a positive integer, got {frames_per_scene!r}"
        )
    if fov_deg is not None and not 0.0 < fov_deg <= 360.0:
        raise SimulatorError(f"fov_deg must be in (0, 360], got {fov_deg}")
    height = profile.mount_height if mount_height is None else float(mount_height)
    if not 0.2 <= height <= 5.0:
        raise SimulatorError(f"mount_height must be within 0.2..5 m, got {height}")
    return _frames(
        profile, int(frames), int(seed), shift, int(frames_per_scene), fov_deg, height, scene_config
    )


def _frames(
    profile: SensorProfile,
    frames: int,
    seed: int,
    shift: float,
    frames_per_scene: int,
    fov_deg: float | None,
    height: float,
    scene_config: SceneConfig | None,
) -> Iterator[LabelledFrame]:
    grid = RayGrid(profile)
    period_s = 1.0 / profile.rotation_hz
    for index in range(frames):
        scene_index, step = divmod(index, frames_per_scene)
        if step == 0:
            scene_rng = np.random.default_rng([seed, scene_index])
            scene = generate_scene(
                scene_rng, shift, scene_config, duration_s=frames_per_scene * period_s
            )
        meta = {
            "sensor": profile.name,
            "seed": seed,
            "frame_index": index,
            "scene_index": scene_index,
            "location_shift": shift,
            "mount_height": height,
            "intensity_scale": profile.intensity_scale,
            "fov_deg": fov_deg,
            "source": "dadt_ros.sim",
        }
        yield scan_snapshot(
            scene.snapshot(step * period_s, height),
            grid,
            np.random.default_rng([seed, scene_index, step, 1]),
            fov_deg=fov_deg,
            frame_id=f"{profile.name}-{seed}-{index:06d}",
            stamp_ns=index * profile.frame_period_ns,
            meta=meta,
        )


def scan_snapshot(
    snapshot: Snapshot,
    grid: RayGrid,
    rng: np.random.Generator,
    *,
    fov_deg: float | None = None,
    frame_id: str = "sim",
    stamp_ns: int = 0,
    meta: dict | None = None,
) -> LabelledFrame:
    """Scan one (possibly hand-made) snapshot with ``grid``'s sensor and label the result:
    objects with no ray on them (or wholly outside ``fov_deg``) are left out."""
    scan = cast(snapshot, grid, rng)
    n = len(snapshot.boxes)
    alone_owner = scan.alone_keys // grid.size
    alone = np.bincount(alone_owner, minlength=n)[:n]
    points, rays, ring = scan.points, scan.ray, scan.ring
    truncation = np.zeros(n)
    if fov_deg is not None and fov_deg < 360.0:
        half = np.radians(fov_deg) / 2.0
        in_fov = np.abs(grid.azimuth(scan.alone_keys % grid.size)) <= half
        alone_in = np.bincount(alone_owner[in_fov], minlength=n)[:n]
        truncation = np.where(alone > 0, 1.0 - alone_in / np.maximum(alone, 1), 1.0)
        keep_points = np.abs(grid.azimuth(rays)) <= half
        points, rays, ring = points[keep_points], rays[keep_points], ring[keep_points]
    occlusion = occlusion_levels(scan.visible_rays, alone)
    keep = (alone > 0) & (truncation < 1.0)
    boxes, names = snapshot.boxes[keep], snapshot.names[keep]
    occlusion, truncation = occlusion[keep], np.round(truncation[keep], 4)
    num_points = count_points_by_rays(grid, points, rays, boxes)
    distance = np.hypot(boxes[:, 0], boxes[:, 1])
    return LabelledFrame(
        frame_id=frame_id,
        points=points,
        boxes=boxes,
        names=names,
        difficulty=difficulty_levels(num_points, distance, occlusion, truncation),
        num_points=num_points,
        occlusion=occlusion,
        truncation=truncation,
        ring=ring.astype(np.int64),
        stamp_ns=stamp_ns,
        meta={"sensor": grid.profile.name} if meta is None else meta,
    )
