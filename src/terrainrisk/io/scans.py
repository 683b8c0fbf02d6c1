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
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from terrainrisk.core.errors import InputError

SCAN_ARRAYS = ("stamp_ns", "offsets", "dropped")
"""The per-scan arrays of a scan folder (no point field may take these names)."""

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
        bad = [n for n in self.all_names if n in SCAN_ARRAYS or not _FIELD_NAME.match(n)]
        if bad:
            raise InputError(
                f"{self.source}: PointCloud2 field name(s) {bad} clash with the scan folder's own "
                f"arrays ({', '.join(SCAN_ARRAYS)}) or are not usable as file names"
            )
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


class ScanStore:
    """The scans of one LiDAR, read lazily: per-scan arrays in memory, point fields on demand.

    Backed by a scan folder (``open``), each read a positioned read of the slice asked for, or by
    arrays in memory (``from_arrays``, for tests and tools), each read a view.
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
    ) -> None:
        self.stamp_ns, self.offsets, self.dropped = stamp_ns, offsets, dropped
        self.dtypes, self.source, self.folder, self._arrays = dtypes, source, folder, arrays
        self._data_offset: dict[str, int] = {}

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
