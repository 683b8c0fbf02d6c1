"""LIO-SAM's ``transformations.pcd`` (``save_map`` service): binary PCD of key-frame poses.

Fields ``x y z intensity roll pitch yaw time`` (float32 x 7, float64 time), packed; intensity is the
key-frame index; roll/pitch/yaw compose as Rz(yaw) Ry(pitch) Rx(roll); time in seconds. The pose
is that of LIO-SAM's LiDAR frame in its map/odom frame. ``read_pcd`` reads any ascii/binary PCD.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from terrainrisk.core.errors import InputError

LIO_SAM_FIELDS = ("x", "y", "z", "intensity", "roll", "pitch", "yaw", "time")
_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4",
          ("I", 8): "i8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}  # fmt: skip


def read_pcd(path: str | Path) -> dict[str, np.ndarray]:
    """Read a PCD file (DATA ascii or binary) into ``{field: array}``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"PCD file {path} not found")
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise InputError(f"{path}: PCD header has no DATA line")
        line = raw[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    try:
        names = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(names))]
        npts = int(header["POINTS"][0])
    except (KeyError, ValueError, IndexError) as exc:
        raise InputError(f"{path}: PCD header is incomplete or malformed ({exc})") from exc
    lengths = {"FIELDS": len(names), "SIZE": len(sizes), "TYPE": len(types), "COUNT": len(counts)}
    if len(set(lengths.values())) != 1 or not names:
        raise InputError(
            f"{path}: PCD header lines FIELDS, SIZE, TYPE and COUNT must list one entry per field; "
            f"found {', '.join(f'{k} {v}' for k, v in lengths.items())}"
        )
    if npts < 0:
        raise InputError(f"{path}: PCD POINTS is {npts}; expected >= 0")
    if "WIDTH" in header and "HEIGHT" in header:
        try:
            wh = int(header["WIDTH"][0]) * int(header["HEIGHT"][0])
        except (ValueError, IndexError) as exc:
            raise InputError(f"{path}: PCD WIDTH/HEIGHT malformed ({exc})") from exc
        if wh != npts:
            raise InputError(f"{path}: PCD WIDTH x HEIGHT is {wh} but POINTS is {npts}")
    if any(c != 1 for c in counts):
        raise InputError(f"{path}: PCD fields with COUNT > 1 are not supported")
    try:
        dtype = np.dtype(
            [(n, "<" + _TYPES[(t, s)]) for n, t, s in zip(names, types, sizes, strict=True)]
        )
    except KeyError as exc:
        raise InputError(f"{path}: unsupported PCD field type/size {exc}") from exc
    kind = header["DATA"][0].lower()
    if kind == "binary":
        need = npts * dtype.itemsize
        if len(raw) - pos < need:
            raise InputError(
                f"{path}: PCD is truncated: {len(raw) - pos} data bytes, expected {need} for {npts} points"
            )
        rec = np.frombuffer(raw, dtype, count=npts, offset=pos)
    elif kind == "ascii":
        rows = []
        for lineno, line in enumerate(raw[pos:].decode("ascii", "replace").splitlines(), 1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) != len(names):
                raise InputError(
                    f"{path}: ascii PCD data row {lineno} has {len(parts)} values, expected "
                    f"{len(names)} ({' '.join(names)})"
                )
            try:
                rows.append([float(v) for v in parts])
            except ValueError as exc:
                raise InputError(f"{path}: ascii PCD data row {lineno}: {exc}") from exc
        if len(rows) != npts:
            raise InputError(f"{path}: ascii PCD has {len(rows)} data rows, POINTS says {npts}")
        table = np.asarray(rows, float).reshape(len(rows), len(names))
        rec = np.empty(len(table), dtype)
        for i, n in enumerate(names):
            rec[n] = table[:, i]
    else:
        raise InputError(f"{path}: PCD DATA '{kind}' not supported; expected ascii or binary")
    return {n: np.array(rec[n]) for n in names}


def write_lio_sam_transformations(path: str | Path, xyz, rpy, stamps_ns, index=None) -> None:
    """Write key-frame poses as LIO-SAM's ``save_map`` writes ``transformations.pcd``."""
    xyz = np.asarray(xyz, float)
    rpy = np.asarray(rpy, float)
    n = len(xyz)
    dtype = np.dtype([(f, "<f4") for f in LIO_SAM_FIELDS[:-1]] + [("time", "<f8")])
    rec = np.zeros(n, dtype)
    rec["x"], rec["y"], rec["z"] = xyz.T
    rec["intensity"] = np.arange(n) if index is None else index
    rec["roll"], rec["pitch"], rec["yaw"] = rpy.T
    rec["time"] = np.asarray(stamps_ns, np.int64) / 1e9
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(LIO_SAM_FIELDS)}\nSIZE 4 4 4 4 4 4 4 8\nTYPE F F F F F F F F\n"
        f"COUNT 1 1 1 1 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    )
    Path(path).write_bytes(header.encode() + rec.tobytes())
