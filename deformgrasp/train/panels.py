"""Pictures of the evaluation: Figure 1-style panels of one test object, and rfc histograms (matplotlib Agg).

A panel shows (a) the query view as the models see it, (b) the retrieved template with its best
grasps, (c) the deformed template with the same grasps moved, (d) the target's true shape with
the deformed grasps closed on it, (e) the same with the rigid grasps, (f) the target's own
generated grasps. Grasps are the first `n` of each pool in the robot's order (template rfc; the
generated ones by stage rfc), coloured by their report-draw rfc on the true shape. The objects
shown are drawn at random (evaluation.panel_objects), not picked by their results.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .grasp_transfer import ffd_np


def _plt():
    import matplotlib  # heavy: loaded only when a picture is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_histograms(path: Path, pooled: dict) -> None:
    """Density of report-draw rfc over every grasp of each source's pools."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    bins = np.linspace(0, 1, 21)
    for src, values in pooled.items():
        ax.hist(values, bins=bins, histtype="step", linewidth=2, density=True, label=src)
    ax.set_xlabel("robust force closure on the true shape (report draws)")
    ax.set_ylabel("density")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _cloud_axes(fig, k, title, pts, a, b, rfc, lim):
    ax = fig.add_subplot(2, 3, k, projection="3d")
    p = pts[:: max(1, len(pts) // 1500)]
    ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=0.5, c="0.8", depthshade=False)
    cmap = _plt().get_cmap("RdYlGn")
    for i, (ca, cb) in enumerate(zip(a, b)):
        if np.all(np.isfinite(ca)) and np.all(np.isfinite(cb)):
            c = "tab:blue" if rfc is None else cmap(float(rfc[i]))
            ax.plot(*np.stack([ca, cb]).T, c=c, lw=2.5)
            ax.scatter(*np.stack([ca, cb]).T, color=c, s=16, edgecolors="k", linewidths=0.3, depthshade=False)
    ax.set_xlim(-lim, lim), ax.set_ylim(-lim, lim), ax.set_zlim(-lim, lim)
    ax.set_title(title, fontsize=8)


def plot_panel(path: Path, keep: dict, n: int = 15) -> None:
    """Figure 1-style panel of one evaluated object (evaluation.evaluate_one's `keep`)."""
    plt = _plt()
    T, tr, gen = keep["target"], keep["transfers"], keep["generated"]
    main = tr.get("deformed") or next(iter(tr.values()), None)
    fig = plt.figure(figsize=(13, 8.5))
    ax = fig.add_subplot(2, 3, 1)
    ax.imshow(keep["query"].image)
    ax.set_axis_off()
    ax.set_title(f"(a) query view of {T.object_id}", fontsize=8)
    lim = float(np.abs(T.points).max())
    if main is not None:
        S, d, mv = main["template"], main["deformation"], main["moved"]
        lim = max(lim, float(np.abs(S.points).max()))
        g = S.grasps
        order = np.argsort(-np.asarray(g["rfc"], np.float64), kind="stable")[:n]
        _cloud_axes(fig, 2, f"(b) template {S.object_id}, its best grasps", S.points, np.asarray(g["contact_a"])[order],
                    np.asarray(g["contact_b"])[order], None, lim)
        pts = S.points if d.offsets is None else ffd_np(S.points[::4], d.offsets, d.box)
        _cloud_axes(fig, 3, "(c) deformed template, grasps moved", pts, mv["deformed_contact_a"][:n],
                    mv["deformed_contact_b"][:n], None, lim)
        _cloud_axes(fig, 4, "(d) true shape, deformed grasps closed (rfc: red 0, green 1)", T.points,
                    main["closed"]["contact_a"][:n], main["closed"]["contact_b"][:n], main["report"][:n], lim)
    if "rigid" in tr:
        r = tr["rigid"]
        _cloud_axes(fig, 5, "(e) true shape, rigid grasps closed", T.points, r["closed"]["contact_a"][:n],
                    r["closed"]["contact_b"][:n], r["report"][:n], lim)
    _cloud_axes(fig, 6, "(f) true shape, its generated grasps", T.points, gen["contact_a"][:n], gen["contact_b"][:n],
                gen["report"][:n], lim)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
