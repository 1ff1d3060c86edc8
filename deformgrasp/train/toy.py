"""A small dataset folder built directly from parametric shapes, with the pipeline's own geometry code.

Owns: `build_toy_dataset`, the stand-in for a pipeline run that the train tests and the
benchmark use while (and where) the full pipeline is too slow to run: the same table
folders (`<out>/<table>/train-00000-of-00001.parquet`) and columns, made with the same functions
(voxelize, sample_surface, antipodal sampling, robust force closure), but with a plain
Embree depth renderer instead of the render stage and no watertight repair (parametric
shapes are already closed). Cameras as the render stage's metric mode: the distance is drawn in
metres (DISTANCE_M), whatever the object's size, with the render stage's default field of view.
Splits are fixed per family: every 5th object is test, every 7th (not 5th) val.
No torch here.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..geometry.antipodal import sample_antipodal
from ..geometry.camera import intrinsics_from_fov, look_at, spherical_eye
from ..geometry.grasp_quality import robust_force_closure
from ..geometry.raycast import RayCaster
from ..geometry.sampling import sample_surface
from ..geometry.voxelize import pack, voxelize
from ..render.png import depth_to_png, encode_png
from ..schemas import arrow as A
from ..sources import parametric as P
from ..stages.render import RenderParams
from .data import DEFAULT_FOV_DEG

MU, MAX_WIDTH, RFC_SAMPLES = 0.5, 0.085, 16
DISTANCE_M = RenderParams.model_fields["distance_m"].default  # the render stage's metric range


def _write(out: Path, table: str, cols: dict[str, tuple[list, pa.DataType]]) -> None:
    d = out / table
    d.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table({k: A.to_arrow(v, t) for k, (v, t) in cols.items()}), d / "train-00000-of-00001.parquet")


def render_view(caster, K: np.ndarray, T: np.ndarray, width: int, height: int, background=(255, 255, 255)):
    """Lambert-shaded RGB (H, W, 3) uint8, z-depth (H, W) float32 m and mask (H, W) bool of a mesh."""
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1)
    d_cam = pix @ np.linalg.inv(K).T
    R, t = T[:3, :3], T[:3, 3]
    eye = -R.T @ t
    d = d_cam @ R  # camera-to-world rotation is R^T: (R^T d)^T = d^T R
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hit, p, _, n = caster.first_hit(np.broadcast_to(eye, d.shape), d)
    shade = 0.25 + 0.75 * np.abs(np.einsum("ij,ij->i", n, d))
    rgb = np.tile(np.asarray(background, np.float64), (len(d), 1))
    rgb[hit] = np.outer(shade[hit], [200.0, 170.0, 140.0])
    depth = np.where(hit, (np.nan_to_num(p) - eye) @ R[2], 0.0)
    return (rgb.reshape(height, width, 3).astype(np.uint8), depth.reshape(height, width).astype(np.float32),
            hit.reshape(height, width))


def build_toy_dataset(out, per_family: int = 5, seed: int = 0, views: int = 4, image_size: int = 96,
                      n_points: int = 2048, n_grasps: int = 60, families=None, val: bool = False) -> Path:
    """Write objects/meshes/voxels/points/renders/grasps/parts tables for `per_family` shapes per family
    (val: every 7th shape that is not a 5th goes to the val split)."""
    import trimesh

    out = Path(out)
    rows: dict[str, dict[str, list]] = {}

    def add(table, **kv):
        t = rows.setdefault(table, {})
        for k, v in kv.items():
            t.setdefault(k, []).append(v)

    for family in families or P.FAMILIES:
        for i in range(1, per_family + 1):
            oid = f"parametric-{family}-{i:04d}"
            rng = np.random.default_rng([seed, P.FAMILIES.index(family), i])
            v, f, part = P.make_shape(family, i, seed)
            offset = -(v.min(0) + v.max(0)) / 2  # object frame: bbox centre at the origin
            v = v + offset
            split = "test" if i % 5 == 0 else "val" if val and i % 7 == 0 else "train"
            add("objects", object_id=oid, category=family, split=split, source="parametric",
                source_path=f"{family}/{family}-{i:04d}.obj")
            add("meshes", object_id=oid, vertices=v.astype(np.float32), faces=f.astype(np.int32), scale=1.0,
                offset=offset)
            add("parts", object_id=oid, face_part=part.astype(np.int16), part_names=list(P.PART_NAMES[family]),
                labeled=True, label_distance=0.0)
            occ, origin, pitch = voxelize(trimesh.Trimesh(v, f, process=False), 32)
            add("voxels", object_id=oid, resolution=32, origin=origin, pitch=float(pitch), occupancy=pack(occ),
                filled=int(occ.sum()))
            pts, nrm, _ = sample_surface(v, f, n_points, rng)
            add("points", object_id=oid, surface=pts.astype(np.float32), normals=nrm.astype(np.float32))
            caster = RayCaster(v, f)
            K = intrinsics_from_fov(image_size, image_size, DEFAULT_FOV_DEG)
            for view in range(views):
                az, el = rng.uniform(0, 360), rng.uniform(15, 45)
                dist = rng.uniform(*DISTANCE_M)
                eye = spherical_eye(np.array([az]), np.array([el]), np.array([dist]))[0]
                T = look_at(eye, np.zeros(3), np.array([0.0, 0.0, 1.0]))
                rgb, depth, mask = render_view(caster, K, T, image_size, image_size)
                add("renders", object_id=oid, view=view, rgb=encode_png(rgb), depth=depth_to_png(depth, mask)[0],
                    mask=encode_png(mask.astype(np.uint8) * 255), intrinsics=K, extrinsics=T, azimuth_deg=az,
                    elevation_deg=el, distance=dist, width=image_size, height=image_size)
            g, _ = sample_antipodal(caster, rng, mu=MU, max_width=MAX_WIDTH, num_points=200, target=n_grasps * 2)
            take = np.arange(min(n_grasps, len(g["center"])))
            rfc = robust_force_closure(caster, g["center"][take], g["axis"][take], MU, n_samples=RFC_SAMPLES, rng=rng,
                                       max_width=MAX_WIDTH)
            for j in take:
                add("grasps", object_id=oid, grasp_id=int(j), center=g["center"][j], axis=g["axis"][j],
                    contact_a=g["contact_a"][j], contact_b=g["contact_b"][j], width=float(g["width"][j]),
                    rfc=float(rfc[j]))
    types = dict(object_id=A.string, category=A.string, split=A.string, source=A.string, source_path=A.string,
                 vertices=A.ragged(A.f32, 3), faces=A.ragged(A.i32, 3), scale=A.f64, offset=A.fixed(A.f64, 3),
                 face_part=A.ragged(pa.int16()), part_names=pa.list_(A.string), labeled=pa.bool_(),
                 label_distance=A.f64, resolution=A.i32, origin=A.fixed(A.f64, 3), pitch=A.f64, occupancy=A.binary,
                 filled=A.i64, surface=A.ragged(A.f32, 3), normals=A.ragged(A.f32, 3), view=A.i32, rgb=A.binary,
                 depth=A.binary, mask=A.binary, intrinsics=A.mat3, extrinsics=A.mat4, azimuth_deg=A.f64,
                 elevation_deg=A.f64, distance=A.f64, width=A.f64, height=A.i32, grasp_id=A.i64, center=A.vec3,
                 axis=A.vec3, contact_a=A.vec3, contact_b=A.vec3, rfc=A.f64)
    for table, cols in rows.items():
        typed = {k: (vals, (A.i32 if (table == "renders" and k == "width") else types[k])) for k, vals in cols.items()}
        _write(out, table, typed)
    (out / "data_manifest.yaml").write_text(
        f"# toy dataset (deformgrasp.train.toy)\nstages:\n  grasps: {{friction_coef: {MU}, max_width: {MAX_WIDTH}, "
        f"rfc_samples: {RFC_SAMPLES}}}\n  render: {{camera_distance: metric, distance_m: [{DISTANCE_M[0]}, {DISTANCE_M[1]}]}}\n")
    return out
