"""sensor_msgs/PointCloud2 <-> numpy, through the message's own ``fields`` (vectorised).

Decoding honours every field's offset and datatype, ``point_step``, ``row_step`` padding,
``is_bigendian`` and organised clouds (height > 1); it drops NaN/inf and all-zero points and keeps
every field. Encoding writes packed little-endian clouds like the Velodyne driver's.
"""

from __future__ import annotations

import numpy as np

from terrainrisk.core.errors import InputError

# sensor_msgs/PointField datatypes
DATATYPES = {
    1: np.dtype("i1"), 2: np.dtype("u1"), 3: np.dtype("i2"), 4: np.dtype("u2"),
    5: np.dtype("i4"), 6: np.dtype("u4"), 7: np.dtype("f4"), 8: np.dtype("f8"),
}  # fmt: skip
CODES = {v: k for k, v in DATATYPES.items()}


def cloud_dtype(fields, point_step: int, bigendian: bool) -> np.dtype:
    """The numpy structured dtype of one point, from the message's PointField list."""
    names, formats, offsets = [], [], []
    for f in fields:
        if f.datatype not in DATATYPES:
            raise InputError(
                f"PointCloud2 field '{f.name}' has unknown datatype {f.datatype}; expected 1..8"
            )
        base = DATATYPES[f.datatype].newbyteorder(">" if bigendian else "<")
        count = int(f.count) if int(f.count) > 0 else 1
        names.append(f.name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(int(f.offset))
    return np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": int(point_step)}
    )


def decode(msg, source: str = "PointCloud2") -> tuple[dict[str, np.ndarray], int]:
    """Decode a PointCloud2 into ``{field: array}`` of valid points.

    Returns:
        The fields (native byte order; x, y, z as float32) and the number of points dropped
        (NaN/inf coordinates or exactly (0, 0, 0), which drivers use for "no return").
    """
    names = [f.name for f in msg.fields]
    missing = [c for c in ("x", "y", "z") if c not in names]
    if missing:
        raise InputError(
            f"{source}: PointCloud2 lacks field(s) {', '.join(missing)}; it has {', '.join(names) or 'none'}"
        )
    dtype = cloud_dtype(msg.fields, msg.point_step, bool(msg.is_bigendian))
    data = np.frombuffer(memoryview(msg.data), np.uint8)
    height, width = int(msg.height), int(msg.width)
    row_bytes = width * int(msg.point_step)
    if int(msg.row_step) < row_bytes or len(data) < height * int(msg.row_step) - (
        int(msg.row_step) - row_bytes
    ):
        raise InputError(
            f"{source}: PointCloud2 data has {len(data)} bytes, expected {height} rows of {msg.row_step} bytes"
        )
    if height > 1 and int(msg.row_step) != row_bytes:
        rows = [
            data[r * int(msg.row_step) : r * int(msg.row_step) + row_bytes] for r in range(height)
        ]
        data = np.concatenate(rows)  # a loop over rows (not points) to strip row padding
    points = np.frombuffer(data[: height * row_bytes], dtype=dtype, count=height * width)
    return valid_fields(points, names)


def valid_fields(points: np.ndarray, names) -> tuple[dict[str, np.ndarray], int]:
    """``{field: array}`` of the valid points of a structured array of points (``decode``'s rule:
    finite and not exactly (0, 0, 0)); native byte order, x, y, z as float32. The fields are
    ``names`` (in that order), and the number of points dropped.

    ``decode`` and the reader of scans indexed in the bag (``terrainrisk.io.scans``) both go
    through here, so the copied and the referenced scans read alike.
    """
    # validity on the float fields themselves (no float64 copy of xyz): finite and not (0, 0, 0)
    valid = valid_mask(points)
    out = {}
    for n in names:
        a = points[n][valid]  # boolean indexing copies out of the message buffer
        out[n] = a if a.dtype.isnative else a.astype(a.dtype.newbyteorder("="))
    for c in ("x", "y", "z"):
        if c in out and out[c].dtype != np.float32:
            out[c] = out[c].astype(np.float32)
    return out, int((~valid).sum())


def valid_mask(points: np.ndarray) -> np.ndarray:
    """Points with finite x, y, z that are not exactly (0, 0, 0) ("no return" of drivers)."""
    x, y, z = points["x"], points["y"], points["z"]
    return np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & ((x != 0) | (y != 0) | (z != 0))


def kept_dtype(name: str, dtype: np.dtype) -> np.dtype:
    """The dtype ``valid_fields`` gives field ``name`` of ``dtype`` (native order; x, y, z: float32)."""
    if name in ("x", "y", "z"):
        return np.dtype(np.float32)
    return dtype if dtype.isnative else dtype.newbyteorder("=")


def encode(fields: dict[str, np.ndarray]) -> tuple[list[tuple[str, int, int, int]], int, bytes]:
    """Pack ``{name: 1-D array}`` into PointCloud2 content.

    Returns:
        ``(pointfields, point_step, data)`` where pointfields is a list of
        ``(name, offset, datatype, count)`` in the given order.
    """
    arrays = {k: np.asarray(v) for k, v in fields.items()}
    n = {len(a) for a in arrays.values()}
    if len(n) != 1:
        raise ValueError(
            f"fields have different lengths: { {k: len(a) for k, a in arrays.items()} }"
        )
    dtype = np.dtype([(k, a.dtype.newbyteorder("<")) for k, a in arrays.items()])
    rec = np.empty(n.pop(), dtype)
    for k, a in arrays.items():
        rec[k] = a
    pfields, offset = [], 0
    for k, a in arrays.items():
        code = CODES.get(a.dtype.newbyteorder("="))
        if code is None:
            raise ValueError(f"field {k}: dtype {a.dtype} has no PointField datatype")
        pfields.append((k, dtype.fields[k][1], code, 1))
        offset += a.dtype.itemsize
    return pfields, dtype.itemsize, rec.tobytes()


def make_message(typestore, header, fields: dict[str, np.ndarray]):
    """A PointCloud2 message object of ``typestore`` (height 1, dense) holding ``fields``."""
    PointField = typestore.types["sensor_msgs/msg/PointField"]
    PointCloud2 = typestore.types["sensor_msgs/msg/PointCloud2"]
    pfields, step, data = encode(fields)
    n = len(data) // step if step else 0
    return PointCloud2(
        header=header,
        height=1,
        width=n,
        fields=[
            PointField(name=nm, offset=off, datatype=dt, count=c) for nm, off, dt, c in pfields
        ],
        is_bigendian=False,
        point_step=step,
        row_step=step * n,
        data=np.frombuffer(data, np.uint8),
        is_dense=True,
    )
