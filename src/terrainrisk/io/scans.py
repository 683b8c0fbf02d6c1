"""LiDAR scans as ``extract`` writes them: one folder per LiDAR, one plain ``.npy`` per array.

Layout of ``scans/<lidar_id>/``:

- ``stamp_ns.npy`` (S,) int64 header stamps, sorted; ``offsets.npy`` (S + 1,) int64, scan ``i``
  holds points ``offsets[i]:offsets[i + 1]``; ``dropped.npy`` (S,) int64 NaN/zero points dropped
  per scan;
- ``<field>.npy`` (P,) per point field kept, in the bag's point order within each scan: x, y, z,
  the per-point time field(s) and what ``extract.scan_fields`` adds (the rest of the PointCloud2
  fields are not written: nothing downstream reads them).

Every file is an uncompressed ``.npy``: ``np.load(f, mmap_mode="r")`` opens it without reading it.
``ScanStore`` reads one scan's slice of a field with a positioned read, so a stage that walks a
drive scan by scan holds only the scans it works on, however long the drive is.

``ScanWriter`` appends each scan's fields to their files as the scans arrive, so every point is
written once: the ``.npy`` header is written first with room for any length and rewritten with the
final length at ``close`` (``NpyAppender``).

**Scans referenced in the bag** (``extract.scans: reference``, the default where the bag allows
it: ROS1, uncompressed chunks). The folder then holds no point fields, only an index into the bag:
``stamp_ns``, ``offsets`` and ``dropped`` as above, and per scan ``bag_file`` (int64, which file of
a split bag), ``bag_pos`` (int64, absolute byte offset of the message's point data), ``bag_points``
(int64, width x height) and ``bag_step`` (int64, point_step); ``reference.json`` holds the field
layout (name, offset, datatype, count; byte order), the fields a reader gets with their dtypes,
and the bag's files (the path as configured, size, a fingerprint: ``bag_index.file_fingerprint``).
``ScanStore`` reads a scan's points from the bag with one positioned read and applies what
``extract`` applies when it copies (``pointcloud2.valid_fields``: NaN/inf and (0, 0, 0) points
dropped, native byte order, x, y, z float32), so both layouts read alike. ``write_reference``
writes such a folder (it reads x, y, z of every scan once, to count the valid points that
``offsets`` needs); a bag that changed, moved or went is an InputError on open or read.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from terrainrisk.core.errors import InputError
from terrainrisk.io import pointcloud2
from terrainrisk.io.bag_index import CloudRef, NotReferencable, file_fingerprint

SCAN_ARRAYS = ("stamp_ns", "offsets", "dropped")
"""The per-scan arrays of a scan folder (no point field may take these names)."""

REF_ARRAYS = ("bag_file", "bag_pos", "bag_points", "bag_step")
"""The per-scan arrays of a folder of scans referenced in the bag."""
REFERENCE = "reference.json"
"""Marks a folder of scans referenced in the bag, and describes the bag and the points' layout."""

_FIELD_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
_NPY_HEADER = 128  # bytes: magic, version, length and the dict, padded (a multiple of 64)


def npy_header(dtype: np.dtype, n: int) -> bytes:
    """A version 1.0 ``.npy`` header of exactly ``_NPY_HEADER`` bytes for a 1-D array of ``n``."""
    descr = np.lib.format.dtype_to_descr(np.dtype(dtype))
    text = f"{{'descr': {descr!r}, 'fortran_order': False, 'shape': ({int(n)},), }}"
    room = _NPY_HEADER - 10 - 1  # magic (6) + version (2) + length (2); the dict ends in '\n'
    if len(text) > room:
        raise ValueError(f"npy header for {dtype} x {n} does not fit {_NPY_HEADER} bytes")
    body = (text + " " * (room - len(text)) + "\n").encode("latin1")
    return b"\x93NUMPY\x01\x00" + len(body).to_bytes(2, "little") + body


def check_field_names(names: Sequence[str], source: str) -> None:
    """InputError when a PointCloud2 field name cannot name a file of a scan folder."""
    bad = [n for n in names if n in SCAN_ARRAYS or not _FIELD_NAME.match(n)]
    if bad:
        raise InputError(
            f"{source}: PointCloud2 field name(s) {bad} clash with the scan folder's own "
            f"arrays ({', '.join(SCAN_ARRAYS)}) or are not usable as file names"
        )


class NpyAppender:
    """A 1-D ``.npy`` file written by appending chunks; the header gets the length at ``close``."""

    def __init__(self, path: str | Path, dtype) -> None:
        self.path = Path(path)
        self.dtype = np.dtype(dtype)
        self.n = 0
        self._fh = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        self._fh.write(npy_header(self.dtype, 0))

    def append(self, a: np.ndarray) -> None:
        a = np.ascontiguousarray(a, self.dtype)
        self._fh.write(a.data)
        self.n += len(a)

    def close(self) -> int:
        if not self._fh.closed:
            self._fh.seek(0)
            self._fh.write(npy_header(self.dtype, self.n))
            self._fh.close()
        return self.n


class ScanWriter:
    """Stream decoded scans of one LiDAR into ``folder`` (the layout above) with bounded memory.

    ``select(field_names)`` -> the names to write, asked once with the first scan's fields
    (None: all). Scans that arrive out of stamp order are reordered at ``close``.
    """

    def __init__(
        self,
        folder: str | Path,
        source: str,
        select: Callable[[list[str]], list[str]] | None = None,
    ) -> None:
        self.folder = Path(folder)
        self.source = source
        self.select = select
        self.folder.mkdir(parents=True, exist_ok=False)
        self.all_names: list[str] | None = None
        self.dtypes: dict[str, np.dtype] = {}
        self.files: dict[str, NpyAppender] = {}
        self.stamps: list[int] = []
        self.counts: list[int] = []
        self.dropped: list[int] = []

    def __len__(self) -> int:
        return len(self.stamps)

    def _start(self, fields: dict[str, np.ndarray]) -> None:
        self.all_names = list(fields)
        self.dtypes = {n: fields[n].dtype for n in self.all_names}
        check_field_names(self.all_names, self.source)
        keep = self.all_names if self.select is None else list(self.select(list(self.all_names)))
        for n in keep:
            self.files[n] = NpyAppender(self.folder / f"{n}.npy", self.dtypes[n])

    def add(self, stamp_ns: int, fields: dict[str, np.ndarray], dropped: int) -> None:
        if self.all_names is None:
            self._start(fields)
        elif list(fields) != self.all_names or any(
            fields[n].dtype != self.dtypes[n] for n in self.all_names
        ):
            got = {k: str(v.dtype) for k, v in fields.items()}
            want = {k: str(v) for k, v in self.dtypes.items()}
            raise InputError(
                f"{self.source}: scan {len(self.stamps)} has fields {got}, earlier scans have {want}"
            )
        for n, f in self.files.items():
            f.append(fields[n])
        self.stamps.append(int(stamp_ns))
        self.counts.append(len(fields["x"]))
        self.dropped.append(int(dropped))

    def close(self) -> dict:
        """Finish the files; returns a summary (scans, points, dropped, fields kept, not kept)."""
        if self.all_names is None:  # no scans: empty x, y, z
            for n in ("x", "y", "z"):
                self.files[n] = NpyAppender(self.folder / f"{n}.npy", np.float32)
        for f in self.files.values():
            f.close()
        stamps = np.asarray(self.stamps, np.int64)
        counts = np.asarray(self.counts, np.int64)
        order = np.argsort(stamps, kind="stable")
        if not (order == np.arange(len(order))).all():
            self._reorder(order, counts)
        offsets = np.concatenate([[0], np.cumsum(counts[order])]).astype(np.int64)
        np.save(self.folder / "stamp_ns.npy", stamps[order])
        np.save(self.folder / "offsets.npy", offsets)
        np.save(self.folder / "dropped.npy", np.asarray(self.dropped, np.int64)[order])
        return {
            "scans": len(stamps),
            "points": int(offsets[-1]),
            "dropped": int(sum(self.dropped)),
            "fields": {n: str(f.dtype) for n, f in self.files.items()},
            "fields_not_written": [n for n in (self.all_names or []) if n not in self.files],
        }

    def _reorder(self, order: np.ndarray, counts: np.ndarray) -> None:
        """Rewrite every field with its scans in stamp order (scans arrived out of order)."""
        starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        for f in self.files.values():
            src = np.load(f.path, mmap_mode="r")
            tmp = NpyAppender(f.path.with_suffix(".sorting"), f.dtype)
            for j in order:
                tmp.append(src[starts[j] : starts[j + 1]])
            tmp.close()
            del src
            os.replace(tmp.path, f.path)


class _Field:
    """A PointField as ``pointcloud2.cloud_dtype`` reads it, from a stored (name, offset, datatype,
    count) row."""

    def __init__(self, name: str, offset: int, datatype: int, count: int) -> None:
        self.name, self.offset, self.datatype, self.count = name, offset, datatype, count


def _layout_dtype(fields, step: int, bigendian: bool, names: Sequence[str] | None = None):
    rows = [f for f in fields if names is None or f[0] in names]
    return pointcloud2.cloud_dtype([_Field(*f) for f in rows], step, bigendian)


@dataclass
class ReferencePlan:
    """The scans of one LiDAR as ``write_reference`` will index them (checked, nothing read of
    the points yet): ``plan_reference`` makes it or says why the scans must be copied."""

    source: str
    refs: list[CloudRef]
    fields: tuple[tuple[str, int, int, int], ...]
    bigendian: bool
    kept: list[str]
    all_names: list[str]


def plan_reference(
    refs: list[CloudRef], source: str, select: Callable[[list[str]], list[str]] | None = None
) -> ReferencePlan:
    """Check that the scans ``refs`` can be read in place, with the checks and errors of a copy.

    Raises:
        NotReferencable: why they cannot (the field layout changes between scans, a kept field
            holds several values per point, rows are padded); the caller copies them.
        InputError: what a copy would refuse too (no x, y, z; an unknown datatype; a field name
            that cannot name a file; too few bytes of points).
    """
    first = refs[0]
    names = [f[0] for f in first.fields]
    missing = [c for c in ("x", "y", "z") if c not in names]
    if missing:
        raise InputError(
            f"{source}: PointCloud2 lacks field(s) {', '.join(missing)}; it has {', '.join(names) or 'none'}"
        )
    _layout_dtype(first.fields, first.point_step, first.is_bigendian)  # unknown datatypes
    check_field_names(names, source)
    kept = names if select is None else list(select(list(names)))
    for j, r in enumerate(refs):
        if r.fields != first.fields or r.is_bigendian != first.is_bigendian:
            raise NotReferencable(
                f"{source}: scan {j} has another field layout than the first scan"
            )
        row_bytes = r.width * r.point_step
        if r.row_step < row_bytes or r.data_len < r.height * r.row_step - (r.row_step - row_bytes):
            raise InputError(
                f"{source}: PointCloud2 data has {r.data_len} bytes, expected {r.height} rows of "
                f"{r.row_step} bytes"
            )
        if r.height > 1 and r.row_step != row_bytes:
            raise NotReferencable(f"{source}: scan {j} has padded rows (row_step {r.row_step})")
    multi = [f[0] for f in first.fields if f[0] in kept and f[3] > 1]
    if multi:
        raise NotReferencable(f"{source}: field(s) {multi} hold several values per point")
    return ReferencePlan(source, refs, first.fields, first.is_bigendian, kept, names)


def valid_counts(plan: ReferencePlan, paths: Sequence[Path]) -> np.ndarray:
    """Valid points per scan (``pointcloud2.valid_mask``), reading x, y, z of each scan once."""
    out = np.zeros(len(plan.refs), np.int64)
    fds: dict[int, int] = {}
    buf = bytearray()
    try:
        for j, r in enumerate(plan.refs):
            n = r.height * r.width
            nbytes = n * r.point_step
            if r.file not in fds:
                fds[r.file] = os.open(paths[r.file], os.O_RDONLY)
            if len(buf) < nbytes:
                buf = bytearray(nbytes)
            view = memoryview(buf)[:nbytes]
            if os.preadv(fds[r.file], [view], r.data_pos) != nbytes:
                raise InputError(f"{plan.source}: {paths[r.file]} ends inside scan {j}'s points")
            dt = _layout_dtype(plan.fields, r.point_step, plan.bigendian, ("x", "y", "z"))
            pts = np.frombuffer(view, dt, count=n)
            out[j] = int(np.count_nonzero(pointcloud2.valid_mask(pts)))
            del pts, view
    finally:
        for fd in fds.values():
            os.close(fd)
    return out


def write_reference(folder: str | Path, plan: ReferencePlan, bag: dict, valid: np.ndarray) -> dict:
    """Write the index of ``plan``'s scans into ``folder`` (the layout above).

    ``bag``: the bag's identity for ``reference.json`` (``source``: the params key of its path;
    ``files``: per file its path as configured, ``bytes`` and ``sha256`` of ``file_fingerprint``);
    ``valid``: the valid points of each scan (``valid_counts``). Returns the summary
    ``ScanWriter.close`` returns.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=False)
    refs = plan.refs
    stamps = np.array([r.stamp_ns for r in refs], np.int64)
    order = np.argsort(stamps, kind="stable")
    points = np.array([r.height * r.width for r in refs], np.int64)[order]
    kept = valid[order]
    arrays = {
        "stamp_ns": stamps[order],
        "offsets": np.concatenate([[0], np.cumsum(kept)]).astype(np.int64),
        "dropped": points - kept,
        "bag_file": np.array([r.file for r in refs], np.int64)[order],
        "bag_pos": np.array([r.data_pos for r in refs], np.int64)[order],
        "bag_points": points,
        "bag_step": np.array([r.point_step for r in refs], np.int64)[order],
    }
    for k, a in arrays.items():
        np.save(folder / f"{k}.npy", a)
    dt = _layout_dtype(plan.fields, refs[0].point_step, plan.bigendian)
    fields = {n: str(pointcloud2.kept_dtype(n, dt.fields[n][0])) for n in plan.kept}
    meta = {
        "format": 1,
        "bag": bag,
        "layout": {"fields": [list(f) for f in plan.fields], "is_bigendian": plan.bigendian},
        "fields": fields,
    }
    (folder / REFERENCE).write_text(json.dumps(meta, indent=2))
    return {
        "scans": len(refs),
        "points": int(arrays["offsets"][-1]),
        "dropped": int(arrays["dropped"].sum()),
        "fields": fields,
        "fields_not_written": [n for n in plan.all_names if n not in fields],
    }


# (path, size, mtime_ns) -> sha256 of file_fingerprint: each bag file checked once per process
_VERIFIED: dict[tuple, str] = {}


def _resolve_bag(folder: Path, bag: dict) -> list[Path]:
    """The bag files of a referenced scan folder, checked to be those ``extract`` indexed."""
    redo = "re-run the extract stage (`dvc repro extract`), or extract with `extract.scans: copy` to keep scans that do not need the bag"
    out = []
    for f in bag["files"]:
        p = Path(f["path"])
        where = f"{bag.get('source', 'the bag path')} '{f['path']}'"
        if not p.is_file():
            raise InputError(
                f"scan folder {folder} reads its points from the bag file {where} "
                f"({f['bytes']} bytes), which is not found (from {Path.cwd()}); put the bag back "
                f"there, or {redo}"
            )
        st = p.stat()
        if st.st_size != f["bytes"]:
            raise InputError(
                f"scan folder {folder}: the bag file {where} is {st.st_size} bytes; extract "
                f"indexed it at {f['bytes']} bytes, so it changed or is another bag; {redo}"
            )
        key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
        if key not in _VERIFIED:
            _VERIFIED[key] = file_fingerprint(p)["sha256"]
        if _VERIFIED[key] != f["sha256"]:
            raise InputError(
                f"scan folder {folder}: the bag file {where} has other contents than the bag "
                f"extract indexed (fingerprint {_VERIFIED[key][:12]}, expected {f['sha256'][:12]}); {redo}"
            )
        out.append(p)
    return out


@dataclass
class _BagScans:
    """What ``ScanStore`` needs to read the scans of a referenced folder from the bag."""

    paths: list[Path]
    file: np.ndarray
    pos: np.ndarray
    points: np.ndarray
    step: np.ndarray
    fields: tuple
    bigendian: bool
    kept: list[str]

    def dtype(self, step: int) -> np.dtype:
        return _layout_dtype(self.fields, step, self.bigendian)


class ScanStore:
    """The scans of one LiDAR, read lazily: per-scan arrays in memory, point fields on demand.

    Backed by a scan folder (``open``), each read a positioned read of the slice asked for, or by
    arrays in memory (``from_arrays``, for tests and tools), each read a view. A folder of scans
    referenced in the bag reads each scan from the bag (one positioned read of its points, the
    last scan read kept for the next field asked of it).
    """

    def __init__(
        self,
        stamp_ns: np.ndarray,
        offsets: np.ndarray,
        dropped: np.ndarray,
        dtypes: dict[str, np.dtype],
        source: str,
        folder: Path | None = None,
        arrays: dict[str, np.ndarray] | None = None,
        bag: _BagScans | None = None,
    ) -> None:
        self.stamp_ns, self.offsets, self.dropped = stamp_ns, offsets, dropped
        self.dtypes, self.source, self.folder, self._arrays = dtypes, source, folder, arrays
        self._data_offset: dict[str, int] = {}
        self._bag = bag
        self._last: tuple[int, dict[str, np.ndarray]] | None = None

    @property
    def referenced(self) -> bool:
        """Whether the points are read from the bag (``extract.scans: reference``)."""
        return self._bag is not None

    @classmethod
    def from_arrays(
        cls,
        stamp_ns: Sequence[int],
        offsets: Sequence[int],
        fields: dict[str, np.ndarray],
        dropped: Sequence[int] | None = None,
        source: str = "scans",
    ) -> ScanStore:
        stamps = np.asarray(stamp_ns, np.int64)
        drop = np.zeros(len(stamps), np.int64) if dropped is None else np.asarray(dropped, np.int64)
        dtypes = {k: np.asarray(v).dtype for k, v in fields.items()}
        return cls(stamps, np.asarray(offsets, np.int64), drop, dtypes, source, arrays=dict(fields))

    @classmethod
    def open(cls, folder: str | Path) -> ScanStore:
        """Open ``scans/<lidar>/``; an InputError names what is missing or inconsistent."""
        folder = Path(folder)
        if not folder.is_dir():
            old = folder.with_suffix(".npz")
            if old.is_file():
                raise InputError(
                    f"{old} is the scan layout of an older extract; expected the folder {folder} "
                    f"(re-run the extract stage: `dvc repro extract`)"
                )
            raise InputError(f"scan folder {folder} not found; run the extract stage first")
        if (folder / REFERENCE).is_file():
            return cls._open_reference(folder)
        missing = [k for k in (*SCAN_ARRAYS, "x", "y", "z") if not (folder / f"{k}.npy").is_file()]
        if missing:
            have = sorted(p.stem for p in folder.glob("*.npy"))
            raise InputError(
                f"scan folder {folder} lacks {', '.join(f'{k}.npy' for k in missing)}; "
                f"it has {', '.join(have) or 'nothing'}"
            )
        try:
            stamps, offsets, dropped = (np.load(folder / f"{k}.npy") for k in SCAN_ARRAYS)
            fields = {}
            for p in sorted(folder.glob("*.npy")):
                if p.stem not in SCAN_ARRAYS:
                    fields[p.stem] = np.load(p, mmap_mode="r")
        except (ValueError, OSError, EOFError) as e:
            raise InputError(f"scan folder {folder}: unreadable .npy file ({e})") from e
        n_points = len(fields["x"])
        if (
            len(offsets) != len(stamps) + 1
            or len(dropped) != len(stamps)
            or int(offsets[-1]) != n_points
        ):
            raise InputError(
                f"scan folder {folder}: offsets ({len(offsets)}) and dropped ({len(dropped)}) do not "
                f"match {len(stamps)} scans / {n_points} points"
            )
        short = [k for k, v in fields.items() if len(v) != n_points]
        if short:
            raise InputError(
                f"scan folder {folder}: field(s) {short} are not {n_points} points long"
            )
        store = cls(stamps.astype(np.int64), offsets.astype(np.int64), dropped.astype(np.int64),
                    {k: v.dtype for k, v in fields.items()}, str(folder), folder=folder)  # fmt: skip
        for k, v in fields.items():
            store._data_offset[k] = int(v.offset)
        return store

    @classmethod
    def _open_reference(cls, folder: Path) -> ScanStore:
        names = (*SCAN_ARRAYS, *REF_ARRAYS)
        missing = [k for k in names if not (folder / f"{k}.npy").is_file()]
        if missing:
            raise InputError(
                f"scan folder {folder} (scans referenced in the bag) lacks "
                f"{', '.join(f'{k}.npy' for k in missing)}; re-run the extract stage"
            )
        try:
            meta = json.loads((folder / REFERENCE).read_text())
            a = {k: np.load(folder / f"{k}.npy").astype(np.int64) for k in names}
            fields = [tuple(f) for f in meta["layout"]["fields"]]
            bigendian = bool(meta["layout"]["is_bigendian"])
            dtypes = {k: np.dtype(v) for k, v in sorted(meta["fields"].items())}  # as a copy
            bag = meta["bag"]
            bag["files"] = list(bag["files"])
        except (ValueError, OSError, EOFError, KeyError, TypeError) as e:
            raise InputError(
                f"scan folder {folder}: unreadable index ({e}); re-run the extract stage"
            ) from e
        n = len(a["stamp_ns"])
        if len(a["offsets"]) != n + 1 or any(len(a[k]) != n for k in names if k != "offsets"):
            raise InputError(
                f"scan folder {folder}: its per-scan arrays do not all have {n} entries "
                f"(offsets {n} + 1); re-run the extract stage"
            )
        paths = _resolve_bag(folder, bag)
        store = cls(a["stamp_ns"], a["offsets"], a["dropped"], dtypes, str(folder), folder=folder,
                    bag=_BagScans(paths, a["bag_file"], a["bag_pos"], a["bag_points"],
                                  a["bag_step"], tuple(fields), bigendian, list(dtypes)))  # fmt: skip
        return store

    def _bag_scan(self, i: int) -> dict[str, np.ndarray]:
        """Every kept field of scan ``i``, read from the bag."""
        if self._last is not None and self._last[0] == i:
            return self._last[1]
        b = self._bag
        n, step, f = int(b.points[i]), int(b.step[i]), int(b.file[i])
        fd = os.open(b.paths[f], os.O_RDONLY)
        try:
            buf = os.pread(fd, n * step, int(b.pos[i]))
        finally:
            os.close(fd)
        if len(buf) != n * step:
            raise InputError(
                f"{self.source}: the bag file {b.paths[f]} ends inside scan {i}'s points (it "
                "changed after extract); re-run the extract stage"
            )
        out, _ = pointcloud2.valid_fields(np.frombuffer(buf, b.dtype(step), count=n), b.kept)
        if len(out["x"]) != int(self.offsets[i + 1] - self.offsets[i]):
            raise InputError(
                f"{self.source}: scan {i} read from {b.paths[f]} has {len(out['x'])} valid points, "
                f"extract counted {int(self.offsets[i + 1] - self.offsets[i])}: the bag changed "
                "after extract; re-run the extract stage"
            )
        self._last = (i, out)
        return out

    def _bag_read(self, name: str, a: int, b: int) -> np.ndarray:
        """Points ``a:b`` of field ``name`` from the scans of the bag that hold them."""
        a, b = int(a), int(b)
        if b <= a:
            return np.zeros(0, self.dtypes[name])
        first = int(np.searchsorted(self.offsets, a, "right")) - 1
        parts, i = [], first
        while i < len(self) and int(self.offsets[i]) < b:
            lo, hi = int(self.offsets[i]), int(self.offsets[i + 1])
            if hi > a:
                parts.append(self._bag_scan(i)[name][max(a, lo) - lo : min(b, hi) - lo])
            i += 1
        if not parts or sum(len(p) for p in parts) != b - a:
            raise InputError(f"{self.source}: points {a}:{b} asked, it has {self.n_points}")
        return parts[0].copy() if len(parts) == 1 else np.concatenate(parts)

    def __len__(self) -> int:
        return len(self.stamp_ns)

    @property
    def field_names(self) -> list[str]:
        return list(self.dtypes)

    @property
    def n_points(self) -> int:
        return int(self.offsets[-1])

    def read(self, name: str, a: int, b: int) -> np.ndarray:
        """Points ``a:b`` of field ``name`` (a view for arrays in memory, else a fresh array)."""
        if name not in self.dtypes:
            raise InputError(
                f"{self.source}: no point field '{name}' (it has {', '.join(self.dtypes)})"
            )
        if self._arrays is not None:
            return self._arrays[name][a:b]
        if self._bag is not None:
            return self._bag_read(name, a, b)
        dt = self.dtypes[name]
        with open(self.folder / f"{name}.npy", "rb") as fh:
            fh.seek(self._data_offset[name] + int(a) * dt.itemsize)
            out = np.fromfile(fh, dt, int(b) - int(a))
        if len(out) != int(b) - int(a):
            raise InputError(f"{self.folder / (name + '.npy')}: truncated (points {a}:{b} asked)")
        return out

    def scan(self, i: int, names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """The fields (all, or ``names``) of scan ``i``."""
        a, b = int(self.offsets[i]), int(self.offsets[i + 1])
        return {k: self.read(k, a, b) for k in (self.field_names if names is None else names)}

    def xyz(self, i: int) -> np.ndarray:
        """Points of scan ``i`` as an (n, 3) array of the fields' dtype."""
        s = self.scan(i, ("x", "y", "z"))
        return np.stack([s["x"], s["y"], s["z"]], 1)

    def column(self, name: str) -> np.ndarray:
        """A whole field (memory-mapped when backed by a folder: nothing is read until used)."""
        if self._arrays is not None:
            return self._arrays[name]
        if self._bag is not None:  # read whole from the bag (the scans referenced there)
            return self.read(name, 0, self.n_points)
        return np.load(self.folder / f"{name}.npy", mmap_mode="r")

    def nearest(self, t_ns: int) -> int:
        """Index of the scan whose stamp is nearest to ``t_ns``."""
        j = int(np.searchsorted(self.stamp_ns, t_ns))
        cands = [k for k in (j - 1, j) if 0 <= k < len(self)]
        return min(cands, key=lambda k: abs(int(self.stamp_ns[k]) - int(t_ns)))


class BitsWriter:
    """Boolean arrays appended to a bit-packed ``.npy`` (uint8, ``np.packbits`` order), streaming:
    the bits of a chunk that do not fill a byte wait for the next chunk."""

    def __init__(self, path: str | Path) -> None:
        self.out = NpyAppender(path, np.uint8)
        self.carry = np.zeros(0, bool)

    def append(self, bits: np.ndarray) -> None:
        bits = np.concatenate([self.carry, np.asarray(bits, bool)])
        whole = len(bits) // 8 * 8
        self.out.append(np.packbits(bits[:whole]))
        self.carry = bits[whole:]

    def append_zeros(self, n: int) -> None:
        self.append(np.zeros(n, bool))

    def close(self) -> int:
        """Flush (the last byte zero-padded); returns the number of bits written."""
        total = self.out.n * 8 + len(self.carry)
        if len(self.carry):
            self.out.append(np.packbits(self.carry))
        self.out.close()
        return total
