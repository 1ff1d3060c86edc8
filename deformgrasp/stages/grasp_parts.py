"""`grasp_parts`: the part under each contact of every grasp, and whether the grasp is on the preferred part.

A contact takes the part of the watertight face nearest to it (object frame); a grasp holds
`part` when both contacts agree, else 'mixed'. `prefer` maps a category to a part name
("grasp the mug by its handle"): `preferred` is true for grasps on that part, and for every
grasp of a category without a preference. With `keep_only_preferred`, other grasps are
dropped (an object left with none is an errors row naming the part).
"""
from __future__ import annotations

import numpy as np
from pydantic import Field

from ..geometry.part_labels import nearest_faces
from ..schemas import arrow as A
from .base import BadInput, ObjectInput, Params, Stage

MIXED = "mixed"


class GraspPartsParams(Params):
    prefer: dict[str, str] = Field(default_factory=lambda: {"mug": "handle"},
                                   description="category -> the part its grasps should hold, e.g. {mug: handle}")
    keep_only_preferred: bool = Field(False, description="drop grasps not on the preferred part instead of marking them")


def grasp_parts(obj: ObjectInput, params: GraspPartsParams) -> list[dict]:
    g = obj.table("grasps")
    if g.num_rows == 0:
        raise BadInput("object has no grasps")
    m = obj.row("meshes")
    p = obj.row("parts")
    face_part = np.asarray(p["face_part"])
    names = [str(n) for n in p["part_names"]]
    if len(face_part) != len(m["faces"]):
        raise BadInput(f"parts row has {len(face_part)} labels for {len(m['faces'])} mesh faces (stale parts table?)")
    ca = np.asarray(A.to_numpy(g.column("contact_a")), np.float64).reshape(-1, 3)
    cb = np.asarray(A.to_numpy(g.column("contact_b")), np.float64).reshape(-1, 3)
    tri, _ = nearest_faces(m["vertices"], m["faces"], np.concatenate([ca, cb]))
    lab = np.asarray(names, dtype=object)[face_part[tri]]
    pa_, pb_ = lab[:len(ca)], lab[len(ca):]
    part = np.where(pa_ == pb_, pa_, MIXED)
    ids = (np.asarray(A.to_numpy(g.column("grasp_id")), np.int64) if "grasp_id" in g.column_names
           else np.arange(g.num_rows, dtype=np.int64))
    want = params.prefer.get(str(obj.object.get("category", "")))
    if want is not None and want not in names and names != ["unlabeled"]:
        obj.warn(f"prefer names part {want!r}, which this object does not have (parts: {', '.join(names)})")
    preferred = np.ones(len(part), bool) if want is None else (part == want)
    rows = [dict(object_id=obj.object_id, grasp_id=int(i), part_a=str(a), part_b=str(b), part=str(c), preferred=bool(k))
            for i, a, b, c, k in zip(ids, pa_, pb_, part, preferred)]
    if params.keep_only_preferred:
        rows = [r for r in rows if r["preferred"]]
        if not rows:
            raise BadInput(f"no grasp holds the preferred part {want!r} (keep_only_preferred is on)")
    return rows


STAGE = Stage(name="grasp_parts", table="grasp_parts", reads=("grasps", "meshes", "parts"), params=GraspPartsParams,
              process=grasp_parts, doc="the part each grasp holds, and whether it is the category's preferred part")
