import argparse
import json
import os
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from dadt_ros.cli import main
from dadt_ros.models.checkpoint import save_checkpoint
from dadt_ros.models.detector import build_detector
from dadt_ros.paths import REPO_DIR
from dadt_ros.sim import get_profile
from dadt_ros.sim.cache import SimRecipe, ensure_simulated
from dadt_ros.train.synthetic import tiny_model_config
from research.experiments import protocol as protocols
from research.experiments.cells import CellRunner, CellStore
from research.experiments.plans import figure_models
from research.experiments.protocol import (
    Protocol,
    ProtocolError,
    block_split,
    fold_split,
    quick_protocol,
    sample_positions,
)
from research.experiments.report import aggregate, compare
from research.experiments.runner import ORDER, run_experiments, write_report
from research.experiments.studies.lambdas import plan as plan_lambdas
from research.experiments.studies.table1 import plan as plan_table1
from research.experiments.targets import real_split


def small_protocol(real_root: Path, real_test_root: Path) -> Protocol:
    """Quick mode shrunk to one optimiser step per cell: 16-beam clouds, 2-frame pools and
    samples (one frame trains, one validates), 2 evaluation frames."""
    quick = quick_protocol(steps=1, batch_size=1)
    sim = {"sensor": "vlp16", "pool_frames": 2, "eval_frames": 2, "frame_counts": (2,)}
    # 16-beam clouds: the teacher's PLBG view keeps 8 of them
    targets = tuple(
        replace(t, **sim, source_beams=8)
        if t.kind == "sim"
        else replace(t, source_beams=8)
        if t.folds
        else replace(t, frame_counts=(2,), source_beams=8)
        for t in quick.targets
    )
    return replace(
        quick,
        targets=targets,
        ablation_frames=2,
        lambda_frames=2,
        height_frames=(2,),
        continual_frames=2,
        semi_pool_frames=3,
        semi_labelled=2,
        umap_frames=2,
        context_frames=2,
        figure_beams=(4, 8, 16),
        figure_max_frames=2,
        context_frames_scored=1,
        real_eval_frames=2,
        real_root=str(real_root),
        real_test_root=str(real_test_root),  # never the shared test split, present or not
    )


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory, as_test_split):
    """One quick ``dadt experiment all`` on a tiny random model; a simulated KITTI-layout drive
    of 22 frames (two blocks of 11) stands in for real KITTI 0005."""
    base = tmp_path_factory.mktemp("experiments")
    cache, out = base / "cache", base / "out"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DADT_CACHE", str(cache))
        drive = ensure_simulated(SimRecipe("vlp16", 22, 5, 0.0, 11), progress=False)
        test_split = as_test_split(
            ensure_simulated(SimRecipe("vlp16", 3, 9, 0.0, 3), progress=False), 100
        )
        protocol = small_protocol(drive, test_split)
        mp.setattr(protocols, "quick_protocol", lambda **_: protocol)
        torch.manual_seed(0)
        config = {"model": tiny_model_config(), "train": {"augment": {"flip_y": True}}}
        source = base / "tiny.pt"
        save_checkpoint(
            source,
            build_detector(config["model"]),
            config=config,
            sensor="pandar40",
            data_summary={},
        )
        argv = ["experiment", "all", "--quick", "--out", str(out), "--init", str(source)]
        threads = torch.get_num_threads()
        try:  # one thread: two would spin against each other on busy cores
            assert main([*argv, "--no-progress", "--threads", "1"]) == 0
        finally:
            torch.set_num_threads(threads)
    return {"out": out, "cache": cache, "protocol": protocol, "argv": argv, "source": source}


def test_quick_run_writes_every_experiments_cells(quick_run):
    cells = CellStore(quick_run["out"]).all()
    experiments = {c["experiment"] for c in cells.values()}
    # every registered experiment (test_experiment_registry pins the list) wrote cells, except
    # the figures, which draw from the others' models
    assert experiments == set(ORDER) - {"figures"}
    # the teacher-height row moves the teacher to the Pandar40's 1.6 m above the VLP-16's road
    height = cells["height__sim_waymo__dadt_height__n2__s0"]
    assert height["spec"]["teacher_height"] == "align" and height["reused_from"] is None
    assert height["finetune"]["teacher_z_shift"] == pytest.approx(
        get_profile("vlp16").mount_height - 1.6, abs=0.1
    )
    assert (
        cells["height__real_kitti__dadt__n2__s0"]["reused_from"] == "real__real_kitti__dadt__n2__s0"
    )
    shifted = cells["height__sim_waymo__direct_height__n0__s0"]
    assert shifted["finetune"] is None and shifted["reused_from"] is None
    assert shifted["eval_z_shift"] == pytest.approx(
        get_profile("vlp16").mount_height - 1.6, abs=0.1
    )
    assert (
        cells["height__sim_waymo__direct_source__n0__s0"]["reused_from"]
        == "table1__sim_waymo__direct_source__n0__s0"
    )
    # the lambda rows finetune with the smaller weights; lambda 1 is table1's cell, copied
    small = cells["lambdas__sim_kitti__dadt_lambda_0.1__n2__s0"]
    assert small["spec"]["lambda_o"] == small["spec"]["lambda_c"] == 0.1
    assert small["finetune"]["steps"] >= 1 and small["reused_from"] is None
    assert (
        cells["lambdas__sim_kitti__dadt__n2__s0"]["reused_from"]
        == "table1__sim_kitti__dadt__n2__s0"
    )
    # so do the kept-head ones, and the teacher row keeps the target's height; vanilla and
    # DADT's defaults are table1_keep's cells
    kept_small = cells["keep_dadt__sim_kitti__dadt_keep_lambda0.1__n2__s0"]
    assert kept_small["spec"]["lambda_o"] == kept_small["spec"]["lambda_c"] == 0.1
    assert kept_small["spec"]["head"] == "keep" and kept_small["reused_from"] is None
    teacher_off = cells["keep_dadt__sim_waymo__dadt_keep_teacher_off__n2__s0"]
    assert teacher_off["spec"]["teacher_height"] == "off"
    assert teacher_off["finetune"]["teacher_z_shift"] == 0.0
    assert "keep_dadt__sim_waymo__dadt_keep_lambda0.1__n2__s0" not in cells  # sim_kitti only
    for target in ("sim_kitti", "sim_waymo"):
        for variant in ("dadt_keep", "vanilla_keep"):
            assert (
                cells[f"keep_dadt__{target}__{variant}__n2__s0"]["reused_from"]
                == f"table1_keep__{target}__{variant}__n2__s0"
            )
    table1 = [s.key for s in plan_table1(quick_run["protocol"])]
    assert set(table1) <= set(cells)
    # the source model as it is, once per target: the direct-transfer rows
    direct = cells["table1__sim_kitti__direct_source__n0__s0"]
    assert direct["finetune"] is None and direct["eval"]["sim_kitti"]["summary"]
    assert "real__real_kitti__direct_source__n0__s0" in cells
    cell = cells[next(k for k in table1 if "direct" not in k)]
    assert cell["eval"]["sim_kitti"]["summary"]["kitti_3d_mod_map"] is not None
    assert cell["finetune"]["steps"] >= 1 and cell["finetune"]["s_per_step"] > 0
    assert cell["command"].startswith("dadt experiment all --out")
    # the ablation's full-DADT row is table1's identical cell, copied, not trained again
    full = cells["ablation__sim_waymo__dadt__n2__s0"]
    assert full["reused_from"] == "table1__sim_waymo__dadt__n2__s0"
    # A->B starts from A's kept checkpoint and keeps its head; stage-2 semi used pseudo labels
    ab = cells["continual__sim_kitti__dadt_a_then_b__n2__s0"]["spec"]
    assert ab["init"] == "continual__sim_waymo__dadt_ema__n2__s0" and ab["head"] == "keep"
    semi = cells["semi__sim_kitti__dadt_pseudo__n2__s0"]
    assert semi["train"]["pseudo_frames"] == 1 and semi["pseudo"]["threshold"] == 0.6
    assert cells["real__real_kitti__vanilla__n2__s0"]["eval"]["real_kitti"]["fov_only"]
    # only the cells that later cells or figures need keep their checkpoints
    kept = {p.stem for p in (quick_run["out"] / "checkpoints").glob("*.pt")}
    assert {s.key for s in figure_models(quick_run["protocol"]).values()} <= kept
    assert "ablation__sim_waymo__no_lc__n2__s0" not in kept
    assert not (quick_run["out"] / "work").exists()


def test_real_folds_keep_the_head_use_the_tuners_rules_and_pool_the_folds(quick_run):
    cells = CellStore(quick_run["out"]).all()
    folds = [t.name for t in quick_run["protocol"].fold_targets()]
    assert len(folds) == 2
    for fold in folds:
        cell = cells[f"real_folds__{fold}__dadt_keep__nall__s0"]
        assert cell["spec"]["head"] == "keep" and cell["spec"]["rules"] == "user"
        assert cell["spec"]["teacher_height"] == "auto"
        # the whole finetune part, and nothing of the scored frames or their guard
        used = set(cell["train"]["train_ids"]) | set(cell["train"]["val_ids"])
        scored = set(cell["eval"][fold]["detections"])
        assert scored and not used & scored
        assert cell["finetune"]["kept"] in ("best", "last")
    report = (quick_run["out"] / "report.md").read_text()
    assert "## Real KITTI 0005, cross-validated" in report
    assert "**Pooled over the folds" in report and "Targets:" in report
    results = json.loads((quick_run["out"] / "results.json").read_text())
    pooled = results["experiments"]["real_folds"]["real_folds"]["3D"]["pooled"]
    assert pooled["dadt_keep"]["n"] == 1 and pooled["direct"]["n"] == 1
    breakdown = results["experiments"]["real_folds"]["real_folds"]["box_errors"]["dadt_keep"]
    assert breakdown["class"] == "Car" and "all" in breakdown["oracle_ap_moderate"]
    assert "Where the Car AP goes" in report


def test_pooled_score_scores_every_folds_frames_with_its_own_detections(quick_run, monkeypatch):
    from dadt_ros.data.frame import Detections
    from research.experiments.scoring import detections_json, pooled_score
    from research.experiments.targets import load_target

    monkeypatch.setenv("DADT_CACHE", str(quick_run["cache"]))
    protocol = quick_run["protocol"]
    parts = []
    for target in protocol.fold_targets():
        evaluation = list(load_target(protocol, target.name, progress=False).evaluation)
        perfect = {
            f.frame_id: detections_json(Detections(f.boxes, f.names, [0.9] * len(f.names)))
            for f in evaluation
        }
        parts.append((evaluation, {"detections": perfect}))
    summary = pooled_score(parts, ("Car",), fov_only=True)
    assert summary["kitti_3d_mod/Car"] == pytest.approx(summary["ceiling_3d_mod/Car"])
    assert summary["kitti_3d_mod/Car"] > 0
    empty = [(frames, {"detections": {}}) for frames, _ in parts]
    with pytest.raises(KeyError, match="no stored detections"):
        pooled_score(empty, ("Car",), fov_only=True)


def test_second_run_trains_nothing(quick_run, monkeypatch):
    from dadt_ros.dadt import tuner

    def no_training(*args, **kwargs):
        raise AssertionError("a finished cell was trained again")

    monkeypatch.setattr(tuner, "finetune", no_training)
    monkeypatch.setenv("DADT_CACHE", str(quick_run["cache"]))
    before = {p.name: p.stat().st_mtime_ns for p in (quick_run["out"] / "cells").iterdir()}
    _, runner = run_experiments(
        ["all"],
        quick_run["out"],
        quick_run["protocol"],
        quick_run["source"],
        progress=False,
        log=lambda _: None,
    )
    assert runner.finetunes == 0
    after = {p.name: p.stat().st_mtime_ns for p in (quick_run["out"] / "cells").iterdir()}
    assert after == before


def test_report_has_the_tables_and_links_existing_pngs(quick_run):
    out = quick_run["out"]
    report = (out / "report.md").read_text()
    titles = (
        "Table I/II",
        "Table I/II with the pre-trained head kept",
        "Real KITTI 0005",
        "Table III",
        "Regulariser weight",
        "Teacher height",
        "Learning rate of a finetune with the head kept",
        "DADT's settings with the head kept",
    )
    for title in (*titles, "Table IV", "Table V", "Figures"):
        assert f"## {title}" in report
    rates = report.split("## Learning rate of a finetune")[1].split("\n## ")[0]
    for lr in ("0.002", "0.0005", "0.0002"):  # each rate has a finished row for both methods
        rows = [r for r in rates.splitlines() if r.startswith(("| vanilla |", "| DADT |"))]
        assert sum(f"| {lr} |" in r and "pending" not in r for r in rows) == 2, lr
    settings = report.split("## DADT's settings with the head kept")[1].split("\n## ")[0]
    rows = [r for r in settings.splitlines() if r.startswith("| DADT")]
    assert len(rows) == 3 * 2 + 1  # defaults, teacher, lambda 0.3 on both; lambda 0.1 on one
    assert all("pending" not in r and "(" in r.split("|")[-2] for r in rows), rows
    assert "gap (DADT - vanilla)" in report and "Teacher's added cost" in report
    assert "dadt experiment all --out" in report and "Quick mode" in report
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert {"ablation.png", "umap_models.png", "context_dadt.png", "umap_beams.png"} <= set(links)
    for link in links:
        assert (out / link).is_file() and (out / link).read_bytes()[:4] == b"\x89PNG"
    results = json.loads((out / "results.json").read_text())
    assert set(results["experiments"]) == set(ORDER)
    assert results["targets"]["real_kitti"]["class_counts"]["evaluation"]


def test_spec_id_follows_what_decides_a_cell(quick_run):
    protocol = quick_run["protocol"]
    runner = CellRunner(quick_run["out"], protocol, quick_run["source"], progress=False)
    spec = plan_table1(protocol)[0]
    same_elsewhere = replace(spec, experiment="ablation", label="other")
    longer = CellRunner(
        quick_run["out"], replace(protocol, steps=5), quick_run["source"], progress=False
    )
    assert runner.spec_id(spec) == runner.spec_id(same_elsewhere)
    assert runner.spec_id(spec) != longer.spec_id(spec)
    assert runner.spec_id(spec) != runner.spec_id(replace(spec, seed=7))
    # options added later change the id only away from their defaults (old cells stay valid)
    assert runner.spec_id(replace(spec, teacher_height="off", lambda_o=1.0)) == runner.spec_id(spec)
    assert runner.spec_id(replace(spec, teacher_height="align")) != runner.spec_id(spec)
    assert runner.spec_id(replace(spec, rules="paper")) == runner.spec_id(spec)
    assert runner.spec_id(replace(spec, rules="user")) != runner.spec_id(spec)


def test_spec_id_follows_the_training_rules_a_cell_resolves(quick_run, monkeypatch):
    from dadt_ros.dadt.tuner import FinetuneConfig
    from research.experiments import cells as cells_module

    protocol = quick_run["protocol"]
    runner = CellRunner(quick_run["out"], protocol, quick_run["source"], progress=False)
    paper = next(s for s in plan_table1(protocol) if s.method is not None)
    assert paper.method is not None and paper.rules == "paper"
    user = replace(paper, rules="user")
    ids = {name: runner.spec_id(spec) for name, spec in (("paper", paper), ("user", user))}
    # a rate given as the one in force hashes as if not given; another one is a new cell
    in_force = FinetuneConfig(head=user.head).peak_lr()
    assert runner.spec_id(replace(user, lr=in_force)) == ids["user"]
    assert runner.spec_id(replace(paper, lr=cells_module.PAPER_RULES["lr"])) == ids["paper"]
    assert runner.spec_id(replace(user, lr=1e-4)) != ids["user"]
    # the paper's rows train at the paper's rate whatever the tuner's default; user rows take it
    assert runner.finetune_config(paper).peak_lr() == cells_module.PAPER_RULES["lr"]
    assert runner.finetune_config(user).peak_lr() == in_force
    assert runner.finetune_config(replace(user, lr=1e-4)).lr == 1e-4
    # a tuner default changed since the stored user-rule cells trained makes them stale
    earlier = dict(cells_module.USER_DEFAULTS_HASHED_FROM, lr=in_force * 2)
    monkeypatch.setattr(cells_module, "USER_DEFAULTS_HASHED_FROM", earlier)
    assert runner.spec_id(user) != ids["user"]
    assert runner.spec_id(paper) == ids["paper"]


def test_a_cell_is_current_while_its_training_rules_are(monkeypatch):
    from dadt_ros.dadt import options
    from research.experiments.cells import CellSpec, rules_current, training_rules

    spec = CellSpec("x", "sim_kitti", "vanilla_keep", 32, 0, "vanilla", ("sim_kitti",))
    user = replace(spec, head="keep", rules="user")
    cell = {"spec": {"method": "vanilla", "head": "keep", "rules": "user"}}
    assert rules_current({"spec": {"method": None}})  # nothing trained, nothing to be stale
    assert rules_current({"spec": {"method": "dadt"}})  # a paper-rule cell without its rules
    legacy_current = rules_current(cell)  # stored before rules were: at the first default
    assert legacy_current == (options.LR_BY_HEAD["keep"] == 2e-3)
    recorded = {**cell, "training_rules": training_rules(user)}
    assert rules_current(recorded)
    monkeypatch.setattr(options, "LR_BY_HEAD", {**options.LR_BY_HEAD, "keep": 1e-5})
    assert not rules_current(recorded)  # the default moved on: recompute
    explicit = replace(user, lr=3e-4)
    given = {"spec": {**cell["spec"], "lr": 3e-4}, "training_rules": training_rules(explicit)}
    assert rules_current(given)  # a cell's own rate does not follow the default


def test_stored_kept_head_cells_keep_their_ids(monkeypatch):
    """The stored kept-head cells match their spec ids exactly when they trained under the
    rules their specs resolve to; those stored before the rules were recorded trained at the
    kept head's first default rate, and match under it."""
    from dadt_ros.dadt import options
    from dadt_ros.models.pretrained import SHIPPED_CHECKPOINT
    from research.experiments.cells import USER_DEFAULTS_HASHED_FROM, rules_current
    from research.experiments.registry import get

    results = REPO_DIR / "docs" / "results"
    source = REPO_DIR / "dadt_ros" / "models" / "pretrained" / SHIPPED_CHECKPOINT
    if not (results / "keep" / "cells").is_dir() or not source.is_file():
        pytest.skip("docs/results/keep or the shipped model is not in this checkout")

    rules_recorded: dict[str, bool] = {}

    def stored(then: bool) -> dict[str, bool]:
        """Each stored finetune cell's key -> whether its id matches and it is current."""
        if then:
            first = {**options.LR_BY_HEAD, "keep": USER_DEFAULTS_HASHED_FROM["lr"]}
            monkeypatch.setattr(options, "LR_BY_HEAD", first)
        else:
            monkeypatch.undo()
        found = {}
        for folder, name, steps in (
            ("keep", "table1_keep", 100),
            ("keep", "keep_lr", 100),
            ("folds", "real_folds", 150),
            ("folds_lr2e-3", "real_folds", 150),
        ):
            protocol = replace(protocols.full_protocol(), seeds=(0,), steps=steps)
            runner = CellRunner(results / folder, protocol, source, progress=False)
            for spec in get(name).plan(protocol):
                cell = runner.store.load(spec.key)
                if cell is not None and spec.method is not None:
                    key = f"{folder}/{spec.key}"
                    matches = cell["spec_id"] == runner.spec_id(spec)
                    assert matches == rules_current(cell), key
                    found[key] = matches
                    rules_recorded[key] = "training_rules" in cell
        return found

    then, now = stored(True), stored(False)
    assert set(then) == set(now) and len(now) >= 4 + 2 + 8
    # cells stored before the rules were recorded all trained at the first rate
    assert all(then[key] for key, recorded in rules_recorded.items() if not recorded)


def test_cells_made_before_the_folds_keep_their_ids():
    """The fold fields of a target enter a cell's id only on fold targets: table1's and real's
    stored full-run cells still match their spec ids."""
    from dadt_ros.models.pretrained import SHIPPED_CHECKPOINT
    from research.experiments.cells import target_identity

    full = protocols.full_protocol()
    assert "folds" not in target_identity(full.target("real_kitti"))
    assert target_identity(full.target("real_kitti_f1"))["fold"] == 1
    stored = REPO_DIR / "docs" / "results" / "full" / "cells"
    source = REPO_DIR / "dadt_ros" / "models" / "pretrained" / SHIPPED_CHECKPOINT
    if not stored.is_dir() or not source.is_file():
        pytest.skip("docs/results/full or the shipped model is not in this checkout")
    runner = CellRunner(stored.parent, full, source, progress=False)
    from research.experiments.studies import real as real_study

    for spec in real_study.plan(full):
        cell = runner.store.load(spec.key)
        assert cell is not None and cell["spec_id"] == runner.spec_id(spec), spec.key


# ---------------------------------------------------------------------------------------------
# Aggregation on hand-made cells


def test_aggregate_and_gap_math():
    stat = aggregate([1.0, 2.0, None, float("nan"), 3.0])
    assert (stat.mean, stat.std, stat.n) == (2.0, 1.0, 3)
    assert aggregate([]).mean is None and aggregate([4.0]).std == 0.0
    gap = compare({0: 1.0, 1: 2.0, 2: 3.0}, {0: 4.0, 1: 5.0, 2: 0.0})
    assert gap.value == pytest.approx(3.0 - 2.0)
    assert gap.threshold == pytest.approx(np.std([4.0, 5.0, 0.0], ddof=1))
    assert gap.exceeds is False and (gap.wins, gap.pairs) == (2, 3)
    clear = compare({0: 1.0, 1: 1.2}, {0: 3.0, 1: 3.2})
    assert clear.exceeds is True and clear.verdict().startswith("yes")
    assert compare({0: 1.0}, {0: 2.0}).exceeds is None


def _cell(spec, value, method_seconds):
    return {
        "key": spec.key,
        "experiment": spec.experiment,
        "label": spec.label,
        "spec": {"method": spec.method, "eval_targets": list(spec.eval_targets)},
        "eval": {
            t: {
                "summary": {"kitti_3d_mod_map": value, "waymo_ap_l1_mean": value},
                "frames_per_s": 10.0,
            }
            for t in spec.eval_targets
        },
        "finetune": {"s_per_step": method_seconds, "frames_per_s": 4.0, "plbg_seconds": 0.5}
        if spec.method
        else None,
        "reused_from": None,
        "wall_seconds": 60.0,
        "command": "dadt experiment table1 --out R",
        "protocol": {  # the budget of the default protocol, so the report counts the cell
            key: getattr(protocols.full_protocol(), key)
            for key in ("steps", "batch_size", "validations", "quick")
        },
        "source": {"path": "src.pt", "sha256": "ab" * 32},
    }


def test_report_from_hand_made_cells(tmp_path):
    protocol = protocols.full_protocol()
    store = CellStore(tmp_path)
    # vanilla 10, 12, 14 at every count; DADT +6 at 32 frames, -1 at the others
    for spec in plan_table1(protocol):
        base = 10.0 + 2 * spec.seed
        dadt = base + (6.0 if spec.frames == 32 else -1.0)
        value = dadt if spec.variant == "dadt" else base
        store.save(_cell(spec, value, 1.5 if spec.variant == "dadt" else 1.0))
    entry = {"protocol": protocol.to_json(), "status": "done"}
    (tmp_path / "protocols.json").write_text(json.dumps({"table1": entry}))
    report = write_report(tmp_path).read_text()
    assert "Direct transfer on sim_kitti (the source model, no finetuning): " in report
    assert "| 32 | 12.00 ± 2.00 | 18.00 ± 2.00 | +6.00 | yes (std 2.00) | 3/3 |" in report
    assert "| 64 | 12.00 ± 2.00 | 11.00 ± 2.00 | -1.00 | no (std 2.00) | 0/3 |" in report
    assert "does **not** beat the baseline at 64 frames, 96 frames, 128 frames" in report
    assert "Teacher's added cost: +0.500 s/step" in report
    assert "![AP vs frames on sim_kitti](ap_vs_frames_sim_kitti.png)" in report
    assert (tmp_path / "ap_vs_frames_sim_kitti.png").is_file()
    results = json.loads((tmp_path / "results.json").read_text())
    gap = results["experiments"]["table1"]["sim_kitti"]["32"]["gap"]
    assert gap["gap"] == pytest.approx(6.0) and gap["exceeds_std"] is True


def test_lambda_is_chosen_per_seed_on_validation_not_evaluation(tmp_path):
    protocol = replace(protocols.full_protocol(), seeds=(0, 1))
    store = CellStore(tmp_path)
    # (evaluation score, validation score): seed 0's best validation is lambda 0.3, seed 1's
    # lambda 0.1; lambda 1 has the best evaluation score and must not be picked for it
    scores = {
        "vanilla": ((10.0, 5.0), (12.0, 5.0)),
        "dadt": ((40.0, 1.0), (40.0, 1.0)),
        "dadt_lambda_0.3": ((20.0, 9.0), (11.0, 2.0)),
        "dadt_lambda_0.1": ((30.0, 3.0), (16.0, 8.0)),
    }
    for spec in plan_lambdas(protocol):
        evaluation, validation = scores[spec.variant][spec.seed]
        cell = _cell(spec, evaluation, 1.0)
        cell["finetune"]["val_score"] = validation
        store.save(cell)
    entry = {"protocol": protocol.to_json(), "status": "done"}
    (tmp_path / "protocols.json").write_text(json.dumps({"lambdas": entry}))
    report = write_report(tmp_path).read_text()
    row = "| DADT, lambda chosen on validation (seed 0: 0.3, seed 1: 0.1) |"
    assert row in report
    assert "| 18.00 ± 2.83 | +7.00 (" in report.split(row)[1].split("\n")[0]  # 20 and 16
    data = json.loads((tmp_path / "results.json").read_text())["experiments"]["lambdas"]
    assert data["lambda_by_validation"]["chosen"] == {"0": 0.3, "1": 0.1}
    # a seed with a DADT lambda still running is not picked yet
    (tmp_path / "cells" / f"{plan_lambdas(protocol)[-1].key}.json").unlink()
    assert "seed 0: 0.3)" in write_report(tmp_path).read_text()


def test_stale_cells_are_left_out_of_the_report(tmp_path):
    protocol = protocols.full_protocol()
    spec = plan_table1(protocol)[0]
    cell = _cell(spec, 50.0, 1.0)
    cell["protocol"]["steps"] = 999  # made under another budget
    CellStore(tmp_path).save(cell)
    entry = {"protocol": protocol.to_json(), "status": "done"}
    (tmp_path / "protocols.json").write_text(json.dumps({"table1": entry}))
    assert "50.00" not in write_report(tmp_path).read_text()


# ---------------------------------------------------------------------------------------------
# Protocol, splits, errors


def test_protocol_round_trips_and_checks_sizes():
    for protocol in (protocols.full_protocol(), quick_protocol()):
        assert Protocol.from_json(json.loads(json.dumps(protocol.to_json()))) == protocol
    full = protocols.full_protocol()
    assert full.target("sim_kitti").pool_seed != full.target("sim_kitti").eval_seed
    with pytest.raises(ProtocolError, match="256 frames asked of a 128-frame pool"):
        full.with_target("sim_kitti", frame_counts=(256,))
    with pytest.raises(ProtocolError, match="umap_frames"):
        replace(full, umap_frames=50)
    with pytest.raises(ProtocolError, match="not a target"):
        replace(full, ablation_target="nuscenes")


def test_sampling_is_seeded_nested_and_checked():
    a = sample_positions(128, 32, seed=1)
    assert a == sample_positions(128, 32, seed=1) and a != sample_positions(128, 32, seed=2)
    assert set(a) <= set(sample_positions(128, 64, seed=1)) and len(set(a)) == 32
    with pytest.raises(ProtocolError, match="cannot sample"):
        sample_positions(10, 11, seed=0)


def test_block_split_alternates_blocks_of_eleven():
    finetune, evaluate = block_split(132)
    assert finetune[:12] == [*range(11), 22] and evaluate[:2] == [11, 12]
    assert len(finetune) == len(evaluate) == 66 and not set(finetune) & set(evaluate)
    with pytest.raises(ProtocolError):
        block_split(15)


def test_real_kitti_split_has_cars_on_both_sides(kitti_0005):
    from research.experiments.targets import label_counts

    dataset, finetune, evaluate = real_split(kitti_0005)
    assert len(finetune) == len(evaluate) == 66
    for part in (finetune, evaluate):
        assert label_counts(dataset, part)["Car"] > 0
    # Cars enter at frame 109: block 9 (evaluate) and blocks 10 (finetune) and 11 (evaluate)
    car_frames = [i for i in range(len(dataset)) if "Car" in label_counts(dataset, [i])]
    assert car_frames[0] == 109 and set(car_frames) & set(finetune) == set(range(110, 121))


def test_fold_split_puts_the_class_in_every_fold_and_guards_the_edges():
    has_car = [i >= 100 for i in range(132)]  # like KITTI 0005: Cars only at the end
    evaluated = []
    for fold in range(4):
        finetune, evaluate = fold_split(has_car, folds=4, fold=fold, guard=2)
        assert any(has_car[i] for i in evaluate) and any(has_car[i] for i in finetune)
        for i in evaluate:  # no finetune frame within 2 frames of a scored one
            assert not set(range(i - 2, i + 3)) & set(finetune)
        evaluated += evaluate
    assert sorted(evaluated) == list(range(132))  # the folds' scored parts tile the drive
    finetune, evaluate = fold_split(has_car, folds=4, fold=0, guard=0)
    assert sorted(finetune + evaluate) == list(range(132))
    with pytest.raises(ProtocolError, match="too few"):
        fold_split([True, True, False, False], folds=4, fold=0)
    with pytest.raises(ProtocolError, match="a fold trains on its whole part"):
        replace(protocols.real_fold_targets()[0], frame_counts=(32,))


def test_real_kitti_folds_score_cars_in_every_fold(kitti_0005):
    from research.experiments.targets import label_counts, real_folds

    cars = 0
    for target in protocols.real_fold_targets():
        dataset, finetune, evaluate = real_folds(kitti_0005, target)
        assert label_counts(dataset, evaluate)["Car"] > 0
        assert label_counts(dataset, finetune)["Car"] > 0
        cars += label_counts(dataset, evaluate)["Car"]
    assert cars == 85  # every labelled Car of the drive is scored once


def test_a_split_without_cars_on_one_side_is_refused(tmp_path):
    (tmp_path / "training" / "velodyne").mkdir(parents=True)
    (tmp_path / "training" / "label_2").mkdir()
    for i in range(22):
        (tmp_path / "training" / "velodyne" / f"{i:06d}.bin").write_bytes(b"")
        kind = "Car" if i >= 11 else "Pedestrian"  # Cars only in the evaluation block
        line = f"{kind} 0 0 0 0 0 10 10 1.5 1.6 3.9 1 1.5 10 0\n"
        (tmp_path / "training" / "label_2" / f"{i:06d}.txt").write_text(line)
    with pytest.raises(ProtocolError, match=r"finetune part .* holds no Car"):
        real_split(tmp_path)


def test_bad_names_and_missing_init_are_clear_errors(tmp_path, capsys):
    with pytest.raises(ValueError, match="unknown experiment"):
        run_experiments(["table9"], tmp_path, quick_protocol())
    code = main(
        [
            "experiment",
            "table1",
            "--quick",
            "--out",
            str(tmp_path),
            "--init",
            str(tmp_path / "missing.pt"),
        ]
    )
    assert code == 1 and "missing.pt not found" in capsys.readouterr().err
    assert main(["experiment", "report", "--out", str(tmp_path / "empty")]) == 1


def test_workers_share_a_folder_and_finish_the_experiment_together(
    quick_run, tmp_path, monkeypatch
):
    from research.experiments.claims import Claims

    monkeypatch.setenv("DADT_CACHE", str(quick_run["cache"]))
    out, protocol = tmp_path / "shared", quick_run["protocol"]
    plan = [s.key for s in plan_table1(protocol)]
    held = [k for k in plan if "direct" not in k][:3]
    run = dict(progress=False, log=lambda _: None)
    # Another live worker (this process's parent stands in) holds two finetuning cells.
    claims = Claims(out / "claims")
    for key in held[:2]:
        claims.path(key).write_text(f"{os.getppid()}\n")
    # A claim of a process that is gone is taken over.
    claims.path(held[2]).write_text("999999999\n")
    _, first = run_experiments(["table1"], out, protocol, quick_run["source"], worker=(0, 2), **run)
    assert set(CellStore(out).all()) == set(plan) - set(held[:2])
    assert first.left_to_others == held[:2]
    status = json.loads((out / "protocols.json").read_text())["table1"]["status"]
    assert status == "running (1 of 2 workers done)"
    assert "Status: running (1 of 2 workers done)" in (out / "report.md").read_text()
    assert not claims.path(held[2]).exists()  # released after the cell
    for key in held[:2]:
        claims.path(key).unlink()  # the other worker died before its cells
    _, second = run_experiments(
        ["table1"], out, protocol, quick_run["source"], worker=(1, 2), **run
    )
    assert set(CellStore(out).all()) == set(plan) and second.finetunes == 2
    assert json.loads((out / "protocols.json").read_text())["table1"]["status"] == "done"
    # Starting again un-marks the worker until it has passed the experiment once more.
    _, third = run_experiments(["table1"], out, protocol, quick_run["source"], worker=(1, 2), **run)
    assert third.finetunes == 0
    assert json.loads((out / "protocols.json").read_text())["table1"]["status"] == "done"
    with pytest.raises(ValueError, match="worker"):
        run_experiments(["table1"], out, protocol, quick_run["source"], worker=(2, 2), **run)


def test_a_dependency_another_worker_holds_is_waited_for(quick_run, tmp_path, monkeypatch):
    import threading
    import time

    from research.experiments.claims import Claims

    monkeypatch.setenv("DADT_CACHE", str(quick_run["cache"]))
    claims = Claims(tmp_path / "claims")
    runner = CellRunner(
        tmp_path,
        quick_run["protocol"],
        quick_run["source"],
        progress=False,
        log=lambda _: None,
        claims=claims,
    )
    runner.claim_poll_s = 0.05
    spec = figure_models(quick_run["protocol"])["oracle"]
    runner.specs[spec.key] = spec
    claims.path(spec.key).write_text(f"{os.getppid()}\n")  # a live worker is on it
    released = threading.Timer(0.5, claims.path(spec.key).unlink)
    started = time.perf_counter()
    released.start()
    model, _ = runner.model_of(spec.key)  # waits, then (the holder left it undone) trains it
    assert time.perf_counter() - started >= 0.5 and model is not None
    assert runner.store.checkpoint(spec.key).is_file() and runner.finetunes == 1


def test_claims_are_exclusive_while_held(tmp_path):
    from research.experiments.claims import Claims

    claims = Claims(tmp_path)
    with claims.hold("cell") as first:
        assert first and claims.path("cell").read_text().strip() == str(os.getpid())
        with claims.hold("cell") as second:
            assert not second  # this (live) process holds it
    assert not claims.path("cell").exists()
    claims.path("cell").write_text("garbage")  # unreadable owner: treated as gone
    with claims.hold("cell") as third:
        assert third


def test_the_command_line_offers_every_experiment_of_the_runner():
    from research.experiments.command import EXPERIMENT_NAMES
    from research.experiments.runner import NAMES

    assert EXPERIMENT_NAMES == NAMES


def test_worker_argument_is_checked():
    from research.experiments.command import worker_arg

    assert worker_arg("1/3") == (1, 3)
    for bad in ("3/3", "a/2", "1", "-1/2"):
        with pytest.raises(argparse.ArgumentTypeError):
            worker_arg(bad)


def test_frame_counts_run_a_subset_and_leave_the_rest_pending():
    from research.experiments.runner import only_frames
    from research.experiments.studies import real_folds, table1_keep

    full = protocols.full_protocol()
    plan = table1_keep.plan(full)
    kept = only_frames(plan, [32])
    assert {s.frames for s in kept} == {0, 32}
    assert sum(s.method is None for s in kept) == 2  # the direct rows of both targets
    assert {s.variant for s in kept if s.method} == {"vanilla_keep", "dadt_keep"}
    assert only_frames(plan, None) == plan
    folds = real_folds.plan(full)
    assert only_frames(folds, [32]) == folds  # whole-part cells are always run
    report = table1_keep.report_section(full, {}, Path("/nonexistent"), {})
    assert "sim_kitti, head kept" in "\n".join(report.blocks)
    args = argparse.Namespace(
        name="table1_keep",
        out=Path("out"),
        init=None,
        steps=48,
        batch_size=None,
        threads=None,
        seeds=[0],
        frame_counts=[32],
        quick=False,
        force=False,
        keep_checkpoints=False,
        no_progress=False,
    )
    from research.experiments.command import _rebuild_command

    assert _rebuild_command(args).endswith("--steps 48 --seeds 0 --frame-counts 32")


def test_cell_files_keep_number_lists_on_one_line_and_round_trip(tmp_path):
    from research.experiments.cells import atomic_write_json

    data = {"boxes": [[1.0, -2.5, 3e-05], [4, 5, 6]], "names": ["Car, big", "Van"], "none": []}
    path = tmp_path / "cell.json"
    atomic_write_json(path, data)
    text = path.read_text()
    assert json.loads(text) == data
    assert "[1.0, -2.5, 3e-05]" in text and '"Car, big"' in text
    assert not list(tmp_path.glob(".*.tmp"))
