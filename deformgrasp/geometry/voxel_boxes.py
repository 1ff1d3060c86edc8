"""A convex decomposition that always finishes: the solid's voxels, as boxes.

The collision stage's way out where CoACD cannot be trusted to finish: a mesh no
decimation keeps closed (CoACD's own remeshing then runs, and on the soup fixture it ran
past two minutes) or a CoACD run that overran its limit. The solid is voxelized
conservatively (`voxelize`: every voxel the solid or its surface meets), the voxels are
covered by boxes greedily (grown along z, then y, then x), and the boxes are returned as
corner sets for the stage's greedy merge. Every surface point lies in an occupied voxel,
so the boxes cover the whole surface (coverage 1); they overshoot it by up to one voxel.
Time: O(voxels), about 0.1 s at 24^3. Knows nothing of CoACD or of rows.
"""
from __future__ import annotations

import numpy as np

from .voxelize import voxelize


def voxel_boxes(mesh, resolution: int) -> list[np.ndarray]:
    """Corner sets (8, 3) float64 of boxes whose union holds every voxel the closed mesh meets.

    mesh : trimesh.Trimesh, watertight; resolution : voxels along the longest bbox side.
    """
    occ, origin, pitch = voxelize(mesh, resolution, padding=0.05)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float64)
    out = []
    for lo, hi in greedy_boxes(occ):
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        out.append(origin + pitch * (lo + corners * (hi - lo)))
    return out


def greedy_boxes(occ: np.ndarray) -> list[tuple[tuple[int, int, int], tuple[int, int, int]]]:
    """Disjoint boxes [lo, hi) of voxel indices that together are exactly the True voxels of occ (n, n, n).

    From the first voxel left (C order) a box grows along z, then y, then x while every
    voxel it would take is True and not yet taken. Deterministic.
    """
    left = np.array(occ, dtype=bool)
    nx, ny, nz = left.shape
    boxes = []
    for i, j, k in np.argwhere(left):
        if not left[i, j, k]:
            continue
        k1 = k + 1
        while k1 < nz and left[i, j, k1]:
            k1 += 1
        j1 = j + 1
        while j1 < ny and left[i, j1, k:k1].all():
            j1 += 1
        i1 = i + 1
        while i1 < nx and left[i1, j:j1, k:k1].all():
            i1 += 1
        left[i:i1, j:j1, k:k1] = False
        boxes.append(((int(i), int(j), int(k)), (int(i1), int(j1), int(k1))))
    return boxes
