"""``real_test``, the real protocol: every pool frame finetunes, only the separate test split
scores, with seeds paired and a bootstrap interval of the gap over the test frames."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from dadt_ros.models.checkpoint import save_checkpoint
from dadt_ros.models.detector import build_detector
from dadt_ros.sim.cache import SimRecipe, ensure_simulated
from dadt_ros.train.synthetic import tiny_model_config
from research.experiments.cells import CellStore
from research.experiments.protocol import ProtocolError, Target, quick_protocol
from research.experiments.runner import run_experiments
from research.experiments.studies import real_test
from research.experiments.targets import load_target


@pytest.fixture(scope="module")
def run(tmp_path_factory, as_test_split):
    base = tmp_path_factory.mktemp("real_test")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DADT_CACHE", str(base / "cache"))
        drive = ensure_simulated(SimRecipe("vlp16", 6, 5, 0.0, 3), progress=False)
        test = as_test_split(
            ensure_simulated(SimRecipe("vlp16", 3, 9, 0.0, 3), progress=False), 100
        )
        quick = quick_protocol(seeds=(0, 1), steps=1, batch_size=2)
        targets = tuple(
            replace(t, frame_counts=(0,), source_beams=8) if t.test_split else t
            for t in quick.targets
        )
        protocol = replace(
            quick,
            targets=targets,
            real_root=str(drive),
            real_test_root=str(test),
            real_eval_frames=None,
            bootstrap_resamples=10,
        )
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
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            report, _ = run_experiments(
                ["real_test"], base / "out", protocol, source, progress=False
            )
        finally:
            torch.set_num_threads(threads)
    return {"out": base / "out", "report": report, "protocol": protocol, "test": test}


def test_every_pool_frame_finetunes_and_only_the_test_split_scores(run):
    cells = CellStore(run["out"]).all()
    name = real_test.target_name(run["protocol"])
    expected = {s.key for s in real_test.plan(run["protocol"])}
    assert set(cells) == expected  # direct transfer, and both methods on both seeds
    test_ids = {f"{i:06d}" for i in range(100, 103)}
    for spec in real_test.plan(run["protocol"]):
        cell = cells[spec.key]
        assert set(cell["eval"][name]["detections"]) == test_ids
        if spec.method is None:
            continue
        trained = set(cell["train"]["train_ids"]) | set(cell["train"]["val_ids"])
        assert len(trained) == 6 and not trained & test_ids  # all 6 pool frames, no test frame
        assert cell["spec"]["steps"] == run["protocol"].real_test_steps
        assert cell["spec"]["ema_decay"] == 0.99 and cell["spec"]["head"] == "keep"
    dadt = cells[f"real_test__{name}__dadt_l03_ema__nall__s1"]["spec"]
    assert (dadt["method"], dadt["lambda_o"], dadt["lambda_c"]) == ("dadt", 0.3, 0.3)


def test_the_report_pairs_seeds_and_bounds_the_gap_over_test_frames(run):
    results = json.loads((run["out"] / "results.json").read_text())
    data = results["experiments"]["real_test"]["real_test"]
    car = data["gap"]["Car 3D"]
    assert car["pairs"] == 2 and set(car["per_seed"]) == {"0", "1"}
    interval = car["interval"]
    assert interval["resamples"] <= 10 and interval["level"] == 0.95
    if interval["low"] is not None:
        assert interval["low"] <= interval["high"]
    assert data["rows"]["vanilla_ema"]["Car 3D"]["n"] == 2
    stored = json.loads((run["out"] / real_test.BOOTSTRAP_FILE).read_text())
    assert stored["seeds"] == [0, 1]
    text = run["report"].read_text()
    assert "test split" in text and "Verdict" in text and "95% interval" in text


def test_a_test_root_overlapping_the_train_frames_is_refused(run, tmp_path, monkeypatch):
    protocol = replace(run["protocol"], real_test_root=run["protocol"].real_root)
    (Path(protocol.real_root) / "ImageSets").mkdir(exist_ok=True)
    ids = sorted(p.stem for p in (Path(protocol.real_root) / "training" / "velodyne").iterdir())
    (Path(protocol.real_root) / "ImageSets" / "test.txt").write_text("\n".join(ids))
    with pytest.raises(ProtocolError, match="also in the train root"):
        load_target(protocol, real_test.target_name(protocol), progress=False)


def test_a_test_split_target_is_real_and_not_a_fold():
    with pytest.raises(ProtocolError, match="test split"):
        Target("t", "sim", ("kitti",), (0,), ("Car",), test_split=True)
    with pytest.raises(ProtocolError, match="one frame count"):
        Target("t", "real", ("kitti",), (0, 8), ("Car",), test_split=True)
