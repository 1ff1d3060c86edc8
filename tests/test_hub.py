"""The output as a Hugging Face dataset: splits that follow `objects`, images that decode, a card that
documents every column; and a PyTorch reader in a few lines."""
from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from deformgrasp.app.recipe import load_recipe
from deformgrasp.app.wiring import run_recipe
from deformgrasp.pipeline.job import Selection
from deformgrasp.pipeline.validate import validate
from deformgrasp.render.decode import decode_view
from deformgrasp.schemas import TABLES

REPO = Path(__file__).resolve().parent.parent
STAGES = ["ingest", "watertight", "render", "grasps"]
BROKEN = "bundled-random-168"  # NaN vertices: ingest refuses it, so the output has an errors row


@dataclass(frozen=True)
class _FirstAndBroken(Selection):
    """The first 29 bundled objects by id, and BROKEN."""

    def pick(self, rows: list[dict]) -> list[dict]:
        rows = sorted(rows, key=lambda r: r["object_id"])
        return rows[:29] + [r for r in rows[29:] if r["object_id"] == BROKEN]


# enough objects that every split has some (the default ratios are 0.8 / 0.1 / 0.1)
SEL = _FirstAndBroken()
SET = ["render.num_views=2", "grasps.num_grasps=10", "grasps.num_candidates=40"]


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    out = tmp_path_factory.mktemp("hub") / "ds"
    run_recipe(out, load_recipe(overrides=SET), stages=STAGES, sel=SEL, workers=2)
    return out


@pytest.fixture(scope="module")
def hf(tmp_path_factory):
    datasets = pytest.importorskip("datasets")
    cache = str(tmp_path_factory.mktemp("hf-cache"))
    return lambda out, table, split: datasets.load_dataset(str(out), table, split=split, cache_dir=cache)


def _split_of(out: Path) -> dict[str, str]:
    names = {"train": "train", "val": "validation", "test": "test"}
    t = pq.read_table(out / "objects", columns=["object_id", "split"]).to_pylist()
    return {r["object_id"]: names[r["split"]] for r in t}


def test_each_per_object_table_is_sharded_by_the_objects_split_and_loads_per_split(out, hf):
    split_of = _split_of(out)
    assert set(split_of.values()) == {"train", "validation", "test"}
    for table in ("objects", "grasps", "renders"):
        files = sorted((out / table).glob("*.parquet"))
        assert {f.name.split("-")[0] for f in files} == {"train", "validation", "test"}, files
        for f in files:
            ids = set(pq.read_table(f, columns=["object_id"]).column(0).to_pylist())
            assert {split_of[i] for i in ids} == {f.name.split("-")[0]}, f
    test_grasps = hf(out, "grasps", "test")
    assert set(test_grasps["object_id"]) == {i for i, s in split_of.items() if s == "test"} & set(
        pq.read_table(out / "grasps", columns=["object_id"]).column(0).to_pylist())
    val_views = hf(out, "renders", "validation")
    assert set(val_views["object_id"]) == {i for i, s in split_of.items() if s == "validation"}
    assert validate(out) == []


def test_errors_table_is_one_split(out, hf):
    assert [f.name for f in (out / "errors").glob("*.parquet")] == ["train-00000-of-00001.parquet"]
    errors = hf(out, "errors", "train")
    assert set(errors["object_id"]) == {BROKEN} and set(errors["stage"]) == {"ingest"}
    assert "NaN" in errors["message"][0]


def test_renders_decode_as_images_equal_to_decode_view_pixel_for_pixel(out, hf):
    views = hf(out, "renders", "validation")
    raw = {(r["object_id"], r["view"]): r for r in pq.read_table(out / "renders").to_pylist()}
    for i in range(min(4, len(views))):
        row = views[i]
        assert type(row["rgb"]).__module__.startswith("PIL")
        assert row["rgb"].mode == "RGB" and row["depth"].mode.startswith("I;16") and row["mask"].mode == "1"
        ours = decode_view(raw[(row["object_id"], row["view"])])  # from pyarrow's {bytes, path}
        theirs = decode_view(row)  # from the PIL images datasets made
        for k in ("rgb", "depth", "mask"):
            assert ours[k].dtype == theirs[k].dtype and np.array_equal(ours[k], theirs[k]), k
        assert ours["mask"].any() and np.array_equal(ours["mask"], ours["depth"] > 0)
    assert isinstance(next(iter(raw.values()))["rgb"]["bytes"], bytes)  # pyarrow and pandas users get the PNG


def test_card_documents_every_column_of_every_table_and_shows_one_object(out):
    card = (out / "README.md").read_text()
    assert card.startswith("---\nconfigs:\n")
    for table in [d.name for d in out.iterdir() if d.is_dir() and d.name in TABLES]:
        section = card.split(f"### `{table}`", 1)
        assert len(section) == 2, f"no section for {table}"
        body = section[1].split("\n### ", 1)[0]
        for c in TABLES[table].columns:
            assert f"| `{c.name}` |" in body, f"{table}.{c.name} is not documented in the card"
    for must in ("Kurenkov", "bibtex", "OpenCV", "metres", "## Recipe", "## Errors", "split"):
        assert must in card, must
    for pic in ("card/views.png", "card/grasps.png"):
        assert f"]({pic})" in card and (out / pic).stat().st_size > 1000


def test_old_part_names_are_merged_into_split_names_by_finalize(tmp_path):
    out = tmp_path / "ds"
    run_recipe(out, load_recipe(), stages=["ingest"], sel=Selection(limit=20))
    import pyarrow as pa

    files = sorted((out / "objects").glob("*.parquet"))
    old = pa.concat_tables([pq.read_table(f) for f in files])
    for f in files:
        f.unlink()
    pq.write_table(old, out / "objects" / "part-00000-of-00001.parquet")  # as deformgrasp 0.1 named it
    from deformgrasp.app.wiring import job_of
    from deformgrasp.pipeline.finalize import finalize
    from deformgrasp.pipeline.plan import make_plan
    from deformgrasp.pipeline.store import Store

    job = job_of(load_recipe())
    assert finalize(Store(out), job, make_plan(job))
    names = sorted(f.name.split("-")[0] for f in (out / "objects").glob("*.parquet"))
    assert "part" not in names and set(names) <= {"train", "validation", "test"}
    assert pq.read_table(out / "objects").num_rows == 20 and validate(out) == []


def test_torch_reader_example_gives_views_with_camera_and_grasps(out):
    pytest.importorskip("torch")
    spec = importlib.util.spec_from_file_location("torch_views", REPO / "examples" / "torch_views.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ds = mod.ViewsDataset(out, split="train")
    item = ds[0]
    h, w = item["image"].shape[1:]
    assert item["image"].shape == (3, h, w) and item["depth"].shape == (h, w) and item["mask"].shape == (h, w)
    assert item["K"].shape == (3, 3) and item["T"].shape == (4, 4) and item["grasps"].shape[1:] == (4, 4)
    assert len(ds) == sum(pq.read_metadata(f).num_rows for f in (out / "renders").glob("train-*.parquet"))
