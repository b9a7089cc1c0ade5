"""Bird's-eye-view rendering and ``dadt render``."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from dadt_ros.cli import main
from dadt_ros.data.bags import (
    BagError,
    cloud_data_to_msg,
    open_bag_writer,
    read_detections,
    write_bag,
)
from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.data.ros_types import DETECTION3D_ARRAY, POINT_CLOUD2, detections_to_msg, typestore
from dadt_ros.pointcloud import xyzi_to_cloud_fields
from dadt_ros.render import RenderError, render_bev

BOXES = np.array([[12.0, 4.0, -0.8, 4.5, 1.9, 1.6, 0.6], [-8.0, -6.0, -0.9, 0.8, 0.7, 1.8, 2.0]])
NAMES = np.array(["Car", "Pedestrian"], dtype=object)


def cloud(num_points: int = 5000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    points = np.column_stack(
        [
            rng.uniform(-45, 45, (num_points, 2)),
            rng.uniform(-2, 1, num_points),
            rng.random(num_points),
        ]
    )
    return points.astype(np.float32)


def pixels(path: Path) -> np.ndarray:
    return matplotlib.image.imread(path)


def test_boxes_and_detections_change_the_picture(tmp_path):
    points = cloud()
    plain = render_bev(points, path=tmp_path / "plain.png", size_px=256)
    labelled = render_bev(
        points, path=tmp_path / "labels.png", gt_boxes=BOXES, gt_names=NAMES, size_px=256
    )
    detected = render_bev(
        points,
        path=tmp_path / "both.png",
        gt_boxes=BOXES,
        det=Detections(BOXES + [0.5, 0, 0, 0, 0, 0, 0], NAMES, [0.9, 0.3]),
        size_px=256,
    )
    for path in (plain, labelled, detected):
        assert path.is_file() and path.stat().st_size > 0
        assert pixels(path).shape[:2] == (256, 256)
    assert not np.array_equal(pixels(plain), pixels(labelled))
    assert not np.array_equal(pixels(labelled), pixels(detected))
    # Label boxes are green: the labelled picture has pixels with green well above red/blue.
    rgb = pixels(labelled)[..., :3]
    greenish = (rgb[..., 1] > 0.6) & (rgb[..., 0] < 0.3) & (rgb[..., 2] < 0.3)
    rgb_plain = pixels(plain)[..., :3]
    assert greenish.sum() > ((rgb_plain[..., 1] > 0.6) & (rgb_plain[..., 0] < 0.3)).sum()


def test_colour_by_intensity_differs_from_height(tmp_path):
    points = cloud()
    height = render_bev(points, path=tmp_path / "h.png", size_px=128)
    intensity = render_bev(points, path=tmp_path / "i.png", colour_by="intensity", size_px=128)
    assert not np.array_equal(pixels(height), pixels(intensity))


def test_empty_cloud_still_renders(tmp_path):
    path = render_bev(np.zeros((0, 4), np.float32), path=tmp_path / "sub" / "e.png", title="none")
    assert path.stat().st_size > 0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"points": np.zeros((5, 2))}, "points must be"),
        ({"colour_by": "ring"}, "colour_by must be"),
        ({"points": np.zeros((5, 3)), "colour_by": "intensity"}, "needs"),
        ({"range_m": 0.0}, "range_m must be positive"),
        ({"gt_boxes": BOXES, "gt_names": ["Car"]}, "1 gt_names for 2"),
        ({"size_px": 10}, "size_px"),
    ],
)
def test_bad_inputs(tmp_path, kwargs, message):
    arguments = {"points": cloud(10), "path": tmp_path / "x.png", **kwargs}
    with pytest.raises(RenderError, match=message):
        render_bev(**arguments)


def write_detection_bag(path: Path, count: int) -> list[int]:
    """/points, /labels and /dadt/detections (one box fewer than labelled) per frame."""
    store = typestore()
    stamps = [1_000_000_000 + i * 100_000_000 for i in range(count)]
    with open_bag_writer(path) as writer:
        points = writer.add_connection("/points", POINT_CLOUD2, typestore=store)
        labels = writer.add_connection("/labels", DETECTION3D_ARRAY, typestore=store)
        dets = writer.add_connection("/dadt/detections", DETECTION3D_ARRAY, typestore=store)
        for i, stamp in enumerate(stamps):
            encoded = xyzi_to_cloud_fields(cloud(2000, i), frame_id="velodyne", stamp_ns=stamp)
            writer.write(
                points, stamp, store.serialize_cdr(cloud_data_to_msg(encoded), POINT_CLOUD2)
            )
            for connection, keep, scores in ((labels, 2, None), (dets, 1, [0.8])):
                msg = detections_to_msg(
                    BOXES[:keep], NAMES[:keep], scores, stamp_ns=stamp, frame_id="velodyne"
                )
                writer.write(connection, stamp, store.serialize_cdr(msg, DETECTION3D_ARRAY))
    return stamps


def test_read_detections_by_stamp(tmp_path):
    bag = tmp_path / "d.mcap"
    stamps = write_detection_bag(bag, 3)
    found = read_detections(bag)
    assert sorted(found) == stamps
    assert [len(d) for d in found.values()] == [1, 1, 1]
    np.testing.assert_allclose(found[stamps[1]].scores, [0.8])
    assert read_detections(bag, "/absent") == {}
    with pytest.raises(BagError, match="/points has type sensor_msgs/msg/PointCloud2"):
        read_detections(bag, "/points")


def test_render_command_draws_every_nth_frame_with_detections(tmp_path, capsys):
    bag = tmp_path / "d.mcap"
    write_detection_bag(bag, 5)
    out = tmp_path / "png"
    assert main(["render", str(bag), "--out", str(out), "--every", "2", "--range", "30"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "frame_000000.png",
        "frame_000002.png",
        "frame_000004.png",
    ]
    assert "wrote 3 PNGs (3 with detections)" in capsys.readouterr().out


def test_render_command_without_detections_topic(tmp_path, capsys):
    frames = [LabelledFrame("0", cloud(500), BOXES, NAMES)]
    bag = write_bag(tmp_path / "plain.mcap", frames).path
    assert main(["render", str(bag), "--out", str(tmp_path / "o"), "--max-frames", "1"]) == 0
    assert "wrote 1 PNGs (0 with detections)" in capsys.readouterr().out
    assert main(["render", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "o")]) == 1
    assert "does not exist" in capsys.readouterr().err
