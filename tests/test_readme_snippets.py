"""Every ```python block of README.md runs, in order and in one namespace, against a small dataset
made here (the README's "dataset" paths rewritten to it); and each block's imports come with the
install the README names beside it (the base install, or the extra it names in the text above)."""
from __future__ import annotations

import importlib.metadata as md
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from deformgrasp.app.recipe import load_recipe
from deformgrasp.app.wiring import run_recipe
from deformgrasp.pipeline.job import Selection

REPO = Path(__file__).resolve().parent.parent
README = (REPO / "README.md").read_text()
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
# What the snippets read: bundled-mug's meshes, renders and grasps, and a test and a validation
# split (the mug is in train, prism in validation, shape_sorter in test under the default seed).
OBJECTS = ("mug", "prism", "shape_sorter")
STAGES = ["ingest", "watertight", "render", "grasps"]
SET = ["render.num_views=2", "grasps.num_grasps=10", "grasps.num_candidates=40"]


def snippets() -> list[tuple[int, str, str]]:
    """(README line, the text above it since the previous block or heading, the code) of each
    python block."""
    out, last = [], 0
    for m in BLOCK.finditer(README):
        heading = max((h.end() for h in re.finditer(r"^#.*$", README[:m.start()], re.M)), default=0)
        out.append((README.count("\n", 0, m.start()) + 1, README[max(last, heading):m.start()], m.group(1)))
        last = m.end()
    return out


def _requirements(names: list[str]) -> set[str]:
    """Distribution names the base install (and these extras) bring."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"])
    for extra in names:
        reqs += project["optional-dependencies"].get(extra, [])
    got = set()
    for r in reqs:
        name = re.split(r"[\s<>=!~;\[]", r, maxsplit=1)[0].lower()
        if name == "deformgrasp":  # an extra that includes others
            got |= _requirements(re.findall(r"\w+", r.split("[", 1)[1]))
        got.add(name)
    return got


def test_the_readme_has_python_snippets_and_each_ones_imports_come_with_the_install_it_names():
    assert len(snippets()) >= 3
    dist_of = md.packages_distributions()
    for line, before, code in snippets():
        extras = [e for group in re.findall(r"(?:deformgrasp|\.)\[([\w,]+)\]", before) for e in group.split(",")]
        have = _requirements(extras) | {"deformgrasp"}
        for mod in re.findall(r"^\s*(?:import|from)\s+(\w+)", code, re.M) + re.findall(r";\s*import\s+(\w+)", code):
            if mod in sys.stdlib_module_names or mod == "deformgrasp":
                continue
            dists = {d.lower() for d in dist_of.get(mod, [mod])}
            assert dists & have, (f"README line {line}: `import {mod}` needs {sorted(dists)}, which "
                                  f"{'the extras ' + str(extras) if extras else 'the base install'} "
                                  "does not bring; name the extra in the text above the block")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("readme") / "dataset"
    run_recipe(out, load_recipe(overrides=SET), stages=STAGES, sel=Selection(categories=OBJECTS))
    return out


@pytest.mark.slow
def test_every_readme_python_snippet_runs_against_a_small_dataset(dataset, tmp_path):
    pytest.importorskip("datasets", reason="the README's snippets need the [hub] extra")
    pytest.importorskip("pandas", reason="the README's snippets need the [hub] extra")
    blocks = []
    for line, _, code in snippets():
        code = re.sub(r"""(["'])dataset(?=[/"'])""", lambda m: m.group(1) + str(dataset), code)
        blocks.append(f"_line = {line}\nexec(compile({code!r}, 'README.md:{line}', 'exec'), ns)\n")
    script = tmp_path / "snippets.py"
    script.write_text("ns = {}\n" + "".join(blocks))
    env = {**os.environ, "HF_HOME": str(tmp_path / "hf"), "HF_DATASETS_OFFLINE": "1", "HF_HUB_OFFLINE": "1"}
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, cwd=tmp_path,
                       timeout=600)
    assert p.returncode == 0, f"a README snippet failed:\n{p.stderr[-3000:]}"
