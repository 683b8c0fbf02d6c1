"""Outputs written completely or not at all, and never over something that is not ours.

Rules (README "Outputs"):

- A folder output is written into a temporary folder beside it, ``.<name>.tmp-<pid>``, which
  replaces the target in one step (an atomic exchange where the kernel has one, else two renames).
- Every folder output carries a marker file, ``.terrainrisk-output.json``, naming the stage that
  wrote it. An existing target is replaced only when it is empty or carries the marker of the same
  stage (``owner``); anything else (a file, a folder of a user's data, another stage's output) is
  refused with an :class:`OutputError` naming the path, unless the policy says ``force``.
- Temporary names match ``.*.tmp-*`` / ``.*.old-*`` (git-ignored); the ones left beside the same
  target by a killed run (their process is gone) are removed when a new run starts.
- Temporary folders and files are created with the process umask (0755/0644 as usual), not the
  0700/0600 of ``tempfile``.

The owner and the ``force`` flag come from :func:`output_policy`, which each entry point (the
stages' ``run_main``, ``terrainrisk predict``) sets once; library code only calls ``atomic_dir``.
"""

from __future__ import annotations

import contextlib
import contextvars
import ctypes
import errno
import functools
import json
import os
import re
import shutil
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from terrainrisk.core.errors import TerrainRiskError

MARKER = ".terrainrisk-output.json"
DVC_GITIGNORE = ".gitignore"
"""DVC writes one beside the cached outputs inside a stage's folder (eval/<x>/, reports/, a
model's live/plots/): it is git's business, not data, so it neither makes a folder foreign nor
gets lost when the folder is replaced (see :func:`_carry_gitignores`)."""
"""The marker file every folder output carries: ``{"stage": <owner>}``."""


class OutputError(TerrainRiskError):
    """An output path that cannot or must not be written (exists and is not ours, unwritable)."""


@dataclass(frozen=True)
class Policy:
    owner: str = "terrainrisk"
    force: bool = False


_POLICY: contextvars.ContextVar[Policy | None] = contextvars.ContextVar(
    "output_policy", default=None
)


def current_policy() -> Policy:
    """The owner and force flag outputs are written with now (default owner 'terrainrisk')."""
    return _POLICY.get() or Policy()


@contextlib.contextmanager
def output_policy(owner: str, force: bool = False) -> Iterator[Policy]:
    """Within the block, outputs are written (and may replace earlier outputs) as ``owner``."""
    token = _POLICY.set(Policy(owner, force))
    try:
        yield current_policy()
    finally:
        _POLICY.reset(token)


def set_force(force: bool) -> None:
    """Set the ``force`` flag of the current policy (a stage's ``--force``)."""
    _POLICY.set(Policy(current_policy().owner, force))


def read_marker(folder: Path) -> str | None:
    """The stage named by ``folder``'s marker, or None (no marker or unreadable)."""
    try:
        doc = json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return None
    stage = doc.get("stage") if isinstance(doc, dict) else None
    return stage if isinstance(stage, str) else None


def write_marker(folder: Path, owner: str | None = None) -> None:
    """Write the marker (deterministic content: DVC hashes the folder)."""
    owner = owner or current_policy().owner
    (folder / MARKER).write_text(json.dumps({"stage": owner}) + "\n")


def check_output(
    target: str | Path,
    inputs: Iterable[str | Path] = (),
    owned: Iterable[str] | None = None,
) -> None:  # noqa: C901
    """Raise OutputError unless ``target`` may be written (replaced) by the current owner.

    Args:
        inputs: paths the run reads; a target that is one of them or holds one is refused.
        owned: for a folder whose foreign entries are kept (the train stage's model folder), the
            entry names that are replaced; the folder itself needs a marker only when one of them
            exists.
    """
    target = Path(target)
    policy = current_policy()
    hint = "choose a new or empty folder" + (", or pass --force" if not policy.force else "")
    if target.exists() or target.is_symlink():
        res = target.resolve()
        for p in inputs:
            p = Path(p)
            if p.exists() and (p.resolve() == res or res in p.resolve().parents):
                raise OutputError(f"output {target} holds the input {p}; choose another output")
    if target.is_symlink() or (target.exists() and not target.is_dir()):
        raise OutputError(f"output {target} exists and is not a folder; {hint}")
    if not target.exists():
        _check_parent(target)
        return
    if policy.force:
        return
    stage = read_marker(target)
    if stage == policy.owner:
        return
    try:
        entries = [e.name for e in target.iterdir()]
    except OSError as exc:
        raise OutputError(f"output folder {target} cannot be read: {exc.strerror}") from exc
    if owned is not None:
        owned = set(owned)
        if stage is None and not any(e in owned for e in entries):
            return
    elif not [e for e in entries if e != MARKER and not _only_gitignores(target / e)]:
        return
    what = f"an output of stage '{stage}'" if stage else f"not an earlier '{policy.owner}' output"
    raise OutputError(f"output folder {target} exists and is {what} (no {MARKER} naming "
                      f"'{policy.owner}'); it would be replaced: {hint}")  # fmt: skip


def _check_parent(target: Path) -> None:
    for parent in (target.parent, *target.parent.parents):
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"output {target}: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise OutputError(f"output {target}: folder {parent} is not writable")
            return


def _mkparent(target: Path) -> None:
    _check_parent(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(
            f"output {target}: cannot create {target.parent}: {exc.strerror}"
        ) from exc


_TMP_RE = re.compile(r"\.(?:tmp|old)-(\d+)$")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def stale_temps(target: Path) -> list[Path]:
    """Temporary paths beside ``target`` left by runs that are gone (and pre-0.x random names)."""
    prefix = f".{target.name}."
    found = []
    try:
        entries = list(target.parent.iterdir())
    except OSError:
        return []
    for p in entries:
        name = p.name
        if not name.startswith(prefix):
            continue
        rest = name[len(prefix) - 1 :]
        m = _TMP_RE.fullmatch(rest)
        if m and not _alive(int(m.group(1))) or not m and name.endswith(".tmp") and "/" not in rest:
            found.append(p)
    return found


def clean_stale(target: Path, owned: Iterable[str] | None = None) -> None:
    """Remove the stale temporary paths of ``target``; with ``owned``, first move back into the
    target the foreign entries a killed swap had already carried into its temporary folder."""
    for p in stale_temps(target):
        if owned is not None and p.is_dir() and not p.is_symlink() and target.is_dir():
            owned_set = set(owned) | {MARKER}
            for e in list(p.iterdir()):
                if e.name not in owned_set and not (target / e.name).exists():
                    os.replace(e, target / e.name)
        _remove(p)


def _tmp_name(target: Path, kind: str = "tmp") -> Path:
    return target.parent / f".{target.name}.{kind}-{os.getpid()}"


def _fresh_tmpdir(target: Path) -> Path:
    """This process's empty temporary folder beside ``target`` (a leftover of it removed)."""
    tmp = _tmp_name(target)
    _remove(tmp)
    try:
        tmp.mkdir()
    except OSError as exc:
        raise OutputError(f"output {target}: cannot create {tmp}: {exc.strerror}") from exc
    return tmp


@contextlib.contextmanager
def atomic_dir(
    target: str | Path,
    owned: Iterable[str] | None = None,
    inputs: Iterable[str | Path] = (),
    guarded: Iterable[str] | None = None,
) -> Iterator[Path]:
    """Yield a temporary directory beside ``target``; on success it replaces ``target``.

    The temporary directory gets the marker of the current owner. ``target`` is checked
    (:func:`check_output`) before and again just before the swap. On any exception the
    temporary directory is removed and ``target`` is left as it was.

    Args:
        owned: keep the foreign entries of an existing ``target``: every entry whose name is not
            in ``owned`` is carried into the new folder before the swap (checkpoints, DVC's
            .gitignore, a user's notes).
        guarded: with ``owned``, the entries whose presence in a target without the marker
            refuses it (default: all of ``owned``).
    """
    target = Path(target)
    owned = None if owned is None else frozenset(owned)
    guard = owned if guarded is None else frozenset(guarded)
    check_output(target, inputs, guard)
    _mkparent(target)
    clean_stale(target, owned)
    tmp = _fresh_tmpdir(target)
    try:
        write_marker(tmp)
        yield tmp
        check_output(target, inputs, guard)
        if owned is not None and target.is_dir():
            for e in list(target.iterdir()):
                if e.name not in owned and e.name != MARKER and not (tmp / e.name).exists():
                    os.replace(e, tmp / e.name)
        _carry_gitignores(target, tmp)
        _swap(tmp, target)
    except BaseException:
        _remove(tmp)
        raise


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


@functools.cache
def _renameat2():
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2  # the process's libc (glibc >= 2.28)
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    return fn


def _exchange(a: Path, b: Path) -> bool:
    """Atomically exchange two paths (Linux renameat2); False where that is not available."""
    fn = _renameat2()
    if fn is None:
        return False
    rc = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _only_gitignores(path: Path) -> bool:
    """DVC's .gitignore, or a folder holding nothing but them (left where DVC removed outputs)."""
    if path.is_symlink() or not path.is_dir():
        return path.name == DVC_GITIGNORE and path.is_file() and not path.is_symlink()
    entries = list(path.iterdir())
    return bool(entries) and all(_only_gitignores(e) for e in entries)


def _carry_gitignores(target: Path, tmp: Path) -> None:
    """Copy DVC's .gitignore files of the old ``target`` into the new tree where it has none of
    its own (otherwise git would see the cached outputs beside them as new files)."""
    if not target.is_dir():
        return
    for old in target.rglob(DVC_GITIGNORE):
        new = tmp / old.relative_to(target)
        if not new.exists():
            new.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(old, new)


def _swap(tmp: Path, target: Path) -> None:
    """Put ``tmp`` at ``target``; an existing ``target`` ends at ``tmp`` and is removed."""
    if not (target.exists() or target.is_symlink()):
        os.replace(tmp, target)
        return
    if _exchange(tmp, target):
        _remove(tmp)
        return
    old = _tmp_name(target, "old")
    _remove(old)
    os.replace(target, old)
    os.replace(tmp, target)
    _remove(old)


@contextlib.contextmanager
def atomic_file(target: str | Path, mode: str = "wb") -> Iterator:
    """Open a temporary file beside ``target`` for writing; rename it onto ``target`` on success.

    A folder at ``target`` is refused (OutputError).
    """
    target = Path(target)
    _check_file_target(target)
    _mkparent(target)
    clean_stale(target)
    name = _tmp_name(target)
    _remove(name)
    try:
        fd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except OSError as exc:
        raise OutputError(f"output {target}: cannot create {name}: {exc.strerror}") from exc
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
        os.replace(name, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(name)
        raise


def _check_file_target(target: Path) -> None:
    if target.is_dir() and not target.is_symlink():
        stage = read_marker(target)
        if not (stage == current_policy().owner or current_policy().force):
            raise OutputError(f"output file {target} exists as a folder; choose another path")


def atomic_path(target: str | Path) -> contextlib.AbstractContextManager[Path]:
    """Yield a temporary *path* (file not created) beside ``target``; renamed onto it on success.

    For writers that insist on opening the path themselves (rosbags' Writer, OpenCV, torch.save).
    A folder written there (a ROS2 bag) gets the marker; an existing folder at ``target`` is
    replaced only when it carries the current owner's marker.
    """
    return _atomic_path(Path(target))


@contextlib.contextmanager
def _atomic_path(target: Path) -> Iterator[Path]:
    _check_file_target(target)
    _mkparent(target)
    clean_stale(target)
    tmpdir = _fresh_tmpdir(target)
    tmp = tmpdir / target.name
    try:
        yield tmp
        _check_file_target(target)
        if tmp.is_dir():
            write_marker(tmp)
        if target.is_dir() and not target.is_symlink():
            _swap_path(tmp, target)
        else:
            os.replace(tmp, target)
    finally:
        _remove(tmpdir)


def _swap_path(tmp: Path, target: Path) -> None:
    if tmp.is_dir() and _exchange(tmp, target):
        return  # the old folder is now at tmp, removed with tmpdir
    shutil.rmtree(target)
    os.replace(tmp, target)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()
