"""The package's shape: layers that run one way, a new stage that is one module + one schema + one line,
and a default recipe file that is the stages' own defaults."""
from __future__ import annotations

import os
import pkgutil
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import yaml

import deformgrasp

REPO = Path(__file__).resolve().parent.parent
LAYERS = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"][0]["layers"]


def _modules(package: str) -> list[str]:
    mod = __import__(f"deformgrasp.{package}", fromlist=["_"])
    names = [mod.__name__]
    if hasattr(mod, "__path__"):
        names += [m.name for m in pkgutil.walk_packages(mod.__path__, mod.__name__ + ".")]
    return sorted(names)


@pytest.mark.parametrize("depth", range(len(LAYERS)))
def test_each_layer_imports_alone_in_a_fresh_interpreter_and_loads_nothing_above_it(depth):
    """Lowest layer first: importing a layer's modules (each first in its own process would be the
    strictest, this is one process per layer) must not fail on a cycle, nor load a higher layer."""
    order = list(reversed(LAYERS))
    here = [p.strip() for p in order[depth].split("|")]
    above = [p.strip() for layer in order[depth + 1:] for p in layer.split("|")]
    # siblings on one line may not import each other either
    code = "\n".join([
        "import importlib, sys",
        f"for name in {[m for p in here for m in _modules(p)]!r}:",
        "    importlib.import_module(name)",
        f"bad = sorted(m for m in sys.modules for p in {above!r} if m == 'deformgrasp.' + p or m.startswith('deformgrasp.' + p + '.'))",
        "assert not bad, f'importing the layer loaded higher layers: {bad}'",
    ])
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]


def test_every_module_belongs_to_a_layer():
    top = {m.name for m in pkgutil.iter_modules(deformgrasp.__path__)}
    listed = {p.strip() for layer in LAYERS for p in layer.split("|")}
    assert top - {"py"} == listed, f"modules outside the layers: {sorted(top - listed)}; listed but missing: {sorted(listed - top)}"


def test_default_recipe_file_is_the_stages_defaults():
    """data_manifest.yaml is the built-in default recipe written out (`deformgrasp recipe --out`), so a
    changed Params default cannot leave the file behind."""
    from deformgrasp.app.recipe import load_recipe, recipe_yaml

    text = (REPO / "data_manifest.yaml").read_text()
    assert text == recipe_yaml(), "data_manifest.yaml is stale: run `deformgrasp recipe --out data_manifest.yaml`"
    assert load_recipe(REPO / "data_manifest.yaml").model_dump(mode="json") == load_recipe().model_dump(mode="json")
    assert yaml.safe_load(text)["stages"].keys() == load_recipe().stages.model_dump().keys()


THROWAWAY_STAGE = '''"""`face_count`: a throwaway stage for the layout test: the watertight mesh's face count."""
from pydantic import Field

from .base import ObjectInput, Params, Stage


class FaceCountParams(Params):
    times: int = Field(1, ge=1, description="a factor, to show parameters reach the stage")


def face_count(obj: ObjectInput, params: FaceCountParams) -> list[dict]:
    return [dict(object_id=obj.object_id, faces=params.times * len(obj.row("meshes")["faces"]))]


STAGE = Stage(name="face_count", table="face_counts", reads=("meshes",), params=FaceCountParams,
              process=face_count, doc="faces of the watertight mesh")
'''

THROWAWAY_SCHEMA = '''"""`face_counts`: one row per object (the layout test's throwaway table)."""
from .arrow import i64, string
from .table import TableSchema, column

SCHEMA = TableSchema(name="face_counts", version=1, doc="faces of each object's watertight mesh",
                     columns=[column("object_id", string, "the object"),
                              column("faces", i64, "face count times the stage's factor")])
'''


@pytest.mark.slow
def test_a_new_stage_is_one_stage_module_one_schema_module_and_one_registry_line(tmp_path):
    """Copy the package, add exactly those three things, and run the new stage through the CLI: the
    recipe, the engine, finalize and validate must need nothing else."""
    pkg = tmp_path / "src" / "deformgrasp"
    shutil.copytree(REPO / "deformgrasp", pkg, ignore=shutil.ignore_patterns("__pycache__"))
    (pkg / "stages" / "face_count.py").write_text(THROWAWAY_STAGE)
    (pkg / "schemas" / "face_counts.py").write_text(THROWAWAY_SCHEMA)
    reg = pkg / "stages" / "__init__.py"
    text = reg.read_text()
    assert text.count("REGISTRY: list[Stage] = [") == 1
    reg.write_text(text.replace("REGISTRY: list[Stage] = [", "from . import face_count\n\nREGISTRY: list[Stage] = [")
                   .replace("    watertight.STAGE,\n", "    watertight.STAGE,\n    face_count.STAGE,\n"))
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "src")}
    out = tmp_path / "ds"
    cli = [sys.executable, "-m", "deformgrasp.app.cli"]
    r = subprocess.run([*cli, "run", "--out", str(out), "--limit", "2", "--stages", "ingest,watertight,face_count",
                        "--set", "face_count.times=3"], capture_output=True, text=True, env=env, cwd=tmp_path,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    v = subprocess.run([*cli, "validate", "--out", str(out)], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert v.returncode == 0, v.stdout + v.stderr
    import pyarrow.parquet as pq

    counts = pq.read_table(out / "face_counts").to_pylist()
    meshes = {r["object_id"]: len(r["faces"]) for r in pq.read_table(out / "meshes").to_pylist()}
    assert len(counts) == 2 and all(c["faces"] == 3 * meshes[c["object_id"]] for c in counts)
