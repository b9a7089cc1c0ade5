"""Waymo v1 readers: CRC-32C, TFRecord framing, protobuf codec, range images, real records."""

from __future__ import annotations

import os
import zlib
from pathlib import Path

import numpy as np
import pytest

from dadt_ros.data.waymo import (
    LaserCalibration,
    WaymoFormatError,
    decode_range_image,
    encode_range_image,
    encode_record,
    range_image_to_points,
    read_records,
    read_waymo_frames,
    read_waymo_kitti_bin,
    read_waymo_objects,
    write_records,
)
from dadt_ros.data.waymo.crc32c import _raw_loop, crc32c, masked_crc32c
from dadt_ros.data.waymo.proto import Field, Message, decode, encode, encode_varint, read_varint
from dadt_ros.data.waymo.schema import FRAME, LABEL, OBJECTS, TRANSFORM

# --- CRC-32C -----------------------------------------------------------------------------


def test_crc32c_check_value() -> None:
    assert crc32c(b"123456789") == 0xE3069283  # RFC 3720 check value
    assert crc32c(b"") == 0
    assert crc32c(bytes(32)) == 0x8A9136AA  # RFC 3720 B.4: 32 bytes of zeros


@pytest.mark.parametrize("size", [16383, 16384, 16385, 70001, 1 << 20])
def test_crc32c_lanes_match_plain_loop(size: int) -> None:
    data = np.random.default_rng(size).integers(0, 256, size, dtype=np.uint8).tobytes()
    assert crc32c(data) == _raw_loop(data, 0xFFFFFFFF) ^ 0xFFFFFFFF


def test_masked_crc_is_rotation_plus_delta() -> None:
    crc = crc32c(b"abc")
    assert (
        masked_crc32c(b"abc") == ((((crc >> 15) | (crc << 17)) & 0xFFFFFFFF) + 0xA282EAD8) % 2**32
    )


# --- TFRecord ----------------------------------------------------------------------------


def test_tfrecord_round_trip(tmp_path: Path) -> None:
    payloads = [b"", b"hello", os.urandom(40_000)]
    write_records(tmp_path / "a.tfrecord", payloads)
    assert list(read_records(tmp_path / "a.tfrecord")) == payloads


@pytest.mark.parametrize(
    ("corrupt", "message"),
    [
        (lambda b: b[:4] + bytes([b[4] ^ 1]) + b[5:], "record 1 at byte 17: length CRC mismatch"),
        (
            lambda b: b[:-3] + bytes([b[-3] ^ 0x40]) + b[-2:],
            "record 1 at byte 17: data CRC mismatch",
        ),
        (lambda b: b[:-2], "record 1 at byte 17: truncated"),
        (lambda b: b[:5], "record 1 at byte 17: truncated header"),
    ],
)
def test_tfrecord_corruption_is_detected(tmp_path: Path, corrupt, message: str) -> None:
    first = encode_record(b"x")  # 17 bytes: the corrupt record is the second
    second = encode_record(b"payload of the second record")
    (tmp_path / "bad.tfrecord").write_bytes(first + corrupt(second))
    with pytest.raises(WaymoFormatError) as info:
        list(read_records(tmp_path / "bad.tfrecord"))
    assert message in str(info.value) and "bad.tfrecord" in str(info.value)


# --- protobuf ----------------------------------------------------------------------------

_INNER = Message("Inner", (Field(1, "a", "int32"), Field(2, "b", "string")))
_TEST = Message(
    "Test",
    (
        Field(1, "i64", "int64"),
        Field(2, "f", "float"),
        Field(3, "d", "double", repeated=True),
        Field(4, "packed", "float", repeated=True, packed=True),
        Field(5, "inner", "message", message=_INNER),
        Field(6, "inners", "message", repeated=True, message=_INNER),
        Field(7, "flag", "bool"),
        Field(8, "raw", "bytes"),
        Field(9, "ints", "int32", repeated=True, packed=True),
    ),
)


@pytest.mark.parametrize("value", [0, 1, 127, 128, 300, 2**32, 2**63 - 1, -1, -(2**63)])
def test_varint_round_trip(value: int) -> None:
    raw = encode_varint(value)
    decoded, end = read_varint(memoryview(raw), 0)
    assert end == len(raw) and (decoded - 2**64 if decoded >= 2**63 else decoded) == value
    assert len(encode_varint(-1)) == 10


def test_message_round_trip() -> None:
    msg = {
        "i64": -5,
        "f": 1.5,
        "d": np.array([1.0, -2.5]),
        "packed": np.arange(5, dtype=np.float32),
        "inner": {"a": -7, "b": "ünïcode"},
        "inners": [{"a": 1}, {"b": "x"}],
        "flag": True,
        "raw": b"\x00\xff",
        "ints": [3, -4, 300],
    }
    back = decode(encode(msg, _TEST), _TEST)
    assert back["i64"] == -5 and back["f"] == 1.5 and back["flag"] is True
    np.testing.assert_array_equal(back["d"], [1.0, -2.5])
    np.testing.assert_array_equal(back["packed"], np.arange(5))
    assert back["inner"] == {"a": -7, "b": "ünïcode"}
    assert back["inners"] == [{"a": 1}, {"b": "x"}]
    assert back["raw"] == b"\x00\xff" and back["ints"].tolist() == [3, -4, 300]
    with pytest.raises(ValueError, match="Test has no field"):
        encode({"nope": 1}, _TEST)


def test_decoder_accepts_packed_and_unpacked_and_merges_messages() -> None:
    packed = b"\x1a\x10" + np.array([1.0, 2.0]).tobytes()  # field 3, wire type 2
    unpacked = b"".join(b"\x19" + np.array([v]).tobytes() for v in (1.0, 2.0))  # wire type 1
    assert decode(packed, _TEST)["d"].tolist() == decode(unpacked, _TEST)["d"].tolist() == [1, 2]
    # A singular sub-message sent twice merges; unknown field 15 is skipped.
    chunks = encode({"inner": {"a": 1}}, _TEST) + b"\x78\x05" + encode({"inner": {"b": "z"}}, _TEST)
    assert decode(chunks, _TEST)["inner"] == {"a": 1, "b": "z"}
    assert decode(b"", _TEST)["d"].size == 0 and "i64" not in decode(b"", _TEST)


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        (b"\x08", "varint at byte 1 is truncated"),
        (b"\x2a\x05\x08", "run past the end"),
        (b"\x08" + b"\xff" * 11, "longer than 10 bytes"),
        (b"\x0b", "unsupported wire type 3"),
        (b"\x0a\x01x", "field i64 (1): wire type 2, expected 0"),
        (b"\x00\x01", "field number 0"),
        (b"\x22\x03abc", "packed float block of 3 bytes"),
        (b"\x2a\x03\x12\x01\xff", "string is not UTF-8"),
    ],
)
def test_malformed_protobuf_raises(raw: bytes, message: str) -> None:
    with pytest.raises(WaymoFormatError) as info:
        decode(raw, _TEST)
    assert message in str(info.value) and str(info.value).startswith("Test: ")


# --- range images ------------------------------------------------------------------------

_H, _W = 64, 400
_SENSOR = np.array([1.43, 0.0, 2.184])
_YAW = np.deg2rad(148.5)  # the real TOP laser's extrinsic yaw in val.tfrecord


def _top_calibration(uniform: bool) -> LaserCalibration:
    extrinsic = np.eye(4)
    c, s = np.cos(_YAW), np.sin(_YAW)
    extrinsic[:2, :2] = [[c, -s], [s, c]]
    extrinsic[:3, 3] = _SENSOR
    beams = np.sort(np.random.default_rng(3).uniform(-0.31, 0.04, _H))
    if uniform:
        return LaserCalibration(1, extrinsic, inclination_min=-0.31, inclination_max=0.04)
    return LaserCalibration(1, extrinsic, beam_inclinations=beams)


def _expected_rays(calib: LaserCalibration) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell unit ray in the vehicle frame from the Waymo convention stated as facts: row 0
    is the highest beam; column c looks at vehicle azimuth pi - (c + 0.5) 2 pi / W."""
    if len(calib.beam_inclinations):
        incl = calib.beam_inclinations[::-1]
    else:
        incl = np.linspace(0.04, -0.31, 2 * _H + 1)[1::2]  # cell centres, top first
    az = np.pi - (np.arange(_W) + 0.5) * 2 * np.pi / _W
    incl, az = np.meshgrid(incl, az, indexing="ij")
    rays = np.stack([np.cos(incl) * np.cos(az), np.cos(incl) * np.sin(az), np.sin(incl)], -1)
    return rays, incl


def _ground_scene(calib: LaserCalibration) -> tuple[np.ndarray, np.ndarray]:
    """Range image of a flat ground at vehicle z = 0 (no return above the horizon) and the
    expected vehicle-frame points per cell."""
    rays, incl = _expected_rays(calib)
    rng_m = np.where(incl < -0.01, _SENSOR[2] / -np.sin(np.minimum(incl, -1e-9)), -1.0)
    image = np.zeros((_H, _W, 4), dtype=np.float32)
    image[..., 0] = rng_m
    image[..., 1] = np.linspace(0, 3, _H * _W).reshape(_H, _W)
    image[..., 2] = 0.25
    image[:, :10, 3] = 1.0
    return image, _SENSOR + rays * rng_m[..., None]


@pytest.mark.parametrize("uniform", [False, True])
def test_range_image_to_points_known_ground(uniform: bool) -> None:
    calib = _top_calibration(uniform)
    image, expected = _ground_scene(calib)
    decoded = decode_range_image(encode_range_image(image))
    np.testing.assert_array_equal(decoded, image)
    pts = range_image_to_points(decoded, calib)
    valid = image[..., 0] > 0
    assert len(pts.xyz) == valid.sum() > 0
    np.testing.assert_allclose(pts.xyz, expected[pts.row, pts.column], atol=2e-4)
    np.testing.assert_allclose(pts.xyz[:, 2], 0.0, atol=2e-4)
    np.testing.assert_allclose(pts.intensity, image[pts.row, pts.column, 1], rtol=1e-6)
    assert np.array_equal(pts.no_label_zone, pts.column < 10)


def test_range_image_columns_sweep_clockwise_from_behind() -> None:
    calib = _top_calibration(False)
    image = np.zeros((_H, _W, 4), dtype=np.float32)
    for col in (0, _W // 4, _W // 2, 3 * _W // 4):
        image[_H // 2, col, 0] = 10.0
    pts = range_image_to_points(image, calib)
    rel = pts.xyz[np.argsort(pts.column)] - _SENSOR
    heading = np.degrees(np.arctan2(rel[:, 1], rel[:, 0]))
    np.testing.assert_allclose(heading, [180 - 0.45, 90 - 0.45, -0.45, -90 - 0.45], atol=1e-6)


def test_range_image_errors() -> None:
    with pytest.raises(WaymoFormatError, match="not zlib"):
        decode_range_image(b"not compressed")
    bad_shape = zlib.compress(b"\x0a\x04" + np.zeros(1, np.float32).tobytes() + b"\x12\x02\x08\x02")
    with pytest.raises(WaymoFormatError, match=r"shape \[2\] does not fit 1 values"):
        decode_range_image(bad_shape)
    with pytest.raises(WaymoFormatError, match="64 beam inclinations for a range image of 3 rows"):
        range_image_to_points(np.ones((3, 5, 4)), _top_calibration(False))


# --- frames written with our encoder -----------------------------------------------------


def _label(kind: int, box: list[float], label_id: str, level: int = 0) -> dict:
    keys = ("center_x", "center_y", "center_z", "length", "width", "height", "heading")
    return {
        "box": dict(zip(keys, box, strict=True)),
        "type": kind,
        "id": label_id,
        "detection_difficulty_level": level,
    }


def _frame_message(image: np.ndarray | None, calib: LaserCalibration) -> dict:
    lasers = [{"name": 2, "ri_return1": {"range_image_compressed": b"ignored: FRONT laser"}}]
    if image is not None:
        lasers.append(
            {"name": 1, "ri_return1": {"range_image_compressed": encode_range_image(image)}}
        )
    return {
        "context": {"name": "synthetic_segment", "laser_calibrations": [calib.to_message()]},
        "timestamp_micros": 1_500_000_000_123_456,
        "pose": {"transform": np.eye(4).ravel()},
        "lasers": lasers,
        "laser_labels": [
            _label(1, [10.0, 0.0, 0.5, 4.5, 2.0, 1.6, 0.3], "veh", 2),
            _label(2, [0.0, 8.0, 0.0, 0.8, 0.8, 1.8, 0.0], "ped"),
            _label(4, [-6.0, -6.0, 0.0, 1.8, 0.6, 1.7, 1.0], "cyc"),
            _label(3, [20.0, 5.0, 3.0, 0.1, 0.6, 0.6, 0.0], "sign"),
        ],
    }


def test_frames_written_then_read(tmp_path: Path) -> None:
    calib = _top_calibration(False)
    image, _ = _ground_scene(calib)
    write_records(tmp_path / "f.tfrecord", [encode(_frame_message(image, calib), FRAME)] * 2)
    frames = list(read_waymo_frames(tmp_path / "f.tfrecord"))
    assert len(frames) == 2
    frame = frames[0]
    assert frame.frame_id == "synthetic_segment_1500000000123456"
    assert frame.stamp_ns == 1_500_000_000_123_456_000
    assert list(frame.names) == ["Car", "Pedestrian", "Cyclist", "Sign"]
    np.testing.assert_allclose(frame.boxes[0], [10.0, 0.0, 0.5, 4.5, 2.0, 1.6, 0.3])
    assert frame.difficulty.tolist() == [1, 0, 0, 0]
    assert frame.meta["has_points"] and frame.meta["label_ids"] == ["veh", "ped", "cyc", "sign"]
    assert len(frame.points) == (image[..., 0] > 0).sum()
    assert frame.points.dtype == np.float32 and frame.ring.max() < _H
    np.testing.assert_allclose(frame.points[:, 2], 0.0, atol=2e-4)
    assert frame.points[:, 3].min() >= 0.0 and frame.points[:, 3].max() < 1.0
    # The ground boxes (centre z 0 or 0.5, height >= 1.6) hold ground points, the sign none.
    assert np.all(frame.num_points[:3] > 0) and frame.num_points[3] == 0


def test_frame_without_range_image_has_no_points(tmp_path: Path) -> None:
    write_records(
        tmp_path / "f.tfrecord", [encode(_frame_message(None, _top_calibration(True)), FRAME)]
    )
    (frame,) = read_waymo_frames(tmp_path / "f.tfrecord")
    assert frame.points.shape == (0, 4) and not frame.meta["has_points"]
    assert len(frame.boxes) == 4 and frame.num_points.tolist() == [0, 0, 0, 0]


def test_corrupt_frame_record_names_file_and_record(tmp_path: Path) -> None:
    good = encode(_frame_message(None, _top_calibration(True)), FRAME)
    bad = encode({"pose": {"transform": [1.0, 2.0]}}, FRAME)
    write_records(tmp_path / "f.tfrecord", [good, bad])
    with pytest.raises(
        WaymoFormatError, match=r"f.tfrecord: record 1: Frame.pose: transform has 2"
    ):
        list(read_waymo_frames(tmp_path / "f.tfrecord"))


# --- real data ---------------------------------------------------------------------------


def test_real_val_record(shared_data: Path) -> None:
    path = shared_data / "waymo" / "val.tfrecord"
    (frame,) = read_waymo_frames(path)
    assert len(frame.boxes) == 18
    assert sorted(frame.names.tolist()) == ["Car"] + ["Sign"] * 17
    assert frame.points.shape == (0, 4) and frame.meta["has_points"] is False
    assert frame.meta["context_name"] == "1071392229495085036_1844_790_1864_790"
    assert (
        frame.meta["calibration"] is not None
        and len(frame.meta["calibration"].beam_inclinations) == 64
    )
    car = frame.boxes[frame.names == "Car"][0]
    assert car[3] > car[4] > 1.0  # a vehicle: longer than wide
    assert np.all(frame.meta["num_lidar_points_in_box"] >= 0)
    np.testing.assert_allclose(frame.meta["pose"][3], [0, 0, 0, 1])


def test_real_gt_objects(shared_data: Path) -> None:
    objects = read_waymo_objects(shared_data / "waymo" / "gt.bin")
    assert len(objects) == 1 and objects.names.tolist() == ["Car"]
    np.testing.assert_allclose(objects.boxes[0, :3], [69.68, 33.34, 0.77], atol=0.01)
    np.testing.assert_allclose(objects.boxes[0, 3:6], [4.36, 2.01, 1.46], atol=0.01)
    assert objects.scores[0] == pytest.approx(0.8)
    assert objects.context_names == ["1071392229495085036_1844_790_1864_790"]
    assert len(objects.to_detections()) == 1


def test_real_waymo_kitti_bin(shared_data: Path, tmp_path: Path) -> None:
    frame = read_waymo_kitti_bin(shared_data / "waymo" / "kitti_format_velodyne_0000000.bin")
    assert frame.points.shape == (800, 4)
    assert frame.points[:, 3].min() >= 0.0 and frame.points[:, 3].max() < 1.0
    assert frame.meta["elongation"].shape == (800,)
    (tmp_path / "bad.bin").write_bytes(bytes(30))
    with pytest.raises(WaymoFormatError, match=r"bad.bin: 30 bytes"):
        read_waymo_kitti_bin(tmp_path / "bad.bin")


def test_schema_transform_and_objects_encode() -> None:
    # A gt-like Objects message written by our encoder reads back through the same schema.
    label = _label(1, [1.0, 2.0, 3.0, 4.0, 2.0, 1.5, 0.1], "a")
    raw = encode({"objects": [{"object": label, "score": 0.5, "context_name": "c"}]}, OBJECTS)
    back = decode(raw, OBJECTS)["objects"][0]
    assert back["object"]["box"]["length"] == 4.0 and back["object"]["id"] == "a"
    assert decode(encode(label, LABEL), LABEL)["type"] == 1
    assert (
        decode(encode({"transform": np.arange(16.0)}, TRANSFORM), TRANSFORM)["transform"][15] == 15
    )
