"""ROS 2 bags of labelled frames: round trips, stamps, pairing, info, damage, the message types,
and the ``dadt bag`` command."""

from __future__ import annotations

import importlib
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.rosbag2 import StoragePlugin, Writer

from dadt_ros.boxes import wrap_angle
from dadt_ros.cli import main
from dadt_ros.commands.bag import frame_range
from dadt_ros.data.bags import (
    BagError,
    bag_info,
    cloud_data_to_msg,
    read_bag,
    write_bag,
)
from dadt_ros.data.frame import LabelledFrame
from dadt_ros.data.ros_types import (
    DETECTION3D_ARRAY,
    POINT_CLOUD2,
    RosTypesError,
    detections_to_msg,
    interfaces_dir,
    msg_to_boxes,
    quaternion_to_yaw,
    typestore,
    yaw_to_quaternion,
)
from dadt_ros.pointcloud import xyzi_to_cloud_fields

CLASSES = np.array(["Car", "Pedestrian", "Cyclist", "Van", "DontCare"], dtype=object)


def make_frames(
    count: int = 4, seed: int = 0, stamps: list[int] | None = None
) -> list[LabelledFrame]:
    """Frames with 0..3 boxes (frame 0 has none), yaw over [-pi, pi), ring on frame 1."""
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(count):
        num_boxes = i % 4
        boxes = np.column_stack(
            [
                rng.uniform(-60, 60, (num_boxes, 3)),
                rng.uniform(0.3, 12, (num_boxes, 3)),
                rng.uniform(-np.pi, np.pi, num_boxes),
            ]
        )
        num_points = int(rng.integers(50, 400))
        points = np.column_stack(
            [rng.normal(0, 30, (num_points, 3)), rng.uniform(0, 1, num_points)]
        ).astype(np.float32)
        frames.append(
            LabelledFrame(
                frame_id=f"{i:06d}",
                points=points,
                boxes=boxes,
                names=rng.choice(CLASSES, num_boxes),
                ring=rng.integers(0, 64, num_points) if i == 1 else None,
                stamp_ns=0 if stamps is None else stamps[i],
            )
        )
    return frames


def assert_same_frames(read: list[LabelledFrame], written: list[LabelledFrame]) -> None:
    assert len(read) == len(written)
    for got, want in zip(read, written, strict=True):
        np.testing.assert_array_equal(got.points, want.points[:, :4])  # bit-identical float32
        assert got.boxes.shape == want.boxes.shape
        np.testing.assert_allclose(got.boxes[:, :6], want.boxes[:, :6], rtol=0, atol=0)
        np.testing.assert_allclose(got.boxes[:, 6], want.boxes[:, 6], rtol=0, atol=1e-12)
        assert list(got.names) == list(want.names)
        if want.ring is None:
            assert got.ring is None
        else:
            np.testing.assert_array_equal(got.ring, want.ring)
        assert got.meta["labelled"]


@pytest.mark.parametrize("name", ["bag.mcap", "bag.db3", "bag_dir"])
def test_round_trip_is_bit_identical(tmp_path, name):
    frames = make_frames(6)
    summary = write_bag(tmp_path / name, frames)
    assert summary.num_frames == 6 and summary.num_boxes == sum(len(f.boxes) for f in frames)
    assert summary.storage == ("sqlite3" if name.endswith(".db3") else "mcap")
    read = list(read_bag(tmp_path / name))
    assert_same_frames(read, frames)
    assert [f.stamp_ns for f in read] == [i * 100_000_000 for i in range(6)]  # synthetic 10 Hz
    assert [f.frame_id for f in read] == [f"{i:06d}" for i in range(6)]
    assert read[0].meta["tf_frame"] == "velodyne"
    assert not list(tmp_path.glob(".*partial"))  # scratch directory cleaned up


def test_sqlite3_directory_bag(tmp_path):
    frames = make_frames(3)
    write_bag(tmp_path / "sq", frames, storage="sqlite3", frame_id="lidar_top")
    assert list((tmp_path / "sq").glob("*.db3"))
    read = list(read_bag(tmp_path / "sq"))
    assert_same_frames(read, frames)
    assert read[0].meta["tf_frame"] == "lidar_top"
    assert bag_info(tmp_path / "sq")["storage"] == "sqlite3"


def test_own_stamps_are_kept_including_a_zero_first_stamp(tmp_path):
    stamps = [0, 100_000_123, 200_000_456]  # KITTI frame numbers x 100 ms start at 0
    write_bag(tmp_path / "a.mcap", make_frames(3, stamps=stamps))
    assert [f.stamp_ns for f in read_bag(tmp_path / "a.mcap")] == stamps
    real = [1_317_000_000_123_456_789 + i * 99_999_999 for i in range(3)]
    write_bag(tmp_path / "b.mcap", make_frames(3, stamps=real))
    assert [f.stamp_ns for f in read_bag(tmp_path / "b.mcap")] == real


@pytest.mark.parametrize(
    ("stamps", "message"),
    [
        ([0, 0, 5], "earlier frames had none"),
        ([10, 10, 20], "does not follow 10 ns"),
        ([30, 20, 40], "does not follow 30 ns"),
        ([-1, 0, 1], "negative stamp"),
    ],
)
def test_bad_stamps_raise_and_leave_no_file(tmp_path, stamps, message):
    with pytest.raises(BagError, match=message):
        write_bag(tmp_path / "x.mcap", make_frames(3, stamps=stamps))
    assert not any(tmp_path.iterdir())


def test_frames_failing_mid_stream_leave_no_bag(tmp_path):
    def frames():
        yield from make_frames(2)
        raise OSError("disk gone")

    for name in ("x.mcap", "x_dir"):
        with pytest.raises(OSError, match="disk gone"):
            write_bag(tmp_path / name, frames())
    assert not any(tmp_path.iterdir())


def test_existing_paths_and_storage_mismatch(tmp_path):
    bag = tmp_path / "a.mcap"
    write_bag(bag, make_frames(2))
    with pytest.raises(BagError, match="exists; pass overwrite=True"):
        write_bag(bag, make_frames(2))
    write_bag(bag, make_frames(3), overwrite=True)
    assert bag_info(bag)["topics"]["/points"]["count"] == 3
    (tmp_path / "not_a_bag").mkdir()
    with pytest.raises(BagError, match="is not a bag; not overwriting"):
        write_bag(tmp_path / "not_a_bag", make_frames(1), overwrite=True)
    with pytest.raises(BagError, match=r"suffix .db3 means sqlite3 storage, not mcap"):
        write_bag(tmp_path / "b.db3", make_frames(1), storage="mcap")
    with pytest.raises(BagError, match="unknown storage 'rosbag1'"):
        write_bag(tmp_path / "c", make_frames(1), storage="rosbag1")


def test_info_counts_types_duration_and_rate(tmp_path):
    write_bag(tmp_path / "a.mcap", make_frames(5))
    info = bag_info(tmp_path / "a.mcap")
    assert info["topics"] == {
        "/labels": {"type": DETECTION3D_ARRAY, "count": 5, "rate_hz": pytest.approx(10.0)},
        "/points": {"type": POINT_CLOUD2, "count": 5, "rate_hz": pytest.approx(10.0)},
    }
    assert info["messages"] == 10
    assert info["duration_s"] == pytest.approx(0.4)
    assert info["rate_hz"] == pytest.approx(10.0)
    assert info["storage"] == "mcap"
    write_bag(tmp_path / "one.mcap", make_frames(1))
    assert bag_info(tmp_path / "one.mcap")["rate_hz"] is None


def test_empty_bag(tmp_path):
    summary = write_bag(tmp_path / "e.mcap", [])
    assert summary.num_frames == 0
    assert list(read_bag(tmp_path / "e.mcap")) == []
    info = bag_info(tmp_path / "e.mcap")
    assert info["messages"] == 0 and info["duration_s"] == 0 and info["rate_hz"] is None


def _raw_bag(path: Path, messages: list[tuple[str, int, object]]) -> None:
    """A bag written message by message, for layouts write_bag never makes."""
    store = typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for topic, stamp, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=store)
            writer.write(conns[topic], stamp, store.serialize_cdr(msg, msg.__msgtype__))


def _cloud(stamp: int, value: float):
    return cloud_data_to_msg(
        xyzi_to_cloud_fields(np.full((3, 4), value, np.float32), stamp_ns=stamp)
    )


def _labels(stamp: int, name: str):
    return detections_to_msg(np.ones((1, 7)), [name], stamp_ns=stamp, frame_id="velodyne")


def test_pairing_by_stamp_with_missing_and_late_labels(tmp_path):
    # Clouds 1..4; labels for 1 arrive late (after cloud 2), 2 has none, 3 before its cloud,
    # 4 has none at the end; one orphan label array (stamp 9) matches no cloud.
    messages = [
        ("/points", 1, _cloud(1, 1.0)),
        ("/points", 2, _cloud(2, 2.0)),
        ("/labels", 3, _labels(1, "Car")),
        ("/labels", 4, _labels(3, "Van")),
        ("/points", 5, _cloud(3, 3.0)),
        ("/points", 6, _cloud(4, 4.0)),
        ("/labels", 7, _labels(9, "Cyclist")),
    ]
    _raw_bag(tmp_path / "raw", messages)
    frames = list(read_bag(tmp_path / "raw"))
    assert [f.stamp_ns for f in frames] == [1, 2, 3, 4]
    assert [f.points[0, 0] for f in frames] == [1.0, 2.0, 3.0, 4.0]
    assert [list(f.names) for f in frames] == [["Car"], [], ["Van"], []]
    assert [f.meta["labelled"] for f in frames] == [True, False, True, False]


def test_bag_without_labels_topic_gives_unlabelled_frames(tmp_path):
    _raw_bag(tmp_path / "points_only", [("/points", s, _cloud(s, s)) for s in (5, 6)])
    frames = list(read_bag(tmp_path / "points_only"))
    assert [len(f.boxes) for f in frames] == [0, 0]
    assert not frames[0].meta["labelled"]
    with pytest.raises(BagError, match="no /lidar topic"):
        list(read_bag(tmp_path / "points_only", points_topic="/lidar"))
    with pytest.raises(
        BagError, match="/points has type sensor_msgs/msg/PointCloud2, expected vision"
    ):
        list(read_bag(tmp_path / "points_only", points_topic="/other", labels_topic="/points"))


def test_non_finite_points_are_dropped_on_read(tmp_path):
    frame = make_frames(1)[0]
    frame.points[:2, 1] = np.nan
    write_bag(tmp_path / "n.mcap", [frame])
    (read,) = read_bag(tmp_path / "n.mcap")
    np.testing.assert_array_equal(read.points, frame.points[2:])
    assert read.meta["num_non_finite_dropped"] == 2


@pytest.mark.parametrize("suffix", [".mcap", ".db3"])
def test_truncated_and_garbage_files_raise_bag_error(tmp_path, suffix):
    frames = make_frames(4)
    good = tmp_path / f"good{suffix}"
    write_bag(good, frames)
    data = good.read_bytes()
    bad = tmp_path / f"bad{suffix}"
    errors = 0
    for cut in (0, 5, 16, 100, len(data) // 3, len(data) // 2, len(data) - 40, len(data) - 1):
        bad.write_bytes(data[:cut])
        try:
            bag_info(bad)
            read = list(read_bag(bad))
        except BagError as exc:
            assert str(bad) in str(exc)
            errors += 1
        else:
            # sqlite3 may not miss a cut-off unused tail; then nothing may have changed.
            assert_same_frames(read, frames)
    assert errors >= 7
    bad.write_bytes(b"this is not a bag at all" * 100)
    with pytest.raises(BagError, match="not a readable rosbag2 bag"):
        bag_info(bad)


@pytest.mark.parametrize("suffix", [".mcap", ".db3"])
def test_bit_flips_never_escape_as_other_errors(tmp_path, suffix):
    good = tmp_path / f"good{suffix}"
    write_bag(good, make_frames(4))
    data = good.read_bytes()
    rng = np.random.default_rng(7)
    bad = tmp_path / f"bad{suffix}"
    outcomes = set()
    for _ in range(60):
        flipped = bytearray(data)
        for index in rng.integers(0, len(data), 6):
            flipped[index] ^= 0xFF
        bad.write_bytes(bytes(flipped))
        try:
            bag_info(bad)
            list(read_bag(bad))
            outcomes.add("read")  # flips inside point payloads are undetectable (no CRCs)
        except BagError:
            outcomes.add("BagError")
    assert "BagError" in outcomes


def test_missing_bag_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        bag_info(tmp_path / "nope.mcap")


def test_bag_payloads_decode_with_real_ros_and_mcap(tmp_path):
    """Independent readers: the mcap library parses the file, rclpy decodes our CDR."""
    serialization = pytest.importorskip("rclpy.serialization")
    sensor_msgs = pytest.importorskip("sensor_msgs.msg")
    vision_msgs = pytest.importorskip("vision_msgs.msg")
    from mcap.reader import make_reader

    from dadt_ros.pointcloud import cloud_to_xyzi

    frames = make_frames(3)
    write_bag(tmp_path / "a.mcap", frames)
    seen = {"/points": 0, "/labels": 0}
    with (tmp_path / "a.mcap").open("rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            index = seen[channel.topic]
            seen[channel.topic] += 1
            if channel.topic == "/points":
                assert schema.name == POINT_CLOUD2
                msg = serialization.deserialize_message(message.data, sensor_msgs.PointCloud2)
                points, _info = cloud_to_xyzi(msg)
                np.testing.assert_array_equal(points, frames[index].points)
            else:
                assert schema.name == DETECTION3D_ARRAY
                msg = serialization.deserialize_message(message.data, vision_msgs.Detection3DArray)
                boxes, names, scores = msg_to_boxes(msg)
                np.testing.assert_allclose(boxes, frames[index].boxes, atol=1e-12)
                assert list(names) == list(frames[index].names)
                np.testing.assert_array_equal(scores, 1.0)
    assert seen == {"/points": 3, "/labels": 3}


# ---------------------------------------------------------------------------- message types


@settings(max_examples=200, deadline=None)
@given(st.floats(-np.pi, np.pi), st.floats(0.1, 10.0))
def test_yaw_quaternion_round_trip(yaw, scale):
    quat = yaw_to_quaternion(yaw)
    assert np.linalg.norm(quat) == pytest.approx(1.0, abs=1e-15)
    back = quaternion_to_yaw(quat * scale)  # any norm
    assert abs(wrap_angle(back - yaw)) < 1e-12


def test_quaternion_known_values_and_wrapping():
    np.testing.assert_allclose(yaw_to_quaternion(np.pi / 2), [0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    np.testing.assert_allclose(quaternion_to_yaw([0, 0, 1, 0]), np.pi)
    np.testing.assert_allclose(quaternion_to_yaw(yaw_to_quaternion(3 * np.pi / 2)), -np.pi / 2)
    np.testing.assert_allclose(quaternion_to_yaw(yaw_to_quaternion([0.1, -2.0])), [0.1, -2.0])


def test_detections_work_with_any_keyword_message_classes():
    """The builder only calls classes with keywords: plain namespaces stand in for messages."""

    def namespace_class(name):
        return lambda **fields: SimpleNamespace(**fields)

    boxes = np.array([[1.0, 2.0, 3.0, 4.0, 2.0, 1.5, 0.7], [-5, 0, 1, 0.8, 0.6, 1.7, -3.0]])
    msg = detections_to_msg(
        boxes,
        ["Car", "Pedestrian"],
        [0.9, 0.4],
        stamp_ns=3_000_000_007,
        frame_id="v",
        msg_class=namespace_class,
    )
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 7)
    assert msg.detections[0].bbox.size.x == 4.0
    got_boxes, names, scores = msg_to_boxes(msg)
    np.testing.assert_allclose(got_boxes, boxes, atol=1e-12)
    assert list(names) == ["Car", "Pedestrian"]
    np.testing.assert_array_equal(scores, [0.9, 0.4])


def test_detection_without_results_and_bad_lengths():
    msg = detections_to_msg(np.ones((1, 7)), ["Car"], stamp_ns=0, frame_id="v")
    msg.detections[0].results = []
    _, names, scores = msg_to_boxes(msg)
    assert list(names) == [""] and list(scores) == [0.0]
    with pytest.raises(RosTypesError, match="2 boxes, 1 names, 2 scores"):
        detections_to_msg(np.ones((2, 7)), ["Car"], [1, 1], stamp_ns=0, frame_id="v")


def test_our_definitions_serialise_like_upstream_vision_msgs():
    """The repo's .msg files must give the wire format rclpy's vision_msgs uses."""
    serialization = pytest.importorskip("rclpy.serialization")
    pytest.importorskip("vision_msgs.msg")

    def rclpy_class(name):
        package, _, type_name = name.split("/")
        return getattr(importlib.import_module(f"{package}.msg"), type_name)

    boxes = np.array([[1.0, -2.0, 0.5, 4.2, 1.8, 1.6, 2.5]])
    ours = detections_to_msg(boxes, ["Car"], [0.8], stamp_ns=12_000_000_345, frame_id="v")
    theirs = detections_to_msg(
        boxes, ["Car"], [0.8], stamp_ns=12_000_000_345, frame_id="v", msg_class=rclpy_class
    )
    # Compare decoded values both ways (rclpy leaves CDR padding bytes uninitialised).
    ours_raw = bytes(typestore().serialize_cdr(ours, DETECTION3D_ARRAY))
    theirs_raw = serialization.serialize_message(theirs)
    assert len(ours_raw) == len(theirs_raw)
    from_ours = serialization.deserialize_message(ours_raw, type(theirs))
    from_theirs = typestore().deserialize_cdr(theirs_raw, DETECTION3D_ARRAY)
    for msg in (from_ours, from_theirs, theirs):
        got_boxes, names, scores = msg_to_boxes(msg)
        np.testing.assert_allclose(got_boxes, boxes, atol=1e-12)
        assert list(names) == ["Car"] and list(scores) == [0.8]
    assert from_ours.header.stamp.nanosec == 345 and from_theirs.header.frame_id == "v"


def test_interfaces_dir_env_override(tmp_path, monkeypatch):
    monkeypatch.setenv("DADT_INTERFACES_DIR", str(tmp_path))
    with pytest.raises(RosTypesError, match=r"no .msg files for vision_msgs, dadt_interfaces"):
        interfaces_dir()
    for package in ("vision_msgs", "dadt_interfaces"):
        (tmp_path / package / "msg").mkdir(parents=True)
        (tmp_path / package / "msg" / "X.msg").write_text("int32 x\n")
    assert interfaces_dir() == tmp_path
    monkeypatch.delenv("DADT_INTERFACES_DIR")
    assert (interfaces_dir() / "vision_msgs" / "msg" / "Detection3D.msg").is_file()


def test_typestore_knows_our_types():
    types = typestore().types
    assert "vision_msgs/msg/Detection3DArray" in types
    assert "dadt_interfaces/msg/ModelUpdate" in types


# ---------------------------------------------------------------------------- dadt bag


def test_frame_range_parsing():
    assert frame_range("3:10") == slice(3, 10)
    assert frame_range(":5") == slice(None, 5)
    assert frame_range("-4:") == slice(-4, None)
    for bad in ("5", "a:b", "1:2:3"):
        with pytest.raises(Exception, match="expected A:B"):
            frame_range(bad)


def test_info_command_table_and_json(tmp_path, capsys):
    write_bag(tmp_path / "a.mcap", make_frames(3))
    assert main(["bag", "info", str(tmp_path / "a.mcap"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["topics"]["/points"]["count"] == 3
    assert main(["bag", "info", str(tmp_path / "a.mcap")]) == 0
    out = capsys.readouterr().out
    assert "/labels" in out and "sensor_msgs/msg/PointCloud2" in out and "10.00 Hz" in out


def test_info_command_on_a_damaged_bag_is_one_error_line(tmp_path, capsys):
    (tmp_path / "x.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 50)
    assert main(["bag", "info", str(tmp_path / "x.mcap")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("dadt bag: error:") and "\n" not in err


def test_from_kitti_command(tmp_path, kitti_0005, capsys):
    kitti = pytest.importorskip("dadt_ros.data.kitti")
    out = tmp_path / "k.mcap"
    assert main(["bag", "from-kitti", str(kitti_0005), "--out", str(out), "--frames", "2:5"]) == 0
    assert "wrote 3 frames" in capsys.readouterr().out
    dataset = kitti.KittiDataset(kitti_0005)
    expected = [dataset[i] for i in range(2, 5)]
    read = list(read_bag(out))
    assert_same_frames(read, expected)
    assert [f.stamp_ns for f in read] == [f.stamp_ns for f in expected]


def test_from_kitti_fov_only(tmp_path, kitti_0005):
    kitti = pytest.importorskip("dadt_ros.data.kitti")
    out = tmp_path / "k.db3"
    assert (
        main(
            [
                "bag",
                "from-kitti",
                str(kitti_0005),
                "--out",
                str(out),
                "--frames",
                ":1",
                "--fov-only",
            ]
        )
        == 0
    )
    (read,) = read_bag(out)
    np.testing.assert_array_equal(
        read.points, kitti.KittiDataset(kitti_0005, fov_only=True)[0].points
    )


def test_from_sim_command(tmp_path):
    simulate = getattr(pytest.importorskip("dadt_ros.sim"), "simulate", None)
    if simulate is None:
        pytest.skip("dadt_ros.sim.simulate not written yet")
    out = tmp_path / "s.mcap"
    args = [
        "bag",
        "from-sim",
        "--sensor",
        "vlp16",
        "--frames",
        "2",
        "--seed",
        "3",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    assert_same_frames(list(read_bag(out)), list(simulate("vlp16", 2, 3)))


def test_from_waymo_command(tmp_path, shared_data):
    read_waymo_frames = getattr(
        pytest.importorskip("dadt_ros.data.waymo"), "read_waymo_frames", None
    )
    if read_waymo_frames is None:
        pytest.skip("dadt_ros.data.waymo.read_waymo_frames not written yet")
    record = shared_data / "waymo" / "val.tfrecord"
    if not record.is_file():
        pytest.skip(f"{record} not found")
    out = tmp_path / "w.mcap"
    assert main(["bag", "from-waymo", str(record), "--out", str(out)]) == 0
    expected = list(read_waymo_frames(record))
    read = list(read_bag(out))
    assert len(read) == len(expected)
    for got, want in zip(read, expected, strict=True):
        np.testing.assert_allclose(got.boxes, want.boxes, atol=1e-9)
        assert list(got.names) == list(want.names)
