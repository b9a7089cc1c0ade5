"""Which cells each experiment runs. Seeds pair frame samples: for one seed every method
finetunes on the same frames (:func:`dadt_ros.dadt.experiments.protocol.sample_positions`)."""

from __future__ import annotations

from dataclasses import replace

from dadt_ros.dadt.experiments.cells import CellSpec, variant_spec
from dadt_ros.dadt.experiments.protocol import Protocol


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


def plan_table1(protocol: Protocol) -> list[CellSpec]:
    kept = {s.key for s in figure_models(protocol).values()}
    specs = [direct_spec(protocol, "table1", name) for name in table1_targets(protocol)]
    for name in table1_targets(protocol):
        for frames in protocol.target(name).frame_counts:
            for seed in protocol.seeds:
                for variant in ("vanilla", "dadt"):
                    spec = variant_spec("table1", name, variant, frames, seed, label=variant)
                    specs.append(replace(spec, keep_checkpoint=spec.key in kept))
    return specs


def plan_real(protocol: Protocol) -> list[CellSpec]:
    name = next(t.name for t in protocol.targets if t.kind == "real")
    return [direct_spec(protocol, "real", name)] + [
        variant_spec("real", name, variant, frames, seed, label=variant)
        for frames in protocol.target(name).frame_counts
        for seed in protocol.seeds
        for variant in ("vanilla", "dadt")
    ]


ABLATION_ROWS = (  # variant, label, PLBG, L_o, L_c
    ("dadt", "full DADT", True, True, True),
    ("even_plbg", "even PLBG (paper's beam rule)", True, True, True),
    ("no_lc", "no L_c", True, True, False),
    ("no_lo", "no L_o", True, False, True),
    ("no_plbg", "no PLBG", False, True, True),
    ("vanilla", "vanilla", False, False, False),
)


def plan_ablation(protocol: Protocol) -> list[CellSpec]:
    target, frames = protocol.ablation_target, protocol.ablation_frames
    return [
        variant_spec("ablation", target, variant, frames, seed, label=label)
        for seed in protocol.seeds
        for variant, label, *_ in ABLATION_ROWS
    ]


LAMBDA_ROWS = (  # variant, label, lambda_o = lambda_c
    ("vanilla", "vanilla", 0.0),
    ("dadt", "DADT, lambda 1 (paper)", 1.0),
    ("dadt_lambda_0.3", "DADT, lambda 0.3", 0.3),
    ("dadt_lambda_0.1", "DADT, lambda 0.1", 0.1),
)


def plan_lambdas(protocol: Protocol) -> list[CellSpec]:
    """DADT with smaller lambda_o = lambda_c: do the regularisers outweigh L_det here?"""
    target, frames = protocol.lambda_target, protocol.lambda_frames
    return [
        variant_spec("lambdas", target, variant, frames, seed, label=label)
        for seed in protocol.seeds
        for variant, label, _ in LAMBDA_ROWS
    ]


HEIGHT_ROWS = (  # variant, label
    ("vanilla", "vanilla"),
    ("dadt", "DADT (teacher at the target sensor's height, as in the paper)"),
    ("dadt_height", "DADT, teacher moved to the source sensor's height"),
)


def height_settings(protocol: Protocol) -> list[tuple[str, int]]:
    """(target, frames) of the teacher-height study, most telling first: every target at the
    smallest count, then the larger ones (the real target only at its own counts)."""
    out = []
    for frames in sorted(protocol.height_frames):
        for name in protocol.height_targets:
            target = protocol.target(name)
            counts = target.frame_counts if target.kind == "real" else (frames,)
            out += [(name, n) for n in counts if (name, n) not in out]
    return out


def height_direct_specs(protocol: Protocol, name: str) -> list[CellSpec]:
    """The source model on ``name`` as it is (table1's / real's cell) and with every cloud
    moved to its own sensor's height (the shift estimated from the pool frames)."""
    seed = protocol.seeds[0]
    shifted = CellSpec(
        "height",
        name,
        "direct_height",
        0,
        seed,
        None,
        (name,),
        teacher_height="align",
        label="source model, clouds moved to its sensor's height",
    )
    return [direct_spec(protocol, "height", name), shifted]


def plan_height(protocol: Protocol) -> list[CellSpec]:
    """DADT with the teacher's cloud shifted to the source sensor's mounting height, against
    table1's (and real's) vanilla and DADT cells on the same frames; and the source model with
    and without the same shift."""
    direct = [s for name in protocol.height_targets for s in height_direct_specs(protocol, name)]
    return direct + [
        variant_spec("height", name, variant, frames, seed, label=label)
        for name, frames in height_settings(protocol)
        for seed in protocol.seeds
        for variant, label in HEIGHT_ROWS
    ]


def continual_specs(protocol: Protocol) -> dict[str, list[CellSpec]]:
    """Rows of the continual table, each a list over seeds (dependencies come first)."""
    a, b, frames = protocol.continual_a, protocol.continual_b, protocol.continual_frames
    ema = protocol.continual_ema
    both = (b, a)
    rows: dict[str, list[CellSpec]] = {k: [] for k in CONTINUAL_ROWS}
    rows["direct"].append(
        CellSpec(
            "continual",
            b,
            "direct_source",
            0,
            protocol.seeds[0],
            None,
            both,
            label="direct transfer (source model)",
        )
    )
    for seed in protocol.seeds:
        for method in ("vanilla", "dadt"):
            first = variant_spec(
                "continual",
                a,
                f"{method}_ema",
                frames,
                seed,
                base=method,
                ema_decay=ema,
                eval_targets=both,
                keep_checkpoint=True,
                label=f"{method} on A (EMA)",
            )
            second = variant_spec(
                "continual",
                b,
                f"{method}_a_then_b",
                frames,
                seed,
                base=method,
                ema_decay=ema,
                head="keep",
                init=first.key,
                eval_targets=both,
                label=f"{method} A->B (EMA)",
            )
            rows[f"{method}_a"].append(first)
            rows[f"{method}_ab"].append(second)
        rows["vanilla_b"].append(
            variant_spec("continual", b, "vanilla", frames, seed, label="vanilla on B")
        )
    return rows


CONTINUAL_ROWS = {
    "direct": "direct transfer: source model on B, no finetuning",
    "vanilla_a": "A only: vanilla on A (EMA), no B training",
    "dadt_a": "A only: DADT on A (EMA), no B training",
    "vanilla_b": "vanilla on B (from the source model)",
    "vanilla_ab": "vanilla A->B (EMA), control",
    "dadt_ab": "DADT A->B (EMA)",
}


def plan_continual(protocol: Protocol) -> list[CellSpec]:
    rows = continual_specs(protocol)
    return [
        *rows["direct"],
        *rows["vanilla_a"],
        *rows["dadt_a"],
        *rows["vanilla_b"],
        *rows["vanilla_ab"],
        *rows["dadt_ab"],
    ]


SEMI_ROWS = {
    "vanilla_labelled": "vanilla, labelled frames only",
    "dadt_labelled": "DADT, labelled frames only",
    "vanilla_pseudo": "vanilla, labelled + pseudo-labelled (SS)",
    "dadt_pseudo": "DADT, labelled + pseudo-labelled (SS)",
}


def semi_specs(protocol: Protocol) -> dict[str, list[CellSpec]]:
    target, n = protocol.semi_target, protocol.semi_labelled
    rows: dict[str, list[CellSpec]] = {k: [] for k in SEMI_ROWS}
    for seed in protocol.seeds:
        for method in ("vanilla", "dadt"):
            first = variant_spec(
                "semi",
                target,
                f"{method}_labelled",
                n,
                seed,
                base=method,
                pool="semi",
                keep_checkpoint=True,
                label=SEMI_ROWS[f"{method}_labelled"],
            )
            # Stage 2 starts again from the source model; the stage-1 model only labels.
            second = variant_spec(
                "semi",
                target,
                f"{method}_pseudo",
                n,
                seed,
                base=method,
                pool="semi",
                pseudo_from=first.key,
                label=SEMI_ROWS[f"{method}_pseudo"],
            )
            rows[f"{method}_labelled"].append(first)
            rows[f"{method}_pseudo"].append(second)
    return rows


def plan_semi(protocol: Protocol) -> list[CellSpec]:
    rows = semi_specs(protocol)
    return [spec for key in SEMI_ROWS for spec in rows[key]]


def plan_figures(protocol: Protocol) -> list[CellSpec]:
    return list(figure_models(protocol).values())
