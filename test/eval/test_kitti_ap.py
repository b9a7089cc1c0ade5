"""KITTI AP R40: hand-worked cases, ignore rules, and a loop-based devkit reference."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest
from shapely.geometry import Polygon

from dadt_ros.boxes import bev_corners
from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.eval import EvaluationError, evaluate_kitti
from dadt_ros.eval.image_boxes import image_boxes

NO_POINTS = np.zeros((0, 4))
IMAGE_SIZE = (1242, 375)


@dataclass
class PinholeCalib:
    """KITTI-like calibration: camera looking along LiDAR +x, focal 700 px, no rectification."""

    P2: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray

    @classmethod
    def make(cls) -> PinholeCalib:
        p2 = np.array([[700.0, 0, 620, 0], [0, 700, 187, 0], [0, 0, 1, 0]])
        # LiDAR (x fwd, y left, z up) -> camera (x right, y down, z fwd).
        tr = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0]])
        return cls(P2=p2, R0_rect=np.eye(3), Tr_velo_to_cam=tr)


def car(x: float, y: float = 0.0, yaw: float = 0.0) -> list[float]:
    return [x, y, -0.8, 4.0, 1.7, 1.5, yaw]


def person(x: float, y: float = 0.0) -> list[float]:
    return [x, y, -0.9, 0.8, 0.6, 1.7, 0.0]


DONTCARE_BOX = [-1000.0, -1000, -1000, -1, -1, -1, -10]  # what KITTI labels hold for DontCare


def frame(boxes, names, difficulty=None, fid="f", **meta) -> LabelledFrame:
    return LabelledFrame(
        frame_id=fid,
        points=NO_POINTS,
        boxes=np.asarray(boxes, dtype=float).reshape(-1, 7),
        names=names,
        difficulty=difficulty,
        meta=meta,
    )


def dets(boxes, names, scores) -> Detections:
    return Detections(np.asarray(boxes, dtype=float).reshape(-1, 7), names, scores)


def one_car_per_frame(n: int, calib: bool = False) -> tuple[list[LabelledFrame], list[Detections]]:
    """``n`` frames, each one easy car detected exactly, all scores distinct."""
    meta = {"calib": PinholeCalib.make(), "image_size": IMAGE_SIZE} if calib else {}
    frames = [frame([car(10.0)], ["Car"], fid=f"{i:03d}", **meta) for i in range(n)]
    preds = [dets([car(10.0)], ["Car"], [0.9 - 0.001 * i]) for i in range(n)]
    return frames, preds


def car_ap(result: dict, metric: str = "3d_r40") -> dict:
    return result["classes"]["Car"][metric]


# --- hand-worked values -------------------------------------------------------------------------


def test_perfect_detections_give_100() -> None:
    frames, preds = one_car_per_frame(80)
    result = evaluate_kitti(frames, preds)
    for metric in ("3d_r40", "bev_r40"):
        assert car_ap(result, metric) == {"easy": 100.0, "moderate": 100.0, "hard": 100.0}
    # No pedestrian or cyclist ground truth at all: reported as None, not as 0.
    assert result["classes"]["Pedestrian"]["3d_r40"] == {
        "easy": None,
        "moderate": None,
        "hard": None,
    }


def test_result_is_json_serialisable_plain_floats() -> None:
    frames, preds = one_car_per_frame(10)
    result = evaluate_kitti(frames, preds)
    assert json.loads(json.dumps(result)) == result
    assert type(car_ap(result)["easy"]) is float
    assert result["frames"] == 10 and result["metric"] == "kitti"


def test_iou_below_threshold_gives_zero() -> None:
    frames, _ = one_car_per_frame(80)
    # Shifted 0.8 m along its 4 m length: IoU (3D and BEV) = 3.2 / 4.8 = 0.667 < 0.7.
    preds = [dets([car(10.8)], ["Car"], [0.9 - 0.001 * i]) for i in range(80)]
    result = evaluate_kitti(frames, preds, classes=("Car",))
    assert car_ap(result) == {"easy": 0.0, "moderate": 0.0, "hard": 0.0}
    assert car_ap(result, "bev_r40")["moderate"] == 0.0
    relaxed = evaluate_kitti(frames, preds, classes=("Car",), iou_thresholds={"Car": 0.6})
    assert car_ap(relaxed)["moderate"] == 100.0


def test_two_ground_truths_hand_worked() -> None:
    # GT a, b; detections: on a (0.9), a false positive (0.8), on b (0.7).
    # Threshold pass: TP scores [0.9, 0.7]; with 2 GT both are kept by getThresholds.
    # At 0.9: 1 TP, 0 FP -> precision 1; at 0.7: 2 TP, 1 FP -> 2/3. The devkit indexes the
    # 41-slot precision array by threshold, so slots 0, 1 hold 1, 2/3 and R40 (slots 1..40) is
    # (2/3) / 40 * 100.
    gt = [frame([car(10), car(10, 8)], ["Car", "Car"])]
    pred = [dets([car(10), car(30, -8), car(10, 8)], ["Car"] * 3, [0.9, 0.8, 0.7])]
    result = evaluate_kitti(gt, pred, classes=("Car",))
    assert car_ap(result)["moderate"] == pytest.approx((2 / 3) / 40 * 100, abs=1e-12)


def test_half_recall_gives_50() -> None:
    # 80 GT, 40 found (all precision 1): getThresholds keeps the scores at i = 0, 1, 3, ..., 39,
    # 21 thresholds, so slots 1..20 of 40 are 1.
    frames, preds = one_car_per_frame(80)
    preds = [p if i < 40 else dets([], [], []) for i, p in enumerate(preds)]
    assert car_ap(evaluate_kitti(frames, preds, classes=("Car",)))["moderate"] == pytest.approx(
        50.0
    )


def test_interleaved_false_positives_hand_worked() -> None:
    # Frame i: its car found with score s_i, and a false positive scored just below s_i.
    # At the k-th kept threshold (i = 2k - 1 for 80 GT) there are 2k TP and 2k - 1 FP, so
    # precision is 2k / (4k - 1), already decreasing; R40 is their mean over k = 1..40.
    frames, preds = one_car_per_frame(80)
    preds = [
        dets([car(10.0), car(40.0, 10.0)], ["Car", "Car"], [p.scores[0], p.scores[0] - 0.0005])
        for p in preds
    ]
    expected = np.mean([2 * k / (4 * k - 1) for k in range(1, 41)]) * 100
    result = evaluate_kitti(frames, preds, classes=("Car",))
    assert car_ap(result)["hard"] == pytest.approx(expected, abs=1e-9)


def test_each_ground_truth_takes_its_best_overlapping_detection() -> None:
    # Frame 0: cars a (x=10) and b (x=10.6); detection p1 (x=10.5) overlaps a by 3.5/4.5 = 0.78
    # and b by 3.9/4.1 = 0.95; p2 (x=9.85) overlaps a by 3.85/4.15 = 0.93 and b by 3.25/4.75 =
    # 0.68 (< 0.7). a takes its largest overlap p2, leaving p1 for b: no error. Taking the first
    # candidate instead would give a p1 and leave b missed and p2 a false positive.
    frames, preds = one_car_per_frame(80)
    frames[0] = frame([car(10.0), car(10.6)], ["Car", "Car"], fid=frames[0].frame_id)
    preds[0] = dets([car(10.5), car(9.85)], ["Car", "Car"], [0.95, 0.97])
    assert car_ap(evaluate_kitti(frames, preds, classes=("Car",)))["moderate"] == 100.0


# --- ignore rules --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("cls", "neighbour", "box"),
    [("Car", "Van", car(20, 6)), ("Pedestrian", "Person_sitting", person(8, 4))],
)
def test_neighbour_class_detection_is_not_a_false_positive(cls, neighbour, box) -> None:
    own = car(10.0) if cls == "Car" else person(10.0)
    frames = [frame([own], [cls], fid=str(i)) for i in range(80)]
    preds = [dets([own], [cls], [0.9 - 0.001 * i]) for i in range(80)]
    # Frame 0 also holds the neighbour class, detected as the evaluated class with the top score.
    frames[0] = frame([own, box], [cls, neighbour], fid="0")
    preds[0] = dets([own, box], [cls, cls], [0.9, 0.99])
    assert evaluate_kitti(frames, preds)["classes"][cls]["3d_r40"]["moderate"] == 100.0
    # The same box labelled as an unrelated class is a plain false positive.
    frames[0] = frame([own, box], [cls, "Truck"], fid="0")
    assert evaluate_kitti(frames, preds)["classes"][cls]["3d_r40"]["moderate"] < 100.0


def _frames_with_extra_detection(extra_box, calib: bool, **frame0_meta):
    frames, preds = one_car_per_frame(80, calib=calib)
    preds[0] = dets([car(10.0), extra_box], ["Car", "Car"], [0.9, 0.99])
    frames[0].meta.update(frame0_meta)
    return frames, preds


def test_detection_with_small_image_box_is_ignored() -> None:
    far = car(60.0, 2.0)  # about 18 px tall: below 25 px at every level
    calib = PinholeCalib.make()
    assert np.ptp(image_boxes(np.array([far]), calib, IMAGE_SIZE)[0, [1, 3]]) < 25
    frames, preds = _frames_with_extra_detection(far, calib=True)
    assert car_ap(evaluate_kitti(frames, preds)) == {
        "easy": 100.0,
        "moderate": 100.0,
        "hard": 100.0,
    }
    # Without a calib there is no image box, so the same detection is a false positive.
    frames, preds = _frames_with_extra_detection(far, calib=False)
    assert car_ap(evaluate_kitti(frames, preds))["moderate"] < 100.0


def test_easy_uses_the_40_px_height() -> None:
    mid = car(30.0, 4.0)  # about 38 px tall: ignored for Easy only
    height = np.ptp(image_boxes(np.array([mid]), PinholeCalib.make(), IMAGE_SIZE)[0, [1, 3]])
    assert 25 < height < 40
    frames, preds = _frames_with_extra_detection(mid, calib=True)
    result = car_ap(evaluate_kitti(frames, preds))
    assert result["easy"] == 100.0
    assert result["moderate"] < 100.0 and result["hard"] < 100.0


def test_detection_behind_the_camera_is_ignored() -> None:
    frames, preds = _frames_with_extra_detection(car(-10.0, 0.0), calib=True)
    assert car_ap(evaluate_kitti(frames, preds))["moderate"] == 100.0


def _dontcare_case(cover: float) -> tuple[list[LabelledFrame], list[Detections]]:
    """A false positive whose image box is covered to ``cover`` (of its area) by a DontCare box."""
    fp = car(15.0, 6.0)
    frames, preds = _frames_with_extra_detection(fp, calib=True)
    x1, y1, x2, y2 = image_boxes(np.array([fp]), PinholeCalib.make(), IMAGE_SIZE)[0]
    dontcare_2d = [x1 - 5, y1 - 5, x1 + cover * (x2 - x1), y2 + 5]
    own_2d = image_boxes(np.array([car(10.0)]), PinholeCalib.make(), IMAGE_SIZE)[0]
    frames[0] = frame(
        [car(10.0), DONTCARE_BOX],
        ["Car", "DontCare"],
        difficulty=[0, -1],
        fid=frames[0].frame_id,
        calib=PinholeCalib.make(),
        image_size=IMAGE_SIZE,
        bbox2d=np.array([own_2d, dontcare_2d]),
    )
    return frames, preds


def test_dontcare_region_absorbs_false_positive_with_2d_rule() -> None:
    frames, preds = _dontcare_case(cover=1.0)
    assert car_ap(evaluate_kitti(frames, preds, dontcare_2d=True))["moderate"] == 100.0
    # The devkits never apply DontCare to 3D / BEV (see kitti_ap docstring): off by default.
    assert car_ap(evaluate_kitti(frames, preds))["moderate"] < 100.0


def test_dontcare_needs_more_than_the_class_threshold_of_overlap() -> None:
    # 60 % of the detection inside the DontCare box is below Car's 0.7: still a false positive.
    frames, preds = _dontcare_case(cover=0.6)
    assert car_ap(evaluate_kitti(frames, preds, dontcare_2d=True))["moderate"] < 100.0


def test_difficulty_levels_are_cumulative() -> None:
    # Per frame two easy, one moderate, one hard car; only the easy ones detected.
    # Easy: 80/80 found -> 100. Moderate: 80 of 120 (getThresholds keeps i = 0, 2, 5, .., 77, 79:
    # 28 thresholds) -> 27/40. Hard: 80 of 160 (i = 0, 3, 7, .., 79: 21) -> 20/40.
    frames, preds = [], []
    for i in range(40):
        frames.append(
            frame([car(10), car(20), car(10, 8), car(20, 8)], ["Car"] * 4, [0, 0, 1, 2], fid=str(i))
        )
        preds.append(dets([car(10), car(20)], ["Car"] * 2, [0.9 - 0.002 * i, 0.899 - 0.002 * i]))
    result = car_ap(evaluate_kitti(frames, preds, classes=("Car",)))
    assert result == pytest.approx({"easy": 100.0, "moderate": 67.5, "hard": 50.0})

    # Detecting the moderate car too: at Easy it is an ignored (not false) positive.
    preds = [
        dets([car(10), car(20), car(10, 8)], ["Car"] * 3, [*p.scores, p.scores[1] - 0.0005])
        for p in preds
    ]
    result = car_ap(evaluate_kitti(frames, preds, classes=("Car",)))
    assert result == pytest.approx({"easy": 100.0, "moderate": 100.0, "hard": 75.0})


def test_unscored_ground_truth_is_neither_hit_nor_miss() -> None:
    frames, preds = one_car_per_frame(80)
    frames[0] = frame([car(10.0), car(20.0, 5.0)], ["Car", "Car"], [0, -1], fid=frames[0].frame_id)
    found = [dets([car(10.0), car(20.0, 5.0)], ["Car"] * 2, [0.9, 0.99]), *preds[1:]]
    missed = [preds[0], *preds[1:]]
    for p in (found, missed):
        assert car_ap(evaluate_kitti(frames, p))["hard"] == 100.0


def test_other_class_detection_does_not_count() -> None:
    frames, preds = one_car_per_frame(80)
    preds[0] = dets([car(10.0), car(30.0, 5.0)], ["Car", "Cyclist"], [0.9, 0.99])
    assert car_ap(evaluate_kitti(frames, preds))["moderate"] == 100.0


# --- inputs ---------------------------------------------------------------------------------------


def test_predictions_by_frame_id() -> None:
    frames, preds = one_car_per_frame(80)
    by_id = {f.frame_id: p for f, p in zip(frames, preds, strict=True)}
    assert evaluate_kitti(frames, by_id) == evaluate_kitti(frames, preds)
    del by_id[frames[3].frame_id]
    with pytest.raises(EvaluationError, match="no predictions for 1 frame"):
        evaluate_kitti(frames, by_id)


def test_bad_inputs_raise_evaluation_error() -> None:
    frames, preds = one_car_per_frame(3)
    with pytest.raises(EvaluationError, match="2 prediction sets for 3"):
        evaluate_kitti(frames, preds[:2])
    with pytest.raises(EvaluationError, match="unknown metric"):
        evaluate_kitti(frames, preds, metrics=("2d",))
    with pytest.raises(EvaluationError, match="no IoU threshold for class"):
        evaluate_kitti(frames, preds, classes=("Tram",))
    frames[0].meta.update(calib=PinholeCalib.make(), bbox2d=np.zeros((5, 4)))
    frames[0] = frame([car(10), DONTCARE_BOX], ["Car", "DontCare"], **frames[0].meta)
    with pytest.raises(EvaluationError, match="bbox2d"):
        evaluate_kitti(frames, preds)


def test_empty_inputs() -> None:
    result = evaluate_kitti([], [])
    assert result["frames"] == 0
    assert car_ap(result) == {"easy": None, "moderate": None, "hard": None}
    frames, _ = one_car_per_frame(5)
    no_dets = [dets([], [], []) for _ in frames]
    assert car_ap(evaluate_kitti(frames, no_dets))["easy"] == 0.0


# --- independent loop-based reference (the devkit, line by line) ---------------------------------

REF_MIN_HEIGHT = [40, 25, 25]


def ref_overlap(det_box, gt_box, metric):
    inter = (
        Polygon(bev_corners(np.array([det_box]))[0])
        .intersection(Polygon(bev_corners(np.array([gt_box]))[0]))
        .area
    )
    a, b = det_box[3] * det_box[4], gt_box[3] * gt_box[4]
    if metric == "3d":
        top = min(det_box[2] + det_box[5] / 2, gt_box[2] + gt_box[5] / 2)
        bottom = max(det_box[2] - det_box[5] / 2, gt_box[2] - gt_box[5] / 2)
        inter *= max(0.0, top - bottom)
        a, b = a * det_box[5], b * gt_box[5]
    return inter / (a + b - inter)


_overlap_cache: dict = {}


def ref_overlaps(gt: LabelledFrame, det: Detections, metric: str) -> np.ndarray:
    key = (id(gt), id(det), metric)
    if key not in _overlap_cache:
        ov = np.zeros((len(det.boxes), len(gt.boxes)))
        for j in range(len(det.boxes)):
            for i in range(len(gt.boxes)):
                if gt.names[i] != "DontCare":
                    ov[j, i] = ref_overlap(det.boxes[j], gt.boxes[i], metric)
        _overlap_cache[key] = ov
    return _overlap_cache[key]


def ref_clean(gt: LabelledFrame, det: Detections, cls: str, level: int, det_2d):
    ignored_gt, ignored_det, dontcare = [], [], []
    n_gt = 0
    for i, name in enumerate(gt.names):
        name = name.lower()
        if name == cls.lower():
            valid = 1
        elif (cls.lower() == "pedestrian" and name == "person_sitting") or (
            cls.lower() == "car" and name == "van"
        ):
            valid = 0
        else:
            valid = -1
        ignore = not 0 <= gt.difficulty[i] <= level
        if valid == 1 and not ignore:
            ignored_gt.append(0)
            n_gt += 1
        elif valid == 0 or (ignore and valid == 1):
            ignored_gt.append(1)
        else:
            ignored_gt.append(-1)
        if name == "dontcare" and "bbox2d" in gt.meta:
            dontcare.append(gt.meta["bbox2d"][i])
    for j, name in enumerate(det.names):
        valid = 1 if name.lower() == cls.lower() else -1
        height = abs(det_2d[j][3] - det_2d[j][1]) if det_2d is not None else np.inf
        if height < REF_MIN_HEIGHT[level]:
            ignored_det.append(1)
        elif valid == 1:
            ignored_det.append(0)
        else:
            ignored_det.append(-1)
    return ignored_gt, ignored_det, dontcare, n_gt


def ref_dc_overlap(a, b):
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    if w <= 0 or h <= 0:
        return 0.0
    return w * h / ((a[2] - a[0]) * (a[3] - a[1]))


def ref_statistics(ov, scores, ign_gt, ign_det, dontcare, det_2d, min_ov, compute_fp, thresh):
    no_detection = -10000000
    n_det, n_gt = ov.shape
    assigned = [False] * n_det
    below = [compute_fp and scores[j] < thresh for j in range(n_det)]
    tp = fp = fn = 0
    tp_scores = []
    for i in range(n_gt):
        if ign_gt[i] == -1:
            continue
        det_idx, valid_detection, max_overlap, assigned_ignored = -1, no_detection, 0.0, False
        for j in range(n_det):
            if ign_det[j] == -1 or assigned[j] or below[j]:
                continue
            overlap = ov[j, i]
            if not compute_fp and overlap > min_ov and scores[j] > valid_detection:
                det_idx, valid_detection = j, scores[j]
            elif (
                compute_fp
                and overlap > min_ov
                and (overlap > max_overlap or assigned_ignored)
                and ign_det[j] == 0
            ):
                max_overlap, det_idx, valid_detection, assigned_ignored = overlap, j, 1, False
            elif (
                compute_fp
                and overlap > min_ov
                and valid_detection == no_detection
                and ign_det[j] == 1
            ):
                det_idx, valid_detection, assigned_ignored = j, 1, True
        if valid_detection == no_detection and ign_gt[i] == 0:
            fn += 1
        elif valid_detection != no_detection and (ign_gt[i] == 1 or ign_det[det_idx] == 1):
            assigned[det_idx] = True
        elif valid_detection != no_detection:
            tp += 1
            tp_scores.append(scores[det_idx])
            assigned[det_idx] = True
    if compute_fp:
        for j in range(n_det):
            if not (assigned[j] or ign_det[j] == -1 or ign_det[j] == 1 or below[j]):
                fp += 1
        n_stuff = 0
        for dc in dontcare:
            for j in range(n_det):
                if assigned[j] or ign_det[j] != 0 or below[j]:
                    continue
                if ref_dc_overlap(det_2d[j], dc) > min_ov:
                    assigned[j] = True
                    n_stuff += 1
        fp -= n_stuff
    return tp, fp, fn, tp_scores


def ref_get_thresholds(scores, n_gt):
    scores = sorted(scores, reverse=True)
    current, out = 0.0, []
    for i, score in enumerate(scores):
        l_recall = (i + 1) / n_gt
        r_recall = (i + 2) / n_gt if i < len(scores) - 1 else l_recall
        if (r_recall - current) < (current - l_recall) and i < len(scores) - 1:
            continue
        out.append(score)
        current += 1 / 40.0
    return out


def ref_ap(gts, preds, cls, metric, level, min_ov, dontcare_2d):
    per_frame = []
    all_scores, total_gt = [], 0
    for gt, det in zip(gts, preds, strict=True):
        calib = gt.meta.get("calib")
        det_2d = image_boxes(det.boxes, calib, gt.meta.get("image_size")) if calib else None
        ign_gt, ign_det, dontcare, n_gt = ref_clean(gt, det, cls, level, det_2d)
        if not dontcare_2d:
            dontcare = []
        ov = ref_overlaps(gt, det, metric)
        per_frame.append((ov, det.scores, ign_gt, ign_det, dontcare, det_2d))
        total_gt += n_gt
        all_scores += ref_statistics(
            ov, det.scores, ign_gt, ign_det, dontcare, det_2d, min_ov, False, 0.0
        )[3]
    if total_gt == 0:
        return None
    thresholds = ref_get_thresholds(all_scores, total_gt)
    precision = [0.0] * 41
    for t, thresh in enumerate(thresholds):
        tp = fp = 0
        for args in per_frame:
            s = ref_statistics(*args, min_ov, True, thresh)
            tp, fp = tp + s[0], fp + s[1]
        precision[t] = tp / (tp + fp)
    for t in range(len(thresholds)):
        precision[t] = max(precision[t:])
    return sum(precision[1:]) / 40 * 100


def random_scene(rng: np.random.Generator, n_frames: int, with_calib: bool):
    kinds = ["Car", "Van", "Pedestrian", "Person_sitting", "Cyclist", "Truck", "DontCare"]
    sizes = {
        "Car": (4.0, 1.7, 1.5),
        "Van": (5.0, 2.0, 2.2),
        "Truck": (8.0, 2.5, 3.0),
        "Pedestrian": (0.8, 0.6, 1.7),
        "Person_sitting": (0.8, 0.6, 1.2),
        "Cyclist": (1.8, 0.6, 1.7),
    }
    calib = PinholeCalib.make()
    frames, preds = [], []
    for f in range(n_frames):
        n_gt = int(rng.integers(0, 9))
        names = list(rng.choice(kinds, n_gt, p=[0.35, 0.1, 0.2, 0.05, 0.15, 0.05, 0.1]))
        boxes = []
        for name in names:
            if name == "DontCare":
                boxes.append(DONTCARE_BOX)
                continue
            x, y = rng.uniform(3, 70), rng.uniform(-12, 12)
            boxes.append([x, y, -0.8, *sizes[name], rng.uniform(-np.pi, np.pi)])
        boxes_arr = np.asarray(boxes, dtype=float).reshape(-1, 7)
        if n_gt > 1 and names[0] != "DontCare" and rng.random() < 0.5:
            # Crowd two objects so that detections compete for ground truth.
            boxes_arr[1] = boxes_arr[0] + [rng.uniform(0.4, 1.0), rng.normal(0, 0.2), 0, 0, 0, 0, 0]
            names[1] = names[0]
        difficulty = rng.choice([-1, 0, 1, 2], n_gt, p=[0.1, 0.4, 0.3, 0.2])
        meta = {}
        if with_calib and f % 2 == 0:
            bbox2d = image_boxes(boxes_arr, calib, IMAGE_SIZE)
            for i, name in enumerate(names):
                if name == "DontCare":
                    cx, cy = rng.uniform(0, IMAGE_SIZE[0]), rng.uniform(150, 250)
                    bbox2d[i] = [cx - 80, cy - 40, cx + 80, cy + 40]
            meta = {"calib": calib, "image_size": IMAGE_SIZE, "bbox2d": bbox2d}
        frames.append(frame(boxes_arr, names, difficulty, fid=str(f), **meta))

        det_boxes, det_names = [], []
        for box, name in zip(boxes_arr, names, strict=True):
            if name == "DontCare" or rng.random() < 0.15:
                continue
            for _ in range(1 + int(rng.random() < 0.2)):  # sometimes a duplicate
                noisy = box.copy()
                noisy[:2] += rng.normal(0, 0.15, 2)
                noisy[3:6] *= rng.uniform(0.9, 1.1, 3)
                noisy[6] += rng.normal(0, 0.08)
                det_boxes.append(noisy)
                guess = {"Van": "Car", "Person_sitting": "Pedestrian", "Truck": "Car"}.get(
                    name, name
                )
                det_names.append(guess if rng.random() < 0.9 else "Cyclist")
        for _ in range(int(rng.integers(0, 4))):  # false positives (some inside DontCare areas)
            det_boxes.append([rng.uniform(3, 70), rng.uniform(-12, 12), -0.8, 4.0, 1.7, 1.5, 0.0])
            det_names.append(rng.choice(["Car", "Pedestrian", "Cyclist"]))
        scores = np.round(rng.uniform(0, 1, len(det_boxes)), 2)  # rounding makes score ties
        preds.append(dets(det_boxes, det_names, scores))
    return frames, preds


@pytest.mark.parametrize(
    ("seed", "with_calib", "dontcare_2d"), [(0, False, False), (1, True, False), (2, True, True)]
)
def test_matches_loop_reference_on_random_scenes(seed, with_calib, dontcare_2d) -> None:
    frames, preds = random_scene(np.random.default_rng(seed), 60, with_calib)
    _overlap_cache.clear()
    result = evaluate_kitti(frames, preds, dontcare_2d=dontcare_2d)
    thresholds = {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}
    for cls, min_ov in thresholds.items():
        for metric in ("3d", "bev"):
            for level, name in enumerate(("easy", "moderate", "hard")):
                expected = ref_ap(frames, preds, cls, metric, level, min_ov, dontcare_2d)
                got = result["classes"][cls][f"{metric}_r40"][name]
                if expected is None:
                    assert got is None
                else:
                    assert got == pytest.approx(expected, abs=1e-9), (cls, metric, name)


# --- real KITTI data -----------------------------------------------------------------------------
# A minimal label reader, only to feed the evaluator here (the project's reader is
# dadt_ros.data.kitti). Label fields and calib keys: KITTI object devkit readme.


@dataclass
class FileCalib:
    P2: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray


def read_kitti_frame(training, frame_id: str) -> LabelledFrame:
    rows = {}
    for line in (training / "calib" / f"{frame_id}.txt").read_text().splitlines():
        if ":" in line:
            key, values = line.split(":", 1)
            rows[key] = np.array(values.split(), dtype=float)
    calib = FileCalib(
        rows["P2"].reshape(3, 4),
        rows["R0_rect"].reshape(3, 3),
        rows["Tr_velo_to_cam"].reshape(3, 4),
    )
    velo_to_rect = np.eye(4)
    velo_to_rect[:3] = calib.R0_rect @ calib.Tr_velo_to_cam
    rect_to_velo = np.linalg.inv(velo_to_rect)
    names, boxes, bbox2d, difficulty = [], [], [], []
    for line in (training / "label_2" / f"{frame_id}.txt").read_text().splitlines():
        f = line.split()
        if not f:
            continue
        trunc, occ = float(f[1]), int(float(f[2]))
        x1, y1, x2, y2, h, w, length, x, y, z, ry = map(float, f[4:15])
        centre = rect_to_velo @ np.array([x, y - h / 2, z, 1.0])  # label y is the bottom
        names.append(f[0])
        boxes.append([*centre[:3], length, w, h, -ry - np.pi / 2])
        bbox2d.append([x1, y1, x2, y2])
        level = -1
        for lv, (min_h, max_occ, max_trunc) in enumerate(
            [(40, 0, 0.15), (25, 1, 0.3), (25, 2, 0.5)]
        ):
            if y2 - y1 > min_h and occ <= max_occ and trunc <= max_trunc:
                level = lv
                break
        difficulty.append(-1 if f[0] == "DontCare" else level)
    return frame(
        boxes,
        names,
        difficulty,
        fid=frame_id,
        calib=calib,
        image_size=IMAGE_SIZE,
        bbox2d=np.array(bbox2d),
    )


def test_projected_boxes_match_real_kitti_2d_labels(kitti_sample) -> None:
    training = kitti_sample / "training"
    for frame_id in ("000000", "000001", "000002"):
        fr = read_kitti_frame(training, frame_id)
        keep = fr.names != "DontCare"
        projected = image_boxes(fr.boxes[keep], fr.meta["calib"], IMAGE_SIZE)
        for p, label in zip(projected, fr.meta["bbox2d"][keep], strict=True):
            w = min(p[2], label[2]) - max(p[0], label[0])
            h = min(p[3], label[3]) - max(p[1], label[1])
            inter = max(w, 0) * max(h, 0)
            union = np.prod(p[2:] - p[:2]) + np.prod(label[2:] - label[:2]) - inter
            assert inter / union > 0.85, (frame_id, p, label)


def test_ground_truth_as_detections_on_real_kitti_0005(kitti_0005) -> None:
    training = kitti_0005 / "training"
    ids = sorted(p.stem for p in (training / "label_2").glob("*.txt"))
    frames = [read_kitti_frame(training, i) for i in ids]
    preds, rank = [], 0
    for fr in frames:
        keep = np.isin(fr.names, ["Car", "Pedestrian", "Cyclist"])
        preds.append(
            dets(fr.boxes[keep], fr.names[keep], 0.99 - 1e-4 * np.arange(rank, rank + keep.sum()))
        )
        rank += int(keep.sum())
    result = evaluate_kitti(frames, preds, dontcare_2d=True)
    n_easy_cars = sum(int(((f.names == "Car") & (f.difficulty == 0)).sum()) for f in frames)
    # Every real box projects to a tall enough, visible image box, so nothing is ignored: full AP
    # wherever there are more than 40 scored boxes...
    assert result["classes"]["Cyclist"]["3d_r40"] == {
        "easy": 100.0,
        "moderate": 100.0,
        "hard": 100.0,
    }
    assert car_ap(result)["moderate"] == 100.0 and car_ap(result)["hard"] == 100.0
    # ...and with N <= 40 boxes the devkit keeps N thresholds, so R40 fills N - 1 slots of 40.
    assert 1 < n_easy_cars <= 40
    assert car_ap(result, "bev_r40")["easy"] == pytest.approx((n_easy_cars - 1) / 40 * 100)
