"""Architecture checks: every stage's import closure is covered by its dvc.yaml deps, and the
library's layers only import downwards.

Both read the source with ``ast`` (nothing is imported), following every ``terrainrisk.*`` and
``stages.*`` import, including ``from pkg import submodule`` and imports inside functions. Importing
``a.b.c`` runs ``a/__init__.py`` and ``a/b/__init__.py`` too, so those files are in the closure.
"""

from __future__ import annotations

import ast
import re
from functools import cache
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PACKAGES = {"terrainrisk": SRC, "stages": ROOT}  # top-level project package -> folder holding it

# The library's layers, lowest first: a module may import its own layer and those below it.
LAYERS = ["core", "io", "terrain", "learn", "eval"]
# sim renders synthetic drives: above io, beside terrain; it may import only core and io.
SIM_MAY_IMPORT = {"core", "io", "sim"}


def module_file(name: str) -> Path | None:
    """The source file of a project module or package, or None for anything else."""
    parts = name.split(".")
    base = PACKAGES.get(parts[0])
    if base is None:
        return None
    path = base.joinpath(*parts)
    if (path / "__init__.py").is_file():
        return path / "__init__.py"
    if path.with_suffix(".py").is_file():
        return path.with_suffix(".py")
    return None


def module_name(path: Path) -> str:
    base = SRC if path.is_relative_to(SRC) else ROOT
    parts = list(path.relative_to(base).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@cache
def imports_of(path: Path) -> frozenset[str]:
    """Project modules (and packages) that the file at ``path`` imports, anywhere in it."""
    tree = ast.parse(path.read_text(), filename=str(path))
    this = module_name(path)
    package = this if path.name == "__init__.py" else this.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            # `from pkg import name`: name is a submodule when such a file exists
            names = [base] + [f"{base}.{a.name}" for a in node.names if a.name != "*"]
        else:
            continue
        for name in names:
            parts = name.split(".")
            # importing a.b.c runs the packages a and a.b as well
            for i in range(1, len(parts) + 1):
                prefix = ".".join(parts[:i])
                if module_file(prefix) is not None:
                    found.add(prefix)
    return frozenset(found)


def closure(path: Path) -> set[Path]:
    """Every project source file that running ``path`` as a module executes."""
    seen: set[Path] = set()
    todo = [path]
    # `python -m stages.x` runs the parent packages first
    parts = module_name(path).split(".")
    todo += [module_file(".".join(parts[:i])) for i in range(1, len(parts))]
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.add(p)
        todo.extend(module_file(m) for m in imports_of(p))
    return seen


def dvc_stages() -> dict[str, dict]:
    """Stage name -> {"cmd", "deps"} for every stage of dvc.yaml (foreach/do and matrix too)."""
    doc = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    out = {}
    for name, stage in doc["stages"].items():
        body = stage.get("do", stage)
        out[name] = {"cmd": body["cmd"], "deps": [str(d) for d in body.get("deps", [])]}
    return out


def stage_module(cmd: str) -> str:
    m = re.search(r"-m\s+(stages\.\w+)", cmd)
    assert m, f"stage command does not run `python -m stages.<name>`: {cmd}"
    return m.group(1)


def covered(rel: str, deps: list[str]) -> bool:
    return any(rel == d or rel.startswith(d.rstrip("/") + "/") for d in deps)


STAGES = dvc_stages()


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_stage_deps_cover_import_closure(stage: str) -> None:
    spec = STAGES[stage]
    entry = module_file(stage_module(spec["cmd"]))
    assert entry is not None, f"stage {stage}: no source file for {stage_module(spec['cmd'])}"
    files = sorted(p.relative_to(ROOT).as_posix() for p in closure(entry))
    missing = [f for f in files if not covered(f, spec["deps"])]
    assert not missing, (
        f"stage {stage!r}: dvc.yaml deps do not cover {', '.join(missing)} "
        f"(imported by {stage_module(spec['cmd'])}); add the file or its layer folder to its deps"
    )


def test_closure_follows_submodule_and_function_imports() -> None:
    """The closure sees `from terrainrisk.learn import risk` inside a function (stages.evaluate)."""
    files = {p.relative_to(ROOT).as_posix() for p in closure(ROOT / "stages" / "evaluate.py")}
    assert "src/terrainrisk/learn/risk.py" in files
    assert "src/terrainrisk/learn/model.py" in files  # through risk
    assert "src/terrainrisk/__init__.py" in files and "stages/_cli.py" in files


def layer_of(name: str) -> str:
    """core / io / terrain / learn / eval / sim for library modules; "app" for the rest."""
    parts = name.split(".")
    if parts[0] == "terrainrisk" and len(parts) > 1 and parts[1] in [*LAYERS, "sim"]:
        return parts[1]
    return "app"  # terrainrisk (the package itself), terrainrisk.cli


def library_modules() -> list[Path]:
    return sorted((SRC / "terrainrisk").rglob("*.py"))


def test_every_library_module_is_in_a_layer() -> None:
    loose = [
        p.relative_to(ROOT).as_posix()
        for p in library_modules()
        if layer_of(module_name(p)) == "app" and p.name not in ("__init__.py", "cli.py")
    ]
    assert not loose, f"modules outside a layer folder: {loose}"


def test_layers_import_downwards_only() -> None:
    bad = []
    for path in library_modules():
        src = module_name(path)
        src_layer = layer_of(src)
        for dst in sorted(imports_of(path)):
            if dst.startswith("stages"):
                bad.append(f"{src} imports {dst} (the library never imports stages)")
                continue
            if dst == "terrainrisk" or src_layer == "app":
                continue
            dst_layer = layer_of(dst)
            if src_layer == "sim":
                ok = dst_layer in SIM_MAY_IMPORT
            elif dst_layer in ("sim", "app"):
                ok = False
            else:
                ok = LAYERS.index(dst_layer) <= LAYERS.index(src_layer)
            if not ok:
                bad.append(f"{src} ({src_layer}) imports {dst} ({dst_layer})")
    assert not bad, "imports against the layer order core < io < terrain < learn < eval:\n" + (
        "\n".join(bad)
    )


def test_stages_do_not_import_each_other() -> None:
    bad = []
    for path in sorted((ROOT / "stages").glob("*.py")):
        src = module_name(path)
        for dst in sorted(imports_of(path)):
            if not dst.startswith("stages.") or dst == "stages._cli" or dst == src:
                continue
            bad.append(f"{src} imports {dst}")
    assert not bad, "stages import each other (only stages._cli is shared):\n" + "\n".join(bad)


def test_benches_use_the_library_not_the_stages() -> None:
    bad = [
        f"{p.relative_to(ROOT).as_posix()} imports {dst}"
        for p in sorted((ROOT / "bench").glob("*.py"))
        for dst in sorted(imports_of(p))
        if dst == "stages" or dst.startswith("stages.")
    ]
    assert not bad, "benches import stages (call the library instead):\n" + "\n".join(bad)
