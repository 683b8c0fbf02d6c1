"""A stage of this tree against the same stage of another git revision, in one run.

Runs ``python -m stages.<stage>`` (clouds, labels or score on one bag; train of one site's
variant; evaluate of one model on one test set) in a reproduced workspace (``--data``: a clone
after ``make repro``, or any folder with ``params.yaml`` and ``data/``), alternately with this
tree's code and with the code of ``--rev`` (checked out into a temporary git worktree; its
``stages`` and ``src`` come first on the path; the stage runs in ``--data``), for each ``--jobs``
value of a per-bag stage, best of ``--repeats``. Prints both times, their ratio (reference / this
tree: above 1 = this tree is faster) and whether the two outputs are the same: byte-identical
files, and for train the same weights and calibration in every seed's ``model.pt`` (the files
also hold the commit, timings and, in the exports, the traced graph). Alternating the two in one
run is what keeps the ratio honest on a shared machine; the machine line says the load.

    .venv/bin/python bench/bench_against_rev.py --rev HEAD~1 --data <clone> --stage clouds \\
        --bag arroyo_train [--jobs 1,2] [--repeats 2]
    .venv/bin/python bench/bench_against_rev.py --rev HEAD~1 --data <clone> --stage train \\
        --model arroyo/density
    .venv/bin/python bench/bench_against_rev.py --rev HEAD~1 --data <clone> --stage evaluate \\
        --model arroyo/density --testset mojave

The stage reads the same inputs in both runs (``data/extracted/<bag>``, ``data/poses/<bag>`` and,
for labels and score, ``data/clouds/<bag>``; score also its truth, ``dataset.truth.<bag>``, and
``data/labels/<site>/<bag>``) with the workspace's ``params.yaml``; the outputs go to a temporary
folder. A revision whose stage reads params this tree does not know fails with its own message.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(Path(__file__).parent)]

from _machine import describe  # noqa: E402

BAG_STAGES = ("clouds", "labels", "score")
STAGES = (*BAG_STAGES, "train", "evaluate")


def stage_args(
    stage: str, data: Path, bag: str, out: Path, model: str = "", testset: str = ""
) -> list[str]:
    """The stage's command-line flags for ``bag`` (train: ``model`` as site/variant; evaluate:
    ``model`` on ``testset``) of the workspace ``data`` (as dvc.yaml's)."""
    d = data / "data"
    if stage == "train":
        site, variant = model.split("/")
        return ["--params", str(data / "params.yaml"), "--site", site, "--variant", variant,
                "--labels", str(d / "labels" / site), "--out", str(out)]  # fmt: skip
    if stage == "evaluate":
        return ["--params", str(data / "params.yaml"), "--model",
                str(data / "models" / model / "model.pt"), "--testset-id", testset,
                "--out", str(out)]  # fmt: skip
    args = ["--params", str(data / "params.yaml"), "--bag-id", bag]
    args += ["--extracted", str(d / "extracted" / bag), "--poses", str(d / "poses" / bag)]
    if stage in ("labels", "score"):
        args += ["--clouds", str(d / "clouds" / bag)]
    if stage == "score":  # the bag's truth entry (params 'dataset.truth'), as dvc.yaml reads it
        truth = yaml.safe_load((data / "params.yaml").read_text())["dataset"]["truth"][bag]
        args += ["--truth", str(data / truth["path"])]
        args += ["--labels", str(d / "labels" / truth["site"] / bag)]
    return [*args, "--out", str(out)]


def digest(folder: Path, stage: str = "") -> str:
    """One hash over every file's relative path and bytes; for train, over each ``model.pt``'s
    weights and calibration."""
    h = hashlib.sha256()
    if stage == "train":
        import torch

        for p in sorted(folder.rglob("model.pt")):
            m = torch.load(p, map_location="cpu", weights_only=False)
            h.update(str(p.relative_to(folder)).encode() + repr(m["calibration"]).encode())
            for k, v in sorted(m["state_dict"].items()):
                h.update(k.encode() + v.numpy().tobytes())
        return h.hexdigest()
    for p in sorted(q for q in folder.rglob("*") if q.is_file()):
        h.update(str(p.relative_to(folder)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def run_once(
    tree: Path, stage: str, args: list[str], jobs: int | None, out: Path, cwd: Path
) -> float:
    """One run of ``tree``'s stage in the workspace ``cwd`` (its relative paths, e.g. the bag a
    referenced scan folder reads, resolve there); ``tree``'s stages and src shadow the
    workspace's own and the installed package."""
    shutil.rmtree(out, ignore_errors=True)
    boot = (
        f"import runpy, sys; sys.path[:0] = [{str(tree)!r}, {str(tree / 'src')!r}]; "
        f"runpy.run_module('stages.{stage}', run_name='__main__', alter_sys=True)"
    )
    t0 = time.perf_counter()
    extra = [] if jobs is None else [f"{stage}.jobs={jobs}"]
    res = subprocess.run([sys.executable, "-c", boot, *args, *extra], cwd=cwd,
                         env={**os.environ, "TQDM_DISABLE": "1"}, capture_output=True, text=True)  # fmt: skip
    dt = time.perf_counter() - t0
    if res.returncode != 0:
        sys.exit(f"stages.{stage} of {tree} failed ({res.returncode}):\n{res.stderr[-3000:]}")
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", required=True, help="git revision of this repository to compare with")
    ap.add_argument("--data", required=True, type=Path, help="a reproduced workspace (a clone)")
    ap.add_argument("--stage", required=True, choices=STAGES)
    ap.add_argument("--bag", help="clouds, labels, score: bag id (a key of params 'dataset.bags')")
    ap.add_argument("--model", help="train, evaluate: site/variant (models/<site>/<variant>)")
    ap.add_argument("--testset", help="evaluate: test set id (a key of params 'dataset.testsets')")
    ap.add_argument("--jobs", default="1,2", help="comma list of a per-bag stage's jobs values")
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args()
    data = a.data.resolve()
    if a.stage in BAG_STAGES:
        need_args = {"--bag": a.bag}
        needs = ["params.yaml", f"data/extracted/{a.bag}", f"data/poses/{a.bag}"]
    elif a.stage == "train":
        need_args = {"--model": a.model}
        needs = ["params.yaml", f"data/labels/{(a.model or '/').split('/')[0]}"]
    else:
        need_args = {"--model": a.model, "--testset": a.testset}
        needs = ["params.yaml", f"models/{a.model}/model.pt", f"data/testsets/{a.testset}"]
    missing = [k for k, v in need_args.items() if not v]
    if missing or (a.model and a.model.count("/") != 1):
        sys.exit(f"--stage {a.stage} needs {', '.join(need_args)} (--model as site/variant)")
    for need in needs:
        if not (data / need).exists():
            sys.exit(f"--data {data}: no {need} (expected a workspace after make repro)")
    print(describe(), f"| load average {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory(prefix="bench_rev_") as tmp:
        tmp = Path(tmp)
        ref = tmp / "ref"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(ref), a.rev], cwd=ROOT,
                       check=True)  # fmt: skip
        try:
            # both trees' bytecode compiled first: where PYTHONDONTWRITEBYTECODE is set, a tree
            # without .pyc files would compile its modules at every start (~1-2 s here)
            for tree in (ref, ROOT):
                subprocess.run([sys.executable, "-m", "compileall", "-q", str(tree / "src"),
                                str(tree / "stages")], check=True, stdout=subprocess.DEVNULL)  # fmt: skip
            short = subprocess.run(["git", "rev-parse", "--short", a.rev], cwd=ROOT,
                                   capture_output=True, text=True).stdout.strip()  # fmt: skip
            what = {"train": f"model {a.model}", "evaluate": f"model {a.model} on {a.testset}"}
            print(
                f"stage {a.stage}, {what.get(a.stage, f'bag {a.bag}')}, reference {a.rev} ({short})"
            )
            print(
                "| jobs | reference (s) | this tree (s) | ratio | outputs |\n|---|---|---|---|---|"
            )
            jobs_list = [int(j) for j in a.jobs.split(",")] if a.stage in BAG_STAGES else [None]
            for jobs in jobs_list:
                trees = {"ref": ref, "new": ROOT}
                best = {k: float("inf") for k in trees}
                outs = {k: tmp / f"out_{k}" for k in trees}
                args = {
                    k: stage_args(a.stage, data, a.bag, outs[k], a.model, a.testset) for k in trees
                }
                for _ in range(a.repeats):
                    for key, tree in trees.items():
                        dt = run_once(tree, a.stage, args[key], jobs, outs[key], data)
                        best[key] = min(best[key], dt)
                same = digest(outs["ref"], a.stage) == digest(outs["new"], a.stage)
                print(f"| {'-' if jobs is None else jobs} | {best['ref']:.2f} | {best['new']:.2f} | "
                      f"{best['ref'] / best['new']:.2f} | {'identical' if same else 'DIFFER'} |")  # fmt: skip
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(ref)], cwd=ROOT)
    print(f"load average after: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
