"""A URDF that pybullet loads, from a `collision` row: one OBJ per convex hull.

Layout written to out_dir:
    <name>.urdf                one link `base`, one <collision> per hull
    <name>_hull_<h>.obj        hull h, object frame, metres
    (visual mesh, if given)    <name>_visual.obj

pybullet treats each collision OBJ as one convex shape (it hulls the vertices), which is
why the decomposition is written as separate files rather than one multi-object OBJ.
Inertia: the hulls' union is approximated by their sum (overlaps count twice), with
uniform density so the total mass is `mass`; the inertial frame sits at that centre of
mass, axes kept (full inertia tensor written).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def hulls_of(row: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """A `collision` row -> list of (vertices (v, 3) float64, faces (f, 3) int64 local to the hull)."""
    v = np.asarray(row["vertices"], dtype=np.float64)
    f = np.asarray(row["faces"], dtype=np.int64)
    vo, fo = np.asarray(row["hull_vertex_offsets"]), np.asarray(row["hull_face_offsets"])
    return [(v[vo[h]:vo[h + 1]], f[fo[h]:fo[h + 1]] - vo[h]) for h in range(len(vo) - 1)]


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    lines = ["v %.9g %.9g %.9g" % tuple(p) for p in vertices]
    lines += ["f %d %d %d" % tuple(t + 1) for t in faces]  # OBJ indices start at 1
    path.write_text("\n".join(lines) + "\n")


def _mass_properties(hulls, mass: float):
    import trimesh

    parts = [trimesh.Trimesh(v, f, process=False) for v, f in hulls]
    for p in parts:
        p.density = 1.0
    vol = np.array([p.volume for p in parts])
    com = sum(p.center_mass * w for p, w in zip(parts, vol)) / vol.sum()
    density = mass / vol.sum()
    inertia = np.zeros((3, 3))
    for p, w in zip(parts, vol):
        # each hull's inertia about its own centre of mass, moved to the common one
        d = p.center_mass - com
        inertia += density * p.moment_inertia  # trimesh's is for density 1, about center_mass
        inertia += density * w * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
    return com, inertia


def write_urdf(row: dict, out_dir: str | Path, name: str, mass: float = 0.1, visual_mesh=None) -> Path:
    """Write `<name>.urdf` plus hull OBJs (and an optional visual mesh) into out_dir.

    row         : a `collision` row (vertices, faces, hull_vertex_offsets, hull_face_offsets)
    mass        : kg
    visual_mesh : trimesh.Trimesh in the object frame, or None to show the hulls
    Returns the URDF path (mesh files are referenced relative to it).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    hulls = hulls_of(row)
    if not hulls:
        raise ValueError("collision row has no hulls")
    files = []
    for h, (v, f) in enumerate(hulls):
        fn = f"{name}_hull_{h}.obj"
        _write_obj(out / fn, v, f)
        files.append(fn)
    if visual_mesh is not None:
        visual = [f"{name}_visual.obj"]
        _write_obj(out / visual[0], np.asarray(visual_mesh.vertices), np.asarray(visual_mesh.faces))
    else:
        visual = files
    com, inertia = _mass_properties(hulls, mass)
    geom = '<geometry><mesh filename="{}" scale="1 1 1"/></geometry>'
    body = [f'<robot name="{name}">', '  <link name="base">',
            '    <inertial>',
            '      <origin xyz="{:.9g} {:.9g} {:.9g}" rpy="0 0 0"/>'.format(*com),
            f'      <mass value="{mass:.9g}"/>',
            '      <inertia ixx="{:.9g}" ixy="{:.9g}" ixz="{:.9g}" iyy="{:.9g}" iyz="{:.9g}" izz="{:.9g}"/>'.format(
                inertia[0, 0], inertia[0, 1], inertia[0, 2], inertia[1, 1], inertia[1, 2], inertia[2, 2]),
            '    </inertial>']
    body += [f'    <visual><origin xyz="0 0 0"/>{geom.format(fn)}</visual>' for fn in visual]
    body += [f'    <collision><origin xyz="0 0 0"/>{geom.format(fn)}</collision>' for fn in files]
    body += ['  </link>', '</robot>', '']
    path = out / f"{name}.urdf"
    path.write_text("\n".join(body))
    return path
