"""A corpus of bad inputs (issue 18): each is refused with exit status 2 and one line on stderr
that names the file or key, without a traceback, and nothing is left behind (no output, no
temporary folder; an existing folder that is not the stage's output is untouched).

The stages run in this process through ``run_main`` (the same error boundary as a process);
``tools/compose_params.py`` and one stage also run as processes.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from real_fixtures import real_fixture
from tinybags import DriveSpec, params_for, write_drive

from stages import extract, labels, poses, train
from stages._cli import run_main
from terrainrisk.io.pcd import LIO_SAM_FIELDS

ROOT = Path(__file__).resolve().parent.parent


def refused(main, argv, capsys, names: str, out: Path | None = None) -> str:
    """Run a stage's main: exit 2, one error line naming ``names``, no traceback, nothing left."""
    parent = out.parent if out is not None else None
    before = (
        sorted(p.name for p in parent.iterdir()) if parent is not None and parent.is_dir() else None
    )
    capsys.readouterr()
    code = run_main(main, [str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, err
    assert names in lines[0], (names, lines[0])
    if parent is not None and before is not None:
        assert sorted(p.name for p in parent.iterdir()) == before  # no output, no temporary
    return lines[0]


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    bag = write_drive(tmp / "tiny.bag", DriveSpec(points=8))
    params = params_for(str(bag), tmp)
    assert run_main(extract.main, ["--params", str(params), "--bag-id", "tiny", "--out",
                                   str(tmp / "ext")]) == 0  # fmt: skip
    return tmp, params


# --- outputs ------------------------------------------------------------------------------------


def test_extract_refuses_a_folder_that_is_not_its_output(drive, capsys):
    tmp, params = drive
    victim = tmp / "victim"
    victim.mkdir()
    shutil.copy(tmp / "tiny.bag", victim / "tiny.bag")
    (victim / "notes.txt").write_text("my notes")
    msg = refused(extract.main, ["--params", params, "--bag-id", "tiny", "--out", victim],
                  capsys, str(victim), out=victim)  # fmt: skip
    assert "is not an earlier 'extract' output" in msg and "--force" in msg
    assert sorted(p.name for p in victim.iterdir()) == ["notes.txt", "tiny.bag"]
    assert (victim / "notes.txt").read_text() == "my notes"
    # a file as --out
    f = tmp / "a_file"
    f.write_text("x")
    refused(extract.main, ["--params", params, "--bag-id", "tiny", "--out", f], capsys,
            "exists and is not a folder", out=f)  # fmt: skip
    assert f.read_text() == "x"
    # a folder that holds the input bag
    refused(extract.main, ["--params", params, "--bag-id", "tiny", "--out", tmp], capsys,
            "not an earlier 'extract' output")  # fmt: skip
    # another stage's output
    refused(poses.main, ["--params", params, "--bag-id", "tiny", "--extracted", tmp / "ext",
                         "--out", tmp / "ext"], capsys, "holds the input")  # fmt: skip


def test_an_earlier_output_of_the_same_stage_is_replaced(drive):
    tmp, params = drive
    argv = ["--params", str(params), "--bag-id", "tiny", "--out", str(tmp / "ext")]
    assert run_main(extract.main, argv) == 0
    assert not [p for p in tmp.iterdir() if ".tmp" in p.name]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_unwritable_output_folder(drive, capsys, tmp_path):
    _, params = drive
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        refused(extract.main, ["--params", params, "--bag-id", "tiny", "--out", ro / "x"],
                capsys, "is not writable")  # fmt: skip
    finally:
        ro.chmod(0o755)


# --- ids ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", ["../evil", "$(touch PWNED)", "a b", "-rf"])
def test_hostile_bag_id_on_the_command_line(drive, capsys, bad, tmp_path, monkeypatch):
    _, params = drive
    monkeypatch.chdir(tmp_path)
    refused(extract.main, ["--params", params, f"--bag-id={bad}", "--out", tmp_path / "o"],
            capsys, "--bag-id")  # fmt: skip
    assert list(tmp_path.iterdir()) == []


def test_hostile_id_in_params(drive, capsys, tmp_path, monkeypatch):
    from omegaconf import OmegaConf

    tmp, _ = drive
    monkeypatch.chdir(tmp_path)
    bad = params_for(str(tmp / "tiny.bag"), tmp_path)
    cfg = OmegaConf.load(bad)
    cfg.dataset.bags["$(touch PWNED)"] = cfg.dataset.bags.tiny
    OmegaConf.save(cfg, bad)
    refused(extract.main, ["--params", bad, "--bag-id", "tiny", "--out", tmp_path / "o"], capsys,
            "key of 'dataset.bags'")  # fmt: skip
    cfg.dataset.bags.tiny.site = "../evil"
    del cfg.dataset.bags["$(touch PWNED)"]
    OmegaConf.save(cfg, bad)
    refused(extract.main, ["--params", bad, "--bag-id", "tiny", "--out", tmp_path / "o"], capsys,
            "'dataset.bags.tiny.site'")  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.yaml"]


# --- bags that are not bags (../shared/fixtures/real/bags/) -------------------------------------


@pytest.mark.parametrize("name", ["empty-file.bag", "not-a-bag.bag", "no-messages.bag"])
def test_real_files_that_are_not_usable_bags(drive, capsys, tmp_path, name):
    path = real_fixture(f"bags/{name}")
    params = params_for(str(path), tmp_path)
    refused(extract.main, ["--params", params, "--bag-id", "tiny", "--out", tmp_path / "o"],
            capsys, name, out=tmp_path / "o")  # fmt: skip


# --- pose files ---------------------------------------------------------------------------------


def _pcd(path: Path, header: dict[str, str], body: bytes) -> Path:
    lines = ["VERSION 0.7"] + [f"{k} {v}" for k, v in header.items()]
    path.write_bytes(("\n".join(lines) + "\n").encode() + body)
    return path


def _lio(path: Path, n: int = 3, time_size: int = 8, nan_at: int | None = None) -> Path:
    tt = "<f8" if time_size == 8 else "<f4"
    dt = np.dtype([(f, "<f4") for f in LIO_SAM_FIELDS[:-1]] + [("time", tt)])
    rec = np.zeros(n, dt)
    rec["time"] = 1.7e9 + np.arange(n)
    if nan_at is not None:
        rec["time"][nan_at] = np.nan
    sizes = "4 4 4 4 4 4 4 " + str(time_size)
    return _pcd(path, {"FIELDS": " ".join(LIO_SAM_FIELDS), "SIZE": sizes, "TYPE": "F " * 8,
                       "COUNT": "1 " * 8, "WIDTH": str(n), "HEIGHT": "1", "POINTS": str(n),
                       "DATA": "binary"}, rec.tobytes())  # fmt: skip


def _cases(tmp: Path) -> list[tuple[list[str], str]]:
    empty_tum = tmp / "empty_tum.txt"
    empty_tum.write_text("# timestamp tx ty tz qx qy qz qw\n\n")
    empty_kitti = tmp / "empty_kitti.txt"
    empty_kitti.write_text("")
    times = tmp / "times.txt"
    times.write_text("0.0\n")
    nan_tum = tmp / "nan_tum.txt"
    nan_tum.write_text("nan 0 0 0 0 0 0 1\n")
    big_tum = tmp / "big_tum.txt"
    big_tum.write_text("1e300 0 0 0 0 0 0 1\n")
    nan_kitti = tmp / "nan_kitti.txt"
    nan_kitti.write_text("1 0 0 nan 0 1 0 0 0 0 1 0\n")
    mismatch = _pcd(tmp / "mismatch.pcd", {"FIELDS": "x y z", "SIZE": "4 4", "TYPE": "F F F",
                                           "COUNT": "1 1 1", "POINTS": "1", "DATA": "ascii"},
                    b"1 2 3\n")  # fmt: skip
    short = _pcd(tmp / "short.pcd", {"FIELDS": " ".join(LIO_SAM_FIELDS), "SIZE": "4 " * 7 + "8",
                                     "TYPE": "F " * 8, "COUNT": "1 " * 8, "POINTS": "2",
                                     "DATA": "ascii"}, b"0 0 0 0 0 0 0 1.7e9\n0 0 0\n")  # fmt: skip
    return [
        (["poses.source.kind=tum", f"poses.source.file={empty_tum}"], f"{empty_tum} holds no data"),
        (["poses.source.kind=kitti", f"poses.source.file={empty_kitti}",
          f"poses.source.times_file={times}"], f"{empty_kitti} holds no data"),
        (["poses.source.kind=tum", f"poses.source.file={nan_tum}"], f"{nan_tum}:1: TUM timestamp"),
        (["poses.source.kind=tum", f"poses.source.file={big_tum}"], f"{big_tum}:1: TUM timestamp"),
        (["poses.source.kind=kitti", f"poses.source.file={nan_kitti}",
          f"poses.source.times_file={times}"], f"{nan_kitti}:1: KITTI pose line has a NaN"),
        (["poses.source.kind=lio_sam_pcd", f"poses.source.file={_lio(tmp / 'nan.pcd', nan_at=1)}"],
         "nan.pcd: LIO-SAM field 'time': 1 time(s) are NaN"),
        (["poses.source.kind=lio_sam_pcd", f"poses.source.file={_lio(tmp / 't4.pcd', time_size=4)}"],
         "t4.pcd: LIO-SAM field 'time' is float32 (SIZE 4); expected float64"),
        (["poses.source.kind=lio_sam_pcd", f"poses.source.file={mismatch}"],
         "mismatch.pcd: PCD header lines FIELDS, SIZE, TYPE and COUNT"),
        (["poses.source.kind=lio_sam_pcd", f"poses.source.file={short}"],
         "short.pcd: ascii PCD data row 2 has 3 values, expected 8"),
    ]  # fmt: skip


def test_bad_pose_files(drive, capsys):
    tmp, params = drive
    files = tmp / "files"
    files.mkdir()
    for overrides, names in _cases(files):
        out = tmp / "poses_out"
        refused(poses.main, ["--params", params, "--bag-id", "tiny", "--extracted", tmp / "ext",
                             "--out", out, *overrides], capsys, names, out=out)  # fmt: skip
        assert not out.exists()


# --- params -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("labels.cell_deg=1000", "labels.cell_deg"),
        ("labels.near_plane=-1", "labels.near_plane"),
        ("labels.gate_deg=-5", "labels.gate_deg"),
        ("labels.rho=.nan", "labels.rho"),
        ("labels.horizon_s=.inf", "labels.horizon_s"),
    ],
)
def test_labels_params_out_of_range(drive, capsys, override, key):
    tmp, params = drive
    out = tmp / "labels_out"
    refused(labels.main, ["--params", params, "--bag-id", "tiny", "--extracted", tmp / "ext",
                          "--poses", tmp / "p", "--clouds", tmp / "c", "--out", out, override],
            capsys, f"params '{key}'", out=out)  # fmt: skip


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("train.threads=-3", "train.threads"),
        ("train.onnx_opset=3", "train.onnx_opset"),
        ("train.export_tolerance=0", "train.export_tolerance"),
    ],
)
def test_train_params_checked_before_training(capsys, tmp_path, override, key):
    out = tmp_path / "models" / "s" / "density"
    refused(train.main, ["--params", ROOT / "params.yaml", "--site", "s", "--variant", "density",
                         "--labels", tmp_path / "labels", "--out", out, override], capsys,
            f"params '{key}'")  # fmt: skip
    assert not (tmp_path / "models").exists()


def test_hostile_site_and_variant(capsys, tmp_path):
    for flag in ("--site", "--variant"):
        argv = ["--params", ROOT / "params.yaml", "--site", "s", "--variant", "density",
                "--labels", tmp_path, "--out", tmp_path / "o"]  # fmt: skip
        argv[argv.index(flag) + 1] = "../evil"
        refused(train.main, argv, capsys, flag)
    assert list(tmp_path.iterdir()) == []


# --- compose_params -----------------------------------------------------------------------------


def _compose(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "tools/compose_params.py", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)  # fmt: skip


def _one_line(res: subprocess.CompletedProcess, names: str) -> None:
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and names in lines[0], res.stderr


def test_compose_params_refusals(tmp_path):
    for name in ("conf", "tools", ".dvc"):
        shutil.copytree(ROOT / name, tmp_path / name)
    shutil.copy(ROOT / "params.yaml", tmp_path / "params.yaml")
    before = (tmp_path / "params.yaml").read_text()
    # a misspelled top-level section
    _one_line(_compose(tmp_path, "label.rho=0.99"), "unknown top-level section 'label'")
    # a hostile bag id in conf/
    ds = tmp_path / "conf" / "dataset" / "synthetic.yaml"
    good = ds.read_text()
    ds.write_text(good.replace("arroyo_train:", "'../evil':", 1))
    _one_line(_compose(tmp_path), "key of 'dataset.bags'")
    # a YAML error
    ds.write_text(good + "\nbroken: [1\n")
    _one_line(_compose(tmp_path), "synthetic.yaml:")
    assert (tmp_path / "params.yaml").read_text() == before  # never half-written
    assert sorted(p.name for p in tmp_path.iterdir()) == [".dvc", "conf", "params.yaml", "tools"]


def test_stage_process_one_line_and_bug_line(tmp_path):
    """As processes: an expected failure is one line; an unexpected one keeps its traceback and
    says it is a bug."""
    res = subprocess.run([sys.executable, "-m", "stages.extract", "--params", str(tmp_path / "no"),
                          "--bag-id", "x", "--out", str(tmp_path / "o")], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    _one_line(res, "params file")
    from terrainrisk.core.boundary import error_boundary

    def boom():
        raise ZeroDivisionError("x")

    assert error_boundary(boom, "stage test") == 1
