"""`watertight`: each source mesh as a closed, metric solid in the object frame (the `meshes` table).

Glue only: loads `obj.source_file` itself (so it is safe without ingest's checks), calls
`deformgrasp.geometry.watertight.make_watertight`, sizes the result and builds the row.

Size rule (size_mode `rules`): a category in `size_rules` gets that longest bbox side in
metres; any other object gets its smallest bbox side set to `default_min_side` (0.04 m,
Dex-Net's `obj_target_scale`), so it fits the default 0.05 m gripper across at least one
direction. `source` keeps the source's own scale (objects.source_scale: a URDF mesh scale,
or 1 for sources already in metres); `auto` (default) is `source` for the parametric
families, which are generated in metres with sizes that vary on purpose, else `rules`.
Frame: object = source * scale + offset, origin at the bbox centre of the watertight mesh.
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from ..geometry.watertight import MeshInputError, make_watertight, surface_fidelity
from ..meshio.geometry import load_mesh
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
    size_rules: dict[str, float] = Field(default_factory=lambda: {"remote": 0.20, "remote_control": 0.20, "mug": 0.12,
                                                                 "knife": 0.25, "hammer": 0.30},
                                         description="category -> longest bbox side in metres")
    default_min_side: float = Field(0.04, gt=0, description="smallest bbox side in metres for categories without a rule "
                                    "(Dex-Net obj_target_scale)")
    fidelity_samples: int = Field(20000, ge=100, description="surface samples per direction for the fidelity figures")


def metric_scale(extents: np.ndarray, category: str, source: str, source_scale: float, params: WatertightParams) -> float:
    """Metres per source unit under the recipe's size rule. extents : (3,) source-unit bbox sides."""
    mode = params.size_mode if params.size_mode != "auto" else ("source" if source == "parametric" else "rules")
    if mode == "source":
        return float(source_scale)
    if category in params.size_rules:
        return float(params.size_rules[category]) / float(np.max(extents))
    return float(params.default_min_side) / float(max(np.min(extents), 1e-12 * np.max(extents)))


def watertight(obj: ObjectInput, params: WatertightParams) -> list[dict]:
    import trimesh

    path = obj.source_file
    if not path.is_file():
        raise BadInput(f"source file missing: {obj.object['source_path']}")
    if path.stat().st_size == 0:
        raise BadInput(f"{path.name} is an empty file")
    src = load_mesh(path)
    try:
        v, f, info = make_watertight(src.vertices, src.faces, resolution=params.resolution,
                                     max_faces=params.max_faces, barrier=params.barrier,
                                     half_thickness=params.half_thickness, max_input_faces=params.max_input_faces)
    except MeshInputError as e:
        raise BadInput(f"{path.name}: {e}") from None
    fid = surface_fidelity(src.vertices, src.faces, v, f, count=params.fidelity_samples)
    lo, hi = v.min(axis=0), v.max(axis=0)
    scale = metric_scale(hi - lo, obj.object.get("category", ""), obj.object.get("source", ""),
                         float(obj.object.get("source_scale", 1.0) or 1.0), params)
    offset = -0.5 * (lo + hi) * scale
    verts = (v * scale + offset).astype(np.float32)
    m = trimesh.Trimesh(verts.astype(np.float64), f, process=False)
    return [dict(object_id=obj.object_id, vertices=verts, faces=f.astype(np.int32), volume=float(m.volume),
                 area=float(m.area), extents=m.extents.astype(np.float32), scale=scale, offset=offset.astype(np.float64),
                 method=info["method"], resolution=int(info["resolution"]), fidelity=fid["forward"],
                 fidelity_reverse=fid["reverse"], fidelity_visible=fid["visible"],
                 hidden_fraction=fid["hidden_fraction"], num_input_faces=int(info["num_input_faces"]),
                 num_components=int(info["num_components"]))]


# v2: closed convex parts a hair apart (the random_urdfs) are unioned (`hair_gap_union`), not flood-filled.
STAGE = Stage(name="watertight", table="meshes", reads=(), params=WatertightParams, process=watertight, version=2,
              doc="close every source mesh into a manifold solid (kept, unioned, or flood fill at 128^3), "
                  "size it in metres, centre it")
