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
somewhere (wall, handle, thickness): longest side mug 0.06-0.19 m, remote 0.10-0.26 m,
knife 0.15-0.34 m, hammer 0.20-0.40 m. Version 3 widens the non-uniform variation so that a
template's grasps placed rigidly on another member of its family can miss, land on another
part, or meet a width beyond the opening, unless the template is very close:
- the extents along each axis vary independently by x2-3 (mug height vs diameter; remote
  length vs width vs thickness; knife length vs blade height vs handle thickness; hammer
  handle length vs head length vs head cross-section);
- parts move relative to each other (mug handle height and reach; knife handle/blade split
  and the handle's drop below the spine; hammer head height on the handle and inset from
  its end);
- bodies are tapered or curved, so which grasps are antipodal depends on where they are
  (mug walls tapered either way and bulging or waisted; remotes narrowing and thinning
  towards one end and bowed along their length; tapered knife and hammer handles, the
  hammer's slightly bowed);
- some widths lie on either side of the 0.05 m opening (mug diameters 0.04-0.10 m, remote
  widths 0.03-0.07 m, hammer heads 0.02-0.055 m across).
(Version 1 drew nearly scale-like ranges; version 2 widened them, but with ~64 templates per
family the retrieved template was still 2.5-4.5 mm off the truth per bbox axis, below the
RFC's own 1 cm pose noise, so rigid transfer was nearly lossless by construction.)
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

VERSION = 3
FAMILIES = ("mug", "remote", "knife", "hammer")
PART_NAMES = {"mug": ("body", "handle"), "remote": ("body", "buttons"),
              "knife": ("blade", "handle"), "hammer": ("head", "handle")}
# Longest side (m) of each family, for the watertight stage's size rules.
SIZE_RANGES = {"mug": (0.06, 0.19), "remote": (0.10, 0.26), "knife": (0.15, 0.34), "hammer": (0.20, 0.40)}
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

def _bend(solid, along: int, off: int, sag: float, half_length: float):
    """Bow a solid: move each vertex across `off` by sag * (1 - (x / half_length)^2), x its coordinate
    along `along` (the middle moves by sag, the ends stay). The solid must be finely divided along `along`."""

    def warp(v):
        v = np.array(v, dtype=np.float64)
        v[:, off] += sag * (1.0 - np.clip(v[:, along] / half_length, -1.0, 1.0) ** 2)
        return v

    return solid.warp_batch(warp) if sag else solid


def _profile_radius(z, H: float, Rb: float, Rm: float, Rt: float):
    """Outer radius of a mug body at height z: the quadratic through (0, Rb), (H/2, Rm), (H, Rt)."""
    s = np.asarray(z, np.float64) / H
    return Rb * (1 - s) * (1 - 2 * s) + 4 * Rm * s * (1 - s) + Rt * s * (2 * s - 1)


def mug(rng: np.random.Generator):
    """Revolved cup with a bottom, plus a half-ring handle on +x. Parts: body 0, handle 1.

    Height and radius vary independently (x2.7, x2.5: squat bowls to tall, narrow mugs; diameters
    0.04-0.10 m, either side of the 0.05 m opening); the wall is tapered either way and bulges or
    waists (a quadratic profile), so which grasps are antipodal depends on height; the handle
    sits anywhere from low to high on the wall, with its own reach and thickness.
    """
    H = rng.uniform(0.06, 0.16)
    Rb = rng.uniform(0.02, 0.05)  # outer radius at the bottom
    Rt = Rb * rng.uniform(0.7, 1.4)  # and at the rim
    Rm = 0.5 * (Rb + Rt) * rng.uniform(0.85, 1.2)  # and half-way up: bulging or waisted
    t = rng.uniform(0.003, 0.007)
    tb = rng.uniform(0.005, 0.012)
    zs = np.linspace(0.0, H, 6)
    outer = [(float(_profile_radius(z, H, Rb, Rm, Rt)), float(z)) for z in zs]
    inner = [(float(_profile_radius(z, H, Rb, Rm, Rt) - t), float(z)) for z in np.linspace(H, tb, 6)]
    body = M.Manifold.revolve(M.CrossSection([[(0.0, 0.0)] + outer + inner + [(0.0, tb)]]), 2 * SEGMENTS)
    # Handle: an elliptic half-ring in the x-z plane, its ends buried in the wall.
    zc = H * rng.uniform(0.3, 0.7)
    half_h = max(0.008, min(H * rng.uniform(0.18, 0.4), min(zc, H - zc) - 0.004))
    reach = rng.uniform(0.012, 0.045)
    r_tube = rng.uniform(0.003, 0.008)
    if rng.uniform() < 0.5:
        tube = M.CrossSection.circle(r_tube, SEGMENTS // 2)
    else:
        tube = _rounded_rect(2 * r_tube, 2.6 * r_tube, 0.5 * r_tube)
    # A torus of major radius R0 carrying the tube, scaled in x/z to an ellipse, +x half kept.
    R0 = 0.5 * (reach + half_h)
    torus = M.Manifold.revolve(tube.translate((R0, 0.0)), SEGMENTS)  # in the x-y plane
    torus = torus.rotate((90.0, 0.0, 0.0))  # now in the x-z plane
    torus = torus.scale((reach / R0, 1.0, half_h / R0))
    r_wall = float(np.min(_profile_radius(np.linspace(zc - half_h, zc + half_h, 5), H, Rb, Rm, Rt)))
    keep = M.Manifold.cube((reach + 2 * r_tube + 0.01, 4 * r_tube + 0.01, 2 * (half_h + 2 * r_tube) + 0.01))
    keep = keep.translate((0.0, -(2 * r_tube + 0.005), -(half_h + 2 * r_tube + 0.005)))
    handle = (torus ^ keep).translate((r_wall - 0.5 * t, 0.0, zc))
    return [body, handle], [0, 1]


def remote(rng: np.random.Generator):
    """Rounded slab tapered in width and thickness, bowed along its length, with buttons on top.
    Parts: body 0, buttons 1.

    Length, width and thickness are independent (x2.6, x2.3, x3; widths 0.03-0.07 m, either side
    of the 0.05 m opening); the +x end is narrower and thinner (so the sides are not parallel and a
    grasp's antipodal direction depends on where it is), and the body bows up or down by up to 8%
    of its length (a grasp across the thickness tilts with the bow).
    """
    L = rng.uniform(0.10, 0.26)
    W = rng.uniform(0.03, 0.07)
    T = rng.uniform(0.01, 0.03)
    taper_w, taper_t = rng.uniform(0.55, 1.0), rng.uniform(0.6, 1.0)  # +x end relative to -x end
    r = min(rng.uniform(0.3, 0.5) * T, 0.3 * W)
    section = _rounded_rect(W, T, r)  # width along x, thickness along y of the section; extruded along z
    body = M.Manifold.extrude(section, L, 16, 0.0, (taper_w, taper_t)).translate((0.0, 0.0, -L / 2))
    body = body.rotate((0.0, 0.0, 90.0)).rotate((0.0, 90.0, 0.0))  # section (x, y) -> (y, z); length -> x
    # the +x end is now where the extrusion started (the -z end): put the narrow end at +x
    body = body.mirror((1.0, 0.0, 0.0)) if _end_width(body, +1) > _end_width(body, -1) else body
    rows = int(rng.integers(3, 7))
    cols = int(rng.integers(2, 4))
    rb = rng.uniform(0.0025, 0.0045)
    hb = rng.uniform(0.0015, 0.0035)
    x0, x1 = -L / 2 + rng.uniform(0.25, 0.45) * L, L / 2 - 0.015
    wmin = W * taper_w
    ys = np.linspace(-1, 1, cols) * max(wmin / 2 - rb - 0.005, 0.0) if cols > 1 else np.zeros(1)
    buttons = []
    for x in np.linspace(x0, x1, rows):
        top = 0.5 * T * (1 + (taper_t - 1) * (x + L / 2) / L)  # the top surface's height at x
        for y in ys:
            b = M.Manifold.cylinder(hb + 0.002, rb, rb, SEGMENTS // 2)
            buttons.append(b.translate((float(x), float(y), top - 0.002)))
    if rng.uniform() < 0.7:  # a bigger power button near the -x end
        rp = min(rb * 1.5, 0.4 * W)
        xp = -L / 2 + max(0.02, 0.12 * L)
        top = 0.5 * T * (1 + (taper_t - 1) * (xp + L / 2) / L)
        buttons.append(M.Manifold.cylinder(hb + 0.002, rp, rp, SEGMENTS // 2).translate((xp, 0.0, top - 0.002)))
    sag = L * rng.uniform(0.0, 0.08) * (1 if rng.uniform() < 0.5 else -1)
    parts = [_bend(p, 0, 2, sag, L / 2) for p in [body] + buttons]
    return parts, [0] + [1] * len(buttons)


def _end_width(solid, side: int) -> float:
    """y extent of a solid's vertices at its -x (side -1) or +x (side +1) end."""
    v = np.asarray(solid.to_mesh().vert_properties)[:, :3]
    x = v[:, 0]
    end = v[np.abs(x - (x.max() if side > 0 else x.min())) < 1e-9]
    return float(np.ptp(end[:, 1]))


def knife(rng: np.random.Generator):
    """Thin blade (straight spine, curved edge, pointed tip) and a tapered rounded handle. Parts: blade 0, handle 1.

    The handle/blade split moves along the knife (handle 25-60% of it), the blade's height varies
    x3.3 (paring to chef's knife), the tip drops by up to 80% of the blade height, and the handle
    sits anywhere from level with the spine to well below it, tapering towards its end.
    """
    total = rng.uniform(0.15, 0.34)
    Lh = total * rng.uniform(0.25, 0.6)
    Lb = total - Lh
    hh = rng.uniform(0.012, 0.034)  # handle height (z)
    th = rng.uniform(0.008, 0.024)  # handle thickness (y)
    hb = rng.uniform(0.015, 0.05)  # blade height at its base
    tb = rng.uniform(0.0025, 0.0045)
    drop = rng.uniform(0.0, 0.8)  # how far the tip sits below the spine, in blade heights
    spine = hh * rng.uniform(0.1, 0.6)  # the spine's height over the handle's axis
    # Blade outline in the x-z plane: spine on top, the edge curving up to the tip.
    s = np.linspace(0, 1, 16)
    edge_z = (spine - hb) + (hb * (1 - drop)) * s**2.2
    tip = (Lb, spine - hb * drop * 0.5)
    pts = [(-0.012, spine), (Lb * 0.9, spine), tip] + [(float(Lb * si), float(z)) for si, z in zip(s[::-1], edge_z[::-1])]
    pts[-1] = (-0.012, spine - hb)
    pts = pts[::-1]  # counter-clockwise, or the cross-section reads it as a hole
    blade = M.Manifold.extrude(M.CrossSection([pts]), tb).translate((0.0, 0.0, -tb / 2))
    blade = blade.rotate((90.0, 0.0, 0.0))  # extrusion axis z -> y; outline now in x-z
    taper = rng.uniform(0.65, 1.0)  # the handle's end relative to where it meets the blade
    section = _rounded_rect(hh, th, 0.45 * min(hh, th))  # height along x, thickness along y; extruded along z
    handle = M.Manifold.extrude(section, Lh, 8, 0.0, (taper, taper)).rotate((0.0, -90.0, 0.0))
    # the extrusion ran from x = 0 towards -x (rotate -90 about y maps z -> -x, x -> z)
    return [blade, handle], [0, 1]


def hammer(rng: np.random.Generator):
    """Tapered, slightly bowed elliptic handle along x with a box or round head across it along z.
    Parts: head 0, handle 1.

    Handle length x2, grip width x2.2 with its own thickness and taper; head length x2.8 and
    cross-section 0.02-0.055 m (either side of the 0.05 m opening); the head sits anywhere from
    15% to 65% above the handle and up to 3 cm in from the handle's end.
    """
    Lh = rng.uniform(0.2, 0.4)
    a = rng.uniform(0.018, 0.04)  # handle width (z) at the grip end
    b = a * rng.uniform(0.5, 0.9)  # handle thickness (y)
    taper = rng.uniform(0.5, 0.95)  # size at the head end relative to the grip end
    ell = M.CrossSection.circle(0.5, SEGMENTS).scale((a, b))  # a ends up along z, b along y
    handle = M.Manifold.extrude(ell, Lh, 12, 0.0, (taper, taper)).rotate((0.0, 90.0, 0.0))
    handle = handle.translate((-Lh / 2, 0.0, 0.0))
    handle = _bend(handle, 0, 2, Lh * rng.uniform(-0.04, 0.04), Lh / 2)
    Hl = rng.uniform(0.06, 0.17)  # head length (z)
    s = rng.uniform(0.02, 0.055)  # head cross-section
    up = rng.uniform(0.15, 0.65)  # share of the head above the handle
    inset = rng.uniform(0.0, 0.03)  # how far the handle's end sticks out past the head
    if rng.uniform() < 0.5:
        head = M.Manifold.cube((s, s * rng.uniform(0.7, 1.0), Hl), center=True)
    else:
        head = M.Manifold.cylinder(Hl, s / 2, s / 2 * rng.uniform(0.6, 1.0), SEGMENTS, center=True)
    head = head.translate((Lh / 2 - s / 2 - 0.004 - inset, 0.0, (up - 0.5) * Hl))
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
