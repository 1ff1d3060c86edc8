"""Small shared helpers for the tests: comparing output folders, making mesh folders, writing a fake evaluation."""
from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq


def read_tables(out: Path) -> dict:
    """Every merged table of an output folder as one Arrow table each."""
    tables = {}
    for d in sorted(Path(out).iterdir()):
        parts = sorted(d.glob("*-?????-of-?????.parquet")) if d.is_dir() else []
        if parts:
            import pyarrow as pa

            tables[d.name] = pa.concat_tables([pq.read_table(p) for p in parts]).replace_schema_metadata(None)
    return tables


def assert_same_tables(a: Path, b: Path, tables: list[str] | None = None) -> None:
    ta, tb = read_tables(a), read_tables(b)
    names = tables or sorted(set(ta) | set(tb))
    for n in names:
        assert n in ta and n in tb, f"table {n} missing in one folder: {sorted(ta)} vs {sorted(tb)}"
        assert ta[n].num_rows == tb[n].num_rows, f"{n}: {ta[n].num_rows} vs {tb[n].num_rows} rows"
        assert ta[n].equals(tb[n]), f"{n}: rows differ"


def make_mesh_folder(root: Path, n: int = 6) -> Path:
    """A `dir:` source with n good meshes in two categories and one corrupt file."""
    import trimesh

    for i in range(n):
        cat = "boxes" if i % 2 == 0 else "spheres"
        m = trimesh.creation.box(extents=(1 + i * 0.1, 1, 2)) if cat == "boxes" else trimesh.creation.icosphere(1, 1 + i * 0.1)
        (root / cat).mkdir(parents=True, exist_ok=True)
        m.export(root / cat / f"m{i}.obj")
    (root / "boxes" / "corrupt.obj").write_text("v 0 0 0\nv nan 1 0\nf 1 2 9\ngarbage here\n")
    return root


def shapenet_layout(root: Path) -> Path:
    """A tiny ShapeNetCore tree: v1 and v2 layouts and a taxonomy.json."""
    import json

    import trimesh

    (root).mkdir(parents=True, exist_ok=True)
    (root / "taxonomy.json").write_text(json.dumps([
        {"synsetId": "04074963", "name": "remote control,remote", "children": [], "numInstances": 2},
        {"synsetId": "03797390", "name": "mug", "children": [], "numInstances": 1}]))
    trimesh.creation.box(extents=(0.2, 0.05, 0.02)).export(root / "04074963" / "aaa1" / "model.obj") if \
        (root / "04074963" / "aaa1").mkdir(parents=True) is None else None
    (root / "04074963" / "bbb2" / "models").mkdir(parents=True)
    trimesh.creation.box(extents=(0.18, 0.06, 0.02)).export(root / "04074963" / "bbb2" / "models" / "model_normalized.obj")
    (root / "03797390" / "ccc3").mkdir(parents=True)
    trimesh.creation.cylinder(radius=0.04, height=0.1).export(root / "03797390" / "ccc3" / "model.obj")
    return root


FAULTS = Path(__file__).parent / "faults"


def fault_env(**variables: str) -> dict:
    """Environment variables for a child process that loads tests/faults/sitecustomize.py (the
    crash-injection hooks) with the given DEFORMGRASP_TEST_* settings."""
    import os

    path = os.pathsep.join(p for p in (str(FAULTS), os.environ.get("PYTHONPATH", "")) if p)
    return {"PYTHONPATH": path, **variables}


def auto_renderer_here() -> str:
    """What renderer='auto' must pick on this machine, as the render docs state it: 'egl' on a GPU node
    (an NVIDIA or DRI render device node, DEFORMGRASP_EGL not 0), 'tiny' everywhere else (software
    EGL is never picked by auto). Read from the device nodes, not from the renderer's own choice."""
    import glob
    import os

    gpu = glob.glob("/dev/nvidia[0-9]*") or glob.glob("/dev/dri/renderD*")
    return "egl" if gpu and os.environ.get("DEFORMGRASP_EGL", "") != "0" else "tiny"


def fake_evaluation(path: Path, objects: list[tuple[str, str, float]], sources: tuple[str, ...], top5: dict,
                    chamfer: dict, oracle_offset: float, sim: bool, config: dict, **summary) -> Path:
    """An `evaluate` output folder written by hand, for the tables over evaluations: per object (object_id,
    category, target_diag) and per source its template-ranked figures (top50, top5, best) = top5[source][i], the
    oracle-ranked ones + oracle_offset, `all` = it, sim_first1/5 = it when sim (else NaN), and Chamfer (not for
    `generated`); summary.json = config, draws 100 / 100 and `summary`."""
    path.mkdir(parents=True)
    rows = []
    for i, (object_id, category, diag) in enumerate(objects):
        row = dict(object_id=object_id, category=category, target_diag=float(diag))
        for s in sources:
            v = float(top5[s][i])
            for m in ("top50", "top5", "best"):
                row[f"{s}_template_{m}"], row[f"{s}_oracle_{m}"] = v, v + oracle_offset
            row[f"{s}_all"] = v
            row[f"{s}_sim_first1"] = row[f"{s}_sim_first5"] = v if sim else float("nan")
            if s != "generated":
                row[f"{s}_chamfer"] = float(chamfer[s][i])
        rows.append(row)
    pq.write_table(pa.Table.from_pylist(rows), path / "results.parquet")
    (path / "summary.json").write_text(json.dumps(dict(config=config, draws=dict(select=100, report=100), **summary)))
    return path
