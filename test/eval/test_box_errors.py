"""Box error breakdown: matching, errors in the box's own frame, half-turns, the oracle rows."""

from __future__ import annotations

import numpy as np
import pytest

from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.eval.box_errors import (
    box_error_breakdown,
    format_breakdown,
    match_boxes,
    wrap_half_turn,
)


def car(x: float, y: float = 0.0, yaw: float = 0.0, length: float = 4.0) -> list[float]:
    return [x, y, -0.8, length, 1.7, 1.5, yaw]


def frames_with_cars(count: int, yaw: float = 0.0) -> list[LabelledFrame]:
    return [
        LabelledFrame(
            frame_id=f"{i:03d}",
            points=np.zeros((0, 4)),
            boxes=np.array([car(10.0 + i, yaw=yaw), [30.0, 5.0, -0.8, 5.0, 2.0, 2.2, 0.0]]),
            names=["Car", "Van"],
        )
        for i in range(count)
    ]


def detect(boxes: list[list[float]], scores: list[float]) -> Detections:
    return Detections(np.array(boxes).reshape(-1, 7), ["Car"] * len(boxes), scores)


def test_exact_boxes_match_with_no_error_and_every_oracle_row_equal():
    frames = frames_with_cars(45)
    found = [detect([f.boxes[0].tolist()], [0.9 - 0.01 * i]) for i, f in enumerate(frames)]
    result = box_error_breakdown(frames, found, "Car")
    assert result["ground_truth"] == 45 and result["errors"]["pairs"] == 45
    assert result["errors"]["longitudinal_m"]["median_abs"] == pytest.approx(0.0)
    aps = {label: ap["3d"] for label, ap in result["oracle_ap_moderate"].items()}
    assert all(v == pytest.approx(100.0) for v in aps.values()) and len(aps) == 6
    assert result["unmatched"]["count"] == 0


def test_errors_are_measured_along_and_across_the_true_heading():
    heading = np.pi / 2  # the true car points along +y: an error in y is longitudinal
    frames = frames_with_cars(45, yaw=heading)
    found = [
        detect([car(f.boxes[0, 0] + 0.1, 0.6, yaw=heading + np.pi, length=4.5)], [0.5])
        for f in frames
    ]
    errors = box_error_breakdown(frames, found, "Car")["errors"]
    assert errors["longitudinal_m"]["mean"] == pytest.approx(0.6)
    assert errors["lateral_m"]["mean"] == pytest.approx(-0.1)
    assert errors["length_m"]["mean"] == pytest.approx(0.5)
    # facing backwards is the same box to IoU: no yaw error, but counted as a half-turn
    assert errors["yaw_deg"]["median_abs"] == pytest.approx(0.0, abs=1e-6)
    assert errors["half_turns"] == 45


def test_the_oracle_rows_show_which_component_holds_the_ap():
    frames = frames_with_cars(45)
    # every box 0.9 m too long: 3D IoU 4/4.9 * ... below 0.7 only through the length
    found = [detect([car(f.boxes[0, 0], length=6.0)], [0.5]) for f in frames]
    oracle = box_error_breakdown(frames, found, "Car")["oracle_ap_moderate"]
    assert oracle["as detected"]["3d"] == pytest.approx(0.0)
    assert oracle["size"]["3d"] == pytest.approx(100.0)
    assert oracle["yaw"]["3d"] == pytest.approx(0.0)
    assert oracle["all"]["3d"] == pytest.approx(100.0)


def test_each_box_is_matched_once_by_score_and_the_rest_are_counted_by_what_lies_under():
    frames = frames_with_cars(1)
    found = detect(
        [car(10.3), car(10.1), [30.0, 5.0, -0.8, 5.0, 2.0, 2.2, 0.0], car(50.0)],
        [0.9, 0.8, 0.7, 0.6],
    )
    matches = match_boxes(frames, [found], "Car")
    assert matches == [(0, 0, 0)]  # the higher score takes the box, even though farther
    result = box_error_breakdown(frames, [found], "Car")
    assert result["unmatched"]["count"] == 3
    assert result["unmatched"]["under"] == {"Car": 1, "Van": 1, "nothing": 1}
    assert result["unmatched"]["above_median_found_score"] == 0
    text = format_breakdown(result)
    assert "1 of 1 boxes found" in text and "Van 1" in text and "size from truth" in text


def test_no_detections_gives_no_pairs_and_zero_ap():
    frames = frames_with_cars(3)
    result = box_error_breakdown(frames, [Detections() for _ in frames], "Car")
    assert result["errors"] == {"pairs": 0}
    assert result["oracle_ap_moderate"]["all"]["3d"] == pytest.approx(0.0)
    assert "0 of 3 boxes found" in format_breakdown(result)


def test_wrap_half_turn():
    assert wrap_half_turn(np.array([np.pi, 0.1, -np.pi / 2 - 0.1]))[1] == pytest.approx(0.1)
    assert np.allclose(wrap_half_turn(np.array([np.pi, np.pi + 0.2])), [0.0, 0.2])
