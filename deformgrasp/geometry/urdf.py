"""A URDF that pybullet loads, from a `collision` row: one OBJ per convex hull.

Layout written to out_dir:
    <name>.urdf                one link `base`, one <collision> per hull
    <name>_hull_<h>.obj        hull h, object frame, metres
    (visual mesh, if given)    <name>_visual.obj

pybullet treats each collision OBJ as one convex shape (it hulls the vertices), which is
why the decomposition is written as separate files rather than one multi-object OBJ.

Mass and inertia: given the object's `meshes` row, those of the watertight mesh at `density`
(mass = density x the row's volume; geometry.mass.mass_properties), exactly what the grasp_sim
stage simulates, written in the principal frame (<inertial> origin at the centre of mass, rpy =
principal axes, diagonal inertia), so every simulator reads the same body. pybullet uses the
file's inertia only when loaded with flags=pybullet.URDF_USE_INERTIA_FROM_FILE (otherwise it
computes one from the collision shapes). Without a meshes row, the hulls' union is approximated
by their sum (overlaps count twice) at uniform density, scaled to `mass` when given.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .mass import ACRONYM_DENSITY, MassProperties, mass_properties, principal_frame, rotation_to_rpy


def hulls_of(row: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """A `collision` row -> list of (vertices (v, 3) float64, faces (f, 3) int64 local to the hull)."""
    v = np.asarray(row["vertices"], dtype=np.float64)
    f = np.asarray(row["faces"], dtype=np.int64)
    vo, fo = np.asarray(row["hull_vertex_offsets"]), np.asarray(row["hull_face_offsets"])
    return [(v[vo[h]:vo[h + 1]], f[fo[h]:fo[h + 1]] - vo[h]) for h in range(len(vo) - 1)]


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """A triangle mesh as a plain OBJ file (9 significant digits, 1-based faces)."""
    lines = ["v %.9g %.9g %.9g" % tuple(p) for p in vertices]
    lines += ["f %d %d %d" % tuple(t + 1) for t in faces]  # OBJ indices start at 1
    path.write_text("\n".join(lines) + "\n")


def _hull_mass_properties(hulls, density: float, mass: float | None) -> MassProperties:
    """The hulls' sum (overlaps count twice) as one body of uniform density (or total `mass`)."""
    parts = [mass_properties(v, f, density) for v, f in hulls]
    total = sum(p.mass for p in parts)
    scale = 1.0 if mass is None else mass / total
    com = sum(p.com * p.mass for p in parts) / total
    inertia = np.zeros((3, 3))
    for p in parts:
        d = p.com - com  # each hull's inertia about its own centre of mass, moved to the common one
        inertia += p.inertia + p.mass * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
    inertia *= scale
    moments, axes = principal_frame(inertia)
    return MassProperties(total * scale, com, inertia, moments, axes)


def urdf_mass_properties(row: dict, meshes_row: dict | None = None, density: float = ACRONYM_DENSITY,
                         mass: float | None = None) -> MassProperties:
    """What write_urdf writes: the watertight mesh's (as grasp_sim simulates it) when its
    `meshes` row is given, else the hulls' (see the module docstring)."""
    if meshes_row is not None:
        props = mass_properties(meshes_row["vertices"], meshes_row["faces"], density,
                                float(meshes_row["volume"]))
        if mass is not None:  # the same body, rescaled to the given mass
            k = mass / props.mass
            props = MassProperties(mass, props.com, props.inertia * k, props.principal_moments * k,
                                   props.principal_axes)
        return props
    return _hull_mass_properties(hulls_of(row), density, mass)


def write_urdf(row: dict, out_dir: str | Path, name: str, mass: float | None = None, visual_mesh=None,
               meshes_row: dict | None = None, density: float = ACRONYM_DENSITY) -> Path:
    """Write `<name>.urdf` plus hull OBJs (and an optional visual mesh) into out_dir.

    row         : a `collision` row (vertices, faces, hull_vertex_offsets, hull_face_offsets)
    meshes_row  : the object's `meshes` row: mass and inertia of the watertight mesh, the
                  grasp_sim stage's (recommended); None: of the hulls
    density     : kg/m^3 (ACRONYM's 150, grasp_sim's default)
    mass        : kg; None: density x volume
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
        write_obj(out / fn, v, f)
        files.append(fn)
    if visual_mesh is not None:
        visual = [f"{name}_visual.obj"]
        write_obj(out / visual[0], np.asarray(visual_mesh.vertices), np.asarray(visual_mesh.faces))
    else:
        visual = files
    props = urdf_mass_properties(row, meshes_row, density, mass)
    rpy = rotation_to_rpy(props.principal_axes)
    I = props.principal_moments
    geom = '<geometry><mesh filename="{}" scale="1 1 1"/></geometry>'
    body = [f'<robot name="{name}">', '  <link name="base">',
            '    <inertial>',
            '      <origin xyz="{:.9g} {:.9g} {:.9g}" rpy="{:.12g} {:.12g} {:.12g}"/>'.format(*props.com, *rpy),
            f'      <mass value="{props.mass:.9g}"/>',
            '      <inertia ixx="{:.9g}" ixy="0" ixz="0" iyy="{:.9g}" iyz="0" izz="{:.9g}"/>'.format(*I),
            '    </inertial>']
    body += [f'    <visual><origin xyz="0 0 0"/>{geom.format(fn)}</visual>' for fn in visual]
    body += [f'    <collision><origin xyz="0 0 0"/>{geom.format(fn)}</collision>' for fn in files]
    body += ['  </link>', '</robot>', '']
    path = out / f"{name}.urdf"
    path.write_text("\n".join(body))
    return path
