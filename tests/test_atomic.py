from __future__ import annotations

import pytest

from terrainrisk.core.atomic import atomic_dir, atomic_file, atomic_path


def test_atomic_dir_replaces_only_on_success(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "old.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_dir(target) as tmp:
        (tmp / "half.txt").write_text("half")
        raise RuntimeError("boom")
    assert (target / "old.txt").read_text() == "old"
    assert not (target / "half.txt").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no temporary left behind
    with atomic_dir(target) as tmp:
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in target.iterdir()) == ["new.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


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
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin", "b.bag"]
