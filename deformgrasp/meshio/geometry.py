"""A source mesh file's geometry as one triangle mesh, in the file's own units and face order.

Owns the loading that ingest, watertight and parts share (trimesh, no processing, so vertex
and face order are the file's), and the rule for what cannot become an object: an unreadable
file, a point cloud, a file with no triangles, NaN coordinates. Each is a `BadInput` whose
message names the file and the problem.
"""
from __future__ import annotations

import numpy as np

from ..core.errors import BadInput


def load_mesh(path, process: bool = False):
    """Load any supported mesh file as one Trimesh, with a clear error for what cannot be one."""
    import trimesh

    try:
        loaded = trimesh.load(str(path), process=process)
    except Exception as e:  # trimesh raises many kinds for corrupt files
        raise BadInput(f"cannot read mesh {path.name}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}") from None
    if isinstance(loaded, trimesh.PointCloud):
        raise BadInput(f"{path.name} has {len(loaded.vertices)} vertices but no faces (a point cloud, not a mesh)")
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
        if not geoms:
            kinds = sorted({type(g).__name__ for g in loaded.geometry.values()})
            raise BadInput(f"{path.name} holds no triangle mesh" + (f" (only {', '.join(kinds)})" if kinds else ""))
        loaded = trimesh.util.concatenate(geoms)
    if not isinstance(loaded, trimesh.Trimesh):
        raise BadInput(f"{path.name} holds no triangle mesh (got {type(loaded).__name__})")
    if len(loaded.vertices) == 0:
        raise BadInput(f"{path.name} has no vertices")
    if len(loaded.faces) == 0:
        raise BadInput(f"{path.name} has vertices but no faces (a point cloud, not a mesh)")
    if not np.isfinite(loaded.vertices).all():
        raise BadInput(f"{path.name} has NaN or infinite vertex coordinates")
    return loaded
