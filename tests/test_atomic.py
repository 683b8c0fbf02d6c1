"""terrainrisk.core.atomic: outputs replaced whole, only over the same stage's earlier output."""

from __future__ import annotations

import os
import stat

import pytest

from terrainrisk.core.atomic import (
    MARKER,
    OutputError,
    atomic_dir,
    atomic_file,
    atomic_path,
    output_policy,
    read_marker,
)


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_atomic_dir_replaces_only_on_success(tmp_path):
    target = tmp_path / "out"
    with atomic_dir(target) as tmp:
        (tmp / "old.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_dir(target) as tmp:
        (tmp / "half.txt").write_text("half")
        raise RuntimeError("boom")
    assert (target / "old.txt").read_text() == "old"
    assert not (target / "half.txt").exists()
    assert _names(tmp_path) == ["out"]  # no temporary left behind
    with atomic_dir(target) as tmp:
        (tmp / "new.txt").write_text("new")
    assert _names(target) == [MARKER, "new.txt"]
    assert _names(tmp_path) == ["out"]


def test_a_folder_that_is_not_our_output_is_refused(tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "drive.bag").write_bytes(b"bag")
    (victim / "notes.txt").write_text("notes")
    with output_policy("extract"):
        with (
            pytest.raises(OutputError, match="victim exists and is not an earlier 'extract'"),
            atomic_dir(victim) as tmp,
        ):
            (tmp / "x").write_text("x")
        assert _names(victim) == ["drive.bag", "notes.txt"]
        assert _names(tmp_path) == ["victim"]
        # another stage's output is refused too
        with output_policy("labels"), atomic_dir(tmp_path / "labels") as tmp:
            (tmp / "masks").mkdir()
        with (
            pytest.raises(OutputError, match="an output of stage 'labels'"),
            atomic_dir(tmp_path / "labels"),
        ):
            pass
        # a file is refused as a folder output
        (tmp_path / "file").write_text("f")
        with (
            pytest.raises(OutputError, match="file exists and is not a folder"),
            atomic_dir(tmp_path / "file"),
        ):
            pass
        # an empty folder is fine, and --force replaces anything
        (tmp_path / "empty").mkdir()
        with atomic_dir(tmp_path / "empty") as tmp:
            (tmp / "a").write_text("a")
        assert read_marker(tmp_path / "empty") == "extract"
    with output_policy("extract", force=True), atomic_dir(victim) as tmp:
        (tmp / "a").write_text("a")
    assert _names(victim) == [MARKER, "a"]


def test_stale_temporaries_are_removed_and_modes_follow_the_umask(tmp_path):
    target = tmp_path / "out"
    dead = tmp_path / ".out.tmp-999999999"  # a pid that cannot exist
    dead.mkdir()
    (dead / "half").write_text("h")
    legacy = tmp_path / ".out.abc123.tmp"
    legacy.mkdir()
    other = tmp_path / ".other.tmp-999999999"
    other.mkdir()
    old = os.umask(0o022)
    try:
        with atomic_dir(target) as tmp:
            (tmp / "f").write_text("f")
        with atomic_file(tmp_path / "g.json", "w") as fh:
            fh.write("{}")
    finally:
        os.umask(old)
    assert _names(tmp_path) == [".other.tmp-999999999", "g.json", "out"]
    assert stat.S_IMODE(target.stat().st_mode) == 0o755
    assert stat.S_IMODE((tmp_path / "g.json").stat().st_mode) == 0o644


def test_owned_entries_are_replaced_and_the_others_kept(tmp_path):
    target = tmp_path / "model"
    target.mkdir()
    (target / "checkpoints").mkdir()
    (target / ".gitignore").write_text("/model.pt\n")
    owned = {"model.pt", "seeds"}
    with atomic_dir(target, owned=owned) as tmp:
        (tmp / "model.pt").write_text("1")
    assert _names(target) == [".gitignore", MARKER, "checkpoints", "model.pt"]
    with atomic_dir(target, owned=owned) as tmp:
        (tmp / "model.pt").write_text("2")
    assert (target / "model.pt").read_text() == "2"
    assert _names(target) == [".gitignore", MARKER, "checkpoints", "model.pt"]
    # model files in a folder without the marker are refused
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "model.pt").write_text("theirs")
    with pytest.raises(OutputError, match="bare exists"), atomic_dir(bare, owned=owned):
        pass


def test_atomic_file_and_path(tmp_path):
    f = tmp_path / "a.bin"
    with pytest.raises(ValueError), atomic_file(f) as fh:
        fh.write(b"x")
        raise ValueError
    assert not f.exists()
    with atomic_file(f) as fh:
        fh.write(b"abc")
    assert f.read_bytes() == b"abc"
    with atomic_path(tmp_path / "b.bag") as p:
        p.write_text("bag")
    assert (tmp_path / "b.bag").read_text() == "bag"
    assert _names(tmp_path) == ["a.bin", "b.bag"]
    (tmp_path / "d").mkdir()
    with pytest.raises(OutputError, match="exists as a folder"), atomic_file(tmp_path / "d"):
        pass


def test_dvc_gitignores_are_neither_foreign_nor_lost(tmp_path):
    """A fresh clone has eval/<x>/ holding only DVC's .gitignore (the metrics are git-tracked and
    DVC removed them before the run): the stage may write there, and the .gitignore files DVC
    keeps beside its cached outputs (also nested, as in live/plots/) survive the swap."""
    target = tmp_path / "eval_x"
    (target / "live" / "plots").mkdir(parents=True)
    (target / ".gitignore").write_text("/figures\n")
    (target / "live" / "plots" / ".gitignore").write_text("/images\n")
    with output_policy("evaluate"), atomic_dir(target) as tmp:
        (tmp / "metrics.json").write_text("{}")
        (tmp / "live" / "plots").mkdir(parents=True)
    assert (target / ".gitignore").read_text() == "/figures\n"
    assert (target / "live" / "plots" / ".gitignore").read_text() == "/images\n"
    assert read_marker(target) == "evaluate"
    # a user's file beside it still makes the folder foreign
    other = tmp_path / "notes"
    other.mkdir()
    (other / ".gitignore").write_text("x\n")
    (other / "notes.txt").write_text("mine")
    with pytest.raises(OutputError), output_policy("evaluate"), atomic_dir(other):
        pass
    assert (other / "notes.txt").read_text() == "mine"
