import json

from dadt_ros.data.kitti import KittiDataset
from dadt_ros.sim.cache import SimRecipe, ensure_simulated


def test_simulated_dataset_is_made_once_and_remade_when_the_recipe_changes(tmp_path):
    recipe = SimRecipe("vlp16", frames=2, seed=1)
    root = ensure_simulated(recipe, tmp_path / "ds", progress=False)
    ds = KittiDataset(root)
    assert len(ds) == 2 and ds[0].ring is not None
    mtime = (root / "recipe.json").stat().st_mtime_ns
    assert ensure_simulated(recipe, root, progress=False) == root
    assert (root / "recipe.json").stat().st_mtime_ns == mtime  # reused, not remade
    bigger = SimRecipe("vlp16", frames=3, seed=1)
    ensure_simulated(bigger, root, progress=False)
    assert len(KittiDataset(root)) == 3
    assert json.loads((root / "recipe.json").read_text())["frames"] == 3


def test_half_written_dataset_is_remade(tmp_path):
    root = tmp_path / "ds"
    (root / "training" / "velodyne").mkdir(parents=True)
    (root / "training" / "velodyne" / "000000.bin").write_bytes(b"junk")
    ensure_simulated(SimRecipe("vlp16", frames=1, seed=0), root, progress=False)
    assert len(KittiDataset(root)) == 1
