"""Commands that move grasps between formats: `export` (a dataset's grasps as ACRONYM files) and
`import-grasps` (an ACRONYM file as grasps-table rows). The conversions are `exchange.acronym`."""
from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import List, Optional

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import typer
from rich.markup import escape

from ..core.errors import BadInput
from ..meshio.geometry import load_mesh
from ..reader import open_dataset
from ..schemas import TABLES
from ..schemas.arrow import to_numpy
from ..schemas.rows import rows_to_table
from .console import app, fail, need_folder, out_console, stored_recipe


class Format(str, Enum):
    acronym = "acronym"


class Which(str, Enum):
    simulated = "simulated"
    all = "all"


def _acronym():
    """The format module, imported when a command runs: it loads pybullet (physics.grippers), which
    every other command would otherwise pay for at start."""
    from ..exchange import acronym

    try:
        acronym.h5py_module()
    except ModuleNotFoundError as e:
        fail(str(e))
    return acronym


def _columns(table: pa.Table) -> dict:
    return {c: to_numpy(table.column(c)) for c in table.column_names}


def _check_inputs(ds, out: Path, grasps: Which) -> None:
    """Stop before writing anything when a table the files need is missing."""
    for t in ("grasps", "meshes"):
        if t not in ds:
            fail(f"{out} has no {t} table; run the {t if t == 'grasps' else 'watertight'} stage first")
    if grasps is Which.simulated and "grasp_sim" not in ds:
        fail(f"{out} has no grasp_sim table, so no grasp has a physics label; run the grasp_sim stage "
             "or pass --grasps all")


def _grasp_rows(ds, acronym, out: Path, object_ids: Optional[List[str]]) -> tuple[dict, set, dict[str, list[int]]]:
    """The grasps table's columns, the objects to write, and each object's row indices (grouped once,
    so the per-object loop does not scan the whole table)."""
    g = _columns(ds.to_table("grasps", columns=["object_id", "grasp_id", "pose", *acronym.SCORES]))
    if object_ids:
        unknown = sorted(set(object_ids) - set(g["object_id"].tolist()))
        if unknown:
            fail(f"{out} has no grasps for {', '.join(unknown)}")
    wanted = set(object_ids or g["object_id"].tolist())
    rows_of: dict[str, list[int]] = {}
    for i, oid in enumerate(g["object_id"].tolist()):
        rows_of.setdefault(oid, []).append(i)
    return g, wanted, rows_of


def _trials(ds, acronym) -> dict[tuple[str, int], dict]:
    """grasp_sim's outcome and motions per (object_id, grasp_id); empty when the table is absent."""
    sim = {}
    if "grasp_sim" in ds:
        cols = ["object_id", "grasp_id", "outcome", *acronym.MOTIONS]
        s = _columns(ds.to_table("grasp_sim", columns=cols))
        for i, key in enumerate(zip(s["object_id"].tolist(), s["grasp_id"].tolist())):
            sim[key] = {c: s[c][i] for c in cols[2:]}
    return sim


def _labels(acronym, sim: dict, keys: list) -> tuple[np.ndarray, dict]:
    """ACRONYM's object_in_gripper (1 held, 0 not, NOT_TRIED without a trial) and the trial's motions
    (NaN and 'not_tried' without one)."""
    labels = np.array([int(sim[k]["outcome"] == "held") if k in sim else acronym.NOT_TRIED for k in keys])
    motions = {c: np.array([float(sim[k][c]) if k in sim else np.nan for k in keys])
               for c in acronym.MOTIONS}
    motions["outcome"] = np.array([sim[k]["outcome"] if k in sim else "not_tried" for k in keys],
                                  dtype=object)
    return labels, motions


def _write_object(acronym, to: Path, oid: str, og: dict, labels, motions, v, f, volume: float, params) -> None:
    """One object's mesh (meshes/OID.obj) and its h5 file, which names the mesh by that relative path."""
    rel = f"meshes/{oid}.obj"
    acronym.write_obj(to / rel, v, f)
    # the density that gives the mass the labels were simulated with (GraspGen's fixed test mass, or
    # ACRONYM's density), so object/mass is the trial's
    density = params.density if params.test_mass is None else params.test_mass / volume
    acronym.write_object_file(
        to / f"{oid}.h5", grasps=og, outcomes=labels, vertices=v, faces=f, volume=volume,
        density=density, friction=params.friction, mesh_file=rel, sim=motions,
        attrs={"object_id": oid, "labels_simulated_with": params.gripper,
               "written_by": "deformgrasp export --format acronym"})


@app.command()
def export(format: Format = typer.Option(..., "--format", help="acronym: ACRONYM's h5 layout (Contact-GraspNet, "
                                         "GraspGen, 6-DoF GraspNet read it)"),
           out: Path = typer.Option(Path("dataset"), "--out", "-o", help="the dataset folder"),
           to: Path = typer.Option(..., "--to", help="folder for OBJECT_ID.h5 files and meshes/OBJECT_ID.obj"),
           grasps: Which = typer.Option(Which.simulated, "--grasps", help="simulated: only grasps with a "
                                        "grasp_sim trial (object_in_gripper 1 or 0); all: every grasp, "
                                        "-1 where not tried"),
           object_ids: Optional[List[str]] = typer.Option(None, "--object", help="only this object (repeatable)")):
    """Write each object's grasps as one ACRONYM h5 file: Franka hand transforms, the physics label as
    object_in_gripper, this project's scores, and the watertight mesh in metres beside it."""
    acronym = _acronym()
    need_folder(out)
    ds = open_dataset(out)
    _check_inputs(ds, out, grasps)
    params = stored_recipe(out, None, None).stages.grasp_sim
    g, wanted, rows_of = _grasp_rows(ds, acronym, out, object_ids)
    sim = _trials(ds, acronym)
    (to / "meshes").mkdir(parents=True, exist_ok=True)
    written, untried = 0, []
    # one pass over the meshes table (its vertices are most of a dataset's bytes besides renders)
    for batch in ds["meshes"].to_batches(columns=["object_id", "vertices", "faces", "volume"], batch_size=64):
        meshes = _columns(pa.Table.from_batches([batch]))
        for j, oid in enumerate(meshes["object_id"].tolist()):
            if oid not in wanted or oid not in rows_of:
                continue
            idx = np.asarray(rows_of[oid])
            keys = [(oid, k) for k in g["grasp_id"][idx].tolist()]
            keep = np.array([k in sim for k in keys]) if grasps is Which.simulated else np.ones(len(keys), bool)
            if not keep.any():
                untried.append(oid)
                continue
            idx, keys = idx[keep], [k for k, y in zip(keys, keep) if y]
            og = {c: np.asarray(v)[idx] for c, v in g.items()}
            labels, motions = _labels(acronym, sim, keys)
            _write_object(acronym, to, oid, og, labels, motions, meshes["vertices"][j], meshes["faces"][j],
                          float(meshes["volume"][j]), params)
            written += 1
    if untried:
        out_console.print(f"left out {len(untried)} objects with no grasp_sim trial (--grasps all writes them)")
    out_console.print(escape(f"wrote {written} ACRONYM files to {to} (meshes in {to / 'meshes'})"))


@app.command("import-grasps")
def import_grasps(file: Path = typer.Argument(..., help="the grasp file (ACRONYM: OBJECT.h5)"),
                  mesh: Path = typer.Argument(..., help="the object's mesh, in the file's units (ACRONYM: "
                                              "the watertight mesh object/file names; object/scale is applied)"),
                  format: Format = typer.Option(..., "--format", help="acronym: ACRONYM's h5 layout"),
                  to: Optional[Path] = typer.Option(None, "--to", help="Parquet file to write (default: "
                                                    "FILE's name with .grasps.parquet, in the current folder)"),
                  object_id: Optional[str] = typer.Option(None, "--object-id", help="default: acronym-FILE's stem")):
    """Read an ACRONYM file into grasps-table rows (poses in this project's grasp frame, contacts on the
    mesh) and write them as Parquet, with ACRONYM's label as an extra object_in_gripper column."""
    acronym = _acronym()
    for p in (file, mesh):
        if not p.is_file():
            fail(f"no file at {p}")
    try:
        data = acronym.read_object_file(file)
    except (OSError, ValueError) as e:
        fail(f"{file.name} is not a readable ACRONYM h5 file: {e}")
    try:
        m = load_mesh(mesh)
    except BadInput as e:
        fail(str(e))
    vertices = np.asarray(m.vertices, np.float64) * data["scale"]
    oid = object_id or f"acronym-{file.stem}"
    rows = acronym.grasp_rows(oid, data["transforms"], vertices, np.asarray(m.faces), data["opening"],
                              data["friction"])
    table = rows_to_table(TABLES["grasps"], rows)
    labels = data["object_in_gripper"]
    if labels is not None:
        field = pa.field("object_in_gripper", pa.int64(), metadata={
            "doc": "ACRONYM's grasps/qualities/flex/object_in_gripper: 1 held in its physics trial, 0 not"})
        table = table.append_column(field, pa.array(labels, pa.int64()))
    to = to or Path(f"{file.stem}.grasps.parquet")
    to.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, to)
    found = int(np.isfinite([r["width"] for r in rows]).sum())
    out_console.print(escape(f"wrote {len(rows)} grasps of {oid} to {to} ({found} with both contacts on the mesh)"))
