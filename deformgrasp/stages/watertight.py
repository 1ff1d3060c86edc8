"""`watertight`: each source mesh as a closed, metric solid in the object frame (the `meshes` table).

Glue only: loads `obj.source_file` itself (so it is safe without ingest's checks), calls
`deformgrasp.geometry.watertight.make_watertight`, sizes the result and builds the row.

Size rule (size_mode `rules`): a category in `size_rules` gets that longest bbox side in
metres; a ShapeNet model whose category has no rule gets its synset's real-world longest side
(`synset_sizes`: the table of all 55 ShapeNetCore synsets in `sources/shapenet_sizes.py`,
docs/sizes.md; ACRONYM's choice of real sizes, not Dex-Net's gripper scale); any other object gets its smallest bbox side set to `default_min_side` (0.04 m,
Dex-Net's `obj_target_scale`), so it fits the default 0.05 m gripper across at least one
direction, unless that makes its longest side over `max_longest_side` (0.30 m): a thin object
(a phone, a plate) gets that longest side instead, not ten times its size. `source` keeps the
source's own scale (objects.source_scale: a URDF mesh scale, or 1 for sources already in
metres); `auto` (default) is `source` for the parametric families, which are generated in
metres with sizes that vary on purpose, else `rules`.
Flat inputs: a source thinner than `min_thickness` (1%) of its longest side, measured along its
principal axes (so a tilted sheet counts), has no volume to close, voxelize or grasp; it is
refused in words instead of being closed into a slab and sized up (a 1 m triangle became a
10 x 10 m sheet 4 cm thick).
Frame: object = source * scale + offset, origin at the bbox centre of the watertight mesh.
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, PositiveFloat

from ..geometry.load_safe import load_problems, weld_and_split
from ..geometry.watertight import MeshInputError, make_watertight, surface_fidelity
from ..meshio.geometry import load_mesh
from ..sources.shapenet_sizes import synset_sizes
from .base import BadInput, ObjectInput, Params, Stage


class WatertightParams(Params):
    resolution: int = Field(128, ge=16, le=512, description="flood-fill grid cells along the longest bbox side")
    max_faces: int = Field(20000, ge=100, description="output face budget; larger results are decimated")
    # 1.3M faces took 20 s and 2.3 GB here; above 1M the time and memory a worker needs stop being predictable.
    max_input_faces: int = Field(1_000_000, ge=1, description="source meshes with more faces are refused")
    barrier: float = Field(0.55, gt=0.5, lt=0.9, description="flood barrier radius in cells; gaps under twice it close")
    half_thickness: float = Field(0.25, ge=0, le=0.5, description="cells kept between result and source; sheets get twice it thick")
    size_mode: Literal["auto", "rules", "source"] = Field("auto", description="rules: size_rules/default_min_side; "
                                                          "source: objects.source_scale; auto: source for parametric, else rules")
    size_rules: dict[str, PositiveFloat] = Field(default_factory=lambda: {"remote": 0.20, "remote_control": 0.20, "mug": 0.12,
                                                                 "knife": 0.25, "hammer": 0.30},
                                         description="category -> longest bbox side in metres")
    synset_sizes: dict[str, PositiveFloat] = Field(default_factory=synset_sizes, description="ShapeNet synset -> longest "
                                                   "bbox side in metres (real-world sizes, docs/sizes.md), for objects "
                                                   "whose category has no size_rules entry; {} scales them to the gripper")
    default_min_side: float = Field(0.04, gt=0, description="smallest bbox side in metres for categories without a rule "
                                    "(Dex-Net obj_target_scale)")
    target_distance: float = Field(0.004, gt=0, description="refine the flood fill (resolution doubled) while the "
                                   "95th-percentile distance from visible source samples to it is over this share "
                                   "of the diagonal (the goal is 0.005)")
    max_resolution: int = Field(512, ge=16, le=1024, description="finest flood-fill resolution the refinement may use")
    # 16M nodes is 256^3 for a cube, 512 x 64 x 160 for a flat bench: ~0.5 GB of grid arrays at most
    max_grid_nodes: int = Field(16_000_000, ge=1000, description="the refinement stops before a grid larger than this")
    max_longest_side: float = Field(0.30, gt=0, description="categories without a rule: the longest bbox side in metres "
                                    "is at most this, so a thin object is not blown up by default_min_side")
    min_thickness: float = Field(0.01, ge=0, lt=1, description="a source thinner than this share of its longest side "
                                 "(along its principal axes) is refused: a sheet has no volume; 0 keeps them")
    fidelity_samples: int = Field(20000, ge=100, description="surface samples per direction for the fidelity figures")


def metric_scale(extents: np.ndarray, category: str, source: str, source_scale: float, params: WatertightParams,
                 synset: str = "") -> float:
    """Metres per source unit under the recipe's size rule. extents : (3,) source-unit bbox sides.

    Order: the category's `size_rules` entry, else the synset's real-world size (`synset_sizes`), else Dex-Net's
    smallest side `default_min_side`, with the longest side capped at `max_longest_side`."""
    mode = params.size_mode if params.size_mode != "auto" else ("source" if source == "parametric" else "rules")
    if mode == "source":
        return float(source_scale)
    if category in params.size_rules:
        return float(params.size_rules[category]) / float(np.max(extents))
    if synset and synset in params.synset_sizes:
        return float(params.synset_sizes[synset]) / float(np.max(extents))
    to_min_side = float(params.default_min_side) / float(max(np.min(extents), 1e-12 * np.max(extents)))
    return min(to_min_side, float(params.max_longest_side) / float(np.max(extents)))


def thickness_share(vertices: np.ndarray, faces: np.ndarray) -> float | None:
    """The mesh's extent along its thinnest principal axis over that along its longest (0: flat), or
    None when its faces have no area at all (collinear or coincident points: `clean_mesh` says so)."""
    f = np.asarray(faces)
    used = np.unique(f)
    x = np.asarray(vertices, np.float64) - np.asarray(vertices, np.float64)[used].mean(axis=0)
    x = x / max(float(np.abs(x[used]).max()), 1e-300)  # unit size: nothing under- or overflows
    tri = x[f]
    if not np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).any():
        return None
    _, axes = np.linalg.eigh(x[used].T @ x[used])
    extent = np.ptp(x[used] @ axes, axis=0)
    return float(extent.min() / extent.max())


def refuse_flat(name: str, vertices: np.ndarray, faces: np.ndarray, params: WatertightParams) -> None:
    share = thickness_share(vertices, faces)
    if share is not None and share < params.min_thickness:
        raise BadInput(f"{name} has no volume to speak of: it is {share:.2%} as thick as it is long, under "
                       f"watertight.min_thickness={params.min_thickness:g}; a sheet or a single face cannot be made "
                       f"a solid to voxelize or grasp")


# A meshes row's vertices are at least this far apart and each face at least this high (metres), so
# that loading it the ordinary way, trimesh.Trimesh(vertices, faces), which merges vertices rounding
# to one 1e-8 m grid point, keeps it closed: 10x that merge distance, far below any feature kept
# (a 128^3 flood-fill cell of the smallest object, 4 cm, is 0.3 mm).
LOAD_TOL_M = 1e-7


def _as_stored(v: np.ndarray, f: np.ndarray, scale: float):
    """(float32 metres as the row stores them, offset, load problems) of a result in source units."""
    lo, hi = v.min(axis=0), v.max(axis=0)
    offset = -0.5 * (lo + hi) * scale
    verts = (v * scale + offset).astype(np.float32)
    return verts, offset, load_problems(verts, f, LOAD_TOL_M)


def closed_for_every_loader(src, obj: ObjectInput, params: WatertightParams):
    """(v, f, info, scale, verts32, offset): a solid whose stored row stays closed however it is loaded.

    The stage's final check: after the conversion, weld what sits closer than LOAD_TOL_M and split
    pinched vertices (`load_safe`); when that cannot make the row safe, convert again by the flood
    fill; what still fails is a BadInput, so a violating row is never written."""
    problems: list[str] = []
    sv = np.asarray(src.vertices, np.float64)
    if sv.ndim == 2 and sv.shape[1] == 3 and len(sv) and np.isfinite(sv).all() and np.ptp(sv, axis=0).max() > 0:
        # The flood fill keeps its vertices LOAD_TOL_M apart, with room to spare, at the size the row
        # will have (the rule's scale from the source's bbox; the result's differs by a fraction of a cell).
        ext = np.ptp(sv, axis=0)
        metres = metric_scale(ext, obj.object.get("category", ""), obj.object.get("source", ""),
                              float(obj.object.get("source_scale", 1.0) or 1.0), params,
                              str(obj.object.get("synset") or "")) * float(np.linalg.norm(ext))
        min_gap = max(1e-5, 4 * LOAD_TOL_M / metres)
    else:
        min_gap = 1e-5  # make_watertight refuses it with its reason
    for keep_closed in (True, False):
        v, f, info = make_watertight(src.vertices, src.faces, resolution=params.resolution,
                                     max_faces=params.max_faces, barrier=params.barrier,
                                     half_thickness=params.half_thickness, max_input_faces=params.max_input_faces,
                                     keep_closed=keep_closed, min_gap=min_gap,
                                     target_distance=params.target_distance, max_resolution=params.max_resolution,
                                     max_grid_nodes=params.max_grid_nodes)
        scale = metric_scale(v.max(axis=0) - v.min(axis=0), obj.object.get("category", ""),
                             obj.object.get("source", ""), float(obj.object.get("source_scale", 1.0) or 1.0), params,
                             str(obj.object.get("synset") or ""))
        verts, offset, problems = _as_stored(v, f, scale)
        if problems:
            v, f = weld_and_split(v, f, LOAD_TOL_M / scale)
            verts, offset, problems = _as_stored(v, f, scale)
        if not problems:
            return v, f, info, scale, verts, offset
        if info["method"].startswith("flood_fill"):
            break
    raise BadInput(f"{obj.source_file.name}: its closed mesh would not stay closed when loaded with vertex "
                   f"merging ({problems[0]})")


def watertight(obj: ObjectInput, params: WatertightParams) -> list[dict]:
    import trimesh

    path = obj.source_file
    if not path.is_file():
        raise BadInput(f"source file missing: {obj.object['source_path']}")
    if path.stat().st_size == 0:
        raise BadInput(f"{path.name} is an empty file")
    src = load_mesh(path)
    if len(src.faces) <= params.max_input_faces:  # over it, make_watertight refuses it for its size
        refuse_flat(path.name, src.vertices, src.faces, params)
    try:
        v, f, info, scale, verts, offset = closed_for_every_loader(src, obj, params)
    except MeshInputError as e:
        raise BadInput(f"{path.name}: {e}") from None
    fid = surface_fidelity(src.vertices, src.faces, v, f, count=params.fidelity_samples)
    m = trimesh.Trimesh(verts.astype(np.float64), f, process=False)
    return [dict(object_id=obj.object_id, vertices=verts, faces=f.astype(np.int32), volume=float(m.volume),
                 area=float(m.area), extents=m.extents.astype(np.float32), scale=scale, offset=offset.astype(np.float64),
                 method=info["method"], resolution=int(info["resolution"]), fidelity=fid["forward"],
                 fidelity_reverse=fid["reverse"], fidelity_visible=fid["visible"],
                 hidden_fraction=fid["hidden_fraction"], distance_visible_p95=fid["visible_p95"],
                 distance_reverse_p95=fid["reverse_p95"], distance_hidden_p95=fid["hidden_p95"],
                 hidden_area=fid["hidden_area"], num_input_faces=int(info["num_input_faces"]),
                 num_components=int(info["num_components"]))]


# v2: closed convex parts a hair apart (the random_urdfs) are unioned (`hair_gap_union`), not flood-filled.
# v3: every row stays closed under trimesh's default load (LOAD_TOL_M); the work is done at unit size.
# v4: the fidelity figures use exact distances (libigl), not the k-d tree's upper bounds; a cap face (thin,
#     no short edge) is flipped away instead of refusing the object (the 975-face open cup).
# v5: the flood fill keeps its vertices apart at the row's size (`separate`): no real ShapeNet chair or rifle is
#     refused for merging on load any more; 95th-percentile distances over the source surface visible from outside
#     (distance_visible_p95, distance_reverse_p95, distance_hidden_p95, hidden_area).
# v6 (v5 on wip-input): a flat source (under min_thickness) is refused; without a category rule the longest side
#     is capped at max_longest_side; glTF sources are turned from Y-up to Z-up at load.
STAGE = Stage(name="watertight", table="meshes", reads=(), params=WatertightParams, process=watertight, version=6,
              doc="close every source mesh into a manifold solid (kept, unioned, or flood fill at 128^3), "
                  "size it in metres, centre it")
