"""Reading recorded bags (ROS1 ``.bag``, split ROS1 files, ROS2 sqlite3/mcap) through rosbags.

``open_bag`` opens any recording with rosbags' ``AnyReader`` and turns every reader failure into
an ``InputError`` naming the file. ``require_topic`` checks that a configured topic exists with an
expected type (the error lists the topics the bag has, with their types). ``iter_messages`` yields
deserialised messages with their header stamps. (The LiDAR scans the ``extract`` stage writes
are read back through ``terrainrisk.io.scans``.)

Message types are named as rosbags normalises them for both ROS versions, e.g.
``sensor_msgs/msg/CompressedImage``.
"""

from __future__ import annotations

import contextlib
import functools
import logging
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from terrainrisk.core.config import select, to_schema
from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.core.sensors import SensorsConfig
from terrainrisk.io.bag_index import NotReferencable, ros1_raw_messages

log = logging.getLogger(__name__)


@functools.cache
def _corrupt_errors() -> tuple[type[BaseException], ...]:
    """What a read or decode of a truncated or corrupt bag raises: rosbags' reader, AnyReader and
    serde errors, and what a decode of a bad record raises besides them. Imported on first use:
    the stages that only read ``bag_config`` (clouds, labels, score) need no rosbags (~0.17 s of
    their start)."""
    try:  # rosbags keeps these in a few places; import what exists
        from rosbags.highlevel import AnyReaderError
        from rosbags.rosbag1 import ReaderError as Reader1Error
        from rosbags.rosbag2 import ReaderError as Reader2Error
        from rosbags.serde import SerdeError

        read_errors: tuple[type[BaseException], ...] = (
            AnyReaderError, Reader1Error, Reader2Error, SerdeError
        )  # fmt: skip
    except ImportError:  # pragma: no cover - older rosbags
        from rosbags.highlevel import AnyReaderError

        read_errors = (AnyReaderError,)
    return (*read_errors, EOFError, ValueError, IndexError, KeyError, OSError, AssertionError)


def bag_paths(path: str | Path | Sequence[str | Path], source: str = "bag") -> list[Path]:
    """Normalise a configured bag path (one file/folder, or a list of split ROS1 files).

    Raises:
        InputError: a path does not exist, is an empty file, or a list mixes ROS1 and ROS2.
    """
    items = [path] if isinstance(path, (str, Path)) else list(path)
    if not items:
        raise ConfigError(
            f"{source}: bag path list is empty; expected a .bag file, a ROS2 bag folder or a list of .bag files"
        )
    paths = [Path(str(p)) for p in items]
    missing = [str(p) for p in paths if not p.exists()]
    if missing:
        raise InputError(f"{source}: bag path(s) not found: {', '.join(missing)}")
    if len(paths) > 1 and any(p.suffix != ".bag" for p in paths):
        raise InputError(
            f"{source}: a list of paths must be split ROS1 .bag files; got {', '.join(map(str, paths))}"
        )
    for p in paths:
        if p.is_file() and p.stat().st_size == 0:
            raise InputError(
                f"{source}: bag file {p} is empty (0 bytes); expected a ROS1 or ROS2 bag"
            )
    return paths


def get_default_typestore(name: str):
    """The rosbags typestore ``name`` (e.g. ``ros2_humble``, ``ros1_noetic``)."""
    from rosbags.typesys import Stores, get_typestore

    try:
        return get_typestore(Stores(name))
    except ValueError as exc:
        names = ", ".join(s.value for s in Stores)
        raise ConfigError(
            f"default_typestore '{name}' is not a rosbags typestore; expected one of {names}"
        ) from exc


class Bag:
    """An open recording: the rosbags reader plus what the project needs to describe it."""

    def __init__(self, reader, paths: list[Path], default_typestore: str | None) -> None:
        self.reader = reader
        self.paths = paths
        self.name = (
            str(paths[0]) if len(paths) == 1 else f"{paths[0]} (+{len(paths) - 1} split files)"
        )
        self.default_typestore = default_typestore

    @property
    def is_ros2(self) -> bool:
        return bool(self.reader.is2)

    def topics(self) -> dict[str, tuple[str, int]]:
        """``{topic: (message type, message count)}`` over all connections (split files summed)."""
        out: dict[str, tuple[str, int]] = {}
        for c in self.reader.connections:
            typ, n = out.get(c.topic, (c.msgtype, 0))
            out[c.topic] = (typ, n + int(c.msgcount))
        return out

    def describe_topics(self) -> str:
        topics = self.topics()
        if not topics:
            return "(none: the bag holds no topics)"
        return ", ".join(f"{t} [{typ}, {n}]" for t, (typ, n) in sorted(topics.items()))

    def storage(self) -> str:
        """``ros1``, ``sqlite3`` or ``mcap``."""
        if not self.is_ros2:
            return "ros1"
        p = self.paths[0]
        files = [p] if p.is_file() else sorted(p.iterdir())
        return "mcap" if any(f.suffix == ".mcap" for f in files) else "sqlite3"

    def typestore_used(self) -> str:
        """Whether message definitions came from the bag or from the default typestore."""
        with_defs = [c for c in self.reader.connections if c.msgdef.data]
        if with_defs or not self.reader.connections:
            return "embedded"
        return f"default:{self.default_typestore}"

    def identity(self) -> dict[str, Any]:
        """Paths, sizes, storage, ROS version, typestore, counts and time range."""
        files = []
        for p in self.paths:
            for f in [p] if p.is_file() else sorted(x for x in p.iterdir() if x.is_file()):
                files.append({"path": str(f), "bytes": f.stat().st_size})
        n = int(self.reader.message_count)
        return {
            "paths": [str(p) for p in self.paths],
            "files": files,
            "bytes": int(sum(f["bytes"] for f in files)),
            "storage": self.storage(),
            "ros_version": 2 if self.is_ros2 else 1,
            "typestore": self.typestore_used(),
            "message_count": n,
            "start_ns": int(self.reader.start_time) if n else None,
            "end_ns": int(self.reader.end_time) if n else None,
        }

    def require_topic(self, topic: str, types: Iterable[str], what: str = "topic"):
        """Connections of ``topic``, checked to carry one of ``types``.

        Raises:
            InputError: the topic is absent (lists the bag's topics and types) or of another type.
        """
        types = tuple(types)
        conns = [c for c in self.reader.connections if c.topic == topic]
        if not conns:
            raise InputError(
                f"bag {self.name}: {what} '{topic}' not found; the bag has {self.describe_topics()}"
            )
        bad = sorted({c.msgtype for c in conns if c.msgtype not in types})
        if bad:
            raise InputError(
                f"bag {self.name}: {what} '{topic}' has type {', '.join(bad)}; expected {' or '.join(types)}"
            )
        return conns

    def has_topic(self, topic: str | None) -> bool:
        return bool(topic) and any(c.topic == topic for c in self.reader.connections)

    def messages(self, connections) -> Iterator[tuple[Any, int, Any]]:
        """Yield ``(connection, bag time ns, message)`` in bag-time order, deserialised.

        Raises:
            InputError: the bag is truncated or a record cannot be decoded.
        """
        for conn, t, raw in self.raw_messages(connections):
            try:
                msg = self.reader.deserialize(raw, conn.msgtype)
            except _corrupt_errors() as exc:
                raise InputError(
                    f"bag {self.name}: cannot decode a {conn.msgtype} message on '{conn.topic}' at "
                    f"t={t} ns ({exc}); the bag may be truncated or corrupt"
                ) from exc
            yield conn, int(t), msg

    def raw_messages(self, connections) -> Iterator[tuple[Any, int, bytes]]:
        """Yield ``(connection, bag time ns, raw bytes)``; read errors become InputError.

        A ROS1 bag of uncompressed chunks is read message by message with positioned reads
        (``bag_index.ros1_raw_messages``: the same messages in the same order, without reading the
        chunks' other messages, e.g. the point clouds of a pass over the camera); any other
        through rosbags.
        """
        connections = list(connections)
        if not self.is_ros2 and connections:
            try:
                fast = ros1_raw_messages(self, connections, f"bag {self.name}")
            except NotReferencable:
                pass
            else:
                yield from fast
                return
        it = self.reader.messages(connections=connections)
        while True:
            try:
                item = next(it)
            except StopIteration:
                return
            except _corrupt_errors() as exc:
                raise InputError(
                    f"bag {self.name}: reading messages failed ({type(exc).__name__}: {exc}); "
                    "the bag may be truncated or corrupt"
                ) from exc
            yield item


@contextlib.contextmanager
def open_bag(
    path: str | Path | Sequence[str | Path],
    default_typestore: str | None = "ros2_humble",
    source: str = "bag",
) -> Iterator[Bag]:
    """Open a recording with rosbags' AnyReader.

    Args:
        path: a ROS1 ``.bag`` file, a list of split ROS1 files, a ROS2 bag folder or ``.mcap``/``.db3``.
        default_typestore: rosbags typestore used when a ROS2 bag carries no message definitions.
        source: names the configuration entry in error messages.

    Raises:
        InputError: the path is missing or is not a readable bag.
    """
    from rosbags.highlevel import AnyReader

    paths = bag_paths(path, source)
    # only ROS2 bags may lack definitions; building a typestore costs a fraction of a second
    is_ros2 = any(p.suffix != ".bag" for p in paths)
    store = get_default_typestore(default_typestore) if default_typestore and is_ros2 else None
    try:
        reader = AnyReader(paths, default_typestore=store)
        reader.open()
    except _corrupt_errors() as exc:
        names = ", ".join(map(str, paths))
        if "no type definitions" in str(exc):
            raise InputError(
                f"{source}: ROS2 bag {names} carries no message definitions; set default_typestore "
                "(a rosbags typestore such as ros2_humble) in the stage's params"
            ) from exc
        raise InputError(
            f"{source}: {names} cannot be read as a ROS bag ({exc}); it may be truncated, corrupt or not a bag"
        ) from exc
    try:
        yield Bag(reader, paths, default_typestore)
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def header_stamp_ns(msg) -> int:
    """A message header's stamp as int64 ns (ROS1 and ROS2 time fields alike)."""
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def odometry_positions(bag: Bag, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """Header stamps (N,) and positions (N, 3) of a nav_msgs/Odometry topic (for distance selection)."""
    conns = bag.require_topic(topic, ["nav_msgs/msg/Odometry"], "odometry topic")
    stamps, pos = [], []
    for _, _, msg in bag.messages(conns):
        p = msg.pose.pose.position
        stamps.append(header_stamp_ns(msg))
        pos.append((p.x, p.y, p.z))
    order = np.argsort(np.asarray(stamps, np.int64), kind="stable")
    return np.asarray(stamps, np.int64)[order], np.asarray(pos, float).reshape(-1, 3)[order]


def ros1_typestore():
    """rosbags' ROS1 Noetic typestore plus ``tf2_msgs/TFMessage`` (absent from rosbags' Noetic store).

    For writing ROS1 bags (the simulator, tests) with the message types a recorder writes.
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    if "tf2_msgs/msg/TFMessage" not in store.types:
        store.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
    return store


# --- the bag entries of `dataset.bags` (read by the stages that open a bag: extract, poses) ------


@dataclass
class BagEntry:
    """Schema of one entry of ``dataset.bags`` (conf/dataset/)."""

    # a string or a list of strings: OmegaConf has no union of the two, hence Any (validate checks)
    path: Any
    """A ROS1 .bag, a ROS2 bag folder (or .mcap/.db3), or a list of split ROS1 .bag files."""
    site: str
    """Training site the drive belongs to."""
    overrides: dict[str, Any] | None = None
    """Overrides of the `sensors` section for this bag (any of its keys)."""
    poses: dict[str, Any] | None = None
    """Overrides of the `poses` section for this bag (any of its keys)."""

    def validate(self) -> None:
        ok = isinstance(self.path, str) or (
            isinstance(self.path, list) and self.path and all(isinstance(p, str) for p in self.path)
        )
        if not ok:
            raise ConfigError(
                f"bag 'path' must be a string or a list of strings; got {self.path!r}"
            )


def bag_entry(params, bag_id: str) -> BagEntry:
    """The bag entry ``dataset.bags.<id>``.

    Raises:
        ConfigError: the id is not configured (lists the configured ids) or the entry is malformed.
    """
    bags = OmegaConf.select(params, "dataset.bags")
    if not isinstance(bags, DictConfig):
        raise ConfigError("params key 'dataset.bags' not found or not a mapping of bag ids")
    if bag_id not in bags:
        raise ConfigError(
            f"bag id '{bag_id}' is not configured; dataset.bags has: {', '.join(map(str, bags)) or '(none)'}"
        )
    return to_schema(bags[bag_id], BagEntry, f"dataset.bags.{bag_id}")


def bag_config(params, bag_id: str) -> tuple[BagEntry, SensorsConfig, Any]:
    """The bag entry ``dataset.bags.<id>``, its sensors (overrides merged) and the raw params.

    Raises:
        ConfigError: the id is not configured (lists the configured ids) or a section is malformed.
    """
    entry = bag_entry(params, bag_id)
    sensors = select(params, "sensors")
    if entry.overrides:
        sensors = OmegaConf.merge(sensors, entry.overrides)
    return entry, to_schema(sensors, SensorsConfig, "sensors"), params
