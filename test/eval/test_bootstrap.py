"""The paired bootstrap over evaluation frames, on cases whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.eval.bootstrap import (
    Interval,
    kitti_gap_intervals,
    paired_bootstrap,
    resample_indices,
)


def test_resamples_draw_with_replacement_and_repeat_under_a_seed():
    rows = resample_indices(10, 200, seed=3)
    assert rows.shape == (200, 10) and rows.min() >= 0 and rows.max() <= 9
    assert any(len(set(row)) < 10 for row in rows)  # with replacement
    assert np.array_equal(rows, resample_indices(10, 200, seed=3))
    with pytest.raises(ValueError):
        resample_indices(0, 5, seed=0)


def test_a_constant_paired_gap_has_a_zero_width_interval():
    rng = np.random.default_rng(0)
    base = rng.normal(50, 10, size=30)
    better = base + 2.0  # every item exactly 2 better: any resample's gap is 2

    def gap(i: np.ndarray) -> dict[str, float | None]:
        return {"gap": float(better[i].mean() - base[i].mean())}

    result = paired_bootstrap(30, gap, resamples=200, seed=1)["gap"]
    assert result.estimate == pytest.approx(2.0)
    assert result.low == pytest.approx(2.0) and result.high == pytest.approx(2.0)
    assert result.above_zero and not result.below_zero


def test_the_interval_of_a_mean_matches_its_standard_error():
    # The bootstrap of a mean of n items estimates sd / sqrt(n): the 95 % interval is then
    # about +-1.96 standard errors around the sample mean.
    values = np.random.default_rng(5).normal(0.0, 1.0, size=400)
    result = paired_bootstrap(
        400, lambda i: {"mean": float(values[i].mean())}, resamples=2000, seed=2
    )["mean"]
    half = 1.96 * values.std(ddof=1) / np.sqrt(400)
    assert result.estimate == pytest.approx(values.mean())
    assert result.high - result.low == pytest.approx(2 * half, rel=0.1)
    assert result.low < values.mean() < result.high
    assert not result.above_zero and not result.below_zero  # the true mean 0 is inside


def test_resamples_where_the_statistic_is_undefined_are_left_out():
    has = np.zeros(5, dtype=bool)
    has[0] = True  # only item 0 defines the statistic; resamples without it give None

    def stat(i: np.ndarray) -> dict[str, float | None]:
        return {"x": 1.0 if has[i].any() else None}

    result = paired_bootstrap(5, stat, resamples=500, seed=0)["x"]
    # P(item 0 drawn in 5 draws) = 1 - 0.8**5 = 0.67
    assert 0.55 * 500 < result.resamples < 0.8 * 500
    assert (result.low, result.high) == (1.0, 1.0)
    with pytest.raises(ValueError, match="level"):
        paired_bootstrap(5, stat, level=1.0)


def test_interval_text_and_json():
    interval = Interval(1.25, -0.5, 3.0, 0.95, 100)
    assert interval.text() == "+1.2 [-0.5, +3.0]"
    assert interval.to_json()["resamples"] == 100
    assert Interval(None, None, None, 0.95, 0).text() == "n/a"


def _car(x: float) -> list[float]:
    return [x, 0.0, -0.8, 4.0, 1.7, 1.5, 0.0]


def _frames(n: int) -> list[LabelledFrame]:
    return [
        LabelledFrame(
            frame_id=f"{i:03d}",
            points=np.zeros((0, 4)),
            boxes=np.asarray([_car(10.0 + i)]),
            names=["Car"],
            difficulty=np.zeros(1, dtype=int),
        )
        for i in range(n)
    ]


def _found(frames: list[LabelledFrame], score: float = 0.9) -> list[Detections]:
    return [Detections(f.boxes.copy(), ["Car"], [score - 0.001 * k]) for k, f in enumerate(frames)]


def test_identical_runs_have_a_zero_gap_on_every_resample():
    frames = _frames(12)
    runs = [_found(frames)]
    result = kitti_gap_intervals(frames, runs, runs, ("Car",), fov_only=False, resamples=50)
    for key in ("3d/Car", "bev/Car"):
        assert (result[key].estimate, result[key].low, result[key].high) == (0.0, 0.0, 0.0)


def test_a_model_that_finds_every_car_beats_one_that_finds_none_on_every_resample():
    frames = _frames(12)
    empty = [[Detections(np.zeros((0, 7)), [], []) for _ in frames]]
    perfect = [_found(frames), _found(frames, 0.8)]  # two seeds, both perfect
    result = kitti_gap_intervals(frames, empty, perfect, ("Car",), fov_only=False, resamples=50)
    gap = result["3d/Car"]
    # 12 Cars: the devkit's R40 ceiling is (12 - 1) / 40 = 27.5 points; a resample of 12
    # frames holds 12 Cars too (one per frame), so every resample gives the same gap
    assert gap.estimate == pytest.approx(27.5)
    assert gap.low == pytest.approx(27.5) and gap.above_zero
    with pytest.raises(ValueError, match="one detection set per frame"):
        kitti_gap_intervals(frames, empty, [perfect[0][:3]], ("Car",), fov_only=False)
