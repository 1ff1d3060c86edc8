"""`watertight`: each source mesh as a closed, metric solid in the object frame (the `meshes` table).

Glue only: loads `obj.source_file` itself (so it is safe without ingest's checks), calls
`deformgrasp.geometry.watertight.make_watertight`, sizes the result and builds the row.

Size rule: with size_mode `longest` the longest bbox side becomes `size_rules[category]`
metres, or `default_size` for other categories; with `source` the URDF's own mesh scale
(objects.source_scale) is used. The default 0.15 m longest side keeps a typical object's
smallest side under a 0.085-0.1 m parallel-jaw gripper's opening.
Frame: object = source * scale + offset, origin at the bbox centre of the watertight mesh.
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from ..geometry.watertight import MeshInputError, make_watertight, surface_fidelity
from .base import BadInput, ObjectInput, Params, Stage
from .ingest import load_mesh


class WatertightParams(Params):
    resolution: int = Field(128, ge=16, le=512, description="flood-fill grid cells along the longest bbox side")
    max_faces: int = Field(20000, ge=100, description="output face budget; larger results are decimated")
    max_input_faces: int = Field(2_000_000, ge=1, description="source meshes with more faces are refused")
    barrier: float = Field(0.55, gt=0.5, lt=0.9, description="flood barrier radius in cells; gaps under twice it close")
    half_thickness: float = Field(0.25, ge=0, le=0.5, description="cells kept between result and source; sheets get twice it thick")
    size_mode: Literal["longest", "source"] = Field("longest", description="longest: size rules; source: objects.source_scale")
    size_rules: dict[str, float] = Field(default_factory=lambda: {"remote": 0.20, "mug": 0.12, "knife": 0.25, "hammer": 0.30},
                                         description="category -> longest bbox side in metres")
    default_size: float = Field(0.15, gt=0, description="longest bbox side in metres for categories without a rule")
    fidelity_samples: int = Field(20000, ge=100, description="surface samples per direction for the fidelity figures")


def metric_scale(extent_longest: float, category: str, source_scale: float, params: WatertightParams) -> float:
    """Metres per source unit under the recipe's size rule."""
    if params.size_mode == "source":
        return float(source_scale)
    return float(params.size_rules.get(category, params.default_size)) / float(extent_longest)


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
    scale = metric_scale(float((hi - lo).max()), obj.object.get("category", ""),
                         float(obj.object.get("source_scale", 1.0) or 1.0), params)
    offset = -0.5 * (lo + hi) * scale
    verts = (v * scale + offset).astype(np.float32)
    m = trimesh.Trimesh(verts.astype(np.float64), f, process=False)
    return [dict(object_id=obj.object_id, vertices=verts, faces=f.astype(np.int32), volume=float(m.volume),
                 area=float(m.area), extents=m.extents.astype(np.float32), scale=scale, offset=offset.astype(np.float32),
                 method=info["method"], resolution=int(info["resolution"]), fidelity=fid["forward"],
                 fidelity_reverse=fid["reverse"], fidelity_visible=fid["visible"],
                 hidden_fraction=fid["hidden_fraction"], num_input_faces=int(info["num_input_faces"]),
                 num_components=int(info["num_components"]))]


STAGE = Stage(name="watertight", table="meshes", reads=("objects",), params=WatertightParams, process=watertight, version=1,
              doc="close every source mesh into a manifold solid (flood fill at 128^3), size it in metres, centre it")
