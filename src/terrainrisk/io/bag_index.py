"""Where each PointCloud2 message's point data lies in a ROS1 bag file, from the bag's own index.

A ROS1 bag (format 2.0) keeps, per chunk, an index of the position of every message record in the
chunk; when the chunk is not compressed, a record's bytes lie in the file as they are, so the
``data`` array of a PointCloud2 is a contiguous run of the file that a reader can read in place.
``pointcloud2_refs`` walks rosbags' parsed index (``Reader1.indexes`` and ``Reader1.chunks``,
which rosbags builds when it opens a bag), reads each record's header and the message's fields up
to ``data`` (a few hundred bytes), and returns per message the stamp, the absolute offset of the
point data in its file, the point count, ``point_step`` and the field layout. The point data
itself is not read here.

Only uncompressed ROS1 chunks can be referenced: ``NotReferencable`` says why a topic cannot be
(compressed chunks, ROS2 storage, a rosbags version whose internals differ); the caller copies the
scans instead. MCAP chunks (ROS2) are not handled: rosbags' MCAP reader does not expose message
positions, and chunks there are usually compressed.

``file_fingerprint`` identifies a file cheaply (size and hashes of its first and last MiB and of 14
blocks in between), so that a reader can tell that a bag changed or moved after ``extract``.
"""

from __future__ import annotations

import hashlib
import heapq
import os
import struct
from dataclasses import dataclass
from itertools import groupby
from pathlib import Path

import numpy as np

from terrainrisk.core.errors import InputError

_OP_MSGDATA, _OP_CONNECTION = 2, 7
_U32 = struct.Struct("<I")
# builtin_interfaces/Time as rosbags reads ROS1 time: int32 sec, uint32 nsec
_STAMP = struct.Struct("<iI")
_FIELD_TAIL = struct.Struct("<IBI")  # PointField offset, datatype, count
_PREFIX = 4096  # bytes read per record first: record header and the message up to its data


class NotReferencable(Exception):
    """The messages cannot be read in place from the bag file; ``str(e)`` says why."""


@dataclass(frozen=True)
class CloudRef:
    """One PointCloud2 message as it lies in the bag."""

    time_ns: int  # the record's bag time
    file: int  # index into the bag's files (split ROS1 bags: several)
    data_pos: int  # absolute byte offset of the message's ``data`` array in that file
    data_len: int  # bytes of ``data``
    stamp_ns: int  # header stamp
    height: int
    width: int
    point_step: int
    row_step: int
    is_bigendian: bool
    fields: tuple[tuple[str, int, int, int], ...]  # (name, offset, datatype, count)


def _none_decompressor():
    from rosbags.rosbag1 import reader as r1

    return r1.decompressors["none"], {id(v): k for k, v in r1.decompressors.items()}


def _tagged(index, f: int, owner, conn):
    for e in index:
        yield e.time, f, owner, conn, e


def _entries(bag, conns, source: str):
    """``(bag time, file index, reader, connection, IndexData)`` of ``conns`` in the order
    ``AnyReader.messages`` yields them: per file a merge of the connections' sorted indexes (ties in
    the connections' order), files merged by time (ties in rosbags' order of the readers). Lazy
    (rosbags holds the index; this holds a cursor into it).

    Raises:
        NotReferencable: the bag is not ROS1, a file holding ``conns`` has a compressed chunk, or
            rosbags' reader does not expose its index as expected.
    """
    if bag.is_ros2:
        raise NotReferencable(f"the bag is ROS2 ({bag.storage()}); only ROS1 chunks are indexed")
    try:
        readers = list(bag.reader.readers)
        file_of = {id(r): i for i, r in enumerate(readers)}
        none, names = _none_decompressor()
        streams = []
        for owner, cs in groupby(sorted(conns, key=lambda c: id(c.owner)), key=lambda c: c.owner):
            f = file_of[id(owner)]
            for pos, chunk in owner.chunks.items():
                if chunk.decompressor is not none:
                    kind = names.get(id(chunk.decompressor), "compressed")
                    raise NotReferencable(
                        f"{source}: the bag's chunks are {kind}-compressed (chunk at byte {pos} "
                        f"of {owner.path}); the messages are not in the file as they are"
                    )
            per_conn = [_tagged(owner.indexes[c.id], f, owner, c) for c in cs]
            streams.append(heapq.merge(*per_conn, key=lambda x: x[0]))
    except (AttributeError, KeyError, TypeError) as e:  # pragma: no cover - other rosbags internals
        raise NotReferencable(f"rosbags' ROS1 reader does not expose its index here ({e})") from e
    return heapq.merge(*streams, key=lambda x: x[0])


def ros1_raw_messages(bag, conns, source: str):
    """``(connection, bag time ns, raw bytes)`` of ``conns`` as rosbags' ``AnyReader.messages``
    yields them, each message read with positioned reads of its own bytes (not its whole chunk).

    Raises:
        NotReferencable: before the first message, when the bag is not ROS1 with uncompressed
            chunks (read it through rosbags then).
        InputError: a record is not where the index says (truncated or corrupt bag).
    """
    return _raw(_entries(bag, conns, source), source)


def _raw(entries, source: str):
    files: dict[int, _File] = {}
    try:
        for t, f, owner, conn, e in entries:
            if f not in files:
                files[f] = _File(Path(owner.path))
            fh = files[f]
            start, mlen, head = _record(fh, owner.chunks[e.chunk_pos].datapos + e.offset, source)
            data = head[:mlen] if len(head) >= mlen else fh.read(start, mlen)
            if len(data) != mlen:
                raise InputError(
                    f"{source}: bag file {fh.path} ends inside the message at byte {start}; the "
                    "bag may be truncated or corrupt"
                )
            yield conn, int(t), data
    finally:
        for fh in files.values():
            fh.close()


class _File:
    """Positioned reads of one bag file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fd = os.open(path, os.O_RDONLY)
        self.size = os.fstat(self.fd).st_size

    def read(self, pos: int, n: int) -> bytes:
        return os.pread(self.fd, n, pos)

    def close(self) -> None:
        os.close(self.fd)


def _record(fh: _File, pos: int, source: str) -> tuple[int, int, bytes]:
    """The message of the MSGDATA record at ``pos`` (skipping CONNECTION records, as rosbags does):
    ``(message start, message length, its first bytes)``."""
    while True:
        buf = fh.read(pos, _PREFIX)
        if len(buf) < 4:
            raise InputError(f"{source}: bag file {fh.path} ends inside a record at byte {pos}")
        (hlen,) = _U32.unpack_from(buf, 0)
        if 4 + hlen + 4 > len(buf):
            buf = fh.read(pos, 4 + hlen + 4 + _PREFIX)
            if 4 + hlen + 4 > len(buf):
                raise InputError(
                    f"{source}: bag file {fh.path} ends inside the record at byte {pos}; the bag "
                    "may be truncated or corrupt"
                )
        op, i = None, 4
        while i < 4 + hlen:
            (flen,) = _U32.unpack_from(buf, i)
            name, _, value = bytes(buf[i + 4 : i + 4 + flen]).partition(b"=")
            if name == b"op":
                op = value[0]
            i += 4 + flen
        (dlen,) = _U32.unpack_from(buf, 4 + hlen)
        if op == _OP_CONNECTION:
            pos += 8 + hlen + dlen
            continue
        if op != _OP_MSGDATA:
            raise InputError(
                f"{source}: bag file {fh.path} has a record of op {op} at byte {pos} where its index "
                "points to message data; the bag may be corrupt (reindex it)"
            )
        start = pos + 8 + hlen
        return start, dlen, bytes(buf[8 + hlen :])


def _parse_cloud(head: bytes, fh: _File, start: int, mlen: int) -> tuple:
    """The PointCloud2 fields before ``data`` (ROS1 serialisation) and where ``data`` starts."""
    for attempt in (head, None):
        b = attempt if attempt is not None else fh.read(start, mlen)
        try:
            i = 4  # seq
            sec, nsec = _STAMP.unpack_from(b, i)
            i += 8
            (n,) = _U32.unpack_from(b, i)  # frame_id
            i += 4 + n
            height, width, nfields = struct.unpack_from("<III", b, i)
            i += 12
            fields = []
            for _ in range(nfields):
                (n,) = _U32.unpack_from(b, i)
                name = bytes(b[i + 4 : i + 4 + n]).decode()
                i += 4 + n
                off, dt, cnt = _FIELD_TAIL.unpack_from(b, i)
                i += _FIELD_TAIL.size
                fields.append((name, int(off), int(dt), int(cnt)))
            bigendian = bool(b[i])
            point_step, row_step, data_len = struct.unpack_from("<III", b, i + 1)
            i += 13
        except (struct.error, IndexError):
            if attempt is None:
                raise
            continue
        stamp = int(sec) * 1_000_000_000 + int(nsec)
        return stamp, height, width, tuple(fields), bigendian, point_step, row_step, data_len, i
    raise AssertionError  # pragma: no cover


def pointcloud2_refs(bag, conns, source: str) -> list[CloudRef]:
    """Every message of ``conns`` (PointCloud2 connections of one topic) as a ``CloudRef``, in the
    order ``Bag.messages`` yields them.

    Raises:
        NotReferencable: the messages cannot be read in place (the reason).
        InputError: the bag's index points at something that is not a message (corrupt bag).
    """
    entries = _entries(bag, conns, source)
    files: dict[int, _File] = {}
    out = []
    try:
        for _, f, owner, _, e in entries:
            chunk = owner.chunks[e.chunk_pos]
            if f not in files:
                files[f] = _File(Path(owner.path))
            fh = files[f]
            start, mlen, head = _record(fh, chunk.datapos + e.offset, source)
            try:
                stamp, h, w, fields, big, step, row, dlen, i = _parse_cloud(head, fh, start, mlen)
            except (struct.error, IndexError, UnicodeDecodeError) as exc:
                raise InputError(
                    f"{source}: a PointCloud2 message at byte {start} of {fh.path} cannot be read "
                    f"({exc}); the bag may be truncated or corrupt"
                ) from exc
            if start + i + dlen > fh.size or i + dlen > mlen:
                raise InputError(
                    f"{source}: a PointCloud2 message at byte {start} of {fh.path} claims {dlen} "
                    f"bytes of points past the end of its record; the bag may be truncated"
                )
            out.append(
                CloudRef(int(e.time), f, start + i, dlen, stamp, h, w, step, row, big, fields)
            )
    finally:
        for fh in files.values():
            fh.close()
    return out


_MIB = 1 << 20
_BLOCK = 1 << 16


def file_fingerprint(path: str | Path) -> dict:
    """``{bytes, sha256}``: the size and a SHA-256 over the first and last MiB and 14 blocks of 64
    KiB spread evenly between them (about 3 MiB read, whatever the size)."""
    path = Path(path)
    size = path.stat().st_size
    h = hashlib.sha256(str(size).encode())
    with open(path, "rb") as fh:
        spots = [0, *np.linspace(_MIB, max(size - _MIB, _MIB), 16)[1:-1].astype(np.int64)]
        for i, pos in enumerate(spots):
            fh.seek(int(pos))
            h.update(fh.read(_MIB if i == 0 else _BLOCK))
        fh.seek(max(size - _MIB, 0))
        h.update(fh.read(_MIB))
    return {"bytes": int(size), "sha256": h.hexdigest()}
