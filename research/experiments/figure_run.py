"""The ``figures`` experiment: feature figures of the paper from table1's seed-0 models.

* Figs. 1, 4: a joint UMAP of BEV object features on the UMAP target's evaluation frames for the
  oracle (vanilla on the whole pool), vanilla and DADT at the UMAP frame count.
* Fig. 5: Car context-similarity heatmaps of vanilla and DADT at the context frame count, and
  how much they single out the objects (in-box contrast, averaged over evaluation frames).
* Fig. 3: the source model's features on the same real KITTI frames at 64 (original), 32 and 16
  beams (PLBG): how point density moves the representation.

Results go to ``DIR/figures.json``; the experiment is skipped when that file names the same
models (their ``spec_id``) and its PNGs exist.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from research.experiments.cells import CellRunner, atomic_write_json
from research.experiments.plans import figure_models
from research.experiments.protocol import Protocol
from research.experiments.report import Section

FIGURES_FILE = "figures.json"


def cells_in_boxes(grid: Any, boxes: np.ndarray) -> np.ndarray:
    """Boolean ``(H, W)``: BEV cells whose centre lies inside any box (footprints only)."""
    from dadt_ros.boxes import points_in_boxes

    rows, cols = np.mgrid[0 : grid.height, 0 : grid.width]
    centres = grid.cell_to_xy(np.stack([cols + 0.5, rows + 0.5], axis=-1)).reshape(-1, 2)
    flat = np.array(boxes, dtype=np.float64).reshape(-1, 7)
    flat[:, 2], flat[:, 5] = 0.0, 1.0  # compare footprints: every cell centre sits at z = 0
    inside = points_in_boxes(np.column_stack([centres, np.zeros(len(centres))]), flat)
    return inside.any(axis=1).reshape(grid.height, grid.width)


def in_box_contrast(sim_map: np.ndarray, mask: np.ndarray) -> float:
    """(mean inside the boxes - mean outside) / std of the whole map."""
    if not mask.any() or mask.all():
        return float("nan")
    spread = float(sim_map.std())
    if spread == 0:
        return 0.0
    return float((sim_map[mask].mean() - sim_map[~mask].mean()) / spread)


def _grid_boxes(frame: Any, grid: Any, name: str = "Car") -> np.ndarray:
    x0, y0, _, x1, y1, _ = grid.point_range
    boxes = frame.boxes[np.array([str(n) == name for n in frame.names], dtype=bool)]
    keep = (boxes[:, 0] >= x0) & (boxes[:, 0] < x1) & (boxes[:, 1] >= y0) & (boxes[:, 1] < y1)
    return boxes[keep]


def _embedding_json(plot: Any) -> dict[str, Any]:
    return {
        "png": plot.path.name,
        "method": plot.method,
        "silhouette": plot.silhouette,
        "reference": plot.reference,
        "nn_ratio": plot.nn_ratio,
        "feature_nn_ratio": plot.feature_nn_ratio,
    }


def umap_figure(runner: CellRunner, protocol: Protocol, out_dir: Path) -> dict[str, Any]:
    from research.features import object_features
    from research.figures import plot_umap

    models = figure_models(protocol)
    frames = runner.target_data(protocol.umap_target).evaluation
    sets = {}
    names = {
        "oracle": f"oracle (vanilla, {models['oracle'].frames} frames)",
        "vanilla_umap": f"vanilla @{protocol.umap_frames}",
        "dadt_umap": f"DADT @{protocol.umap_frames}",
    }
    for role, label in names.items():
        model, _ = runner.model_of(models[role].key)
        sets[label] = object_features(model, frames, max_frames=protocol.figure_max_frames)
    counts = {label: len(s) for label, s in sets.items()}
    if min(counts.values()) == 0:
        return {"skipped": f"no objects on the BEV grid in the evaluation frames ({counts})"}
    title = f"BEV object features, {protocol.umap_target} evaluation frames (Figs. 1, 4)"
    by_set = plot_umap(sets, out_dir / "umap_models.png", title, method=protocol.embedding)
    by_class = plot_umap(
        sets, out_dir / "umap_models_classes.png", title, "class", method=protocol.embedding
    )
    return {"objects": counts, "by_set": _embedding_json(by_set), "by_class": by_class.path.name}


def context_figure(runner: CellRunner, protocol: Protocol, out_dir: Path) -> dict[str, Any]:
    import torch

    from dadt_ros.dadt.objective import bev_geometry
    from dadt_ros.models.voxelize import points_to_batch
    from research.features import class_context_similarity, context_similarity_map
    from research.figures import plot_context_similarity

    models = figure_models(protocol)
    frames = runner.target_data(protocol.context_target).evaluation
    loaded = {
        role: runner.model_of(models[role].key)[0] for role in ("vanilla_context", "dadt_context")
    }
    grid = loaded["vanilla_context"].bev_grid
    with_cars = [i for i in range(len(frames)) if len(_grid_boxes(frames[i], grid))]
    if not with_cars:
        return {"skipped": f"no Car on the BEV grid in {protocol.context_target}'s frames"}
    shown = max(with_cars[:20], key=lambda i: len(_grid_boxes(frames[i], grid)))
    out: dict[str, Any] = {"frame": frames[shown].frame_id, "frames_scored": 0, "models": {}}
    scored = with_cars[: protocol.context_frames_scored]
    for role, model in loaded.items():
        label = role.split("_")[0]
        frame = frames[shown]
        sim = context_similarity_map(model, frame, "Car")
        png = out_dir / f"context_{label}.png"
        title = f"{label} @{protocol.context_frames}: Car context similarity (Fig. 5)"
        plot_context_similarity(sim, model.bev_grid, _grid_boxes(frame, grid), png, title)
        geometry = bev_geometry(model)
        contrasts = []
        model.eval()
        for index in scored:
            boxes = _grid_boxes(frames[index], grid)
            with torch.no_grad():
                bev = model.extract_bev(points_to_batch([frames[index].points], model.device))
            sim_i = class_context_similarity(bev.float(), torch.as_tensor(boxes).float(), geometry)
            contrasts.append(in_box_contrast(sim_i, cells_in_boxes(model.bev_grid, boxes)))
        values = [c for c in contrasts if np.isfinite(c)]
        out["models"][label] = {
            "png": png.name,
            "in_box_contrast": float(np.mean(values)) if values else None,
            "in_box_contrast_std": float(np.std(values)) if values else None,
        }
        out["frames_scored"] = len(values)
    return out


def beams_figure(runner: CellRunner, protocol: Protocol, out_dir: Path) -> dict[str, Any]:
    from research.features import low_beam_points, object_features
    from research.figures import plot_umap

    real = next((t.name for t in protocol.targets if t.kind == "real"), None)
    if real is None:
        return {"skipped": "no real target in the protocol"}
    try:
        data = runner.target_data(real)
    except FileNotFoundError as error:
        return {"skipped": f"real KITTI data missing: {error}"}
    dataset = data.pool.dataset  # the whole drive, both parts: the model is not trained here
    count = min(len(dataset), protocol.figure_max_frames)
    positions = np.unique(np.linspace(0, len(dataset) - 1, count).round().astype(int))
    frames = [dataset[int(i)] for i in positions]
    source = runner.source[0]
    sets = {}
    most = max(protocol.figure_beams)  # the sensor's own beams (64: KITTI's HDL-64E)
    for beams in sorted(protocol.figure_beams, reverse=True):
        original = beams == most
        label = f"{beams} beams" + (" (original)" if original else " (PLBG)")
        points_fn = None if original else low_beam_points(beams)
        sets[label] = object_features(source, frames, points_fn=points_fn)
    counts = {label: len(s) for label, s in sets.items()}
    if min(counts.values()) == 0:
        return {"skipped": f"no objects on the BEV grid ({counts})"}
    title = f"Source model on real KITTI 0005 ({len(frames)} frames) by beam count (Fig. 3)"
    plot = plot_umap(sets, out_dir / "umap_beams.png", title, method=protocol.embedding)
    return {"frames": len(frames), "objects": counts, "by_set": _embedding_json(plot)}


def make_figures(runner: CellRunner, protocol: Protocol, out_dir: Path, force: bool) -> dict:
    """Write the feature figures and ``figures.json`` (skipped when up to date)."""
    out_dir = Path(out_dir)
    path = out_dir / FIGURES_FILE
    models = {role: runner.spec_id(spec) for role, spec in figure_models(protocol).items()}
    if path.is_file() and not force:
        old = json.loads(path.read_text())
        pngs = [p for part in old.values() if isinstance(part, dict) for p in _pngs(part)]
        if old.get("models") == models and all((out_dir / p).is_file() for p in pngs):
            runner.log("figures: up to date")
            return old
    result: dict[str, Any] = {"models": models}
    for name, make in (("umap", umap_figure), ("context", context_figure), ("beams", beams_figure)):
        result[name] = make(runner, protocol, out_dir)
        runner.log(f"figures: {name} done")
    atomic_write_json(path, result)
    return result


def _pngs(part: dict[str, Any]) -> list[str]:
    found = []
    for value in part.values():
        if isinstance(value, str) and value.endswith(".png"):
            found.append(value)
        elif isinstance(value, dict):
            found += _pngs(value)
    return found


def _ratio_text(ratios: dict[str, float]) -> str:
    return ", ".join(f"{k}: {v:.2f}" for k, v in ratios.items() if np.isfinite(v))


def section_figures(protocol: Protocol, out_dir: Path, figures: dict | None) -> Section:
    section = Section("figures", "Figures 1, 3-5: features, context similarity, density shift")
    for name in ("sim_kitti", "sim_waymo", "real_kitti"):
        if (out_dir / f"ap_vs_frames_{name}.png").is_file():
            section.add(f"![AP vs frames on {name}](ap_vs_frames_{name}.png)")
    if not figures:
        section.add("Feature figures: not made yet (`dadt experiment figures`).")
        return section
    section.data = figures
    umap = figures.get("umap", {})
    if "skipped" in umap:
        section.add(f"UMAP of the models: skipped ({umap['skipped']}).")
    elif umap:
        e = umap["by_set"]
        section.add(
            f"![UMAP of the models]({e['png']}) ![by class]({umap['by_class']})\n\n"
            f"Objects per set: {umap['objects']}. Separation ({e['method']}): silhouette of the "
            f"sets {e['silhouette']:.3f}; mean distance to the nearest {e['reference']} point "
            f"over the oracle's own (1 = among the oracle's points): embedding "
            f"{_ratio_text(e['nn_ratio'])}; feature space {_ratio_text(e['feature_nn_ratio'])}. "
            + _closer(e["feature_nn_ratio"])
        )
    context = figures.get("context", {})
    if "skipped" in context:
        section.add(f"Context similarity: skipped ({context['skipped']}).")
    elif context:
        pictures = " ".join(f"![{k}]({v['png']})" for k, v in context["models"].items())
        numbers = "; ".join(
            f"{k} {v['in_box_contrast']:.2f} ± {v['in_box_contrast_std']:.2f}"
            for k, v in context["models"].items()
            if v["in_box_contrast"] is not None
        )
        section.add(
            f"{pictures}\n\nFrame {context['frame']}. In-box contrast ((mean similarity in Car "
            f"boxes - mean elsewhere) / map std, over {context['frames_scored']} frames): "
            f"{numbers or 'n/a'}."
        )
    beams = figures.get("beams", {})
    if "skipped" in beams:
        section.add(f"Density shift (Fig. 3): skipped ({beams['skipped']}).")
    elif beams:
        e = beams["by_set"]
        section.add(
            f"![density shift]({e['png']})\n\nSource model, {beams['frames']} real frames, "
            f"objects {beams['objects']}. Silhouette of the beam sets {e['silhouette']:.3f}; "
            f"nearest-{e['reference']} ratios: embedding {_ratio_text(e['nn_ratio'])}; "
            f"features {_ratio_text(e['feature_nn_ratio'])}."
        )
    return section


def _closer(ratios: dict[str, float]) -> str:
    dadt = next((v for k, v in ratios.items() if k.startswith("DADT")), None)
    vanilla = next((v for k, v in ratios.items() if k.startswith("vanilla")), None)
    if dadt is None or vanilla is None or not (np.isfinite(dadt) and np.isfinite(vanilla)):
        return ""
    if dadt < vanilla:
        return "In feature space DADT's objects lie closer to the oracle's than vanilla's do."
    return "In feature space DADT's objects do **not** lie closer to the oracle's than vanilla's."
