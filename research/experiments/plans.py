"""Cells more than one experiment plans (each experiment's own plan is in its module under
:mod:`research.experiments.studies`). Seeds pair frame samples: for one seed every method
finetunes on the same frames (:func:`research.experiments.protocol.sample_positions`)."""

from __future__ import annotations

from research.experiments.cells import CellSpec, variant_spec
from research.experiments.protocol import Protocol


def table1_targets(protocol: Protocol) -> tuple[str, ...]:
    return tuple(t.name for t in protocol.targets if t.kind == "sim")


def figure_models(protocol: Protocol) -> dict[str, CellSpec]:
    """The seed-0 models the figures need, as table1 cells (kept on disk): the oracle (vanilla
    on the whole pool), vanilla/DADT at the UMAP and at the context-similarity frame counts."""
    seed = protocol.seeds[0]
    umap, context = protocol.umap_target, protocol.context_target
    wanted = {
        "oracle": (umap, "vanilla", protocol.target(umap).pool_frames),
        "vanilla_umap": (umap, "vanilla", protocol.umap_frames),
        "dadt_umap": (umap, "dadt", protocol.umap_frames),
        "vanilla_context": (context, "vanilla", protocol.context_frames),
        "dadt_context": (context, "dadt", protocol.context_frames),
    }
    out = {}
    for role, (target, variant, frames) in wanted.items():
        experiment = "table1" if frames in protocol.target(target).frame_counts else "figures"
        out[role] = variant_spec(
            experiment, target, variant, frames, seed, keep_checkpoint=True, label=variant
        )
    return out


def direct_spec(protocol: Protocol, experiment: str, target: str) -> CellSpec:
    """The source model scored on ``target`` as it is (no finetuning): the direct-transfer row."""
    seed = protocol.seeds[0]
    return CellSpec(experiment, target, "direct_source", 0, seed, None, (target,), label="direct")
