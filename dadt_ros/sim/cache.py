"""Simulated datasets on disk, made once and reused: the experiments' source and target domains.

A dataset is a KITTI-layout folder under the cache (``.cache/sim/<name>``) with a ``recipe.json``
naming exactly how it was made; a folder whose recipe differs, or that was left half-written, is
made again.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

from dadt_ros.paths import cache_dir


@dataclass(frozen=True)
class SimRecipe:
    """How a simulated dataset is made: sensor, frame count, seed, location and scene length."""

    sensor: str
    frames: int
    seed: int
    location_shift: str | float = "kitti"
    frames_per_scene: int = 10

    @property
    def name(self) -> str:
        """The dataset's folder name under the cache, unique per recipe."""
        return f"{self.sensor}_{self.location_shift}_s{self.seed}_n{self.frames}"


def ensure_simulated(
    recipe: SimRecipe, root: str | Path | None = None, progress: bool = True
) -> Path:
    """The folder holding ``recipe``'s frames in the KITTI layout, simulating them if needed."""
    from tqdm import tqdm

    from dadt_ros.sim.engine import simulate
    from dadt_ros.sim.kitti_writer import KittiWriter

    folder = Path(root) if root is not None else cache_dir() / "sim" / recipe.name
    stamp = folder / "recipe.json"
    wanted = asdict(recipe)
    if stamp.is_file() and json.loads(stamp.read_text()) == wanted:
        return folder
    if folder.exists():
        shutil.rmtree(folder)
    frames = simulate(
        recipe.sensor,
        recipe.frames,
        recipe.seed,
        location_shift=recipe.location_shift,
        frames_per_scene=recipe.frames_per_scene,
    )
    writer = KittiWriter(folder, "train")
    for frame in tqdm(
        frames, total=recipe.frames, desc=f"simulate {recipe.name}", disable=not progress
    ):
        writer.write(frame)
    writer.close()
    stamp.write_text(json.dumps(wanted))  # written last: its presence means the folder is whole
    return folder
