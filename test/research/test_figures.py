import numpy as np
import pytest
from matplotlib.image import imread

from dadt_ros.dadt.losses import BevGeometry
from dadt_ros.models.grid import BevGrid
from research.features import ObjectFeatureSet
from research.figures import (
    FigureError,
    embed_2d,
    plot_ablation,
    plot_ap_vs_frames,
    plot_context_similarity,
    plot_umap,
)


def _is_png(path):
    image = imread(path)
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and image.shape[0] > 50


def test_ap_vs_frames_writes_a_png(tmp_path):
    results = {
        "vanilla": {32: [10.0, 12.0], 64: [15.0, 16.5], 128: [20.0, 21.0]},
        "dadt": {32: [18.0, 19.0], 64: [24.0, 23.0], 128: [27.0]},
    }
    path = plot_ap_vs_frames(results, tmp_path / "sub" / "ap.png", "Car AP", "AP R40 (%)")
    assert path == tmp_path / "sub" / "ap.png" and _is_png(path)
    # the bar to clear, as a dashed grey line across the plot: grey pixels appear
    barred = plot_ap_vs_frames(
        results, tmp_path / "bar.png", "Car AP", reference=("direct transfer", 22.0)
    )
    plain = plot_ap_vs_frames(results, tmp_path / "plain.png", "Car AP")

    def grey(png):
        rgb = imread(png)[..., :3]
        return int((np.abs(rgb - 0.4).max(axis=-1) < 0.05).sum())

    assert grey(barred) > grey(plain) + 100


@pytest.mark.parametrize(
    ("results", "message"),
    [
        ({}, "results is empty"),
        ({"dadt": {}}, "no frame counts"),
        ({"dadt": {32: []}}, "at 32 frames"),
        ({"dadt": {32: [float("nan")]}}, "finite"),
    ],
)
def test_ap_vs_frames_rejects_bad_results(tmp_path, results, message):
    with pytest.raises(FigureError, match=message):
        plot_ap_vs_frames(results, tmp_path / "ap.png")


def test_ablation_writes_a_png(tmp_path):
    rows = [("PLBG + Lo + Lc", 33.8, 0.9), ("no Lc", 32.0, 1.1), ("vanilla", 15.0, 2.0)]
    assert _is_png(plot_ablation(rows, tmp_path / "ablation.png"))
    with pytest.raises(FigureError, match="label, mean, std"):
        plot_ablation([("x", 1.0)], tmp_path / "bad.png")
    with pytest.raises(FigureError, match="rows is empty"):
        plot_ablation([], tmp_path / "bad.png")


GRID = BevGrid(
    point_range=(0.0, -12.8, -3.0, 25.6, 12.8, 1.0), cell_size=(0.32, 0.32), height=80, width=80
)


def test_context_similarity_writes_a_png(tmp_path):
    sim = np.random.default_rng(0).normal(size=(80, 80))
    boxes = np.array([[10.0, 2.0, -1.0, 4.0, 1.7, 1.5, 0.5], [20.0, -5.0, -1.0, 0.7, 0.6, 1.7, 0]])
    assert _is_png(plot_context_similarity(sim, GRID, boxes, tmp_path / "sim.png", "Car"))
    geometry = BevGeometry(x_min=0.0, y_min=-12.8, cell_x=0.32, cell_y=0.32)
    assert _is_png(plot_context_similarity(sim, geometry, np.zeros((0, 7)), tmp_path / "g.png"))


def test_context_similarity_rejects_a_map_off_the_grid(tmp_path):
    with pytest.raises(FigureError, match="80 x 80"):
        plot_context_similarity(np.zeros((40, 80)), GRID, np.zeros((0, 7)), tmp_path / "s.png")
    with pytest.raises(FigureError, match="finite 2-D"):
        plot_context_similarity(np.zeros(80), GRID, np.zeros((0, 7)), tmp_path / "s.png")
    with pytest.raises(FigureError, match="boxes must have shape"):
        plot_context_similarity(np.zeros((80, 80)), GRID, np.zeros((2, 6)), tmp_path / "s.png")


def test_tiny_inputs_fall_back_to_pca(tmp_path):
    rng = np.random.default_rng(0)
    sets = {"oracle": rng.normal(size=(5, 16)), "vanilla": rng.normal(3.0, 1.0, size=(4, 16))}
    plot = plot_umap(sets, tmp_path / "pca.png", "tiny")
    assert plot.method == "pca" and _is_png(plot.path)
    assert plot.embedding.shape == (9, 2) and plot.silhouette > 0.5
    assert plot.nn_ratio["oracle"] == 1.0 and plot.feature_nn_ratio["vanilla"] > 1.0
    single = plot_umap({"one": np.ones((1, 4))}, tmp_path / "one.png")
    assert single.method == "pca" and np.isnan(single.silhouette)


def test_embedding_rejects_bad_sets(tmp_path):
    with pytest.raises(FigureError, match="empty"):
        plot_umap({}, tmp_path / "u.png")
    with pytest.raises(FigureError, match="different widths"):
        plot_umap({"a": np.zeros((3, 4)), "b": np.zeros((3, 5))}, tmp_path / "u.png")
    with pytest.raises(FigureError, match="colour_by"):
        plot_umap({"a": np.zeros((3, 4))}, tmp_path / "u.png", colour_by="frame")
    with pytest.raises(FigureError, match="needs ObjectFeatureSets"):
        plot_umap({"a": np.zeros((3, 4))}, tmp_path / "u.png", colour_by="class")
    with pytest.raises(FigureError, match="reference"):
        plot_umap({"a": np.zeros((3, 4))}, tmp_path / "u.png", reference="oracle")
    with pytest.raises(FigureError, match="NaN"):
        plot_umap({"a": np.full((3, 4), np.nan)}, tmp_path / "u.png")


def _clouds(offset, count=60, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "oracle": rng.normal(0.0, 1.0, size=(count, 16)),
        "vanilla": rng.normal(offset, 1.0, size=(count, 16)),
    }


@pytest.fixture(scope="module")
def umap_plots(tmp_path_factory):
    """One UMAP per case, shared: numba compiles umap's kernels on the first fit (~10 s)."""
    pytest.importorskip("umap")
    out = tmp_path_factory.mktemp("umap")
    return {
        "apart": plot_umap(_clouds(4.0), out / "apart.png", "apart"),
        "mixed": plot_umap(_clouds(0.0), out / "mixed.png", "mixed"),
    }


def test_umap_writes_a_png_with_umap(umap_plots):
    for plot in umap_plots.values():
        assert plot.method == "umap" and _is_png(plot.path)
        assert plot.embedding.shape == (120, 2)


def test_umap_separation_scores_tell_apart_from_mixed(umap_plots):
    apart, mixed = umap_plots["apart"], umap_plots["mixed"]
    assert apart.silhouette > 0.5 > mixed.silhouette
    assert apart.nn_ratio["vanilla"] > 2 * mixed.nn_ratio["vanilla"]
    assert apart.feature_nn_ratio["vanilla"] > 2 * mixed.feature_nn_ratio["vanilla"]


def test_umap_is_deterministic_and_colours_by_class(umap_plots, tmp_path):
    clouds = _clouds(4.0)
    again, method = embed_2d(np.concatenate(list(clouds.values())))
    assert method == "umap" and np.allclose(again, umap_plots["apart"].embedding)
    classes = np.arange(60) % 3
    sets = {
        name: ObjectFeatureSet(f.astype(np.float32), classes, np.zeros(60, int), np.ones(60))
        for name, f in clouds.items()
    }
    plot = plot_umap(
        sets,
        tmp_path / "classes.png",
        "by class",
        colour_by="class",
        reference="vanilla",
        max_points_per_set=50,
    )
    assert _is_png(plot.path) and plot.embedding.shape == (100, 2)
    assert plot.nn_ratio["vanilla"] == 1.0
