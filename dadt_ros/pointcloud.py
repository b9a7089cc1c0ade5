"""sensor_msgs/PointCloud2 <-> numpy, without ROS.

Decoding is duck-typed: any object with the PointCloud2 attributes (``height, width, fields,
is_bigendian, point_step, row_step, data, is_dense``; each field with ``name, offset, datatype,
count``) works, so rclpy messages and rosbags dataclasses decode alike. Encoding returns
:class:`PointCloud2Data`, whose attribute names match the message so an adapter can copy it over.

Layout facts follow the message definitions in ros2/common_interfaces (sensor_msgs/msg/
PointCloud2.msg, PointField.msg): ``data`` holds ``height`` rows of ``row_step`` bytes, each row
``width`` points of ``point_step`` bytes; a field sits at ``offset`` within its point and holds
``count`` consecutive values of ``datatype``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


class PointCloudError(ValueError):
    """A PointCloud2 whose layout or payload is inconsistent, or an array that cannot be one."""


# PointField datatype constants (sensor_msgs/msg/PointField.msg) and their numpy element types.
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
DATATYPE_TO_NUMPY: dict[int, str] = {
    INT8: "i1",
    UINT8: "u1",
    INT16: "i2",
    UINT16: "u2",
    INT32: "i4",
    UINT32: "u4",
    FLOAT32: "f4",
    FLOAT64: "f8",
}
NUMPY_TO_DATATYPE: dict[str, int] = {code: dt for dt, code in DATATYPE_TO_NUMPY.items()}

INTENSITY_ALIASES: tuple[str, ...] = ("intensity", "reflectance", "i")
RING_ALIASES: tuple[str, ...] = ("ring", "channel", "beam")


@dataclass
class PointFieldData:
    """One sensor_msgs/PointField."""

    name: str
    offset: int
    datatype: int
    count: int = 1


@dataclass
class TimeData:
    """builtin_interfaces/Time."""

    sec: int = 0
    nanosec: int = 0


@dataclass
class HeaderData:
    """std_msgs/Header."""

    stamp: TimeData = field(default_factory=TimeData)
    frame_id: str = ""


@dataclass
class PointCloud2Data:
    """A sensor_msgs/PointCloud2 as a plain dataclass (same attribute names as the message)."""

    header: HeaderData
    height: int
    width: int
    fields: list[PointFieldData]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: bytes
    is_dense: bool


@dataclass
class XyziInfo:
    """What :func:`cloud_to_xyzi` found and dropped."""

    num_input: int
    num_dropped: int
    intensity_field: str | None
    ring_field: str | None
    ring: np.ndarray | None


def time_to_ns(stamp: Any) -> int:
    """Nanoseconds of a builtin_interfaces/Time-like object (``sec``, ``nanosec``)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_time(stamp_ns: int) -> TimeData:
    """``stamp_ns`` as a ``builtin_interfaces/Time``-shaped value."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return TimeData(sec=sec, nanosec=nanosec)


# ----------------------------------------------------------------------------------- decode


def fields_to_dtype(fields: Any, point_step: int, is_bigendian: bool = False) -> np.dtype:
    """The structured dtype of one point: the fields at their offsets, ``itemsize=point_step``."""
    order = ">" if is_bigendian else "<"
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    end = 0
    for f in fields:
        name, offset, datatype, count = str(f.name), int(f.offset), int(f.datatype), int(f.count)
        if name in names:
            raise PointCloudError(f"duplicate field name {name!r}")
        if datatype not in DATATYPE_TO_NUMPY:
            raise PointCloudError(
                f"field {name!r} has unknown datatype {datatype} (expected 1..8, see PointField)"
            )
        if count < 1:
            raise PointCloudError(f"field {name!r} has count {count}; it must be at least 1")
        if offset < 0:
            raise PointCloudError(f"field {name!r} has negative offset {offset}")
        base = np.dtype(order + DATATYPE_TO_NUMPY[datatype])
        names.append(name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(offset)
        end = max(end, offset + base.itemsize * count)
        if offset + base.itemsize * count > point_step and point_step > 0:
            raise PointCloudError(
                f"field {name!r} (offset {offset}, {count} x {base.itemsize} bytes) ends at byte "
                f"{offset + base.itemsize * count}, past point_step {point_step}"
            )
    # An empty cloud may legitimately carry point_step 0; give the dtype room for its fields.
    itemsize = point_step if point_step > 0 else end
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": itemsize})


def _as_buffer(data: Any) -> Any:
    """Something np.frombuffer accepts without copying (bytes, array.array, ndarray, ...)."""
    if isinstance(data, np.ndarray):
        return np.ascontiguousarray(data).view(np.uint8).reshape(-1)
    try:
        memoryview(data)
    except TypeError:
        return np.asarray(data, dtype=np.uint8)  # a plain list: copying is unavoidable
    return data


def cloud_to_array(msg: Any, *, organised: bool = False) -> np.ndarray:
    """All fields of a PointCloud2 as a structured array, a zero-copy view of ``msg.data``.

    Shape is ``(height * width,)``, or ``(height, width)`` with ``organised=True``. Flattening an
    organised cloud with row padding (``row_step > width * point_step``) is the one case that
    copies. Fields keep the message byte order; ``count > 1`` fields are ``(count,)`` sub-arrays.
    The view is read-only when ``msg.data`` is immutable (``bytes``).
    """
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    dtype = fields_to_dtype(msg.fields, point_step, bool(msg.is_bigendian))
    buffer = _as_buffer(msg.data)
    num_bytes = memoryview(buffer).nbytes
    num_points = height * width
    if num_points == 0:
        shape = (height, width) if organised else (0,)
        return np.zeros(shape, dtype=dtype)
    if point_step <= 0:
        raise PointCloudError(f"point_step is {point_step} but the cloud has {num_points} points")
    if row_step < width * point_step:
        raise PointCloudError(
            f"row_step {row_step} is less than width * point_step = {width} * {point_step}"
        )
    if num_bytes != row_step * height:
        raise PointCloudError(
            f"data has {num_bytes} bytes, expected row_step * height = {row_step} * {height} "
            f"= {row_step * height} (point_step * width = {point_step * width})"
        )
    if row_step == width * point_step:
        flat = np.frombuffer(buffer, dtype=dtype, count=num_points)
        return flat.reshape(height, width) if organised else flat
    grid = np.ndarray((height, width), dtype=dtype, buffer=buffer, strides=(row_step, point_step))
    return grid if organised else grid.reshape(-1)


def find_field(names: Any, aliases: tuple[str, ...]) -> str | None:
    """The first of ``aliases`` among ``names``: exact match first, then case-insensitive."""
    names = list(names)
    for alias in aliases:
        if alias in names:
            return alias
    lowered = {n.lower(): n for n in reversed(names)}
    for alias in aliases:
        if alias in lowered:
            return lowered[alias]
    return None


def _scalar_column(points: np.ndarray, name: str) -> np.ndarray:
    column = points[name]
    if column.ndim != 1:
        raise PointCloudError(f"field {name!r} must have count 1, got {column.shape[1:]}")
    return column


def _float32_block(points: np.ndarray, names: list[str]) -> np.ndarray | None:
    """An ``(N, len(names))`` float32 view when ``names`` are float32 scalars packed side by side
    (the usual x, y, z, intensity layout): one strided copy instead of one per column."""
    if not len(points) or not points.flags.c_contiguous:
        return None
    fields = points.dtype.fields
    if fields is None:  # not a structured array: nothing to view
        return None
    first, start = fields[names[0]][:2]
    for index, name in enumerate(names):
        dtype, offset = fields[name][:2]
        if (
            dtype != first
            or dtype.kind != "f"
            or dtype.itemsize != 4
            or offset != start + 4 * index
        ):
            return None
    return np.ndarray(
        (len(points), len(names)),
        dtype=first,
        buffer=points,
        offset=start,
        strides=(points.dtype.itemsize, 4),
    )


def finite_xyz_rows(points: np.ndarray) -> np.ndarray:
    """Rows whose first three columns are all finite (``v - v`` is NaN exactly for inf/NaN).

    Several times faster than ``np.isfinite(points[:, :3]).all(axis=1)``, whose reduction over a
    short axis dominates a 100k-point decode.
    """
    with np.errstate(invalid="ignore"):
        residue = (points[:, 0] - points[:, 0]) + (points[:, 1] - points[:, 1])
        residue += points[:, 2] - points[:, 2]
    return residue == 0


def cloud_to_xyzi(msg: Any) -> tuple[np.ndarray, XyziInfo]:
    """Points as a new float32 ``(N, 4)`` array (x, y, z, intensity) and what was found.

    Points with non-finite x, y or z are dropped (counted in ``info.num_dropped``). Intensity is
    the first field named like :data:`INTENSITY_ALIASES`, unscaled (per-sensor normalisation is
    the caller's job), or 0 when absent. ``info.ring`` holds an int64 beam index per kept point
    when a field named like :data:`RING_ALIASES` exists.
    """
    points = cloud_to_array(msg)
    names = points.dtype.names or ()
    missing = [axis for axis in "xyz" if axis not in names]
    if missing:
        raise PointCloudError(f"cloud has no {'/'.join(missing)} field (fields: {list(names)})")
    intensity_name = find_field(names, INTENSITY_ALIASES)
    ring_name = find_field(names, RING_ALIASES)

    columns = ["x", "y", "z"] + ([intensity_name] if intensity_name else [])
    out = np.zeros((len(points), 4), dtype=np.float32)
    block = _float32_block(points, columns)
    if block is not None:
        out[:, : len(columns)] = block
    else:
        with np.errstate(over="ignore"):  # float64 beyond float32 range becomes inf, dropped
            for index, name in enumerate(columns):
                out[:, index] = _scalar_column(points, name)
    ring = None if ring_name is None else _scalar_column(points, ring_name).astype(np.int64)

    num_dropped = 0
    if not np.isfinite(out).all():  # one contiguous pass; most clouds stop here
        finite = finite_xyz_rows(out)
        num_dropped = int(len(out) - np.count_nonzero(finite))
        if num_dropped:
            out = out[finite]
            ring = None if ring is None else ring[finite]
    info = XyziInfo(len(points), num_dropped, intensity_name, ring_name, ring)
    return out, info


# ----------------------------------------------------------------------------------- encode


def dtype_to_fields(dtype: np.dtype) -> tuple[list[PointFieldData], bool]:
    """PointFields of a structured dtype and whether it is big-endian.

    All multi-byte fields must share one byte order (the message has one ``is_bigendian``).
    """
    if dtype.names is None or dtype.fields is None:
        raise PointCloudError(f"need a structured array, got dtype {dtype}")
    fields: list[PointFieldData] = []
    orders: set[bool] = set()
    for name, (sub, offset, *_) in dtype.fields.items():
        base, shape = (sub.base, sub.shape) if sub.subdtype else (sub, ())
        if len(shape) > 1:
            raise PointCloudError(f"field {name!r} has shape {shape}; only 1-D sub-arrays map")
        code = base.str[1:]
        if code not in NUMPY_TO_DATATYPE:
            raise PointCloudError(f"field {name!r} has dtype {base}, not a PointField datatype")
        if base.itemsize > 1:
            orders.add(base.byteorder == ">" or (base.byteorder == "=" and not np.little_endian))
        count = int(shape[0]) if shape else 1
        fields.append(PointFieldData(name, int(offset), NUMPY_TO_DATATYPE[code], count))
    if len(orders) > 1:
        raise PointCloudError("fields mix big- and little-endian types; convert them to one order")
    return fields, orders == {True}


def _header(frame_id: str, stamp_ns: int) -> HeaderData:
    return HeaderData(stamp=ns_to_time(stamp_ns), frame_id=frame_id)


def _xyz_dense(array: np.ndarray) -> bool:
    names = array.dtype.names or ()
    for axis in "xyz":
        if axis in names and array.dtype[axis].kind == "f" and not np.isfinite(array[axis]).all():
            return False
    return True


def array_to_cloud(array: np.ndarray, frame_id: str = "", stamp_ns: int = 0) -> PointCloud2Data:
    """Encode a structured array, ``(N,)`` or organised ``(height, width)``, as a PointCloud2.

    Offsets and padding come from the dtype (``point_step = itemsize``); ``data`` is
    ``array.tobytes()``.
    """
    array = np.asarray(array)
    fields, big = dtype_to_fields(array.dtype)
    if array.ndim == 1:
        height, width = 1, len(array)
    elif array.ndim == 2:
        height, width = array.shape
    else:
        raise PointCloudError(f"need a 1-D or 2-D structured array, got shape {array.shape}")
    point_step = array.dtype.itemsize
    return PointCloud2Data(
        header=_header(frame_id, stamp_ns),
        height=height,
        width=width,
        fields=fields,
        is_bigendian=big,
        point_step=point_step,
        row_step=point_step * width,
        data=array.tobytes(),
        is_dense=_xyz_dense(array),
    )


XYZI_FIELDS: tuple[PointFieldData, ...] = tuple(
    PointFieldData(name, 4 * i, FLOAT32, 1) for i, name in enumerate(("x", "y", "z", "intensity"))
)
# x, y, z, intensity, ring with two bytes of padding so points stay 4-byte aligned.
XYZIR_DTYPE = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "ring"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u2"],
        "offsets": [0, 4, 8, 12, 16],
        "itemsize": 20,
    }
)


def xyzi_to_cloud_fields(
    points: np.ndarray,
    ring: np.ndarray | None = None,
    *,
    frame_id: str = "",
    stamp_ns: int = 0,
) -> PointCloud2Data:
    """Encode ``(N, >=4)`` points as float32 x, y, z, intensity (+ uint16 ``ring`` when given).

    Little-endian; point_step 16 without ring (``data`` is the points' own bytes), else
    :data:`XYZIR_DTYPE` (point_step 20).
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 4:
        raise PointCloudError(f"points must be (N, >=4), got shape {points.shape}")
    xyzi = np.ascontiguousarray(points[:, :4], dtype="<f4")
    if ring is not None:
        ring = np.asarray(ring).reshape(-1)
        if len(ring) != len(xyzi):
            raise PointCloudError(f"{len(ring)} ring values for {len(xyzi)} points")
        if len(ring) and (ring.min() < 0 or ring.max() > np.iinfo(np.uint16).max):
            raise PointCloudError(f"ring values {ring.min()}..{ring.max()} do not fit uint16")
        packed = np.zeros(len(xyzi), dtype=XYZIR_DTYPE)  # zeros: padding bytes are defined
        for column, name in enumerate(("x", "y", "z", "intensity")):
            packed[name] = xyzi[:, column]
        packed["ring"] = ring
        return array_to_cloud(packed, frame_id, stamp_ns)
    return PointCloud2Data(
        header=_header(frame_id, stamp_ns),
        height=1,
        width=len(xyzi),
        fields=list(XYZI_FIELDS),
        is_bigendian=False,
        point_step=16,
        row_step=16 * len(xyzi),
        data=xyzi.tobytes(),
        is_dense=bool(finite_xyz_rows(xyzi).all()),
    )
