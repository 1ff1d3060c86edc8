"""`parts`: per-face part labels on the watertight mesh, carried over from the source's sidecar labels.

The source mesh (as ingest loads it, faces in file order) is mapped into the object frame
with object = source * scale + offset (the `meshes` row's scale and offset, applied to the
file's raw coordinates), and each watertight face takes the label of the source face
nearest its centroid (`geometry.part_labels.transfer_face_labels`). Sources without
sidecar labels give one part, 'unlabeled', and `labeled = false`; that is not an error.
"""
from __future__ import annotations

import numpy as np
from pydantic import Field

from ..geometry.mesh import source_to_object
from ..geometry.part_labels import transfer_face_labels
from ..meshio.geometry import load_mesh
from ..sources.parametric import part_labels
from .base import BadInput, ObjectInput, Params, Stage

UNLABELED = "unlabeled"


class PartsParams(Params):
    warn_distance: float = Field(0.005, gt=0, description="warn when a watertight face centroid is farther than "
                                 "this (m) from the source face it takes its label from")


def source_labels(obj: ObjectInput) -> tuple[np.ndarray, list[str]] | None:
    try:
        return part_labels(obj.source_file)
    except (OSError, ValueError, KeyError) as e:
        obj.warn(f"part labels beside {obj.object.get('source_path')} are unreadable ({e}); using '{UNLABELED}'")
        return None


def parts(obj: ObjectInput, params: PartsParams) -> list[dict]:
    m = obj.row("meshes")
    faces = np.asarray(m["faces"])
    if len(faces) == 0:
        raise BadInput("meshes row has no faces")
    found = source_labels(obj)
    if found is not None:
        labels, names = found
        src = load_mesh(obj.source_file)
        if len(labels) != len(src.faces):
            obj.warn(f"{len(labels)} part labels for {len(src.faces)} source faces; using '{UNLABELED}'")
            found = None
        elif len(labels) and (labels.min() < 0 or labels.max() >= len(names)):
            obj.warn(f"part labels outside 0..{len(names) - 1}; using '{UNLABELED}'")
            found = None
    if found is None:
        return [dict(object_id=obj.object_id, face_part=np.zeros(len(faces), np.int16), part_names=[UNLABELED],
                     labeled=False, label_distance=0.0)]
    src_obj = source_to_object(src.vertices, float(m["scale"]), np.asarray(m["offset"], np.float64))
    face_part, dist = transfer_face_labels(src_obj, src.faces, labels, m["vertices"], faces)
    worst = float(dist.max())
    if worst > params.warn_distance:
        obj.warn(f"a watertight face is {worst * 1000:.1f} mm from the nearest source face; its label may be wrong")
    return [dict(object_id=obj.object_id, face_part=face_part.astype(np.int16), part_names=list(names),
                 labeled=True, label_distance=worst)]


STAGE = Stage(name="parts", table="parts", reads=("meshes",), params=PartsParams, process=parts,
              doc="per-face part labels of the watertight mesh, from the source's sidecar labels")
