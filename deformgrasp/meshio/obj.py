"""Wavefront OBJ sources as render VisualParts, parsed by tinyobjloader (the C++ parser pybullet uses).

Why not trimesh for OBJ: trimesh parses face lines in Python; a file that mixes triangles and
quads (the bundled mug) takes its per-line fallback, 6 ms for 456 faces, and the duck's 4212
faces take 10 ms. tinyobjloader takes 0.6 and 3.5 ms. A 137 px view renders in ~1 ms, so at 24
views the parse alone was 4-25% of the render time, the largest per-object cost of the stage.
Other formats, and any OBJ this parser rejects, still go through trimesh (meshio.visual).

What the trimesh path did and this keeps:
- one part per material; faces without a material get the plain default colour;
- corners sharing (v, vt, vn) become one vertex (vt only in textured parts, vn only where
  every corner of the part has one);
- normals from the file, else face normals summed per position (trimesh weights them by angle,
  this by area, the common cheaper choice; summed over the whole mesh, so they do not break at
  UV seams or material borders);
- material and texture files are read only through materials.read_beside (inside the
  source root, same warnings); textures decoded and coloured by the same rules (materials).
Polygons are triangulated by tinyobjloader: as trimesh's fan for convex ones; a concave cap
(aliengo's calf.obj has a 30- and a 40-gon) no longer gets overlapping fan triangles.

tinyobjloader 2.0.0rc13's `numpy_indices()` repeats the vertex index (measured), so the
per-kind index accessors are used; tests compare the parts with trimesh's on real files.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .materials import decode_texture, drawn_rgba
from .parts import DEFAULT_RGBA, VisualPart


def _decode(data: bytes) -> str:
    # pybind11 takes str; odd bytes in a material file must not stop the parse
    return data.decode("utf-8", "replace")


PACKED_LIMIT = 2 ** 62
_MTLLIB = re.compile(r"^[ \t]*mtllib[ \t]+(.*?)[ \t]*$", re.MULTILINE)


def _mtllibs(obj_text: str) -> list[str]:
    # a regex over the whole file costs 1 ms on the duck; the word is rare, so look for it first
    out, at = [], obj_text.find("mtllib")
    while at >= 0:
        start = obj_text.rfind("\n", 0, at) + 1
        end = obj_text.find("\n", at)
        out += [m for m in _MTLLIB.findall(obj_text[start:end if end >= 0 else len(obj_text)]) if m]
        at = obj_text.find("mtllib", end) if end >= 0 else -1
    return out


def area_weighted_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) unit vertex normals: the sum of the adjacent faces' normals, each weighted by its area
    (the cross product's length). Vertices on no face, or only degenerate ones, get zeros."""
    tri = points[faces]  # (m, 3, 3)
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    idx = faces.reshape(-1)
    out = np.stack([np.bincount(idx, np.repeat(fn[:, c], 3), minlength=len(points)) for c in range(3)], 1)
    out /= np.maximum(np.linalg.norm(out, axis=1), 1e-300)[:, None]
    return out


@dataclass
class _Obj:
    """What tinyobjloader read: positions V (n, 3), normals VN, UVs VT; per corner (3 per face) the
    index of each (vi, ti, ni; -1 where absent); per face its material id (mi); per-vertex colours."""

    V: np.ndarray
    VN: np.ndarray
    VT: np.ndarray
    vi: np.ndarray
    ti: np.ndarray
    ni: np.ndarray
    mi: np.ndarray
    colours: np.ndarray
    materials: list


def _parse(path: Path, textures: bool, read) -> _Obj | None:
    """The OBJ (and its MTLs, when textures) through tinyobjloader, or None where it cannot be trusted."""
    try:
        import tinyobjloader  # an optional speed-up: trimesh reads every OBJ without it
    except ImportError:
        return None
    text = _decode(path.read_bytes())
    low = text.lower()
    if "nan" in low or "inf" in low:
        # tinyobjloader reads an unparsable number as 0 (bundled random_urdfs/168 has NaN vertices:
        # it became a point at the origin); trimesh keeps the NaN, which later checks report
        return None
    mtl = []
    if textures:
        for name in _mtllibs(text):
            try:
                mtl.append(_decode(read(name)))
            except FileNotFoundError:
                pass
    reader = tinyobjloader.ObjReader()
    config = tinyobjloader.ObjReaderConfig()
    config.triangulate = True
    try:
        if not reader.ParseFromString(text, "\n".join(mtl), config):
            return None
    except Exception:  # the binding's own failures: trimesh decides
        return None
    attrib = reader.GetAttrib()
    vi, ti, ni, mi = [], [], [], []
    for shape in reader.GetShapes():
        m = shape.mesh
        nfv = np.asarray(m.num_face_vertices, np.int64)
        if len(nfv) and (nfv != 3).any():
            return None
        vi.append(np.asarray(m.vertex_indices(), np.int64))
        ti.append(np.asarray(m.texcoord_indices(), np.int64))
        ni.append(np.asarray(m.normal_indices(), np.int64))
        mi.append(np.asarray(m.material_ids, np.int64))
    if not vi or not sum(len(a) for a in vi):
        raise ValueError(f"{path.name} has no faces")
    # per-vertex colours (`v x y z r g b`); tinyobjloader fills 1.0 where a file has none
    return _Obj(np.asarray(attrib.vertices, np.float64).reshape(-1, 3),
                np.asarray(attrib.normals, np.float64).reshape(-1, 3),
                np.asarray(attrib.texcoords, np.float64).reshape(-1, 2),
                *(np.concatenate(a) for a in (vi, ti, ni, mi)),
                np.asarray(attrib.colors, np.float64).reshape(-1, 3) if textures else np.zeros((0, 3)),
                reader.GetMaterials() if textures else [])


def _merge_corners(o: _Obj, cv, ct, cn, use_t: bool, use_n: bool):
    """(first, inverse): corners sharing (v, vt, vn) become one vertex; vt only when use_t, vn only
    when use_n. One packed int64 key while the counts allow, else rows (same result)."""
    if (len(o.V) + 1) * (len(o.VT) + 1) * (len(o.VN) + 1) < PACKED_LIMIT:
        key = cv
        if use_t:
            key = key * (len(o.VT) + 1) + ct
        if use_n:
            key = key * (len(o.VN) + 1) + cn
        _, first, inv = np.unique(key, return_index=True, return_inverse=True)
        return first, inv
    rows = np.stack([cv, ct if use_t else 0 * cv, cn if use_n else 0 * cv], 1)
    _, first, inv = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    return first, inv.reshape(-1)


def load_obj_parts(path: Path, root: Path, scale: float, offset: np.ndarray, warn: Callable[[str], None],
                   textures: bool, read) -> list | None:
    """VisualParts of an OBJ (object frame: source * scale + offset), or None when tinyobjloader
    cannot parse it (the caller then uses trimesh).

    read : read(name) -> bytes of a file named relative to the model folder, raising
           FileNotFoundError (after warning) for missing or refused files (materials.read_beside).
    """
    o = _parse(path, textures, read)
    if o is None:
        return None
    if len(o.vi) % 3 or len(o.mi) * 3 != len(o.vi) or o.vi.min() < 0 or o.vi.max() >= len(o.V) \
            or o.ti.max() >= len(o.VT) or o.ni.max() >= len(o.VN):
        return None  # something this reading does not understand: trimesh decides
    normals_all = None
    coloured = len(o.colours) == len(o.V) and bool(len(o.V)) and not np.all(o.colours == 1.0)
    images: dict[str, object] = {}
    parts = []
    offset = np.asarray(offset, np.float64).reshape(3)
    for mat_id in np.unique(o.mi):
        sel = np.flatnonzero(o.mi == mat_id)
        corners = (sel[:, None] * 3 + np.arange(3)).reshape(-1)
        cv, ct, cn = o.vi[corners], o.ti[corners], o.ni[corners]
        img, rgba = None, DEFAULT_RGBA
        if 0 <= mat_id < len(o.materials):
            img, rgba = _material(o.materials[mat_id], images, read, warn)
        elif coloured:
            rgba = tuple(float(c) for c in o.colours[np.unique(cv)].mean(0).clip(0, 1)) + (1.0,)
            warn(f"{path.name} has per-vertex/face colours; pybullet shapes take one colour, so they are averaged")
        if img is not None and (ct < 0).any():
            warn(f"a textured part of {path.name} has no per-vertex UVs: rendered without its texture")
            img = None
        use_t = img is not None
        use_n = bool(len(cn)) and (cn >= 0).all()
        first, inv = _merge_corners(o, cv, ct, cn, use_t, use_n)
        pos = cv[first]
        if use_n:
            nrm = o.VN[cn[first]]
            nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1), 1e-300)[:, None]
        else:
            if normals_all is None:
                normals_all = area_weighted_normals(o.V, o.vi.reshape(-1, 3))
            nrm = normals_all[pos]
        parts.append(VisualPart(o.V[pos] * float(scale) + offset, inv.reshape(-1, 3).astype(np.int32), nrm,
                                o.VT[ct[first]] if use_t else None, img, rgba))
    return parts


def _material(mat, images: dict, read, warn) -> tuple[object | None, tuple]:
    """(texture image or None, rgba) of a tinyobjloader material; images caches decoded textures by name."""
    kd = [float(c) for c in mat.diffuse]
    alpha = float(mat.dissolve)
    rgba = (kd[0], kd[1], kd[2], alpha if 0 < alpha <= 1 else 1.0)
    name = str(mat.diffuse_texname).strip()
    if not name:
        return None, rgba
    if name not in images:
        try:
            images[name] = decode_texture(read(name), warn)
        except Exception:  # missing, refused or unreadable: read() has said which
            images[name] = None
    img = images[name]
    return img, drawn_rgba(rgba, img is not None)
