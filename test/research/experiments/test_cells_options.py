"""The experiment cells name their finetuning options as the options schema does, and keep the
paper's protocol (fresh head, best checkpoint, no camera view) apart from the user's rules."""

import dataclasses

from dadt_ros.dadt import options
from dadt_ros.dadt.options import BY_NAME


def test_experiment_cells_name_their_options_as_the_schema_and_keep_the_papers_protocol():
    from research.experiments.cells import (
        PAPER_RULES,
        SPEC_OPTIONS,
        VARIANTS,
        CellRunner,
        CellSpec,
    )

    assert {"head", "plbg", "plbg_select", "teacher_height", "ema_decay", "seed"} <= set(
        SPEC_OPTIONS
    )
    spec = CellSpec("table1", "sim_kitti", "dadt", 8, 0, "dadt", ("sim_kitti",))
    for name in SPEC_OPTIONS:
        assert BY_NAME[name].problem(getattr(spec, name)) is None, name
    assert spec.head == "new"  # the paper's fresh head
    assert options.problems(PAPER_RULES) == [] and set(PAPER_RULES) <= set(BY_NAME)
    for variant in VARIANTS.values():
        # "rules" is the cell's, not an option: which training rules the cell follows
        finetune = {k: v for k, v in variant.items() if k != "rules"}
        assert set(finetune) <= set(BY_NAME) and options.problems(finetune) == []
        assert variant.get("rules", "paper") in ("paper", "user")

    class Target:
        source_beams, metrics, fov_only = 32, ("waymo",), False

    class Data:
        target = Target()

    class Protocol:
        steps, batch_size, validations = 7, 2, 3

    runner = type(
        "Runner", (), {"protocol": Protocol(), "target_data": lambda self, name: Data()}
    )()
    config = CellRunner.finetune_config(runner, dataclasses.replace(spec, teacher_height="align"))
    assert (config.head, config.checkpoint_rule, config.camera_view, config.patience) == (
        "new",
        "best",
        "off",
        0,
    )
    assert (config.teacher_height, config.plbg_select, config.source_beams, config.steps) == (
        "align",
        "match",
        32,
        7,
    )
    assert config.metric == "waymo" and config.fov_deg == -1.0
    # the user's rules: the tuner's own defaults, not the paper's
    user = CellRunner.finetune_config(runner, dataclasses.replace(spec, rules="user", head="keep"))
    assert (user.head, user.checkpoint_rule, user.camera_view) == ("keep", "auto", "auto")
    # a cell's own steps, EMA and copy-paste reach the tuner's config (the real protocol's)
    own = CellRunner.finetune_config(
        runner, dataclasses.replace(spec, steps=400, ema_decay=0.99, copy_paste=6)
    )
    assert (own.steps, own.ema_decay, own.copy_paste) == (400, 0.99, 6)
