import json
from types import SimpleNamespace

import numpy as np
import pytest

from dadt_ros.beams.low_beam import low_beam_frames
from dadt_ros.beams.mounting import HeightShiftedModel
from dadt_ros.boxes import CLASS_NAMES
from dadt_ros.cli import main
from dadt_ros.commands.eval import format_table
from dadt_ros.data.frame import Detections
from dadt_ros.data.kitti import boxes_to_kitti_camera, camera_to_lidar_boxes, read_label
from dadt_ros.data.loading import load_frames
from dadt_ros.eval.kitti_results import detections_to_kitti
from dadt_ros.eval.predictions import evaluate_predictions, gt_oracle_ceiling, oracle_detections
from dadt_ros.eval.runner import predict_frames
from dadt_ros.models import load_checkpoint, pretrained, serving
from dadt_ros.sim.kitti_writer import write_kitti
from dadt_ros.train.synthetic import save_tiny_checkpoint, synthetic_frames

N_FRAMES = 5


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory):
    """A simulator-layout root (sim_meta difficulty, objects all around the sensor)."""
    root = tmp_path_factory.mktemp("sim")
    frames = synthetic_frames(
        N_FRAMES,
        seed=3,
        counts={"Car": 4, "Pedestrian": 2, "Cyclist": 1},
        x_range=(3, 23),
        y_range=(-10, 10),
    )
    write_kitti(frames, root)
    return root


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    return save_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt")


class NoisyGroundTruth:
    """Ground truth jittered, some of it missed, plus false positives, with graded scores: a
    detector whose AP lies strictly between 0 and 100."""

    class_names = CLASS_NAMES

    def __init__(self, frames):
        rng = np.random.default_rng(7)
        self.queue = []
        for frame in frames:
            truth = oracle_detections(frame)
            kept = rng.random(len(truth)) < 0.8
            boxes = truth.boxes[kept].copy()
            boxes[:, :2] += rng.normal(0.0, 0.15, size=(len(boxes), 2))
            boxes[:, 6] += rng.normal(0.0, 0.05, size=len(boxes))
            false = np.column_stack(
                [rng.uniform(5, 20, 3), rng.uniform(-5, 5, 3), np.full(3, -0.9)]
                + [np.full(3, v) for v in (4.0, 1.7, 1.5)]
                + [rng.uniform(-np.pi, np.pi, 3)]
            )
            names = np.concatenate([truth.names[kept], ["Car"] * 3])
            scores = np.round(rng.uniform(0.1, 1.0, len(names)), 3)
            self.queue.append(Detections(np.vstack([boxes, false]), names, scores))

    def predict(self, points_list, score_threshold=None):
        out, self.queue = self.queue[: len(points_list)], self.queue[len(points_list) :]
        return out


def _read_results(pred_dir, frames):
    dets = []
    for frame in frames:
        labels = read_label(pred_dir / f"{frame.frame_id}.txt")
        boxes = camera_to_lidar_boxes(labels, frame.meta["calib"])
        scores = labels.score if labels.score is not None else np.zeros(0)
        dets.append(Detections(boxes, labels.names, scores))
    return dets


def test_detect_files_parse_and_match_the_predictions(sim_root, tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "pred"
    rc = main(
        ["detect", "--ckpt", str(tiny_checkpoint), "--data", str(sim_root), "--out", str(out)]
        + ["--fov-only", "--score-threshold", "0.05", "--frames", "1:4"]
    )
    assert rc == 0
    assert "wrote 3 result files" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["000001.txt", "000002.txt", "000003.txt"]
    model, _ = load_checkpoint(tiny_checkpoint)
    frames = load_frames(sim_root, frame_range=slice(1, 4))
    predicted = predict_frames(model, frames, score_threshold=0.05, fov_only=True, progress=False)
    assert sum(map(len, predicted)) > 0
    for frame, det, back in zip(frames, predicted, _read_results(out, frames), strict=True):
        labels = read_label(out / f"{frame.frame_id}.txt")
        assert list(labels.names) == list(det.names)
        assert (labels.truncated == -1).all() and (labels.occluded == -1).all()
        np.testing.assert_allclose(labels.score, det.scores, atol=1e-6)
        np.testing.assert_allclose(labels.bbox, detections_to_kitti(det, frame).bbox, atol=6e-3)
        np.testing.assert_allclose(back.boxes[:, :6], det.boxes[:, :6], atol=1e-5)


def test_detect_and_eval_give_the_same_ap(sim_root, tmp_path, capsys, monkeypatch):
    frames = list(load_frames(sim_root))
    meta = SimpleNamespace(sensor="noisy-truth", weights_sha256="0" * 64)
    monkeypatch.setattr(
        serving,
        "load_for_serving",
        lambda path=None, backend=None: (NoisyGroundTruth(frames), meta, None),
    )
    monkeypatch.setattr(pretrained, "default_checkpoint_path", lambda: tmp_path / "unused.pt")
    out = tmp_path / "pred"
    assert main(["detect", "--data", str(sim_root), "--out", str(out), "--fov-only"]) == 0
    assert main(["eval", "--data", str(sim_root), "--fov-only", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rescored = evaluate_predictions(frames, _read_results(out, frames), fov_only=True)
    values = []
    for cls, metrics in result["classes"].items():
        for key, levels in metrics.items():
            for level, value in levels.items():
                assert value == pytest.approx(rescored["classes"][cls][key][level], abs=1e-6)
                values.append(value)
    assert any(v is not None and 0 < v < 100 for v in values)
    assert result["ceiling"] == gt_oracle_ceiling(frames, fov_only=True)


def test_eval_json_and_table_with_a_real_checkpoint(sim_root, tiny_checkpoint, capsys):
    args = ["eval", "--ckpt", str(tiny_checkpoint), "--data", str(sim_root), "--frames", "0:2"]
    assert main([*args, "--json", "--score-threshold", "0"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["metric"] == "kitti" and result["frames"] == 2
    assert set(result["classes"]) == set(result["ceiling"]) == set(CLASS_NAMES)
    assert set(result["classes"]["Car"]) == {"3d_r40", "bev_r40"}
    assert result["checkpoint"] == str(tiny_checkpoint) and result["frames_per_s"] > 0
    assert main([*args, "--metric", "waymo"]) == 0
    table = capsys.readouterr().out
    assert "waymo metric on 2 frames" in table and "APH L1" in table and "ceiling" in table
    assert all(any(line.startswith(cls) for line in table.splitlines()) for cls in CLASS_NAMES)


def test_eval_intensity_replaces_every_points_intensity_before_the_model(
    sim_root, tiny_checkpoint, capsys, monkeypatch
):
    from dadt_ros.models.detector import Detector

    seen = []
    predict = Detector.predict

    def spy(self, points_list, score_threshold=None):
        seen.extend(np.asarray(p)[:, 3].copy() for p in points_list)
        return predict(self, points_list, score_threshold)

    monkeypatch.setattr(Detector, "predict", spy)
    args = ["eval", "--ckpt", str(tiny_checkpoint), "--data", str(sim_root), "--frames", "0:2"]
    assert main([*args, "--intensity", "0.25", "--errors", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["intensity"] == 0.25 and len(seen) == 2
    assert all(np.all(values == np.float32(0.25)) for values in seen)
    assert set(result["box_errors"]) <= set(CLASS_NAMES) and result["box_errors"]
    assert main([*args, "--pred", str(sim_root), "--intensity", "0"]) == 1
    assert "drop --ckpt, --intensity" in capsys.readouterr().err


def test_stats_measure_points_sizes_and_clutter(sim_root, capsys):
    assert main(["stats", "--data", str(sim_root), "--mount-height", "1.73", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    car = result["classes"]["Car"]
    assert result["frames"] == N_FRAMES and car["objects"] == 4 * N_FRAMES
    assert car["length_m"]["median"] > 2 and car["upper_share_of_points"] is not None
    assert sum(s["n"] for s in car["points_by_range"].values() if s) == car["objects"]
    assert result["unlabelled_points_above_road_per_frame"]["median"] >= 0
    assert main(["stats", "--data", str(sim_root), "--classes", "Car"]) == 0
    assert f"Car: {4 * N_FRAMES} boxes" in capsys.readouterr().out
    assert main(["stats", "--data", str(sim_root), "--classes", ","]) == 1


def test_format_table_kitti_rows():
    levels = {"easy": 50.0, "moderate": None, "hard": 12.345}
    result = {
        "metric": "kitti",
        "frames": 3,
        "fov_only": True,
        "seconds": 1.5,
        "frames_per_s": 2.0,
        "classes": {"Car": {"3d_r40": levels, "bev_r40": levels}},
        "ceiling": {"Car": {"3d_r40": levels, "bev_r40": levels}},
    }
    lines = format_table(result).splitlines()
    assert "camera view only" in lines[0]
    row = next(line for line in lines if line.startswith("Car") and "3D" in line)
    assert row.split()[2:] == ["50.00", "(50.00)", "-", "(-)", "12.35", "(12.35)"]


def test_missing_default_checkpoint_is_one_clear_error(sim_root, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(pretrained, "SHIPPED_CHECKPOINT", "no_such_model.pt")
    assert main(["eval", "--data", str(sim_root)]) == 1
    assert main(["detect", "--data", str(sim_root), "--out", str(tmp_path / "p")]) == 1
    # stderr also carries the compute line (precision, threads) of each run
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(err) == 2 and all("is missing: build it with `dadt pretrain`" in e for e in err)


def test_bad_data_and_arguments_fail_clearly(sim_root, tiny_checkpoint, tmp_path, capsys):
    ckpt = ["--ckpt", str(tiny_checkpoint)]
    assert main(["detect", *ckpt, "--data", str(tmp_path), "--out", str(tmp_path / "p")]) == 1
    assert "not a KITTI object-layout root" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["eval", *ckpt, "--data", str(sim_root), "--frames", "4:2"])
    assert exc.value.code == 2 and "selects no frames" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["eval", *ckpt, "--data", str(sim_root), "--score-threshold", "1.5"])
    assert "in [0, 1]" in capsys.readouterr().err


class CountingModel:
    """Detects nothing; records how many points each cloud it is given has."""

    class_names = CLASS_NAMES

    def __init__(self):
        self.sizes = []

    def predict(self, points_list, score_threshold=None):
        self.sizes.extend(len(p) for p in points_list)
        return [Detections() for _ in points_list]


@pytest.fixture(scope="module")
def hdl64_root(tmp_path_factory):
    """Two simulated HDL-64E frames with their ring channel (what PLBG reads)."""
    from dadt_ros.sim import simulate

    root = tmp_path_factory.mktemp("hdl64")
    write_kitti(list(simulate("hdl64", 2, seed=4, frames_per_scene=1)), root)
    return root


def test_low_beam_frames_keep_labels_and_a_subset_of_the_points(hdl64_root):
    from dadt_ros.sensors import PROFILES

    frames = list(load_frames(hdl64_root))
    low = list(low_beam_frames(frames, source_elevations_deg=PROFILES["pandar40"].elevations_deg))
    for full, sparse in zip(frames, low, strict=True):
        assert 0.3 * len(full.points) < len(sparse.points) < 0.8 * len(full.points)
        assert len(np.unique(sparse.ring)) < len(np.unique(full.ring))
        assert set(map(tuple, sparse.points)) <= set(map(tuple, full.points))
        np.testing.assert_array_equal(sparse.boxes, full.boxes)
        np.testing.assert_array_equal(sparse.names, full.names)
    even = next(low_beam_frames(frames[:1], target_beams=16))
    assert len(np.unique(even.ring)) == 16


def test_eval_on_the_teachers_low_beam_view(hdl64_root, tmp_path, capsys, monkeypatch):
    model = CountingModel()
    meta = SimpleNamespace(sensor="counting", weights_sha256="0" * 64)
    monkeypatch.setattr(
        serving, "load_for_serving", lambda path=None, backend=None: (model, meta, None)
    )
    monkeypatch.setattr(pretrained, "default_checkpoint_path", lambda: tmp_path / "unused.pt")
    data = ["eval", "--data", str(hdl64_root)]
    assert main([*data, "--json"]) == 0
    full = json.loads(capsys.readouterr().out)
    assert "plbg" not in full
    assert main([*data, "--plbg-match", "pandar40", "--json"]) == 0
    low = json.loads(capsys.readouterr().out)
    assert low["plbg"] == {"match": "pandar40", "beams": None}
    assert low["ceiling"] == full["ceiling"]  # the same labels are scored
    assert all(s < f for s, f in zip(model.sizes[2:], model.sizes[:2], strict=True))
    assert main([*data, "--plbg-beams", "32"]) == 0
    assert "pseudo low-beam clouds (32 beams)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main([*data, "--plbg-beams", "32", "--plbg-match", "pandar40"])
    assert "not allowed with" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*data, "--plbg-beams", "0"])
    assert "--plbg-beams" in capsys.readouterr().err


class RecordingModel(CountingModel):
    """Records each cloud's lowest z and returns one Car at z = 0."""

    def __init__(self):
        super().__init__()
        self.floors = []

    def predict(self, points_list, score_threshold=None):
        self.floors.extend(float(np.percentile(p[:, 2], 1)) for p in points_list)
        box = np.array([[10.0, 0.0, 0.0, 4.0, 1.8, 1.5, 0.0]])
        return [
            Detections(box, np.array(["Car"], dtype=object), np.array([0.9])) for _ in points_list
        ]


def test_height_shifted_model_moves_clouds_up_and_boxes_back():
    inner = RecordingModel()
    cloud = np.array([[5.0, 0.0, -2.0, 0.1], [6.0, 1.0, -1.0, 0.2]], np.float32)
    (det,) = HeightShiftedModel(inner, 0.5).predict([cloud])
    assert inner.floors[0] == pytest.approx(-2.0 + 0.5 + 0.01, abs=0.02)
    assert det.boxes[0, 2] == pytest.approx(-0.5) and cloud[0, 2] == -2.0  # the input is kept
    assert HeightShiftedModel(inner, 0.5).class_names == CLASS_NAMES


def test_eval_z_shift_given_or_estimated(hdl64_root, tmp_path, capsys, monkeypatch):
    model = RecordingModel()
    meta = SimpleNamespace(sensor="pandar40", weights_sha256="0" * 64)
    monkeypatch.setattr(
        serving, "load_for_serving", lambda path=None, backend=None: (model, meta, None)
    )
    monkeypatch.setattr(pretrained, "default_checkpoint_path", lambda: tmp_path / "unused.pt")
    data = ["eval", "--data", str(hdl64_root), "--json"]
    assert main(data) == 0
    assert "height" not in json.loads(capsys.readouterr().out)
    assert main([*data, "--z-shift", "0.25"]) == 0
    assert json.loads(capsys.readouterr().out)["height"] == {"z_shift": 0.25}
    assert main([*data, "--z-shift", "auto"]) == 0
    height = json.loads(capsys.readouterr().out)["height"]
    # the simulated HDL-64E sits 1.73 m up, the Pandar40 model's sensor 1.6 m
    assert height["model_mount_height"] == 1.6
    assert height["z_shift"] == pytest.approx(0.13, abs=0.06)
    plain, quarter, auto = model.floors[:2], model.floors[2:4], model.floors[4:]
    assert quarter == pytest.approx([f + 0.25 for f in plain], abs=1e-4)
    assert auto == pytest.approx([f + height["z_shift"] for f in plain], abs=1e-4)
    meta.sensor = "some_lidar"
    assert main([*data, "--z-shift", "auto"]) == 1
    assert "needs the model's sensor profile" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*data, "--z-shift", "high"])
    assert "metres or 'auto'" in capsys.readouterr().err


def _write_openpcdet_style(pred_dir, frames, detections):
    """Result files as OpenPCDet's KITTI dataset writes them (its own column formatting, not
    our writer): ``name -1 -1 alpha x1 y1 x2 y2 h w l x y z ry score``, 4 decimals."""
    pred_dir.mkdir(parents=True, exist_ok=True)
    for frame, det in zip(frames, detections, strict=True):
        labels = boxes_to_kitti_camera(det.boxes, frame.meta["calib"], det.names, det.scores)
        rows = []
        for i in range(len(labels)):
            numbers = [labels.alpha[i], *labels.bbox[i], *labels.dimensions[i]]
            numbers += [*labels.location[i], labels.rotation_y[i], labels.score[i]]
            rows.append(f"{labels.names[i]} -1 -1 " + " ".join(f"{v:.4f}" for v in numbers))
        (pred_dir / f"{frame.frame_id}.txt").write_text("".join(r + "\n" for r in rows))


def test_eval_pred_scores_foreign_result_files_like_our_model(
    sim_root, tmp_path, capsys, monkeypatch
):
    frames = list(load_frames(sim_root))
    meta = SimpleNamespace(sensor="noisy-truth", weights_sha256="0" * 64)
    monkeypatch.setattr(
        serving,
        "load_for_serving",
        lambda path=None, backend=None: (NoisyGroundTruth(frames), meta, None),
    )
    monkeypatch.setattr(pretrained, "default_checkpoint_path", lambda: tmp_path / "unused.pt")
    assert main(["eval", "--data", str(sim_root), "--json"]) == 0
    ours = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    pred = tmp_path / "openpcdet"
    _write_openpcdet_style(pred, frames, NoisyGroundTruth(frames).queue)
    assert main(["eval", "--data", str(sim_root), "--pred", str(pred), "--json"]) == 0
    theirs = json.loads(capsys.readouterr().out)
    assert theirs["predictions"] == str(pred) and "seconds" not in theirs
    assert theirs["frames"] == N_FRAMES and theirs["ceiling"] == ours["ceiling"]
    values = []
    for cls, metrics in ours["classes"].items():
        for key, levels in metrics.items():
            for level, value in levels.items():
                # 4 decimals in the files move boxes by < 1 mm: the same matches, the same AP
                assert theirs["classes"][cls][key][level] == pytest.approx(value, abs=1e-6)
                values.append(value)
    assert any(v is not None and 0 < v < 100 for v in values)
    assert main(["eval", "--data", str(sim_root), "--pred", str(pred)]) == 0
    assert f"result files in {pred}" in capsys.readouterr().out


def test_eval_pred_perfect_files_reach_the_ceiling_and_threshold_filters(
    sim_root, tmp_path, capsys
):
    frames = list(load_frames(sim_root, frame_range=slice(0, 3)))
    pred = tmp_path / "truth"
    truth = [oracle_detections(f) for f in frames]
    for det in truth:
        det.scores[:] = 0.5
    _write_openpcdet_style(pred, frames, truth)
    (pred / "999999.txt").write_text("garbage that is never read\n")  # not a selected frame
    data = ["eval", "--data", str(sim_root), "--frames", "0:3", "--pred", str(pred), "--json"]
    assert main([*data, "--fov-only"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["fov_only"] and result["classes"] == result["ceiling"]
    assert result["ceiling"] == gt_oracle_ceiling(frames, fov_only=True)
    assert main([*data, "--score-threshold", "0.6"]) == 0  # every detection dropped
    dropped = json.loads(capsys.readouterr().out)["classes"]["Car"]["3d_r40"]
    assert set(dropped.values()) == {0.0}
    assert main([*data, "--fov-only", "--errors", "--json"]) == 0
    breakdown = json.loads(capsys.readouterr().out)["box_errors"]["Car"]
    assert breakdown["errors"]["pairs"] == breakdown["ground_truth"] > 0
    assert breakdown["errors"]["length_m"]["median_abs"] == pytest.approx(0.0, abs=1e-3)
    assert main([*data[:-1], "--errors"]) == 0  # the table, then one breakdown per class
    assert capsys.readouterr().out.count("all from truth") == 3


def test_eval_pred_bad_files_and_options_fail_clearly(sim_root, tiny_checkpoint, tmp_path, capsys):
    frames = list(load_frames(sim_root, frame_range=slice(0, 2)))
    pred = tmp_path / "pred"
    _write_openpcdet_style(pred, frames, [oracle_detections(f) for f in frames])
    data = ["eval", "--data", str(sim_root), "--frames", "0:2", "--pred", str(pred)]
    assert main([*data, "--ckpt", str(tiny_checkpoint), "--plbg-beams", "16"]) == 1
    assert "drop --ckpt, --plbg-beams" in capsys.readouterr().err
    assert main(["eval", "--data", str(sim_root), "--pred", str(pred)]) == 1  # 5 frames, 2 files
    assert "3 of 5 frames have no result file, e.g. 000002.txt" in capsys.readouterr().err
    assert main([*data[:-1], str(tmp_path / "absent")]) == 1
    assert "no such directory of KITTI result files" in capsys.readouterr().err
    first = pred / f"{frames[0].frame_id}.txt"
    first.write_text(" ".join(first.read_text().splitlines()[0].split()[:15]) + "\n")
    assert main(data) == 1
    assert "no score column" in capsys.readouterr().err
    (pred / f"{frames[1].frame_id}.txt").write_text("")  # an empty file: no detections
    first.unlink()
    (pred / f"{frames[0].frame_id}.txt").write_text("")
    assert main([*data, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["classes"]["Car"]["3d_r40"]["moderate"] == 0.0
