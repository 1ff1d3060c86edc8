"""Parametric object families with per-face part labels: mug, remote, knife, hammer.

Owns: building watertight, part-labelled meshes of four graspable families from a seed,
and writing them once to a cache folder the ingest stage reads like any folder source:
    <root>/<family>/<family>-0001.obj        the mesh (metres, no normals or UVs)
    <root>/<family>/<family>-0001.parts.npy  (F,) int8 part index of each face, in file order
    <root>/<family>/parts.json               {"names": [...]} the family's part names
    <root>/COMPLETE                          written last; a folder without it is rebuilt

Parts are separate watertight solids joined with manifold3d unions; each part is marked
`as_original()` before the union, so every output triangle knows the part it came from
(`MeshGL.run_original_id`), with no nearest-surface guessing at seams.

Sizes are metric, at the scale of real objects a 0.05 m parallel-jaw opening can hold
somewhere (wall, handle, thickness): longest side mug 0.07-0.16 m, remote 0.12-0.24 m,
knife 0.17-0.32 m, hammer 0.22-0.39 m. The parameters of a family vary independently
(mug height vs radius vs handle height and reach; remote length vs width vs thickness;
knife blade length vs handle length vs blade height; hammer handle length vs head length
vs where the head sits), so members differ by more than a uniform scale and a template's
grasps placed rigidly on another member can miss, land on another part, or meet a width
beyond the opening. (Version 1 drew narrower, nearly scale-like ranges: with 40 per family
the retrieved template was ~5 mm RMS from the truth, below the RFC's own 1 cm pose noise.)
Frames: z up for mugs (opening at +z, handle toward +x); the long axis is x for remote,
knife and hammer. Everything is fixed by (count, seed):
object i of a family uses numpy Generator seeded with (seed, family index, i).

Does not own: the object frame (the watertight stage recentres and may rescale by its
size rules), or turning labels into a table (the `parts` stage does that).
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

# Segment counts are passed by position everywhere below: manifold3d 3.x names the argument
# `circular_segments`, 4.x `quality` (an int there is still a segment count), and a keyword
# works on only one of them.
import manifold3d as M
import numpy as np

VERSION = 2
FAMILIES = ("mug", "remote", "knife", "hammer")
PART_NAMES = {"mug": ("body", "handle"), "remote": ("body", "buttons"),
              "knife": ("blade", "handle"), "hammer": ("head", "handle")}
# Longest side (m) of each family, for the watertight stage's size rules.
SIZE_RANGES = {"mug": (0.07, 0.16), "remote": (0.12, 0.24), "knife": (0.17, 0.32), "hammer": (0.22, 0.39)}
DEFAULT_COUNT = 80  # per family: ~32 test objects (40 gave 14: too few to compare transfers)
DEFAULT_SEED = 0
SEGMENTS = 40  # circle segments of round parts


# ---------------------------------------------------------------- building blocks

def _rounded_rect(w: float, h: float, r: float):
    """CrossSection: a w x h rectangle centred at 0 with corner radius r."""
    r = min(r, 0.49 * min(w, h))
    core = M.CrossSection.square((w - 2 * r, h - 2 * r), center=True)
    return core.offset(r, M.JoinType.Round, 2.0, SEGMENTS)


def _labelled_union(parts: list, labels: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Union manifolds; return vertices (V,3) float64, faces (F,3) int64, face labels (F,) int8."""
    originals = [p.as_original() for p in parts]
    ids = {p.original_id(): lab for p, lab in zip(originals, labels)}
    solid = M.Manifold.batch_boolean(originals, M.OpType.Add)
    mesh = solid.to_mesh()
    verts = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    run_index = np.asarray(mesh.run_index, dtype=np.int64) // 3  # index units are tri_verts entries
    run_ids = np.asarray(mesh.run_original_id, dtype=np.int64)
    face_part = np.zeros(len(faces), dtype=np.int8)
    for a, b, oid in zip(run_index[:-1], run_index[1:], run_ids):
        face_part[a:b] = ids[int(oid)]
    return verts, faces, face_part


# ---------------------------------------------------------------- families

def mug(rng: np.random.Generator):
    """Revolved cup with a bottom, plus a half-ring handle on +x. Parts: body 0, handle 1."""
    H = rng.uniform(0.07, 0.13)  # height and radius independent: squat cups to tall, narrow mugs
    Rb = rng.uniform(0.025, 0.042)  # outer radius at the bottom
    Rt = Rb * rng.uniform(0.8, 1.3)  # and at the rim (tapered either way)
    t = rng.uniform(0.0035, 0.008)
    tb = rng.uniform(0.006, 0.012)
    profile = M.CrossSection([[(0.0, 0.0), (Rb, 0.0), (Rt, H), (Rt - t, H), (Rb - t + (Rt - Rb) * tb / H, tb), (0.0, tb)]])
    body = M.Manifold.revolve(profile, 2 * SEGMENTS)
    # Handle: an elliptic half-ring in the x-z plane, its ends buried in the wall.
    zc = H * rng.uniform(0.38, 0.65)  # the handle sits low, centred or high on the wall
    half_h = min(H * rng.uniform(0.2, 0.4), min(zc, H - zc) - 0.004)
    reach = rng.uniform(0.014, 0.038)
    r_tube = rng.uniform(0.0035, 0.0075)
    if rng.uniform() < 0.5:
        tube = M.CrossSection.circle(r_tube, SEGMENTS // 2)
    else:
        tube = _rounded_rect(2 * r_tube, 2.6 * r_tube, 0.5 * r_tube)
    # A torus of major radius R0 carrying the tube, scaled in x/z to an ellipse, +x half kept.
    n = SEGMENTS
    R0 = 0.5 * (reach + half_h)
    torus = M.Manifold.revolve(tube.translate((R0, 0.0)), n)  # in the x-y plane
    torus = torus.rotate((90.0, 0.0, 0.0))  # now in the x-z plane
    torus = torus.scale((reach / R0, 1.0, half_h / R0))
    r_wall = Rb + (Rt - Rb) * zc / H  # outer radius at the handle's height
    keep = M.Manifold.cube((reach + 2 * r_tube + 0.01, 4 * r_tube + 0.01, 2 * (half_h + 2 * r_tube) + 0.01))
    keep = keep.translate((0.0, -(2 * r_tube + 0.005), -(half_h + 2 * r_tube + 0.005)))
    handle = (torus ^ keep).translate((r_wall - 0.5 * t, 0.0, zc))
    return [body, handle], [0, 1]


def remote(rng: np.random.Generator):
    """Flat, slightly tapered rounded slab with a grid of buttons on top. Parts: body 0, buttons 1."""
    L = rng.uniform(0.12, 0.24)  # length, width and thickness independent
    W = rng.uniform(0.035, 0.062)  # the wider ones do not fit the 0.05 m opening across
    W2 = W * rng.uniform(0.6, 1.0)  # width at the +x end
    T = rng.uniform(0.012, 0.03)
    r = rng.uniform(0.004, 0.012)
    circles = [M.CrossSection.circle(r, SEGMENTS).translate((x, y))
               for x, w in ((-L / 2 + r, W), (L / 2 - r, W2)) for y in (-(w / 2 - r), w / 2 - r)]
    outline = M.CrossSection.batch_hull(circles)
    body = M.Manifold.extrude(outline, T).translate((0.0, 0.0, -T / 2))
    rows = int(rng.integers(3, 7))
    cols = int(rng.integers(2, 4))
    rb = rng.uniform(0.0028, 0.0045)
    hb = rng.uniform(0.0015, 0.0035)
    x0, x1 = -L / 2 + rng.uniform(0.25, 0.45) * L, L / 2 - 0.015
    wmin = min(W, W2)
    ys = np.linspace(-1, 1, cols) * (wmin / 2 - rb - 0.006) if cols > 1 else np.zeros(1)
    buttons = []
    for x in np.linspace(x0, x1, rows):
        for y in ys:
            b = M.Manifold.cylinder(hb + 0.001, rb, rb, SEGMENTS // 2)
            buttons.append(b.translate((float(x), float(y), T / 2 - 0.001)))
    if rng.uniform() < 0.7:  # a bigger power button near the -x end
        rp = rb * 1.5
        buttons.append(M.Manifold.cylinder(hb + 0.001, rp, rp, SEGMENTS // 2)
                       .translate((-L / 2 + max(0.02, 0.12 * L), 0.0, T / 2 - 0.001)))
    return [body] + buttons, [0] + [1] * len(buttons)


def knife(rng: np.random.Generator):
    """Thin blade (straight spine, curved edge, pointed tip) and a rounded handle. Parts: blade 0, handle 1."""
    total = rng.uniform(0.17, 0.32)
    Lh = total * rng.uniform(0.3, 0.55)  # the handle/blade split moves along the knife
    Lb = total - Lh
    hh = rng.uniform(0.015, 0.03)  # handle height (z)
    th = rng.uniform(0.01, 0.022)  # handle thickness (y)
    hb = rng.uniform(0.016, 0.046)  # blade height at its base: paring knife to chef's knife
    tb = rng.uniform(0.0025, 0.0045)
    drop = rng.uniform(0.0, 0.7)  # how far the tip sits below the spine, in blade heights
    spine = hh * 0.35
    # Blade outline in the x-z plane: spine on top, the edge curving up to the tip.
    s = np.linspace(0, 1, 16)
    edge_z = (spine - hb) + (hb * (1 - drop)) * s**2.2
    tip = (Lb, spine - hb * drop * 0.5)
    pts = [(-0.012, spine), (Lb * 0.9, spine), tip] + [(float(Lb * si), float(z)) for si, z in zip(s[::-1], edge_z[::-1])]
    pts[-1] = (-0.012, spine - hb)
    pts = pts[::-1]  # counter-clockwise, or the cross-section reads it as a hole
    blade = M.Manifold.extrude(M.CrossSection([pts]), tb).translate((0.0, 0.0, -tb / 2))
    blade = blade.rotate((90.0, 0.0, 0.0))  # extrusion axis z -> y; outline now in x-z
    handle = M.Manifold.extrude(_rounded_rect(Lh, th, 0.45 * th), hh).translate((-Lh / 2, 0.0, -hh / 2))
    # _rounded_rect is in x-y: length along x, thickness along y; the extrusion gives height z.
    return [blade, handle], [0, 1]


def hammer(rng: np.random.Generator):
    """Tapered elliptic handle along x with a box or round head across it along z. Parts: head 0, handle 1."""
    Lh = rng.uniform(0.22, 0.38)
    a = rng.uniform(0.022, 0.036)  # handle width (z) at the grip end
    b = a * rng.uniform(0.55, 0.85)  # handle thickness (y)
    taper = rng.uniform(0.6, 0.95)  # size at the head end relative to the grip end
    ell = M.CrossSection.circle(0.5, SEGMENTS).scale((a, b))  # a ends up along z, b along y
    handle = M.Manifold.extrude(ell, Lh, scale_top=(taper, taper)).rotate((0.0, 90.0, 0.0))
    handle = handle.translate((-Lh / 2, 0.0, 0.0))
    Hl = rng.uniform(0.07, 0.15)  # head length (z)
    s = rng.uniform(0.022, 0.04)  # head cross-section
    up = rng.uniform(0.2, 0.6)  # share of the head above the handle: moves the handle within the bbox
    if rng.uniform() < 0.5:
        head = M.Manifold.cube((s, s * rng.uniform(0.8, 1.0), Hl), center=True)
    else:
        head = M.Manifold.cylinder(Hl, s / 2, s / 2 * rng.uniform(0.7, 1.0), SEGMENTS, center=True)
    head = head.translate((Lh / 2 - s / 2 - 0.004, 0.0, (up - 0.5) * Hl))
    return [handle, head], [1, 0]


BUILDERS = {"mug": mug, "remote": remote, "knife": knife, "hammer": hammer}


def make_shape(family: str, index: int, seed: int = DEFAULT_SEED) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One shape: vertices (V,3) float64 m, faces (F,3) int64, face_part (F,) int8 into PART_NAMES[family]."""
    rng = np.random.default_rng([int(seed), FAMILIES.index(family), int(index)])
    parts, labels = BUILDERS[family](rng)
    return _labelled_union(parts, labels)


# ---------------------------------------------------------------- the cache folder

def cache_root(count: int = DEFAULT_COUNT, seed: int = DEFAULT_SEED) -> Path:
    base = Path(os.environ.get("DEFORMGRASP_CACHE") or Path.home() / ".cache" / "deformgrasp").expanduser()
    return base / f"parametric-v{VERSION}-n{count}-s{seed}"


def _write_obj(path: Path, verts: np.ndarray, faces: np.ndarray) -> None:
    lines = ["# deformgrasp parametric shape, metres"]
    lines += [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def generate(root: Path, count: int = DEFAULT_COUNT, seed: int = DEFAULT_SEED) -> Path:
    """Write `count` shapes per family under `root` (atomically: built beside it, then renamed)."""
    root = Path(root)
    if (root / "COMPLETE").is_file():
        return root
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = root.parent / f".{root.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    for family in FAMILIES:
        d = tmp / family
        d.mkdir(parents=True)
        (d / "parts.json").write_text(json.dumps({"names": list(PART_NAMES[family])}) + "\n")
        for i in range(1, count + 1):
            v, f, p = make_shape(family, i, seed)
            _write_obj(d / f"{family}-{i:04d}.obj", v, f)
            np.save(d / f"{family}-{i:04d}.parts.npy", p)
    (tmp / "COMPLETE").write_text(json.dumps({"version": VERSION, "count": count, "seed": seed}) + "\n")
    try:
        os.replace(tmp, root) if not root.exists() else None
    except OSError:
        pass  # another process finished first; its folder is identical
    shutil.rmtree(tmp, ignore_errors=True)
    if not (root / "COMPLETE").is_file():  # a stale, incomplete folder from a killed run
        shutil.rmtree(root, ignore_errors=True)
        return generate(root, count, seed)
    return root


def parse_spec(rest: str) -> tuple[int, int]:
    """'' | 'COUNT' | 'COUNT:SEED' -> (count per family, seed)."""
    bits = [b for b in rest.split(":") if b] if rest else []
    try:
        count = int(bits[0]) if bits else DEFAULT_COUNT
        seed = int(bits[1]) if len(bits) > 1 else DEFAULT_SEED
    except ValueError:
        raise ValueError(f"parametric source: expected 'parametric', 'parametric:COUNT' or "
                         f"'parametric:COUNT:SEED', got 'parametric:{rest}'") from None
    if count < 1 or len(bits) > 2:
        raise ValueError(f"parametric source: bad spec 'parametric:{rest}' (COUNT must be >= 1)")
    return count, seed


def ensure(rest: str = "") -> Path:
    """The cache folder for a spec's (count, seed), generated on first use."""
    count, seed = parse_spec(rest)
    return generate(cache_root(count, seed), count, seed)


def candidates(root: Path) -> list[dict]:
    out = []
    for family in FAMILIES:
        for f in sorted((Path(root) / family).glob(f"{family}-*.obj")):
            out.append(dict(object_id=f"parametric-{f.stem}", category=family, synset="", source="parametric",
                            source_path=f.relative_to(root).as_posix(), source_scale=1.0))
    return out


def part_labels(mesh_path: Path) -> tuple[np.ndarray, list[str]] | None:
    """Sidecar labels of a mesh file: (face_part (F,) int, names) or None when it has none.

    Any source may ship them: `<stem>.parts.npy` beside the mesh and `parts.json` in its folder.
    """
    mesh_path = Path(mesh_path)
    npy = mesh_path.with_name(mesh_path.stem + ".parts.npy")
    names_file = mesh_path.with_name(mesh_path.stem + ".parts.json")
    if not names_file.is_file():
        names_file = mesh_path.parent / "parts.json"
    if not npy.is_file() or not names_file.is_file():
        return None
    names = json.loads(names_file.read_text())["names"]
    return np.load(npy).astype(np.int64), [str(n) for n in names]
