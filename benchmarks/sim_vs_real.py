"""Simulated HDL-64E frames vs the real KITTI drive 0005 frames: numbers and pictures.

    .venv/bin/python -m benchmarks.sim_vs_real [--sim-frames 40] [--real-every 2] [--no-images]

Prints points per frame, points per beam, fraction of ground returns, range and intensity
quantiles and points per box vs distance for both, and writes docs/images/sim_*.png. The real
frames are extracted once into the project cache (``.cache/kitti_0005``, marker ``.extracted``),
as the test fixture does.
"""

from __future__ import annotations

import itertools
import sys
import tarfile
from pathlib import Path

import numpy as np

from benchmarks import harness
from dadt_ros.paths import REPO_DIR, cache_dir, shared_data_dir
from dadt_ros.sim import PROFILES, simulate

IMAGES = REPO_DIR / "docs" / "images"
DISTANCE_BINS = (0.0, 10.0, 20.0, 30.0, 40.0, 60.0)
VEHICLES = ("Car", "Van")


def kitti_0005_root() -> Path:
    """Extracted root of the real frames (holding ``training/``); extracts once."""
    out = cache_dir() / "kitti_0005"
    marker = out / ".extracted"
    if not marker.exists():
        archive = shared_data_dir() / "kitti_0005" / "kitti_0005_train.tar.xz"
        if not archive.exists():
            raise FileNotFoundError(f"{archive} not found")
        out.mkdir(parents=True, exist_ok=True)
        with tarfile.open(archive) as tar:
            tar.extractall(out, filter="data")
        marker.touch()
    return next(p.parent for p in out.rglob("training") if (p / "velodyne").is_dir())


def beam_of(points: np.ndarray, elevations_deg: np.ndarray) -> np.ndarray:
    """Nearest beam of each point by elevation angle (real KITTI scans carry no ring)."""
    elev = np.degrees(np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1])))
    mids = (elevations_deg[1:] + elevations_deg[:-1]) / 2.0
    return np.searchsorted(mids, elev)


def ground_mask(points: np.ndarray, cell: float = 2.0, band: float = 0.25) -> np.ndarray:
    """Points within ``band`` of the lowest point of their BEV cell, where that lowest point
    is below -1 m (a cell holding only a wall has no ground)."""
    ij = np.floor(points[:, :2] / cell).astype(np.int64)
    key = (ij[:, 0] + 10_000) * 20_001 + (ij[:, 1] + 10_000)
    uniq, inverse = np.unique(key, return_inverse=True)
    low = np.full(len(uniq), np.inf)
    np.minimum.at(low, inverse, points[:, 2])
    cell_low = low[inverse]
    return (points[:, 2] <= cell_low + band) & (cell_low < -1.0)


def frame_stats(points: np.ndarray, elevations_deg: np.ndarray) -> dict:
    r = np.hypot(points[:, 0], points[:, 1])
    return {
        "points": len(points),
        "per_beam": np.bincount(beam_of(points, elevations_deg), minlength=len(elevations_deg)),
        "ground": float(ground_mask(points).mean()),
        "range": np.percentile(r, [10, 50, 90]),
        "intensity": np.percentile(points[:, 3], [25, 50, 75]),
        "intensities": points[:, 3],
        "far_elevation": np.degrees(np.arctan2(points[r > 20, 2], r[r > 20])),
    }


def per_box(frames: list, classes: tuple[str, ...]):
    """Median points in box per distance bin over the fully visible (occlusion 0) objects of
    ``classes`` in ``frames``."""
    dist, pts = [], []
    for frame in frames:
        boxes, num = frame.boxes, frame.num_points
        keep = np.isin(frame.names.astype(str), classes) & (np.asarray(frame.occlusion) == 0)
        dist.append(np.hypot(boxes[keep, 0], boxes[keep, 1]))
        pts.append(num[keep])
    dist, pts = np.concatenate(dist), np.concatenate(pts)
    rows = []
    for lo, hi in itertools.pairwise(DISTANCE_BINS):
        sel = (dist >= lo) & (dist < hi) & (pts > 0)
        rows.append(
            (lo, hi, int(sel.sum()), float(np.median(pts[sel])) if sel.any() else float("nan"))
        )
    return rows, dist, pts


def summarise(label: str, stats: list[dict]) -> dict:
    points = np.array([s["points"] for s in stats])
    summary = {
        "label": label,
        "points": (points.mean(), points.std()),
        "per_beam": np.mean([s["per_beam"] for s in stats], axis=0),
        "ground": float(np.mean([s["ground"] for s in stats])),
        "range": np.mean([s["range"] for s in stats], axis=0),
        "intensity": np.mean([s["intensity"] for s in stats], axis=0),
        "intensities": np.concatenate([s["intensities"][::20] for s in stats]),
        "far_elevation": np.concatenate([s["far_elevation"] for s in stats]),
    }
    print(f"\n== {label}: {len(stats)} frames")
    print(f"points/frame        {summary['points'][0]:9.0f} +- {summary['points'][1]:.0f}")
    print(f"ground fraction     {summary['ground']:9.3f}")
    print("BEV range p10/50/90 " + " / ".join(f"{v:.1f}" for v in summary["range"]) + " m")
    print("intensity p25/50/75 " + " / ".join(f"{v:.3f}" for v in summary["intensity"]))
    beams = summary["per_beam"]
    print("points per beam, lowest 8 / middle 8 / top 8 beams:")
    print("   " + " ".join(f"{v:5.0f}" for v in beams[:8]))
    print("   " + " ".join(f"{v:5.0f}" for v in beams[28:36]))
    print("   " + " ".join(f"{v:5.0f}" for v in beams[-8:]))
    return summary


def bev(
    ax, points: np.ndarray, boxes: np.ndarray, names: np.ndarray, title: str, extent: float = 50.0
):
    from dadt_ros.boxes import bev_corners

    sel = (np.abs(points[:, 0]) < extent) & (np.abs(points[:, 1]) < extent)
    ax.scatter(
        points[sel, 0],
        points[sel, 1],
        s=0.05,
        c=points[sel, 2],
        cmap="viridis",
        vmin=-2.2,
        vmax=1.5,
    )
    colours = {"Car": "r", "Van": "orange", "Pedestrian": "m", "Cyclist": "c"}
    for corners, name in zip(bev_corners(boxes), names, strict=True):
        if name in colours:
            ax.plot(*np.vstack([corners, corners[:1]]).T, colours[name], lw=0.8)
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.set_title(title)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def main(argv: list[str] | None = None) -> int:
    parser = harness.parser(__doc__, json_option=False)
    parser.add_argument("--sim-frames", type=int, default=40, help="two frames per scene")
    parser.add_argument("--real-every", type=int, default=2, help="use every n-th real frame")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-images", action="store_true")
    args = parser.parse_args(argv)

    from dadt_ros.data.kitti import KittiDataset

    elevations = np.asarray(PROFILES["hdl64"].elevations_deg)
    try:
        real_root = kitti_0005_root()
    except FileNotFoundError as exc:
        print(f"real data unavailable: {exc}", file=sys.stderr)
        return 1
    dataset = KittiDataset(real_root)
    real_frames = [dataset[i] for i in range(0, len(dataset), args.real_every)]
    sim_frames = list(simulate("hdl64", args.sim_frames, args.seed, frames_per_scene=2))

    real = summarise(
        "real KITTI 0005 (HDL-64E)", [frame_stats(f.points, elevations) for f in real_frames]
    )
    sim = summarise("simulated hdl64", [frame_stats(f.points, elevations) for f in sim_frames])
    real_rows, real_d, real_p = per_box(real_frames, VEHICLES)
    sim_rows, sim_d, sim_p = per_box(sim_frames, ("Car",))
    print("\nmedian points per unoccluded vehicle box (real: Car+Van in the camera view; sim: Car)")
    print("distance [m]    real n  real med    sim n  sim med")
    for (lo, hi, rn, rm), (_, _, sn, sm) in zip(real_rows, sim_rows, strict=True):
        print(f"{lo:4.0f}-{hi:<4.0f}     {rn:7d} {rm:9.0f} {sn:8d} {sm:8.0f}")

    if args.no_images:
        return 0
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    IMAGES.mkdir(parents=True, exist_ok=True)
    frame = real_frames[len(real_frames) // 2]
    fig, ax = plt.subplots(figsize=(7, 7))
    bev(ax, frame.points, frame.boxes, frame.names, f"real KITTI 0005 frame {frame.frame_id}")
    fig.savefig(IMAGES / "sim_bev_kitti_real.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    frame = sim_frames[0]
    fig, ax = plt.subplots(figsize=(7, 7))
    bev(ax, frame.points, frame.boxes, frame.names, "simulated hdl64 (seed 0, frame 0)")
    fig.savefig(IMAGES / "sim_bev_hdl64.png", dpi=110, bbox_inches="tight")
    plt.close(fig)

    fig, axes = plt.subplots(1, 4, figsize=(22, 4.5))
    beams = np.arange(len(elevations))
    axes[0].plot(beams, real["per_beam"], "k.-", label="real KITTI 0005")
    axes[0].plot(beams, sim["per_beam"], "r.-", label="sim hdl64")
    axes[0].set_xlabel("beam (0 = lowest, by elevation)")
    axes[0].set_ylabel("points per frame")
    axes[0].set_title("points per beam")
    axes[0].legend()
    axes[1].scatter(real_d, real_p, s=6, c="k", label="real Car+Van")
    axes[1].scatter(sim_d, sim_p, s=6, c="r", alpha=0.5, label="sim Car")
    axes[1].set_yscale("log")
    axes[1].set_xlabel("BEV distance [m]")
    axes[1].set_ylabel("points in box")
    axes[1].set_title("points per vehicle box vs distance")
    axes[1].legend()
    bins = np.linspace(0, 1, 51)
    axes[2].hist(real["intensities"], bins, density=True, histtype="step", color="k", label="real")
    axes[2].hist(sim["intensities"], bins, density=True, histtype="step", color="r", label="sim")
    axes[2].set_xlabel("intensity (0..1)")
    axes[2].set_title("intensity distribution")
    axes[2].legend()
    bins = np.arange(-10.0, 3.0, 0.05)
    for summary, colour in ((real, "k"), (sim, "r")):
        weights = np.full(len(summary["far_elevation"]), 1.0 / len(summary["far_elevation"]))
        axes[3].hist(summary["far_elevation"], bins, weights=weights, histtype="step", color=colour,
                     label=summary["label"])  # fmt: skip
    axes[3].set_xlabel("elevation [deg], points beyond 20 m")
    axes[3].set_title("beam comb (upper block)")
    axes[3].legend()
    fig.tight_layout()
    fig.savefig(IMAGES / "sim_vs_real_stats.png", dpi=90)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(PROFILES), figsize=(4.2 * len(PROFILES), 4.4))
    for ax, name in zip(axes, PROFILES, strict=True):
        frame = next(iter(simulate(name, 1, args.seed)))
        bev(
            ax,
            frame.points,
            frame.boxes,
            frame.names,
            f"{name}: {len(frame.points)} pts",
            extent=30.0,
        )
    fig.tight_layout()
    fig.savefig(IMAGES / "sim_sensors.png", dpi=90)
    plt.close(fig)
    print(f"\npictures in {IMAGES}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
