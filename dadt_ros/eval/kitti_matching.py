"""The KITTI devkit's per-frame statistics, vectorised over rows of (frame, level) batches.

Rows are independent evaluations; within a row, ground truth is visited in order as the devkit's
``computeStatistics`` does (that loop is sequential by nature: each ground truth takes a detection
the later ones can no longer use), while rows and score thresholds are handled in one array pass.
Shapes: ``overlaps`` ``(B, D, G)`` (detections x ground truth per row), ``scores`` and
``ignored_det`` ``(B, D)``, ``ignored_gt`` ``(B, G)``. Flags follow the devkit: 0 (scored),
1 (ignored: may be matched, never counted) or -1 (not involved, e.g. padding).
"""

from __future__ import annotations

import numpy as np

#: Recall samples of the devkit (``N_SAMPLE_PTS``); R40 uses all but recall 0.
N_SAMPLE_PTS = 41


def _candidates(overlaps: np.ndarray, ignored_det: np.ndarray, min_overlap: float) -> np.ndarray:
    """Per (row, gt): indices of usable detections above the IoU threshold, ``(B, K, G)``.

    Ascending detection order (the devkit scans detections in order, keeping the first of equal
    scores / overlaps); unused slots hold the dummy index ``D``. Almost every ground truth has at
    most one or two candidates, so the assignment loops run on ``K`` columns instead of ``D``.
    """
    _n_rows, n_det, _n_gt = overlaps.shape
    mask = (overlaps > min_overlap) & (ignored_det != -1)[:, :, None]
    k = max(int(mask.sum(axis=1).max(initial=0)), 1)
    order = np.argsort(~mask, axis=1, kind="stable")[:, :k, :]
    taken = np.take_along_axis(mask, order, axis=1)
    return np.where(taken, order, n_det)


def _with_dummy(values: np.ndarray, fill: float | int) -> np.ndarray:
    """Append one column (the dummy detection candidates point at)."""
    pad = np.full((*values.shape[:-1], 1), fill, dtype=values.dtype)
    return np.concatenate([values, pad], axis=-1)


def tp_scores(
    overlaps: np.ndarray,
    ignored_gt: np.ndarray,
    ignored_det: np.ndarray,
    scores: np.ndarray,
    min_overlap: float,
) -> np.ndarray:
    """Scores of true positives for the threshold pass (devkit ``compute_fp=false``), ``(B, G)``
    with NaN where a ground truth yields none."""
    n_rows, n_det, n_gt = overlaps.shape
    cand = _candidates(overlaps, ignored_det, min_overlap)
    scores_x = _with_dummy(scores, -np.inf)
    ignored_x = _with_dummy(ignored_det, -1)
    assigned = np.zeros((n_rows, n_det + 1), dtype=bool)
    rows = np.arange(n_rows)
    matched = np.full((n_rows, n_gt), np.nan)
    for g in range(n_gt):
        c = cand[:, :, g]
        free = (c < n_det) & ~np.take_along_axis(assigned, c, axis=1)
        best = np.argmax(np.where(free, np.take_along_axis(scores_x, c, axis=1), -np.inf), axis=1)
        j = c[rows, best]
        found = free.any(axis=1) & (ignored_gt[:, g] != -1)
        is_tp = found & (ignored_gt[:, g] == 0) & (ignored_x[rows, j] == 0)
        matched[is_tp, g] = scores_x[rows[is_tp], j[is_tp]]
        assigned[rows[found], j[found]] = True
    return matched


def counts_at_thresholds(
    overlaps: np.ndarray,
    ignored_gt: np.ndarray,
    ignored_det: np.ndarray,
    scores: np.ndarray,
    in_dontcare: np.ndarray,
    min_overlap: float,
    thresholds: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TP, FP, FN per row and score threshold (devkit ``compute_fp=true``), each ``(B, T)``.

    ``thresholds`` is ``(B, T)``; ``in_dontcare`` marks detections a DontCare area absorbs.
    """
    n_rows, n_det, n_gt = overlaps.shape
    n_thr = thresholds.shape[1]
    cand = _candidates(overlaps, ignored_det, min_overlap)
    scores_x = _with_dummy(scores, -np.inf)
    ignored_x = _with_dummy(ignored_det, -1)
    overlaps_x = np.concatenate([overlaps, np.zeros((n_rows, 1, n_gt))], axis=1)
    assigned = np.zeros((n_rows, n_thr, n_det + 1), dtype=bool)
    tp = np.zeros((n_rows, n_thr), dtype=np.int64)
    fn = np.zeros((n_rows, n_thr), dtype=np.int64)
    for g in range(n_gt):
        state = ignored_gt[:, g][:, None]  # (B, 1)
        c = cand[:, :, g]  # (B, K)
        c_t = np.broadcast_to(c[:, None, :], (n_rows, n_thr, c.shape[1]))
        above = np.take_along_axis(scores_x, c, axis=1)[:, None, :] >= thresholds[:, :, None]
        free = (c < n_det)[:, None, :] & above & ~np.take_along_axis(assigned, c_t, axis=2)
        kind = np.take_along_axis(ignored_x, c, axis=1)[:, None, :]
        scored_free, ignored_free = free & (kind == 0), free & (kind == 1)
        has_scored, has_ignored = scored_free.any(axis=2), ignored_free.any(axis=2)
        overlap_c = np.take_along_axis(overlaps_x[:, :, g], c, axis=1)[:, None, :]
        best_scored = np.argmax(np.where(scored_free, overlap_c, -np.inf), axis=2)
        first_ignored = np.argmax(ignored_free, axis=2)
        pick = np.where(has_scored, best_scored, first_ignored)  # (B, T)
        found = (has_scored | has_ignored) & (state != -1)
        tp += found & has_scored & (state == 0)
        fn += ~(has_scored | has_ignored) & (state == 0)
        bi, ti = np.nonzero(found)
        assigned[bi, ti, c[bi, pick[bi, ti]]] = True
    below = scores[:, None, :] < thresholds[:, :, None]
    false_pos = (ignored_det == 0)[:, None, :] & ~below & ~assigned[:, :, :n_det]
    fp = (false_pos & ~in_dontcare[:, None, :]).sum(axis=2)
    return tp, fp, fn


def score_thresholds(scores: np.ndarray, n_gt: int) -> np.ndarray:
    """The devkit's ``getThresholds``: TP scores kept at ~41 evenly spaced recall steps."""
    v = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    kept: list[float] = []
    current_recall = 0.0
    for i, score in enumerate(v):
        l_recall = (i + 1) / n_gt
        r_recall = (i + 2) / n_gt if i < len(v) - 1 else l_recall
        if (r_recall - current_recall) < (current_recall - l_recall) and i < len(v) - 1:
            continue
        kept.append(float(score))
        current_recall += 1.0 / (N_SAMPLE_PTS - 1.0)
    return np.asarray(kept)


def ap_r40(tp: np.ndarray, fp: np.ndarray, n_thresholds: int) -> float:
    """AP R40 (0..100) from TP / FP at the sampled thresholds (devkit ``eval_class`` + R40)."""
    precision = np.zeros(N_SAMPLE_PTS)
    n = min(n_thresholds, N_SAMPLE_PTS)
    total = tp[:n] + fp[:n]
    precision[:n] = np.where(total > 0, tp[:n] / np.maximum(total, 1), 0.0)
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    return float(precision[1:].sum() / (N_SAMPLE_PTS - 1) * 100.0)
