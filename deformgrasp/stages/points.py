"""`points`: surface points with normals, and occupancy-labelled query points (Occupancy Networks style).

Reads `meshes`; writes one `points` row. All randomness from obj.rng, drawn in a fixed
order (surface, uniform, near-surface), so a seed gives identical rows. Inside/outside
labels come from Embree ray parity (`deformgrasp.geometry.inside.contains`).
"""
from __future__ import annotations

import numpy as np
from pydantic import Field

from ..geometry.inside import contains_checked
from ..geometry.mesh import mesh_from_row
from ..geometry.sampling import near_surface, query_box, sample_surface, uniform_in_cube
from .base import BadInput, ObjectInput, Params, Stage


class PointsParams(Params):
    surface_points: int = Field(16384, ge=1, description="surface samples with normals (16384 as PSGN/DeformNet test sets)")
    uniform_points: int = Field(25000, ge=0, description="query points uniform in the padded cube (ON stores 100k in all; 50k in all here for storage and speed)")
    near_surface_points: int = Field(25000, ge=0, description="query points = surface samples + gaussian noise")
    box_padding: float = Field(0.1, ge=0, description="uniform cube side = longest bbox side x (1 + box_padding), as ON")
    sigma: float = Field(0.01, gt=0, description="near-surface noise std as a fraction of the longest bbox side (ON: 0.01)")


def points(obj: ObjectInput, params: PointsParams) -> list[dict]:
    row = obj.row("meshes")
    mesh = mesh_from_row(row)
    if len(mesh.faces) == 0:
        raise BadInput("meshes row has no faces")
    if not mesh.volume > 0:
        # normals are face normals: they point out only for outward winding
        raise BadInput(f"meshes row has non-positive volume {mesh.volume:.3g} m^3 (inward or broken winding)")
    v, f = mesh.vertices, mesh.faces
    try:
        surf, nrm, _ = sample_surface(v, f, params.surface_points, obj.rng)
    except ValueError as e:
        raise BadInput(str(e)) from None
    corner, side = query_box(v, params.box_padding)
    longest = side / (1.0 + params.box_padding)
    sigma = params.sigma * longest
    uni = uniform_in_cube(params.uniform_points, corner, side, obj.rng)
    near_base, _, _ = sample_surface(v, f, params.near_surface_points, obj.rng)
    query = np.concatenate([uni, near_surface(near_base, sigma, obj.rng)])
    occ, unsure = contains_checked(mesh, query)
    if unsure:
        obj.warn(f"{unsure} of {len(query)} query points crossed the surface an odd number of times on every "
                 "test line (mesh not cleanly closed?); their labels are a guess")
    return [dict(object_id=obj.object_id, surface=surf.astype(np.float32), normals=nrm.astype(np.float32),
                 query=query.astype(np.float32), occupancy=occ, num_surface=len(surf),
                 num_uniform=params.uniform_points, num_near=params.near_surface_points,
                 query_box=np.stack([corner, corner + side]), sigma=sigma)]


STAGE = Stage(name="points", table="points", reads=("meshes",), params=PointsParams, process=points,
              doc="surface points with normals, and Occupancy Networks-style labelled query points")
