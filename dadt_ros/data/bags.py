"""ROS 2 bags of labelled frames, read and written without ROS (the ``rosbags`` library).

A bag holds ``/points`` (sensor_msgs/PointCloud2: float32 x, y, z, intensity, plus uint16 ring
when the frame has one) and ``/labels`` (vision_msgs/Detection3DArray, header stamp equal to its
cloud's). A path ending in ``.mcap`` or ``.db3`` is one self-contained storage file (what
``ros2 bag play`` accepts as well); any other path is a rosbag2 directory with metadata.yaml.
"""

from __future__ import annotations

import os
import shutil
import struct
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import apsw
import numpy as np
from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer, WriterError
from rosbags.serde import SerdeError

from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.data.ros_types import (
    DETECTION3D_ARRAY,
    POINT_CLOUD2,
    POINT_FIELD,
    detections_to_msg,
    msg_to_boxes,
    typestore,
)
from dadt_ros.pointcloud import PointCloud2Data, cloud_to_xyzi, time_to_ns, xyzi_to_cloud_fields

STORAGES: dict[str, StoragePlugin] = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
SUFFIX_STORAGE: dict[str, str] = {".mcap": "mcap", ".db3": "sqlite3"}
SYNTHETIC_PERIOD_NS = 100_000_000  # 10 Hz, the usual spinning-LiDAR rate

# What rosbags, apsw (its sqlite3 reader) and the CDR decoder raise on damaged files: found by
# truncating and bit-flipping bags (test_bags.py). A corrupt length field can ask for a huge
# allocation, hence MemoryError.
_CORRUPTION_ERRORS = (
    ReaderError,
    SerdeError,
    apsw.Error,
    struct.error,
    EOFError,
    IndexError,
    KeyError,
    TypeError,
    ValueError,
    OverflowError,
    MemoryError,
    AssertionError,
)


class BagError(ValueError):
    """A bag that cannot be written, opened or decoded."""


@dataclass
class BagSummary:
    """What :func:`write_bag` wrote."""

    path: Path
    storage: str
    num_frames: int
    num_boxes: int
    start_ns: int
    end_ns: int

    @property
    def duration_s(self) -> float:
        """Seconds between the bag's first and last message."""
        return (self.end_ns - self.start_ns) / 1e9


def _storage_for(path: Path, storage: str | None) -> str:
    implied = SUFFIX_STORAGE.get(path.suffix)
    if storage is None:
        return implied or "mcap"
    if storage not in STORAGES:
        raise BagError(f"unknown storage {storage!r}; choose one of {sorted(STORAGES)}")
    if implied and implied != storage:
        raise BagError(f"{path}: suffix {path.suffix} means {implied} storage, not {storage}")
    return storage


def _remove_old_bag(path: Path) -> None:
    """Delete an existing bag at ``path``, refusing anything that does not look like one."""
    if path.is_file() and path.suffix in SUFFIX_STORAGE:
        path.unlink()
    elif path.is_dir() and (path / "metadata.yaml").is_file():
        shutil.rmtree(path)
    else:
        raise BagError(f"{path} exists and is not a bag; not overwriting it")


def cloud_data_to_msg(cloud: PointCloud2Data) -> Any:
    """A rosbags PointCloud2 dataclass of an encoded cloud."""
    types = typestore().types
    header = cloud.header
    return types[POINT_CLOUD2](
        header=types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](
                sec=header.stamp.sec, nanosec=header.stamp.nanosec
            ),
            frame_id=header.frame_id,
        ),
        height=cloud.height,
        width=cloud.width,
        fields=[
            types[POINT_FIELD](name=f.name, offset=f.offset, datatype=f.datatype, count=f.count)
            for f in cloud.fields
        ],
        is_bigendian=cloud.is_bigendian,
        point_step=cloud.point_step,
        row_step=cloud.row_step,
        data=np.frombuffer(cloud.data, dtype=np.uint8),
        is_dense=cloud.is_dense,
    )


class _StampClock:
    """Header stamps for a stream of frames: their own, which must increase (pairing goes by
    stamp), or synthetic 10 Hz stamps from 0 when the frames have none (the first two are 0).
    Deciding at the second frame works because a synthetic first stamp is 0 as well."""

    def __init__(self) -> None:
        self.synthetic = False
        self.last = -1

    def stamp(self, index: int, frame: LabelledFrame) -> int:
        own = int(frame.stamp_ns)
        if own < 0:
            raise BagError(f"frame {frame.frame_id!r} has negative stamp {own} ns")
        if index == 1:
            self.synthetic = self.last == 0 and own == 0
        if self.synthetic:
            if own:
                raise BagError(
                    f"frame {frame.frame_id!r} has stamp {own} ns but earlier frames had none; "
                    "give every frame a stamp or none"
                )
            own = index * SYNTHETIC_PERIOD_NS
        elif own <= self.last:
            raise BagError(
                f"frame {frame.frame_id!r}: stamp {own} ns does not follow {self.last} ns; "
                "stamps must increase"
            )
        self.last = own
        return own


@contextmanager
def open_bag_writer(
    path: str | Path, *, storage: str | None = None, overwrite: bool = False
) -> Iterator[Writer]:
    """An open rosbags ``Writer`` for a new bag at ``path``, closed (flushed) on exit.

    ``storage`` is ``"mcap"`` (default) or ``"sqlite3"``; a ``.mcap``/``.db3`` suffix implies it
    and makes the bag one file. An error inside the block removes the half-written bag.
    """
    path = Path(path)
    storage = _storage_for(path, storage)
    if path.exists():
        if not overwrite:
            raise BagError(f"{path} exists; pass overwrite=True (--overwrite) to replace it")
        _remove_old_bag(path)
    single_file = path.suffix in SUFFIX_STORAGE
    # rosbags always writes a directory; a single-file bag is moved out of a scratch one.
    bag_dir = path.with_name(f".{path.name}.{os.getpid()}.partial") if single_file else path
    if single_file:
        shutil.rmtree(bag_dir, ignore_errors=True)  # a scratch directory left by a killed run
    try:
        with Writer(bag_dir, version=9, storage_plugin=STORAGES[storage]) as writer:
            yield writer
        if single_file:
            (bag_dir / f"{bag_dir.name}{path.suffix}").replace(path)
            shutil.rmtree(bag_dir)
    except BaseException as exc:
        shutil.rmtree(bag_dir, ignore_errors=True)  # never leave a half-written bag behind
        if isinstance(exc, WriterError):
            raise BagError(f"{path}: cannot write bag: {exc}") from exc
        raise


def write_bag(
    path: str | Path,
    frames: Iterable[LabelledFrame],
    *,
    storage: str | None = None,
    frame_id: str = "velodyne",
    points_topic: str = "/points",
    labels_topic: str = "/labels",
    overwrite: bool = False,
) -> BagSummary:
    """Write ``frames`` to a bag: one cloud and one label array per frame, same stamp.

    ``storage`` is ``"mcap"`` (default) or ``"sqlite3"``; a ``.mcap``/``.db3`` suffix implies it.
    ``frame_id`` is the TF frame in the headers. Extra point columns beyond intensity are not
    stored; neither are difficulty, occlusion or other per-box extras.
    """
    path = Path(path)
    storage = _storage_for(path, storage)
    store = typestore()
    clock = _StampClock()
    num_frames = num_boxes = 0
    start_ns = end_ns = 0
    with open_bag_writer(path, storage=storage, overwrite=overwrite) as writer:
        points = writer.add_connection(points_topic, POINT_CLOUD2, typestore=store)
        labels = writer.add_connection(labels_topic, DETECTION3D_ARRAY, typestore=store)
        for index, frame in enumerate(frames):
            stamp = clock.stamp(index, frame)
            cloud = xyzi_to_cloud_fields(
                frame.points, frame.ring, frame_id=frame_id, stamp_ns=stamp
            )
            writer.write(points, stamp, store.serialize_cdr(cloud_data_to_msg(cloud), POINT_CLOUD2))
            boxes = detections_to_msg(frame.boxes, frame.names, stamp_ns=stamp, frame_id=frame_id)
            writer.write(labels, stamp, store.serialize_cdr(boxes, DETECTION3D_ARRAY))
            start_ns = stamp if num_frames == 0 else start_ns
            end_ns = stamp
            num_frames += 1
            num_boxes += len(frame.boxes)
    return BagSummary(path, storage, num_frames, num_boxes, start_ns, end_ns)


@contextmanager
def _open_reader(path: str | Path) -> Iterator[Reader]:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"bag {path} does not exist")
    try:
        reader = Reader(path)
        reader.open()
    except _CORRUPTION_ERRORS as exc:
        raise BagError(f"{path}: not a readable rosbag2 bag ({exc})") from exc
    try:
        yield reader
    finally:
        reader.close()


def _span_ns(reader: Reader) -> int:
    """Nanoseconds from first to last message (rosbags' ``end_time`` is one past the last)."""
    if not reader.message_count:
        return 0
    return max(0, reader.end_time - 1 - reader.start_time)


def _storage_of(path: Path) -> str | None:
    files = sorted(path.iterdir()) if path.is_dir() else [path]
    return next((SUFFIX_STORAGE[f.suffix] for f in files if f.suffix in SUFFIX_STORAGE), None)


def bag_info(path: str | Path, points_topic: str = "/points") -> dict:
    """Topics (type, count, rate), message count, duration, and the cloud rate of a bag.

    ``rate_hz`` is ``points_topic``'s rate (the busiest topic's when absent), from the count and
    the bag's first-to-last message span; None with fewer than two messages.
    """
    with _open_reader(path) as reader:
        span_ns = _span_ns(reader)
        topics = {
            name: {"type": info.msgtype, "count": info.msgcount}
            for name, info in sorted(reader.topics.items())
        }
        start_ns = reader.start_time if reader.message_count else 0
        messages = reader.message_count

    def rate(count: int) -> float | None:
        return (count - 1) / (span_ns / 1e9) if count > 1 and span_ns > 0 else None

    for topic in topics.values():
        topic["rate_hz"] = rate(topic["count"])
    main = points_topic if points_topic in topics else None
    if main is None and topics:
        main = max(topics, key=lambda name: topics[name]["count"])
    return {
        "path": str(path),
        "storage": _storage_of(Path(path)),
        "topics": topics,
        "messages": messages,
        "start_ns": start_ns,
        "duration_s": span_ns / 1e9,
        "rate_hz": topics[main]["rate_hz"] if main else None,
    }


def _frame_of(index: int, stamp: int, cloud: Any, labels: Any, source: Path) -> LabelledFrame:
    points, info = cloud_to_xyzi(cloud)
    if labels is None:
        boxes, names = np.zeros((0, 7)), np.zeros(0, dtype=object)
    else:
        boxes, names, _ = msg_to_boxes(labels)
    return LabelledFrame(
        frame_id=f"{index:06d}",
        points=points,
        boxes=boxes,
        names=names,
        ring=info.ring,
        stamp_ns=stamp,
        meta={
            "source": str(source),
            "tf_frame": cloud.header.frame_id,
            "labelled": labels is not None,
            "num_non_finite_dropped": info.num_dropped,
        },
    )


def read_bag(
    path: str | Path, *, points_topic: str = "/points", labels_topic: str = "/labels"
) -> Iterator[LabelledFrame]:
    """Frames of a bag in stamp order: each cloud with the label array of the same header stamp.

    A cloud whose labels never come (or a bag without ``labels_topic``) gives a frame without
    boxes and ``meta["labelled"] = False``. Frame ids are the cloud's index, ``000000`` on.
    Points with non-finite x/y/z are dropped (counted in ``meta``). Intensity comes as stored:
    bags written here hold the frames' 0..1 values, a foreign bag may need per-sensor scaling.
    """
    path = Path(path)
    with _open_reader(path) as reader:
        conns = [c for c in reader.connections if c.topic in (points_topic, labels_topic)]
        for conn in conns:
            expected = POINT_CLOUD2 if conn.topic == points_topic else DETECTION3D_ARRAY
            if conn.msgtype != expected:
                raise BagError(f"{path}: {conn.topic} has type {conn.msgtype}, expected {expected}")
        if not any(c.topic == points_topic for c in conns):
            raise BagError(f"{path}: no {points_topic} topic (topics: {sorted(reader.topics)})")
        has_labels = any(c.topic == labels_topic for c in conns)
        clouds: dict[int, Any] = {}  # stamp -> cloud waiting for its labels
        labels: dict[int, Any] = {}  # stamp -> labels waiting for their cloud
        index = 0
        for topic, stamp, msg in _messages(reader, conns, path):
            ready: list[tuple[int, Any, Any]] = []  # (stamp, cloud, labels or None)
            if topic == labels_topic:
                # Labels come in stamp order: clouds older than these will get none.
                ready += [(s, clouds.pop(s), None) for s in sorted(s for s in clouds if s < stamp)]
                if stamp in clouds:
                    ready.append((stamp, clouds.pop(stamp), msg))
                else:
                    labels[stamp] = msg
            else:
                for old in [s for s in labels if s < stamp]:
                    del labels[old]  # labels of a cloud that was never recorded
                if not has_labels or stamp in labels:
                    ready.append((stamp, msg, labels.pop(stamp, None)))
                else:
                    clouds[stamp] = msg
            for cloud_stamp, cloud, cloud_labels in ready:
                yield _decoded(index, cloud_stamp, cloud, cloud_labels, path)
                index += 1
        for stamp in sorted(clouds):
            yield _decoded(index, stamp, clouds[stamp], None, path)
            index += 1


def _messages(reader: Reader, conns: list, path: Path) -> Iterator[tuple[str, int, Any]]:
    """(topic, header stamp ns, message) of ``conns``, with damage reported as BagError."""
    store = typestore()
    messages = reader.messages(connections=conns)
    while True:
        try:
            item = next(messages, None)
            if item is None:
                return
            conn, _, raw = item
            msg = store.deserialize_cdr(raw, conn.msgtype)
        except _CORRUPTION_ERRORS as exc:
            raise BagError(f"{path}: damaged message data ({exc})") from exc
        yield conn.topic, time_to_ns(msg.header.stamp), msg


def _decoded(index: int, stamp: int, cloud: Any, labels: Any, path: Path) -> LabelledFrame:
    try:
        return _frame_of(index, stamp, cloud, labels, path)
    except ValueError as exc:
        raise BagError(f"{path}: message at stamp {stamp} ns: {exc}") from exc


# ------------------------------------------------------------------------- any topic, raw


DETECTIONS_TOPIC = "/dadt/detections"


@dataclass
class RawMessage:
    """One message as stored: its topic, type, bag (log) time and CDR bytes."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


def bag_topic_types(path: str | Path) -> dict[str, str]:
    """Topic name -> message type (``pkg/msg/Type``) of every topic in a bag."""
    with _open_reader(path) as reader:
        return {name: info.msgtype for name, info in sorted(reader.topics.items())}


def bag_topic_qos(path: str | Path) -> dict[str, list[Qos]]:
    """Topic name -> the QoS profiles its recorded publishers offered (rosbag2's
    ``offered_qos_profiles``, empty where the bag stores none)."""
    with _open_reader(path) as reader:
        offers: dict[str, list[Qos]] = {name: [] for name in reader.topics}
        for conn in reader.connections:
            offers[conn.topic] += list(getattr(conn.ext, "offered_qos_profiles", None) or [])
        return offers


def read_raw_messages(
    path: str | Path, topics: Iterable[str] | None = None, *, start_ns: int | None = None
) -> Iterator[RawMessage]:
    """Messages of ``topics`` (all when None) in log-time order, undecoded; from log time
    ``start_ns`` on when given."""
    path = Path(path)
    with _open_reader(path) as reader:
        wanted = None if topics is None else set(topics)
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if not conns:
            return
        messages = reader.messages(connections=conns, start=start_ns)
        while True:
            try:
                item = next(messages, None)
            except _CORRUPTION_ERRORS as exc:
                raise BagError(f"{path}: damaged message data ({exc})") from exc
            if item is None:
                return
            conn, log_time, raw = item
            yield RawMessage(conn.topic, conn.msgtype, int(log_time), bytes(raw))


def read_detections(path: str | Path, topic: str = DETECTIONS_TOPIC) -> dict[int, Detections]:
    """Detections of a Detection3DArray topic keyed by header stamp (empty without the topic).

    A later message with the same stamp replaces an earlier one.
    """
    path = Path(path)
    with _open_reader(path) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for conn in conns:
            if conn.msgtype != DETECTION3D_ARRAY:
                raise BagError(
                    f"{path}: {topic} has type {conn.msgtype}, expected {DETECTION3D_ARRAY}"
                )
        if not conns:
            return {}
        out: dict[int, Detections] = {}
        for _, stamp, msg in _messages(reader, conns, path):
            boxes, names, scores = msg_to_boxes(msg)
            out[stamp] = Detections(boxes, names, scores)
        return out
