"""Dex-Net 1.0 antipodal grasp sampling on a watertight mesh, by ray casting.

Owns: drawing candidate parallel-jaw grasps (contact pairs whose line lies in both
friction cones) and removing near-duplicates. Does not own: scoring (`grasp_quality`),
approach directions and collisions (`gripper`).

Per candidate (all candidates of a round are one Embree call per step):
1. a surface point p1, area-weighted, with outward normal n;
2. an axis v in the friction cone around the inward normal -n (half-angle atan(mu));
3. a ray from just inside p1 along v: the next surface crossing is where the line
   leaves the solid, p2 (farther than the opening: rejected);
4. the jaws close on the line through (p1 + p2) / 2 along v from outside
   (`raycast.contacts_along_axis`), so the stored contacts are where real fingers touch
   (on non-convex objects they can differ from p1, p2);
5. kept when both contacts are in their friction cones (`force_closure`) and
   min_width <= width <= max_width.

Cone sampling. `cone="uniform"` (default) draws v uniformly over the cone's solid angle
(cos α ~ U(cos atan(mu), 1)). Dex-Net draws -(n + r(cos θ t1 + sin θ t2)) with
r = mu·U(0, 1) (`cone="dexnet"`), whose density per solid angle grows like 1/α near
the normal, so it over-samples axes along the normal. Uniform is chosen because every
axis in the cone is an equally valid first-contact axis; the bias toward the normal is
an artefact of Dex-Net's parametrisation, not a modelling choice, and it would make
the grasp set depend on how the cone is parametrised. Both are available.

Cost: 3 rays per sampled axis (1 exit ray + 2 jaw rays), O(log F) each.
"""
from __future__ import annotations

import weakref

import numpy as np

from .grasp_quality import contact_angles, force_closure
from .raycast import RayCaster, contacts_along_axis

_AREA_CDF: "weakref.WeakKeyDictionary[RayCaster, np.ndarray]" = weakref.WeakKeyDictionary()


def sample_surface(caster: RayCaster, count: int, rng: np.random.Generator):
    """Area-weighted surface points.

    Returns
    -------
    points : (count, 3) float64
    face : (count,) int64       face each point lies on
    """
    # rng.choice(F, count, p=areas/sum) draws exactly this (its CDF, then rng.random + searchsorted);
    # the CDF is built once per mesh instead of once per round
    cdf = _AREA_CDF.get(caster)
    if cdf is None:
        cdf = (caster.face_areas / caster.face_areas.sum()).cumsum()
        cdf /= cdf[-1]
        _AREA_CDF[caster] = cdf
    face = cdf.searchsorted(rng.random(count), side="right")
    r = rng.random((count, 2))
    s = np.sqrt(r[:, :1])
    tri = caster.vertices[caster.faces[face]]
    # Uniform barycentric coordinates via the square-root trick.
    points = (1 - s) * tri[:, 0] + s * (1 - r[:, 1:]) * tri[:, 1] + s * r[:, 1:] * tri[:, 2]
    return points, face


def cone_directions(inward: np.ndarray, mu: float, rng: np.random.Generator,
                    cone: str = "uniform") -> np.ndarray:
    """Unit directions inside the friction cone around each inward normal.

    inward : (n, 3) float  unit cone axes
    mu     : float         friction coefficient, half-angle atan(mu)
    cone   : "uniform" (uniform over the solid angle) or "dexnet" (r = mu·U(0,1))
    returns: (n, 3) float
    """
    n = len(inward)
    ref = np.eye(3)[np.argmin(np.abs(inward), axis=1)]
    t1 = np.cross(inward, ref)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(inward, t1)
    u = rng.random((n, 2))
    phi = 2 * np.pi * u[:, 1:]
    if cone == "uniform":
        cos_a = 1.0 - u[:, :1] * (1.0 - np.cos(np.arctan(mu)))
        r = np.sqrt(np.maximum(0.0, 1.0 - cos_a ** 2)) / cos_a  # tan(alpha)
    elif cone == "dexnet":
        r = mu * u[:, :1]
    else:
        raise ValueError(f"cone must be 'uniform' or 'dexnet', got {cone!r}")
    v = inward + r * (np.cos(phi) * t1 + np.sin(phi) * t2)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def dedup(centers: np.ndarray, axes: np.ndarray, distance: float, angle: float) -> np.ndarray:
    """Greedy removal of near-identical grasps, earlier ones win.

    Two grasps are the same when their centres are closer than `distance` and their
    axes (sign ignored) differ by less than `angle` radians.

    returns: (m,) int64 indices of the kept grasps, increasing
    """
    from scipy.spatial import cKDTree

    n = len(centers)
    if n == 0:
        return np.zeros(0, np.int64)
    pairs = cKDTree(centers).query_pairs(r=distance, output_type="ndarray")
    if len(pairs):
        same = np.abs(np.einsum("ij,ij->i", axes[pairs[:, 0]], axes[pairs[:, 1]])) > np.cos(angle)
        pairs = pairs[same]
    if len(pairs) == 0:
        return np.arange(n)
    pairs = np.sort(pairs, axis=1)
    pairs = pairs[np.argsort(pairs[:, 0], kind="stable")]
    starts = np.searchsorted(pairs[:, 0], np.arange(n + 1))
    removed = np.zeros(n, bool)
    for i in np.unique(pairs[:, 0]):  # only grasps that have a later duplicate
        if not removed[i]:
            removed[pairs[starts[i]:starts[i + 1], 1]] = True
    return np.flatnonzero(~removed)


def _draw(caster: RayCaster, count: int, per_point: int, mu: float, max_width: float,
          min_width: float, cone: str, rng: np.random.Generator, stats: dict) -> dict:
    """One round: `count` surface points x `per_point` axes -> the antipodal candidates."""
    p1, face = sample_surface(caster, count, rng)
    p1 = np.repeat(p1, per_point, axis=0)
    n1 = caster.face_normals[np.repeat(face, per_point)]
    v = cone_directions(-n1, mu, rng, cone)
    stats["axes"] += len(v)
    # Step just inside the surface so the exit ray cannot report p1's own face.
    eps = 1e-4 * caster.scale
    hit, p2, _, n2 = caster.first_hit(p1 + eps * v, v, max_dist=max_width)
    leaves = hit & (np.einsum("ij,ij->i", n2, v) > 0)  # an exit: the surface faces along v
    stats["no_exit_within_opening"] += int((~leaves).sum())
    ctr, ax = 0.5 * (p1[leaves] + p2[leaves]), v[leaves]
    ok, ca, cb, na, nb, w = contacts_along_axis(caster, ctr, ax, max_width)
    stats["jaws_blocked"] += int((~ok).sum())
    fc = ok & force_closure(ca, cb, na, nb, mu)
    stats["outside_friction_cone"] += int((ok & ~fc).sum())
    wide = fc & (w >= min_width)
    stats["narrower_than_min_width"] += int((fc & ~wide).sum())
    k = wide
    centers = 0.5 * (ca[k] + cb[k])
    return dict(center=centers, axis=ax[k], contact_a=ca[k], contact_b=cb[k], normal_a=na[k],
                normal_b=nb[k], width=w[k])


def sample_antipodal(caster: RayCaster, rng: np.random.Generator, *, mu: float = 0.5,
                     max_width: float = 0.05, min_width: float = 0.0025, num_points: int = 500,
                     samples_per_point: int = 2, target: int = 400, max_rounds: int = 4,
                     cone: str = "uniform", dedup_distance: float = 0.0025,
                     dedup_angle: float = np.deg2rad(10.0)):
    """Antipodal candidates, drawn in rounds of `num_points` surface points until `target`
    distinct ones are found or `max_rounds` rounds are done.

    Parameters
    ----------
    caster : RayCaster          the watertight mesh
    rng : numpy Generator       the only randomness
    mu : float                  friction coefficient (Dex-Net 0.5)
    max_width, min_width : float  opening and minimum contact distance (Dex-Net 0.05, 0.0025 m)
    num_points : int            surface points per round
    samples_per_point : int     axes per surface point (Dex-Net 2)
    target : int                stop once this many distinct candidates exist
    max_rounds : int            at most this many rounds
    cone : str                  "uniform" or "dexnet" (see module doc)
    dedup_distance, dedup_angle : float  near-duplicate thresholds (m, rad)

    Returns
    -------
    grasps : dict of arrays, m rows, in sampling order, duplicates removed:
      center (m, 3), axis (m, 3) unit from contact_a to contact_b, contact_a (m, 3),
      contact_b (m, 3), normal_a (m, 3), normal_b (m, 3) outward, width (m,),
      angles (m, 2) friction-cone angles at the contacts (rad)
    stats : dict of int
      counts of sampled axes and of why the others were rejected (for error messages)
    """
    stats = dict(axes=0, no_exit_within_opening=0, jaws_blocked=0, outside_friction_cone=0,
                 narrower_than_min_width=0, duplicates=0, rounds=0)
    parts: list[dict] = []
    keep = np.zeros(0, np.int64)
    allc: dict = {}
    for _ in range(max_rounds):
        parts.append(_draw(caster, num_points, samples_per_point, mu, max_width, min_width, cone,
                           rng, stats))
        stats["rounds"] += 1
        allc = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        keep = dedup(allc["center"], allc["axis"], dedup_distance, dedup_angle)
        if len(keep) >= target:
            break
    stats["duplicates"] = len(allc["center"]) - len(keep)
    out = {k: v[keep] for k, v in allc.items()}
    out["angles"] = contact_angles(out["contact_a"], out["contact_b"], out["normal_a"],
                                   out["normal_b"])
    return out, stats
