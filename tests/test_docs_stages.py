"""The stage lists of the docs follow the registry: README.md's run order, docs/stages.md's table,
docs/running.md's waves, and the layers docs/CONTRIBUTING-stages.md lets a stage import. A new or
renamed stage fails here, with the text to write, until the docs say it."""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

from deformgrasp.app.recipe import load_recipe
from deformgrasp.app.wiring import job_of
from deformgrasp.pipeline.plan import make_plan
from deformgrasp.pipeline.runner import waves
from deformgrasp.stages import REGISTRY

REPO = Path(__file__).resolve().parent.parent
TICKED = re.compile(r"`([a-z_]+)`")


def _read(name: str) -> str:
    return (REPO / name).read_text()


def readme_order_text() -> str:
    """The README's sentence, as it must read for the registry."""
    return ", ".join(f"`{s.name}`" + (f" (`{s.table}`)" if s.table != s.name else "") for s in REGISTRY)


def test_readme_lists_the_stages_in_registry_order_with_their_tables():
    m = re.search(r"named after it unless given in\s+brackets:\s+(.*?)\. `deformgrasp stages`", _read("README.md"), re.S)
    assert m, "README.md: the sentence 'The stages run in this order ... brackets: ...' is gone"
    got = " ".join(m.group(1).split())
    assert got == readme_order_text(), f"README.md's stage list should read: {readme_order_text()}"


def test_docs_stages_table_has_every_stage_in_order_with_what_it_reads_and_writes():
    rows = re.findall(r"^\| `([a-z_]+)` \| ([^|]*) \| ([^|]*) \|", _read("docs/stages.md"), re.M)
    assert [r[0] for r in rows] == [s.name for s in REGISTRY], "docs/stages.md's table: stages not in registry order"
    for (name, reads, writes), s in zip(rows, REGISTRY):
        # every stage gets its `objects` row; the table names it for those that use nothing else
        assert set(TICKED.findall(reads)) - {"objects"} == set(s.reads), f"docs/stages.md: {name} reads {s.reads}"
        assert TICKED.findall(writes) == [s.table], f"docs/stages.md: {name} writes `{s.table}`"
    for s in REGISTRY[1:]:  # each stage after ingest has its own section (parts and grasp_parts share one)
        assert re.search(rf"^## .*\b{s.name}\b", _read("docs/stages.md"), re.M), f"docs/stages.md: no section for {s.name}"


def test_docs_running_states_the_default_jobs_waves():
    plans = make_plan(job_of(load_recipe()))
    want = waves(plans, list(plans))
    text = " ".join(_read("docs/running.md").split())
    m = re.search(r"default job runs in (\d+) waves: (.*?)\. ", text)
    assert m, "docs/running.md: the sentence 'The default job runs in N waves: ...' is gone"
    got = [TICKED.findall(w) for w in m.group(2).split("|")]
    said = " | ".join(", ".join(f"`{n}`" for n in w) for w in want)
    assert (int(m.group(1)), got) == (len(want), want), f"docs/running.md should say: {len(want)} waves: {said}"


def test_contributing_names_every_layer_a_stage_may_import():
    layers = tomllib.loads(_read("pyproject.toml"))["tool"]["importlinter"]["contracts"][0]["layers"]
    below = [p.strip() for layer in layers[layers.index("stages | pipeline") + 1:] for p in layer.split("|")]
    text = " ".join(_read("docs/CONTRIBUTING-stages.md").split())
    m = re.search(r"A stage module may import from (.*?)\.", text)
    assert m, "docs/CONTRIBUTING-stages.md: the sentence 'A stage module may import from ...' is gone"
    assert TICKED.findall(m.group(1)) == below, f"docs/CONTRIBUTING-stages.md should name, in order: {below}"
