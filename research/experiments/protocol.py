"""The experiment protocol in one place: targets, splits, frame counts, seeds and budgets.

Every number the report prints comes from a :class:`Protocol`; :func:`full_protocol` is the
paper's set-up scaled to this project (simulated KITTI- and Waymo-like targets, the real KITTI
drive 0005), :func:`quick_protocol` a minutes-long version of every experiment for ``make test``.
"""

from __future__ import annotations

import tarfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from dadt_ros.paths import cache_dir, shared_data_dir

#: Beams of the source sensor (the shipped model is pre-trained on a simulated Pandar40, the
#: 40-beam sensor of ONCE, the paper's source dataset).
SOURCE_BEAMS = 40
#: The tuner holds out this share of a cell's frames to choose its checkpoint (tuner default).
VAL_FRACTION = 0.2
#: Real KITTI 0005 is split by time in blocks of this many frames (even blocks finetune, odd
#: blocks evaluate), so neighbouring, nearly identical scans do not sit on both sides.
REAL_BLOCK = 11
#: Real KITTI 0005 cross-validated over time (:func:`fold_split`): this many folds ...
REAL_FOLDS = 4
#: ... each dropping from its finetune part the frames this close to an evaluated frame: at
#: 10 Hz a neighbouring scan shows nearly the same scene.
REAL_GUARD = 2
#: A frame count meaning "every frame of the finetune part" (the real folds' cells).
WHOLE_PART = 0
REAL_ARCHIVE = Path("kitti_0005") / "kitti_0005_train.tar.xz"
#: ST3D keeps pseudo boxes of score >= 0.6 (Yang et al., CVPR 2021, sec. 4.1).
PSEUDO_SCORE = 0.6


class ProtocolError(ValueError):
    """A protocol that cannot be run (bad sizes, a split without the objects it needs)."""


@dataclass(frozen=True)
class Target:
    """One target domain: where its finetune pool and held-out evaluation frames come from and
    how it is scored. ``kind`` is ``"sim"`` (made with :func:`ensure_simulated`; pool and
    evaluation are different seeds, so different scenes) or ``"real"`` (KITTI 0005 split by
    :func:`block_split`, or with ``folds`` > 0 fold ``fold`` of :func:`fold_split`).
    ``metrics[0]`` is what the tuner validates on. ``fov_only``: the frames are cropped to
    camera 2's view when read (real KITTI labels only that view)."""

    name: str
    kind: str
    metrics: tuple[str, ...]
    frame_counts: tuple[int, ...]
    classes: tuple[str, ...]
    sensor: str = "hdl64"
    location_shift: float = 0.0
    pool_frames: int = 128
    pool_seed: int = 0
    eval_frames: int = 100
    eval_seed: int = 1
    fov_only: bool = False
    source_beams: int = SOURCE_BEAMS
    folds: int = 0
    fold: int = 0
    guard: int = REAL_GUARD
    #: KITTI 0005's real protocol (issue 20): the pool is every shared train frame, the
    #: evaluation part the separate test split (frames 132-153), never trained or chosen on.
    test_split: bool = False

    def __post_init__(self) -> None:
        if self.kind not in ("sim", "real"):
            raise ProtocolError(f"target {self.name}: kind must be 'sim' or 'real'")
        if self.test_split and (self.kind != "real" or self.folds):
            raise ProtocolError(f"target {self.name}: the test split is a real target's, no folds")
        if not self.metrics or set(self.metrics) - {"kitti", "waymo"}:
            raise ProtocolError(f"target {self.name}: metrics must be kitti and/or waymo")
        if self.folds:
            if self.kind != "real" or not 0 <= self.fold < self.folds or self.guard < 0:
                raise ProtocolError(f"target {self.name}: folds need a real target, 0 <= fold")
            if self.frame_counts != (WHOLE_PART,):
                raise ProtocolError(f"target {self.name}: a fold trains on its whole part")
        elif self.test_split:
            if len(self.frame_counts) != 1 or 0 < self.frame_counts[0] < 2:
                raise ProtocolError(f"target {self.name}: one frame count, all (0) or >= 2")
        elif not self.frame_counts or min(self.frame_counts) < 2:
            raise ProtocolError(f"target {self.name}: frame counts must be >= 2 (one validates)")
        if self.kind == "sim" and max(self.frame_counts) > self.pool_frames:
            raise ProtocolError(
                f"target {self.name}: {max(self.frame_counts)} frames asked of a "
                f"{self.pool_frames}-frame pool"
            )


@dataclass(frozen=True)
class Protocol:
    """All constants of one run. Sizes of the later experiments name a target of ``targets``."""

    targets: tuple[Target, ...]
    quick: bool = False
    seeds: tuple[int, ...] = (0, 1, 2)
    steps: int = 200
    batch_size: int = 4
    validations: int = 4
    #: Every evaluation (and the source-model rows) scores inside camera 2's view: the models
    #: crop the front (second_small: x 0..51.2 m), and simulated roots label all around the car.
    eval_in_camera_view: bool = True
    ablation_target: str = "sim_waymo"
    ablation_frames: int = 96
    lambda_target: str = "sim_kitti"
    lambda_frames: int = 64
    #: The teacher-height study: these targets, at these frame counts on the simulated ones
    #: (the real one at its own), in this order (the first ones matter most).
    height_targets: tuple[str, ...] = ("sim_waymo", "real_kitti")
    height_frames: tuple[int, ...] = (32, 96)
    continual_a: str = "sim_waymo"
    continual_b: str = "sim_kitti"
    continual_frames: int = 96
    continual_ema: float = 0.999
    semi_target: str = "sim_kitti"
    semi_pool_frames: int = 400
    semi_pool_seed: int = 13
    semi_labelled: int = 12
    pseudo_score: float = PSEUDO_SCORE
    umap_target: str = "sim_kitti"
    umap_frames: int = 64
    context_target: str = "sim_waymo"
    context_frames: int = 96
    figure_beams: tuple[int, ...] = (16, 32, 64)
    figure_max_frames: int = 100  # eval frames whose objects feed the UMAPs
    context_frames_scored: int = 20  # eval frames averaged for the context-similarity numbers
    embedding: str = "umap"
    real_eval_frames: int | None = None  # None: the whole evaluation part
    real_root: str | None = None  # a KITTI-layout root instead of the shared archive
    #: The real protocol (``real_test``): KITTI 0005's test split instead of the shared archive
    #: (a root holding ``training/`` and ``ImageSets/test.txt``), ...
    real_test_root: str | None = None
    #: ... its optimiser steps (``dadt finetune``'s default: the protocol a user gets), ...
    real_test_steps: int = 400
    #: ... and the resamples of the test frames behind its confidence intervals.
    bootstrap_resamples: int = 1000

    def __post_init__(self) -> None:
        if not self.seeds or self.steps < 1 or self.batch_size < 1:
            raise ProtocolError("a protocol needs seeds, steps >= 1 and batch_size >= 1")
        names = [t.name for t in self.targets]
        if len(set(names)) != len(names):
            raise ProtocolError(f"target names repeat: {names}")
        for role in (
            "ablation_target",
            "lambda_target",
            "continual_a",
            "continual_b",
            "semi_target",
        ):
            if getattr(self, role) not in names:
                raise ProtocolError(f"{role}={getattr(self, role)!r} is not a target {names}")
        for role in ("umap_target", "context_target"):
            if getattr(self, role) not in names:
                raise ProtocolError(f"{role}={getattr(self, role)!r} is not a target {names}")
        for name in self.height_targets:
            target = self.target(name)
            if target.kind == "sim" and set(self.height_frames) - set(target.frame_counts):
                raise ProtocolError(
                    f"height_frames {self.height_frames} are not all {name}'s frame counts "
                    f"{target.frame_counts} (the study reuses table1's vanilla and DADT cells)"
                )
        if not 2 <= self.semi_labelled < self.semi_pool_frames:
            raise ProtocolError("semi: need 2 <= labelled frames < pool frames")
        needs = (  # a list: two roles may share a target
            (self.lambda_target, self.lambda_frames),
            (self.ablation_target, self.ablation_frames),
            (self.continual_a, self.continual_frames),
            (self.continual_b, self.continual_frames),
        )
        for name, count in needs:
            target = self.target(name)
            if target.kind == "sim" and count > target.pool_frames:
                raise ProtocolError(f"{name}: {count} frames asked of a {target.pool_frames} pool")
        for role, count in (("umap", self.umap_frames), ("context", self.context_frames)):
            target = self.target(getattr(self, f"{role}_target"))
            if count not in target.frame_counts:
                raise ProtocolError(
                    f"{role}_frames={count} is not one of {target.name}'s frame counts "
                    f"{target.frame_counts} (the figures use table1's models)"
                )

    def target(self, name: str) -> Target:
        for target in self.targets:
            if target.name == name:
                return target
        raise ProtocolError(f"no target {name!r} in {[t.name for t in self.targets]}")

    def with_target(self, name: str, **changes: Any) -> Protocol:
        """A copy with target ``name`` changed (tests shrink pools this way)."""
        targets = tuple(replace(t, **changes) if t.name == name else t for t in self.targets)
        return replace(self, targets=targets)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    def fold_targets(self) -> tuple[Target, ...]:
        """The real targets that are folds of a cross-validation, in fold order."""
        return tuple(t for t in self.targets if t.folds)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Protocol:
        values = dict(data)
        values["targets"] = tuple(
            Target(**{k: tuple(v) if isinstance(v, list) else v for k, v in t.items()})
            for t in data["targets"]
        )
        for key, value in values.items():
            if isinstance(value, list):
                values[key] = tuple(value)
        return cls(**values)


SIM_CLASSES = ("Car", "Pedestrian", "Cyclist")


def full_protocol(
    seeds: tuple[int, ...] = (0, 1, 2), steps: int = 200, batch_size: int = 4
) -> Protocol:
    """The paper's experiments at this project's scale (see docs/results/README.md). 200 steps
    of batch 4 per run: with 80 the new heads are still far from trained and every finetuned
    model scored below the source model (sim_kitti 32 frames: 17 vs 58 mean 3D AP)."""
    return Protocol(
        targets=(
            Target(
                "sim_kitti",
                "sim",
                ("kitti",),
                (32, 64, 96, 128),
                SIM_CLASSES,
                sensor="hdl64",
                location_shift=0.0,
                pool_frames=128,
                pool_seed=11,
                eval_frames=100,
                eval_seed=12,
            ),
            Target(
                "sim_waymo",
                "sim",
                ("waymo", "kitti"),
                (32, 64, 96, 128),
                SIM_CLASSES,
                sensor="waymo64",
                location_shift=1.0,
                pool_frames=128,
                pool_seed=21,
                eval_frames=100,
                eval_seed=22,
            ),
            Target(
                "real_kitti",
                "real",
                ("kitti",),
                (66,),  # every finetune block: real Cars are few (they enter at frame 109)
                ("Car",),
                sensor="hdl64",
                pool_frames=66,
                eval_frames=66,
                fov_only=True,
            ),
            *real_fold_targets(),
            Target(
                "real_kitti_test",
                "real",
                ("kitti",),
                (WHOLE_PART,),
                SIM_CLASSES,
                sensor="hdl64",
                pool_frames=0,
                eval_frames=0,
                fov_only=True,
                test_split=True,
            ),
        ),
        seeds=tuple(seeds),
        steps=steps,
        batch_size=batch_size,
    )


def real_fold_targets(folds: int = REAL_FOLDS) -> tuple[Target, ...]:
    """KITTI 0005 cross-validated by time (:func:`fold_split`), Car only: each fold finetunes on
    every frame of its finetune part and is scored on its evaluation part."""
    return tuple(
        Target(
            f"real_kitti_f{fold}",
            "real",
            ("kitti",),
            (WHOLE_PART,),
            ("Car",),
            sensor="hdl64",
            pool_frames=0,
            eval_frames=0,
            fov_only=True,
            folds=folds,
            fold=fold,
        )
        for fold in range(folds)
    )


def quick_protocol(seeds: tuple[int, ...] = (0,), steps: int = 3, batch_size: int = 2) -> Protocol:
    """Every experiment in minutes: 8-frame pools, 4/8 frames, 4 evaluation frames, PCA maps."""
    full = full_protocol(seeds, steps, batch_size)
    small = {"frame_counts": (4, 8), "pool_frames": 8, "eval_frames": 4}
    targets = tuple(
        replace(t, frame_counts=(4, 8)) if t.kind == "real" else replace(t, **small)
        for t in full.targets
        if not t.folds and not t.test_split
    )
    targets += tuple(replace(t, frame_counts=(8,)) for t in full.targets if t.test_split)
    targets += full.fold_targets()[:2]  # two of the folds: the plumbing, not the table
    return replace(
        full,
        targets=targets,
        quick=True,
        validations=1,
        ablation_frames=8,
        lambda_frames=8,
        height_frames=(4,),
        continual_frames=8,
        semi_pool_frames=12,
        semi_labelled=4,
        umap_frames=4,
        context_frames=8,
        figure_max_frames=4,
        context_frames_scored=2,
        embedding="pca",
        real_eval_frames=4,
        real_test_steps=steps,
        bootstrap_resamples=20,
    )


# ---------------------------------------------------------------------------------------------
# Sampling and splits


def sample_positions(pool_size: int, count: int, seed: int) -> list[int]:
    """``count`` positions of a ``pool_size`` pool, uniformly at random with ``seed``, sorted.
    For one seed the samples are nested (the first ``count`` of one permutation), so a larger
    count only adds frames."""
    if not 1 <= count <= pool_size:
        raise ProtocolError(f"cannot sample {count} frames from a pool of {pool_size}")
    order = np.random.default_rng(seed).permutation(pool_size)
    return sorted(int(i) for i in order[:count])


def block_split(num_frames: int, block: int = REAL_BLOCK) -> tuple[list[int], list[int]]:
    """Positions ``0..num_frames-1`` in time blocks of ``block``: even blocks (0, 2, ...) to
    finetune on, odd blocks (1, 3, ...) to evaluate on."""
    if block < 1 or num_frames < 2 * block:
        raise ProtocolError(f"{num_frames} frames do not make two blocks of {block}")
    finetune = [i for i in range(num_frames) if (i // block) % 2 == 0]
    evaluate = [i for i in range(num_frames) if (i // block) % 2 == 1]
    return finetune, evaluate


def fold_split(
    has_class: Sequence[bool], folds: int, fold: int, guard: int = REAL_GUARD
) -> tuple[list[int], list[int]]:
    """Cross-validation over time. The frames holding the scored class and the other frames are
    each cut into ``folds`` runs of consecutive frames; fold ``fold`` evaluates on the
    ``fold``-th run of both (so every fold's evaluation part holds the class) and finetunes on
    every frame more than ``guard`` frames away from an evaluated one. Returns (finetune,
    evaluate) positions."""
    with_class = [i for i, has in enumerate(has_class) if has]
    without = [i for i, has in enumerate(has_class) if not has]
    if not 0 <= fold < folds or len(with_class) < folds:
        raise ProtocolError(
            f"{len(with_class)} frames hold the class: too few for fold {fold} of {folds}"
        )
    runs = [
        np.array_split(np.asarray(part, dtype=int), folds)[fold] for part in (with_class, without)
    ]
    evaluate = sorted(int(i) for run in runs for i in run)
    near = {j for i in evaluate for j in range(i - guard, i + guard + 1)}
    finetune = [i for i in range(len(has_class)) if i not in near]
    return finetune, evaluate


def real_test_root(protocol: Protocol) -> Path:
    """KITTI 0005's test split root: ``protocol.real_test_root``, or the shared test archive
    extracted once (:func:`dadt_ros.data.shared_data.kitti_0005_test_root`)."""
    from dadt_ros.data.shared_data import kitti_0005_test_root

    if protocol.real_test_root is None:
        return kitti_0005_test_root()
    root = Path(protocol.real_test_root)
    if not (root / "ImageSets" / "test.txt").is_file():
        raise FileNotFoundError(f"{root}: no ImageSets/test.txt (not the test split's root)")
    return root


def real_kitti_root(protocol: Protocol) -> Path:
    """The KITTI 0005 root (holding ``training/``): ``protocol.real_root``, or the shared archive
    extracted once to ``<cache>/kitti_0005`` (reused when ``.extracted`` is there)."""
    if protocol.real_root is not None:
        root = Path(protocol.real_root)
        if not (root / "training" / "velodyne").is_dir():
            raise FileNotFoundError(f"{root}: no training/velodyne (not a KITTI-layout root)")
        return root
    out = cache_dir() / "kitti_0005"
    if not (out / ".extracted").exists():
        archive = shared_data_dir() / REAL_ARCHIVE
        if not archive.is_file():
            raise FileNotFoundError(
                f"real KITTI archive {archive} not found (set DADT_SHARED_DATA or place ../shared)"
            )
        out.mkdir(parents=True, exist_ok=True)
        with tarfile.open(archive) as tar:
            tar.extractall(out, filter="data")
        (out / ".extracted").touch()
    roots = sorted(p.parent for p in out.rglob("training") if (p / "velodyne").is_dir())
    if not roots:
        raise FileNotFoundError(f"{out}: no training/velodyne after extraction")
    return roots[0]
