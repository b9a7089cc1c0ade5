"""Figures of the DADT experiments, written as PNGs with matplotlib's Agg canvas (no display and
no pyplot state, so the experiment runner can call them from any thread or process).

* :func:`plot_ap_vs_frames`: AP against the number of labelled target frames (paper Tables I-II).
* :func:`plot_umap`: a joint UMAP embedding of object-feature sets (paper Figs. 1, 3, 4), with
  numbers that say how far apart the sets lie (:class:`EmbeddingPlot`).
* :func:`plot_context_similarity`: a context-similarity heatmap over the BEV grid (paper Fig. 5).
* :func:`plot_ablation`: a bar chart of the ablation rows (paper Table III).

Bad input raises :class:`FigureError` (a ``ValueError``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from dadt_ros.boxes import as_boxes, bev_corners
from dadt_ros.dadt.losses import BevGeometry
from dadt_ros.models.grid import BevGrid
from research.features import ObjectFeatureSet

MARKERS = ("o", "^", "s", "D", "v", "P", "X", "*")


class FigureError(ValueError):
    """Input a figure cannot be drawn from."""


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, format="png", dpi=150, bbox_inches="tight")
    return path


def _mean_std(values: Sequence[float], what: str) -> tuple[float, float, int]:
    arr = np.asarray(values, dtype=np.float64).reshape(-1)
    if len(arr) == 0 or not np.all(np.isfinite(arr)):
        raise FigureError(f"{what}: needs one or more finite values, got {list(arr)}")
    # Sample std over seeds; a single seed has no spread.
    return float(arr.mean()), float(arr.std(ddof=1)) if len(arr) > 1 else 0.0, len(arr)


def plot_ap_vs_frames(
    results: Mapping[str, Mapping[int, Sequence[float]]],
    path: str | Path,
    title: str = "AP vs. labelled target frames",
    ylabel: str = "AP",
    reference: tuple[str, float] | None = None,
) -> Path:
    """One line per method: mean AP over seeds at each frame count, with a +- std band;
    ``reference`` (label, AP) is drawn as a dashed horizontal line, the bar to clear."""
    if not results:
        raise FigureError("results is empty: no method to plot")
    fig = Figure(figsize=(6.4, 4.4))
    ax = fig.add_subplot()
    all_frames: set[int] = set()
    seed_counts: set[int] = set()
    for index, (method, by_frames) in enumerate(results.items()):
        if not by_frames:
            raise FigureError(f"method {method!r} has no frame counts")
        frames = sorted(int(f) for f in by_frames)
        stats = [_mean_std(by_frames[f], f"method {method!r} at {f} frames") for f in frames]
        mean = np.array([s[0] for s in stats])
        std = np.array([s[1] for s in stats])
        seed_counts.update(s[2] for s in stats)
        colour = f"C{index % 10}"
        ax.errorbar(
            frames,
            mean,
            yerr=std,
            color=colour,
            marker=MARKERS[index % len(MARKERS)],
            capsize=3,
            label=str(method),
        )
        ax.fill_between(frames, mean - std, mean + std, color=colour, alpha=0.15, linewidth=0)
        all_frames.update(frames)
    if reference is not None:
        ax.axhline(reference[1], color="0.4", linestyle="--", label=reference[0])
    ax.set_xticks(sorted(all_frames))
    ax.set_xlabel("labelled target frames")
    ax.set_ylabel(ylabel)
    low, high = min(seed_counts), max(seed_counts)
    seeds = f"{low}" if low == high else f"{low}-{high}"
    ax.set_title(f"{title}\n(mean ± std over {seeds} seeds)")
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def plot_ablation(
    rows: Sequence[tuple[str, float, float]],
    path: str | Path,
    title: str = "Ablation",
    xlabel: str = "AP",
) -> Path:
    """Horizontal bars (top row first) of ``(label, mean, std)`` rows, value written on each."""
    if not rows:
        raise FigureError("rows is empty: nothing to plot")
    labels, means, stds = [], [], []
    for row in rows:
        if len(row) != 3 or not all(math.isfinite(float(v)) for v in row[1:]):
            raise FigureError(f"ablation row must be (label, mean, std) with finite numbers: {row}")
        labels.append(str(row[0]))
        means.append(float(row[1]))
        stds.append(float(row[2]))
    fig = Figure(figsize=(6.4, 0.6 * len(rows) + 1.4))
    ax = fig.add_subplot()
    ypos = np.arange(len(rows))
    ax.barh(ypos, means, xerr=stds, capsize=3, color=[f"C{i % 10}" for i in ypos], alpha=0.85)
    for y, m, s in zip(ypos, means, stds, strict=True):
        ax.text(m + s, y, f"  {m:.2f} ± {s:.2f}", va="center", fontsize=9)
    ax.set_yticks(ypos, labels)
    ax.invert_yaxis()
    ax.set_xlabel(xlabel)
    right = max(m + s for m, s in zip(means, stds, strict=True))
    ax.set_xlim(min(0.0, min(means)), right * 1.25 if right > 0 else 1.0)
    ax.set_title(title)
    ax.grid(axis="x", alpha=0.3)
    return _save(fig, path)


def _grid_extent(grid: BevGrid | BevGeometry, shape: tuple[int, int]) -> tuple[float, ...]:
    height, width = shape
    if isinstance(grid, BevGrid):
        if (grid.height, grid.width) != (height, width):
            raise FigureError(
                f"map is {height} x {width} cells but the BEV grid is {grid.height} x {grid.width}"
            )
        x0, y0 = grid.point_range[:2]
        cell_x, cell_y = grid.cell_size
    elif isinstance(grid, BevGeometry):
        x0, y0, cell_x, cell_y = grid.x_min, grid.y_min, grid.cell_x, grid.cell_y
    else:
        raise FigureError(f"bev_grid must be a BevGrid or BevGeometry, got {type(grid).__name__}")
    return (x0, x0 + width * cell_x, y0, y0 + height * cell_y)


def plot_context_similarity(
    sim_map: np.ndarray,
    bev_grid: BevGrid | BevGeometry,
    gt_boxes: np.ndarray,
    path: str | Path,
    title: str = "Context similarity",
) -> Path:
    """Heatmap of ``sim_map`` (rows along +y, columns along +x) over the BEV grid in metres,
    x forward to the right and y left upwards, with the ground-truth boxes outlined in red and a
    tick from each box centre to its front edge."""
    sim = np.asarray(sim_map, dtype=np.float64)
    if sim.ndim != 2 or sim.size == 0 or not np.all(np.isfinite(sim)):
        raise FigureError(f"sim_map must be a finite 2-D array, got shape {sim.shape}")
    try:
        boxes = as_boxes(gt_boxes)
    except ValueError as error:
        raise FigureError(str(error)) from error
    extent = _grid_extent(bev_grid, sim.shape)
    width_m, height_m = extent[1] - extent[0], extent[3] - extent[2]
    fig = Figure(figsize=(7.5, max(3.0, 7.5 * height_m / width_m)))
    ax = fig.add_subplot()
    image = ax.imshow(sim, origin="lower", extent=extent, cmap="viridis", interpolation="nearest")
    for index, corners in enumerate(bev_corners(boxes)):
        ring = np.vstack([corners, corners[:1]])
        ax.plot(
            ring[:, 0],
            ring[:, 1],
            color="red",
            linewidth=1.2,
            label="ground truth" if index == 0 else None,
        )
        front = corners[[0, 3]].mean(0)
        ax.plot([boxes[index, 0], front[0]], [boxes[index, 1], front[1]], color="red", lw=1.0)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("x forward (m)")
    ax.set_ylabel("y left (m)")
    ax.set_title(title)
    if len(boxes):
        ax.legend(loc="upper right", fontsize=8)
    fig.colorbar(image, ax=ax, fraction=0.046, pad=0.03, label="mean(z) · F / √C")
    return _save(fig, path)


@dataclass
class EmbeddingPlot:
    """A written embedding figure and how far its sets lie apart.

    ``silhouette``: silhouette of the set labels in the 2-D embedding (near 0: sets mixed; near
    1: apart). ``nn_ratio`` / ``feature_nn_ratio``: per set, the mean distance from its points to
    the nearest ``reference`` point, over the reference set's own mean nearest-neighbour
    distance, in the embedding / in the original feature space (about 1: the set lies among
    the reference points; larger: away from them). NaN where undefined.
    """

    path: Path
    method: str  # "umap" or "pca"
    silhouette: float
    reference: str
    nn_ratio: dict[str, float] = field(default_factory=dict)
    feature_nn_ratio: dict[str, float] = field(default_factory=dict)
    embedding: np.ndarray | None = None  # (N, 2), the sets' points in order, after subsampling
    set_index: np.ndarray | None = None  # (N,) index into the labels


def _pca_2d(features: np.ndarray) -> np.ndarray:
    from sklearn.decomposition import PCA

    n, channels = features.shape
    components = min(2, n, channels)
    out = np.zeros((n, 2), np.float32)
    if components >= 1 and n >= 2:
        out[:, :components] = PCA(n_components=components).fit_transform(features)
    return out


EMBEDDINGS = ("umap", "pca")


def embed_2d(
    features: np.ndarray, *, n_neighbors: int = 15, random_state: int = 0, method: str = "umap"
) -> tuple[np.ndarray, str]:
    """``(N, 2)`` embedding of ``(N, C)`` features and the method used: UMAP, or PCA when asked
    (``method="pca"``: no numba compile, for quick runs), when there are too few points for
    ``n_neighbors`` neighbours or when umap-learn is missing."""
    if n_neighbors < 2:
        raise FigureError(f"n_neighbors must be >= 2, got {n_neighbors}")
    if method not in EMBEDDINGS:
        raise FigureError(f"method must be one of {EMBEDDINGS}, got {method!r}")
    features = np.asarray(features, dtype=np.float32)
    if method == "pca" or len(features) < n_neighbors + 2:
        return _pca_2d(features), "pca"
    try:
        import umap
    except ImportError:
        return _pca_2d(features), "pca"
    from sklearn.neighbors import NearestNeighbors

    # Exact neighbours from scikit-learn skip one of umap's parallel numba kernels, whose first
    # compile costs ~10 s; the neighbour lists (self first) are what umap would compute itself.
    distances, indices = NearestNeighbors(n_neighbors=n_neighbors - 1).fit(features).kneighbors()
    indices = np.hstack([np.arange(len(features))[:, None], indices])
    distances = np.hstack([np.zeros((len(features), 1)), distances])
    reducer = umap.UMAP(
        n_neighbors=n_neighbors,
        random_state=random_state,
        precomputed_knn=(indices.astype(np.int64), distances.astype(np.float32)),
    )
    with warnings.catch_warnings():
        # random_state forces one thread; no search index is kept: both are intended here.
        warnings.simplefilter("ignore", UserWarning)
        warnings.simplefilter("ignore", FutureWarning)
        return reducer.fit_transform(features).astype(np.float32), "umap"


def _silhouette(points: np.ndarray, labels: np.ndarray) -> float:
    from sklearn.metrics import silhouette_score

    count = len(np.unique(labels))
    if count < 2 or count > len(points) - 1:
        return float("nan")
    return float(silhouette_score(points, labels))


def _nn_ratios(points: np.ndarray, labels: np.ndarray, names: list[str], ref: int) -> dict:
    from scipy.spatial import cKDTree

    reference = points[labels == ref]
    if len(reference) < 2:
        return {name: float("nan") for name in names}
    tree = cKDTree(reference)
    own = tree.query(reference, k=2)[0][:, 1].mean()
    ratios = {}
    for index, name in enumerate(names):
        members = points[labels == index]
        if len(members) == 0 or own <= 0:
            ratios[name] = float("nan")
        elif index == ref:
            ratios[name] = 1.0
        else:
            ratios[name] = float(tree.query(members, k=1)[0].mean() / own)
    return ratios


def _as_set(
    value: ObjectFeatureSet | np.ndarray, label: str
) -> tuple[np.ndarray, np.ndarray | None]:
    if isinstance(value, ObjectFeatureSet):
        return np.asarray(value.features, np.float32), np.asarray(value.class_index)
    arr = np.asarray(value, dtype=np.float32)
    if arr.ndim != 2:
        raise FigureError(f"feature set {label!r} must be (N, C), got shape {arr.shape}")
    return arr, None


def plot_umap(
    feature_sets: Mapping[str, ObjectFeatureSet | np.ndarray],
    path: str | Path,
    title: str = "UMAP of BEV object features",
    colour_by: str = "set",
    *,
    reference: str | None = None,
    n_neighbors: int = 15,
    random_state: int = 0,
    max_points_per_set: int | None = 2000,
    method: str = "umap",
) -> EmbeddingPlot:
    """One joint 2-D embedding of all sets (so their positions are comparable), coloured by set
    or by class (then each set has its own marker). ``reference`` (default: the first set, e.g.
    the oracle) anchors the nearest-neighbour ratios. Sets larger than ``max_points_per_set``
    are subsampled, seeded by ``random_state``. ``method`` is passed to :func:`embed_2d`."""
    if colour_by not in ("set", "class"):
        raise FigureError(f"colour_by must be 'set' or 'class', got {colour_by!r}")
    names = [str(k) for k in feature_sets]
    if not names:
        raise FigureError("feature_sets is empty")
    reference = names[0] if reference is None else reference
    if reference not in names:
        raise FigureError(f"reference {reference!r} is not one of the sets {names}")
    rng = np.random.default_rng(random_state)
    feats, set_idx, class_idx, class_names = [], [], [], None
    for index, (name, value) in enumerate(feature_sets.items()):
        arr, classes = _as_set(value, name)
        if colour_by == "class":
            if classes is None:
                raise FigureError(
                    f"colour_by='class' needs ObjectFeatureSets; {name!r} is an array"
                )
            class_names = class_names or tuple(value.class_names)
        if max_points_per_set is not None and len(arr) > max_points_per_set:
            keep = np.sort(rng.choice(len(arr), max_points_per_set, replace=False))
            arr = arr[keep]
            classes = None if classes is None else classes[keep]
        feats.append(arr)
        set_idx.append(np.full(len(arr), index))
        class_idx.append(classes if classes is not None else np.zeros(len(arr), np.int64))
    widths = {f.shape[1] for f in feats}
    if len(widths) != 1:
        raise FigureError(f"feature sets have different widths {sorted(widths)}")
    features = np.concatenate(feats)
    if len(features) == 0:
        raise FigureError("all feature sets are empty")
    if not np.all(np.isfinite(features)):
        raise FigureError("features hold NaN or infinite values")
    labels = np.concatenate(set_idx)
    classes = np.concatenate(class_idx)
    asked = method
    embedding, method = embed_2d(
        features, n_neighbors=n_neighbors, random_state=random_state, method=asked
    )

    fig = Figure(figsize=(6.4, 5.6))
    ax = fig.add_subplot()
    for index, name in enumerate(names):
        members = labels == index
        if colour_by == "set":
            ax.scatter(
                *embedding[members].T,
                s=8,
                alpha=0.6,
                color=f"C{index % 10}",
                label=f"{name} (n={members.sum()})",
            )
            continue
        for c, class_name in enumerate(class_names):
            picked = members & (classes == c)
            if picked.any():
                ax.scatter(
                    *embedding[picked].T,
                    s=10,
                    alpha=0.6,
                    color=f"C{c % 10}",
                    marker=MARKERS[index % len(MARKERS)],
                    label=f"{name}: {class_name} (n={picked.sum()})",
                )
    if method == "umap":
        how = f"UMAP, {n_neighbors} neighbours"
    elif asked == "pca":
        how = "PCA"
    elif len(features) < n_neighbors + 2:
        how = f"PCA fallback: {len(features)} points, too few for UMAP"
    else:
        how = "PCA fallback: umap-learn is not installed"
    ax.set_title(f"{title}\n({how})")
    ax.set_xlabel(f"{method.upper()} 1")
    ax.set_ylabel(f"{method.upper()} 2")
    ax.legend(fontsize=8, markerscale=2)
    saved = _save(fig, path)
    ref = names.index(reference)
    return EmbeddingPlot(
        path=saved,
        method=method,
        silhouette=_silhouette(embedding, labels),
        reference=reference,
        nn_ratio=_nn_ratios(embedding, labels, names, ref),
        feature_nn_ratio=_nn_ratios(features, labels, names, ref),
        embedding=embedding,
        set_index=labels,
    )
