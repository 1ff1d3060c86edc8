"""A corpus of bad source files, made here: each becomes an errors row (or a warning, when the object is
still usable) whose message names the file and the problem in words, never a library's exception or
a missing module; the good files beside them come out as if the bad ones were not there."""
from __future__ import annotations

import gzip
import io
import os
import re
import struct
import zipfile
from pathlib import Path

import numpy as np

import pyarrow as pa
import pyarrow.compute as pc
import pytest
from helpers import read_tables

from deformgrasp.app.recipe import load_recipe
from deformgrasp.app.wiring import run_recipe
from deformgrasp.pipeline.validate import validate

BOX = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n"
       "f 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 2 3 7\nf 2 7 6\nf 3 4 8\nf 3 8 7\nf 4 1 5\nf 4 5 8\n")
# the box with UVs and one material, for the texture cases
UV_BOX = (BOX.split("f ", 1)[0] + "vt 0 0\nvt 1 0\nvt 1 1\nusemtl m\n"
          + "".join(f"f {a}/1 {b}/2 {c}/3\n" for a, b, c in (ln.split()[1:] for ln in BOX.splitlines() if ln[:2] == "f ")))


def _scaled_box(s: float) -> str:
    return "".join(("v " + " ".join(repr(float(x) * s) for x in ln.split()[1:]) if ln.startswith("v ") else ln) + "\n"
                   for ln in BOX.splitlines())


def _tiny_sphere(radius: float) -> str:
    """An icosphere (162 vertices, 320 faces) of `radius`, written with every digit."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2)
    return ("".join("v " + " ".join(repr(float(x) * radius) for x in p) + "\n" for p in m.vertices)
            + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in m.faces))


def _zipped(name: str, text: str) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr(name, text)
    return buf.getvalue()


PHONE = "".join(("v " + " ".join(repr(float(x) * s) for x, s in zip(ln.split()[1:], (0.15, 0.075, 0.008)))
                 if ln.startswith("v ") else ln) + "\n" for ln in BOX.splitlines())

# name -> (bytes or text, the stage that must fail on it or None for "usable, with a warning", pattern
# the message must match)
CORPUS = {
    "garbage.obj": (bytes(range(256)) * 16, "ingest", r"not a readable OBJ file \(binary data\)"),
    "truncated.obj": (BOX[:70], "ingest", r"no faces"),
    "out_of_range.obj": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "ingest", r"face 1 refers to vertex 9, but the file has 3 vertices"),
    "negative.obj": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -7\n", "ingest", r"vertex -7 \(counting back\)"),
    "zero_index.obj": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "ingest", r"start at 1"),
    "nan.obj": (BOX.replace("v 1 0 0", "v nan 0 0"), "ingest", r"NaN or infinite"),
    "inf.obj": (BOX.replace("v 1 0 0", "v inf 0 0"), "ingest", r"NaN or infinite"),
    "not_a_number.obj": (BOX.replace("v 1 0 0", "v one 0 0"), "ingest", r"line 2: 'v' needs numbers"),
    "degenerate.obj": ("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 1 2\n", "watertight", r"zero area"),
    "point_cloud.obj": ("v 0 0 0\nv 1 0 0\nv 2 0 0\n", "ingest", r"3 vertices but no faces \(a point cloud"),
    "lines_only.obj": ("v 0 0 0\nv 1 0 0\nl 1 2\n", "ingest", r"no faces"),
    "empty.obj": ("", "ingest", r"empty file"),
    "comments_only.obj": ("# nothing\n\n", "ingest", r"no triangle mesh"),
    "png_named.obj": (b"\x89PNG\r\n\x1a\n" + bytes(200), "ingest", r"is a PNG image, not an OBJ file \(wrong extension\?\)"),
    "obj_named.stl": (BOX, "ingest", r"looks like an OBJ file"),
    "short.stl": (bytes(80) + struct.pack("<I", 1000) + bytes(100), "ingest", r"header says 1000 triangles .*truncated"),
    "bad_header.ply": ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n2\n3\n", "ingest",
                       r"no y, z properties"),
    "short.off": ("OFF\n3 5 0\n0 0 0\n1 0 0\n", "ingest", r"declares 3 vertices and 5 faces, but only 2"),
    "bad.glb": (b"glTF" + struct.pack("<I", 7) + bytes(100), "ingest", r"header version 7, expected 2"),
    "huge_range.obj": (_scaled_box(1e30), None, None),
    "nanometre.obj": (_scaled_box(1e-9), None, None),
    "missing_mtl.obj": ("mtllib nowhere.mtl\n" + BOX, None, r"material file 'nowhere.mtl' not found"),
    "missing_texture.obj": ("mtllib t1.mtl\n" + UV_BOX, None, r"texture 'gone.png' not found"),
    "escaping_texture.obj": ("mtllib t2.mtl\n" + UV_BOX, None, r"points outside the source root"),
    "zero_byte_texture.obj": ("mtllib t3.mtl\n" + UV_BOX, None, r"texture 'empty.png' is not a readable image \(an empty file\)"),
    # a 1 m triangle was closed into a 10 x 10 m slab 4 cm thick (scale 10.24)
    "flat_triangle.obj": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "watertight",
                          r"no volume to speak of: it is 0\.00% as thick as it is long, under watertight\.min_thickness=0\.01"),
    "tilted_sheet.obj": ("v 0 0 0\nv 1 0 1\nv 0 1 1\nv 1 1 2\nf 1 2 3\nf 2 4 3\n", "watertight", r"no volume to speak of"),
    "compressed.obj.gz": (gzip.compress(BOX.encode(), mtime=0), "ingest",
                          r"is gzip-compressed; decompress it \(gunzip compressed\.obj\.gz\)"),
    "meshes.zip": (_zipped("box.obj", BOX), "ingest", r"meshes\.zip is a zip archive; unpack it"),
    "tiny_sphere.obj": (_tiny_sphere(1e-9), None, None),  # small, not degenerate
    "phone.obj": (PHONE, None, None),  # thin, not flat: sized within watertight.max_longest_side
}
# Made by the fixture: files that are no files. name -> (stage, pattern)
SPECIAL = {
    "pipe.obj": ("ingest", r"pipe\.obj is a named pipe \(FIFO\), not a file; it was not opened"),
    "dangling.obj": ("ingest", r"dangling\.obj is a link to 'gone\.obj', which does not exist \(a dangling link\)"),
    "outside.obj": ("ingest", r"outside\.obj is a link that leads outside the source root"),
    "device.obj": ("ingest", r"device\.obj is a link that leads outside the source root \(to /dev/null\)"),
}
MATERIALS = {"t1.mtl": "newmtl m\nmap_Kd gone.png\n", "t2.mtl": "newmtl m\nmap_Kd ../../../../etc/hosts\n",
             "t3.mtl": "newmtl m\nmap_Kd empty.png\n", "empty.png": ""}
LIBRARY_WORDS = re.compile(r"Error\b|Exception|No module named|Traceback|charset|codec|errno|\bdtype\b")


def _write(folder: Path, files: dict) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name, content in files.items():
        p = folder / name
        p.write_bytes(content if isinstance(content, bytes) else content.encode())


def _good(root: Path) -> None:
    _write(root / "good", {"box.obj": BOX, "wide.obj": _scaled_box(2.0).replace("v 0 0 2.0", "v 0 0 2.5")})


STAGES = ["ingest", "watertight", "voxels", "points", "render"]
SET = ["render.num_views=2", "points.surface_points=256", "points.uniform_points=256", "points.near_surface_points=256"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("corpus")
    mixed, clean = base / "mixed", base / "clean"
    _good(mixed), _good(clean)
    _write(mixed / "bad", {n: c for n, (c, _, _) in CORPUS.items()} | MATERIALS)
    os.symlink("..", mixed / "bad" / "loop")  # a symlink loop in the source folder
    os.mkfifo(mixed / "bad" / "pipe.obj")  # never opened: a reader would wait forever
    os.symlink("gone.obj", mixed / "bad" / "dangling.obj")
    (base / "elsewhere.obj").write_text(BOX)
    os.symlink(base / "elsewhere.obj", mixed / "bad" / "outside.obj")
    os.symlink("/dev/null", mixed / "bad" / "device.obj")
    (mixed / "bad" / "a_folder.obj").mkdir()  # a folder with a mesh suffix
    with open(os.path.join(os.fsencode(mixed / "bad"), b"latin1_name_\xe9.obj"), "w") as f:  # not UTF-8
        f.write(BOX)
    out = {}
    for name, src in (("mixed", mixed), ("clean", clean)):
        out[name] = base / f"ds-{name}"
        run_recipe(out[name], load_recipe(overrides=SET, source=f"dir:{src}"), stages=STAGES)
    return out


def _by_file(tables) -> dict[str, str]:
    """object id -> source path"""
    return {r["object_id"]: r["source_path"] for r in tables["objects"].to_pylist()}


def test_every_bad_file_is_named_and_explained_in_words(runs):
    tables = read_tables(runs["mixed"])
    errors = tables["errors"].to_pylist()
    by_id = {}
    for e in errors:
        by_id.setdefault(e["object_id"], []).append(e)
    assert len(CORPUS) + len(SPECIAL) + 1 >= 30  # the corpus is at least 20 kinds (+ the non-UTF-8 name, the loop, a folder)
    failing = [name for name, (_, stage, _) in CORPUS.items() if stage is not None] + list(SPECIAL)
    # each bad file (and the non-UTF-8 name) is an errors row of its own object: none lost, none merged
    assert len(by_id) == len(failing) + 1, sorted(by_id)
    for e in errors:
        assert not LIBRARY_WORDS.search(e["message"]), f"library text in {e['object_id']}: {e['message']}"
    messages = " | ".join(e["message"] for e in errors)
    for name, (stage, pattern) in [(n, (st, p)) for n, (_, st, p) in CORPUS.items()] + list(SPECIAL.items()):
        if stage is None:
            continue
        hits = [e for e in errors if e["stage"] == stage and name in e["message"]]
        assert hits, f"no {stage} error names {name}: {messages}"
        assert re.search(pattern, hits[0]["message"]), f"{name}: {hits[0]['message']!r} does not say {pattern!r}"
    assert any("latin1_name_" in e["message"] and "not valid UTF-8" in e["message"] for e in errors)


def test_usable_bad_files_become_rows_with_their_warnings_named(runs):
    tables = read_tables(runs["mixed"])
    files = _by_file(tables)
    renders = tables["renders"].to_pylist()
    warned = {files[r["object_id"]].rsplit("/", 1)[-1]: r["warnings"] for r in renders if r["view"] == 0}
    for name, (_, stage, pattern) in CORPUS.items():
        if stage is not None:
            continue
        assert name in warned, f"{name} did not become rows (errors: {tables['errors'].to_pylist()})"
        if pattern:
            assert any(re.search(pattern, w) for w in warned[name]), f"{name}: warnings {warned[name]}"
        assert not any(LIBRARY_WORDS.search(w) for w in warned[name]), warned[name]
    meshes = {files[r["object_id"]].rsplit("/", 1)[-1]: r for r in tables["meshes"].to_pylist()}
    for name in ("huge_range.obj", "nanometre.obj", "tiny_sphere.obj"):  # sized by the size rule like any other
        assert abs(min(meshes[name]["extents"]) - 0.04) < 1e-4, (name, meshes[name]["extents"])
    # 0.04 m across its thinnest side would make the phone 0.75 m long: the longest side is capped instead
    assert np.allclose(sorted(meshes["phone.obj"]["extents"]), [0.016, 0.15, 0.30], atol=1e-3), meshes["phone.obj"]


def test_good_files_beside_bad_ones_come_out_identical(runs):
    mixed, clean = read_tables(runs["mixed"]), read_tables(runs["clean"])
    good = pa.array(sorted(clean["objects"].column("object_id").to_pylist()))
    for name in ("objects", "meshes", "voxels", "points", "renders"):
        ours = mixed[name].filter(pc.is_in(mixed[name].column("object_id"), good))
        assert ours.equals(clean[name]), f"{name}: the good objects' rows differ when bad files sit beside them"
    assert validate(runs["mixed"]) == []


def test_tolerances_of_cleaning_are_relative_to_the_mesh_size():
    # trimesh's merge tolerance is 1e-8 absolute: a 1e-9 m sphere lost every vertex but one, "all faces
    # have zero area", while it is only small
    import trimesh

    from deformgrasp.geometry.solid import clean_mesh

    for radius in (1e-9, 1e-12, 1.0, 1e12):
        m = trimesh.creation.icosphere(subdivisions=2)
        v, f = clean_mesh(m.vertices * radius, m.faces)
        assert (len(v), len(f)) == (162, 320), radius
        assert np.allclose(np.ptp(v, axis=0), radius * np.ptp(m.vertices, axis=0))


def test_gltf_is_turned_from_y_up_to_the_project_z_up(tmp_path):
    """glTF is Y-up by its specification: a box standing on y = 0, tall along glTF +Y, stands on z = 0,
    tall along +z, in objects' bounds, in the meshes row and in what the render stage draws."""
    import trimesh

    from deformgrasp.meshio.visual import load_visual
    from deformgrasp.stages import ingest, watertight
    from deformgrasp.stages.base import run_one

    box = trimesh.creation.box((0.02, 0.06, 0.03))
    box.apply_translation((0, 0.03, 0))  # y in [0, 0.06]
    box.export(tmp_path / "tall.glb")
    row = dict(object_id="tall", source_path="tall.glb", category="c", synset="", source="dir", source_scale=1.0,
               split="train")
    obj = run_one(ingest.STAGE, row, source_root=tmp_path)[0]
    assert np.allclose(obj["bounds"], [[-0.01, -0.015, 0.0], [0.01, 0.015, 0.06]], atol=1e-9), obj["bounds"]
    mesh = run_one(watertight.STAGE, row, source_root=tmp_path)[0]
    assert int(np.argmax(mesh["extents"])) == 2 and np.allclose(sorted(mesh["extents"]), [0.04, 0.06, 0.12], atol=1e-4)
    parts = load_visual(tmp_path / "tall.glb", tmp_path, mesh["scale"], mesh["offset"], warn=lambda m: None)
    v = np.concatenate([p.vertices for p in parts])
    assert np.allclose(v.min(0), -mesh["extents"] / 2, atol=1e-4) and np.allclose(v.max(0), mesh["extents"] / 2, atol=1e-4)


def test_inputs_that_are_no_mesh_files_are_counted_and_named_in_the_summary_and_the_log(tmp_path):
    from typer.testing import CliRunner

    from deformgrasp.app.cli import app

    src = tmp_path / "src"
    _write(src, {"box.obj": BOX, "box.obj.gz": gzip.compress(BOX.encode(), mtime=0), "notes.txt": "not a mesh"})
    os.mkfifo(src / "pipe.obj")
    out = tmp_path / "ds"
    res = CliRunner().invoke(app, ["run", "--source", f"dir:{src}", "--stages", "ingest", "--out", str(out),
                                   "--no-progress"])
    assert res.exit_code == 0 and res.exception is None and "Traceback" not in res.output, res.output
    text = " ".join(res.output.split())
    assert "failed=2" in text and "box.obj.gz is gzip-compressed" in text and "pipe.obj is a named pipe" in text, text
    log = " ".join(p.read_text() for p in (out / "logs").glob("run-*.log"))
    assert "box.obj.gz is gzip-compressed" in log and "pipe.obj is a named pipe" in log, log
    assert read_tables(out)["objects"].num_rows == 1  # the box; notes.txt is no candidate at all


def test_the_run_summary_names_a_folder_with_brackets_whole(tmp_path):
    # rich reads `[old]` as a markup tag: printed as markup, the summary's out= and the errors command it
    # suggests lost the folder's '[old]' (the hint then named another folder)
    from typer.testing import CliRunner

    from deformgrasp.app.cli import app

    src = tmp_path / "src"
    _write(src, {"box.obj": BOX, "box.obj.gz": gzip.compress(BOX.encode(), mtime=0)})
    out = tmp_path / "ds[old]"
    res = CliRunner().invoke(app, ["run", "--source", f"dir:{src}", "--stages", "ingest", "--out", str(out),
                                   "--no-progress"])
    assert res.exit_code == 0 and res.exception is None, res.output
    text = " ".join(res.output.split())
    assert "failed=1" in text and f"out={out};" in text and f"log={out}/logs/run-" in text, text
    assert f"deformgrasp errors --out {out}" in text, text
