"""The frames of each target: its finetune pool and held-out evaluation set, read lazily."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from dadt_ros.data.frame import LabelledFrame
from dadt_ros.data.kitti import KittiDataset, read_label
from dadt_ros.data.loading import KittiFrames
from dadt_ros.sim.cache import SimRecipe, ensure_simulated
from research.experiments.protocol import (
    Protocol,
    ProtocolError,
    Target,
    block_split,
    fold_split,
    real_kitti_root,
    real_test_root,
    sample_positions,
)


@dataclass
class TargetData:
    """A target's frames. ``pool`` is what cells sample their finetune frames from,
    ``evaluation`` the held-out frames every cell is scored on."""

    target: Target
    pool: Sequence[LabelledFrame]
    evaluation: Sequence[LabelledFrame]
    roots: dict[str, str]
    class_counts: dict[str, dict[str, int]]

    def sample(self, count: int, seed: int) -> list[LabelledFrame]:
        """``count`` pool frames, uniformly with ``seed`` (nested across counts)."""
        return [self.pool[i] for i in sample_positions(len(self.pool), count, seed)]


def label_counts(dataset: KittiDataset, positions: Sequence[int]) -> dict[str, int]:
    """Objects per label name in the frames at ``positions`` (label files only, no points)."""
    counts: Counter = Counter()
    for position in positions:
        path = dataset.training / "label_2" / f"{dataset.frame_ids[position]}.txt"
        if path.is_file():
            counts.update(str(n) for n in read_label(path).names)
    return dict(sorted(counts.items()))


def sim_root(target: Target, frames: int, seed: int, progress: bool) -> Path:
    recipe = SimRecipe(target.sensor, frames, seed, float(target.location_shift))
    return ensure_simulated(recipe, progress=progress)


def real_split(
    root: str | Path, fov_only: bool = True
) -> tuple[KittiDataset, list[int], list[int]]:
    """KITTI 0005 in time blocks (:func:`block_split`); :class:`ProtocolError` unless both parts
    hold Cars (they enter the camera's view only in the last blocks)."""
    dataset = KittiDataset(root, fov_only=fov_only)
    finetune, evaluate = block_split(len(dataset))
    for part, positions in (("finetune", finetune), ("evaluation", evaluate)):
        if label_counts(dataset, positions).get("Car", 0) == 0:
            raise ProtocolError(f"{root}: the {part} part of the block split holds no Car")
    return dataset, finetune, evaluate


def real_folds(root: str | Path, target: Target) -> tuple[KittiDataset, list[int], list[int]]:
    """KITTI 0005 split as fold ``target.fold`` of :func:`fold_split`, stratified on the
    frames whose label file holds ``target.classes[0]`` (Car)."""
    dataset = KittiDataset(root, fov_only=target.fov_only)
    scored = target.classes[0]
    has_class = [label_counts(dataset, [i]).get(scored, 0) > 0 for i in range(len(dataset))]
    finetune, evaluate = fold_split(has_class, target.folds, target.fold, target.guard)
    if not any(has_class[i] for i in finetune):
        raise ProtocolError(f"{root}: fold {target.fold}'s finetune part holds no {scored}")
    return dataset, finetune, evaluate


def load_target(protocol: Protocol, name: str, progress: bool = True) -> TargetData:
    """Simulate (once, cached) or locate the target's frames."""
    target = protocol.target(name)
    if target.kind == "sim":
        pool_root = sim_root(target, target.pool_frames, target.pool_seed, progress)
        eval_root = sim_root(target, target.eval_frames, target.eval_seed, progress)
        pool_set, eval_set = KittiDataset(pool_root), KittiDataset(eval_root)
        pool = KittiFrames(pool_set, range(len(pool_set)))
        evaluation = KittiFrames(eval_set, range(len(eval_set)))
        counts = {
            "pool": label_counts(pool_set, range(len(pool_set))),
            "evaluation": label_counts(eval_set, range(len(eval_set))),
        }
        return TargetData(
            target, pool, evaluation, {"pool": str(pool_root), "evaluation": str(eval_root)}, counts
        )
    if target.test_split:
        return test_split_target(protocol, target)
    root = real_kitti_root(protocol)
    if target.folds:
        dataset, finetune, evaluate = real_folds(root, target)
    else:
        dataset, finetune, evaluate = real_split(root, fov_only=target.fov_only)
    if protocol.real_eval_frames is not None:
        evaluate = evaluate[-protocol.real_eval_frames :]  # the last frames: where Cars are
    counts = {
        "pool": label_counts(dataset, finetune),
        "evaluation": label_counts(dataset, evaluate),
    }
    if max(target.frame_counts) > len(finetune):
        raise ProtocolError(
            f"{name}: {max(target.frame_counts)} frames asked of a {len(finetune)}-frame part"
        )
    return TargetData(
        target,
        KittiFrames(dataset, finetune),
        KittiFrames(dataset, evaluate),
        {"pool": str(root), "evaluation": str(root)},
        counts,
    )


def test_split_target(protocol: Protocol, target: Target) -> TargetData:
    """The real protocol: every shared KITTI 0005 train frame to finetune on (the cells' own
    validation part included) and the test split (frames 132-153) to score on."""
    root, test_root = real_kitti_root(protocol), real_test_root(protocol)
    train = KittiDataset(root, fov_only=target.fov_only)
    test = KittiDataset(test_root, split="test", fov_only=target.fov_only)
    overlap = set(train.frame_ids) & set(test.frame_ids)
    if overlap:  # the two archives are disjoint; another root might not be
        raise ProtocolError(
            f"{len(overlap)} test frame(s) also in the train root, e.g. {min(overlap)}"
        )
    evaluate = list(range(len(test)))
    if protocol.real_eval_frames is not None:
        evaluate = evaluate[-protocol.real_eval_frames :]
    finetune = list(range(len(train)))
    if max(target.frame_counts) > len(finetune):
        raise ProtocolError(
            f"{target.name}: {max(target.frame_counts)} frames asked of {len(finetune)}"
        )
    counts = {"pool": label_counts(train, finetune), "evaluation": label_counts(test, evaluate)}
    return TargetData(
        target,
        KittiFrames(train, finetune),
        KittiFrames(test, evaluate),
        {"pool": str(root), "evaluation": str(test_root)},
        counts,
    )


def semi_pool(protocol: Protocol, progress: bool = True) -> Sequence[LabelledFrame]:
    """The semi-supervised experiment's pool: its own simulated frames of the semi target."""
    target = protocol.target(protocol.semi_target)
    root = sim_root(target, protocol.semi_pool_frames, protocol.semi_pool_seed, progress)
    dataset = KittiDataset(root)
    return KittiFrames(dataset, range(len(dataset)))
