"""`voxels`: solid + surface occupancy grids of the watertight mesh at each recipe resolution.

Reads `meshes`; writes one `voxels` row per (object, resolution). The cube, the voxel
rule and the bit order are documented in `deformgrasp.geometry.voxelize` and the table
schema: cube centred at the bbox centre (the object origin), side = longest bbox side x
(1 + padding); a voxel is occupied iff it meets the solid; bits np.packbits of the
C-order [x, y, z] grid.
"""
from __future__ import annotations

from pydantic import Field, field_validator

from ..geometry.mesh import mesh_from_row
from ..geometry.voxelize import pack, voxelize
from .base import BadInput, ObjectInput, Params, Stage


class VoxelsParams(Params):
    resolutions: list[int] = Field([32], min_length=1,
                                   description="grid sizes n (n^3 voxels), one row each; 32 as in 3D-R2N2 and DeformNet")
    padding: float = Field(0.05, ge=0, le=1, description="cube side = longest bbox side x (1 + padding)")

    @field_validator("resolutions")
    @classmethod
    def _sane(cls, v):
        bad = [n for n in v if not 2 <= n <= 512]
        if bad:
            raise ValueError(f"resolutions must be between 2 and 512, got {bad}")
        if len(set(v)) != len(v):
            raise ValueError(f"resolutions repeat: {v}")
        return v


def voxels(obj: ObjectInput, params: VoxelsParams) -> list[dict]:
    mesh = mesh_from_row(obj.row("meshes"))
    if len(mesh.faces) == 0:
        raise BadInput("meshes row has no faces")
    rows = []
    for n in params.resolutions:
        occ, origin, pitch = voxelize(mesh, n, params.padding)
        rows.append(dict(object_id=obj.object_id, resolution=n, origin=origin, pitch=pitch,
                         occupancy=pack(occ), filled=int(occ.sum())))
    return rows


STAGE = Stage(name="voxels", table="voxels", reads=("meshes",), params=VoxelsParams, process=voxels,
              doc="solid + surface occupancy grids of the watertight mesh (32^3 by default)")
