"""Object ids from odd file names: distinct, safe in file names, and nothing written outside --out."""
from __future__ import annotations

import re

import pyarrow.parquet as pq
from test_bad_inputs import BOX

from deformgrasp.app.recipe import load_recipe
from deformgrasp.app.wiring import run_recipe
from deformgrasp.sources import candidates, resolve


def _tree(root):
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))


def test_odd_file_names_give_distinct_safe_ids_and_nothing_is_written_outside_out(tmp_path):
    src = tmp_path / "meshes"
    deep = src / ("d" * 100) / ("e" * 100) / ("f" * 100)  # a relative path of well over 255 bytes
    names = ["my mug.obj", "a..b.obj", "..x.obj", "тарелка.obj", "Mug.obj", "mug.obj", "x" * 200 + ".obj",
             "sp ace/in folder.obj", "#hash!&(1).obj"]
    for n in names:
        (src / n).parent.mkdir(parents=True, exist_ok=True)
        (src / n).write_text(BOX)
    deep.mkdir(parents=True)
    (deep / ("g" * 150 + ".obj")).write_text(BOX)
    before = _tree(tmp_path)
    found = candidates(resolve(f"dir:{src}"))
    ids = [c["object_id"] for c in found]
    # every file but the hidden one (its name starts with a dot), the deep one included, is an
    # object, and no two share an id
    assert len(ids) == len(names) == len(set(ids))
    assert len({i.lower() for i in ids}) == len(ids)  # not even on a case-insensitive file system
    for i in ids:
        assert re.fullmatch(r"[A-Za-z0-9_.-]+", i) and ".." not in i.split("-")[0] and len(i.encode()) <= 200, i
    out = tmp_path / "out"
    run_recipe(out, load_recipe(source=f"dir:{src}"), stages=["ingest", "watertight"])
    assert pq.read_table(out / "meshes").num_rows == len(ids)
    assert sorted(pq.read_table(out / "objects").column("object_id").to_pylist()) == sorted(ids)
    after = _tree(tmp_path)
    assert [p for p in after if not p.startswith("out")] == [p for p in before if not p.startswith("out")]
