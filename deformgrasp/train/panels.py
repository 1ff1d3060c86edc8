"""Pictures of the evaluation: Figure 1-style panels of one test object, and rfc histograms (matplotlib Agg).

A panel shows (a) the query view as the models see it, (b) the retrieved template with its best
grasps, (c) the deformed template with the same grasps moved, (d) the target's true shape with
the deformed grasps closed on it, (e) the same with the rigid grasps, (f) the target's own
generated grasps. Grasps are the first `n` of each pool in the robot's order (template rfc; the
generated ones by stage rfc), coloured by their report-draw rfc on the true shape. The objects
shown are drawn at random (evaluation.panel_objects), not picked by their results, unless
panel_pick is differ: then they are the objects where deformed and rigid_scale differ most
(evaluation.differing_objects), the two drawn side by side, and the panel's title says so.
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


def _moved_axes(fig, k, title, tr, lim, n):
    """A transfer's template as moved onto the target (deformed, scaled or not moved), with its first n grasps."""
    S, d, mv = tr["template"], tr["deformation"], tr["moved"]
    pts = S.points if d.offsets is None else ffd_np(S.points[::4], d.offsets, d.box)
    _cloud_axes(fig, k, title, pts, mv["deformed_contact_a"][:n], mv["deformed_contact_b"][:n], None, lim)


def _closed_axes(fig, k, title, T, tr, lim, n):
    _cloud_axes(fig, k, title, T.points, tr["closed"]["contact_a"][:n], tr["closed"]["contact_b"][:n],
                tr["report"][:n], lim)


def _figures(row: dict | None, src: str) -> str:
    """'template top-5 X, Chamfer Y' of one transfer from its results row, on a line of its own ('' without a row)."""
    if row is None:
        return ""
    return f"\ntemplate-ranked top-5 {row[f'{src}_template_top5']:.3f}, Chamfer {row[f'{src}_chamfer']:.3e} m²"


def plot_panel(path: Path, keep: dict, n: int = 15, row: dict | None = None, compare: str | None = None,
               title: str = "") -> None:
    """Figure 1-style panel of one evaluated object (evaluation.evaluate_one's `keep`; `row` its results row).

    compare None: (e) is the rigid transfer. compare = a variant (panel_pick differ: rigid_scale): deformed and
    it side by side, each moved template above its grasps closed on the true shape, both titled with their
    figures; (d) is then the generated grasps. `title` goes above the whole panel (how the object was chosen)."""
    plt = _plt()
    T, tr, gen = keep["target"], keep["transfers"], keep["generated"]
    main = tr.get("deformed") or next(iter(tr.values()), None)
    fig = plt.figure(figsize=(13, 8.5))
    ax = fig.add_subplot(2, 3, 1)
    ax.imshow(keep["query"].image)
    ax.set_axis_off()
    ax.set_title(f"(a) query view of {T.object_id}", fontsize=8)
    drawn = [t for t in (main, tr.get(compare)) if t is not None]
    lim = max([float(np.abs(T.points).max())] + [float(np.abs(t["template"].points).max()) for t in drawn])
    rgb = "(rfc: red 0, green 1)"
    if compare is not None:
        other = tr[compare]
        _moved_axes(fig, 2, f"(b) template {main['template'].object_id} deformed, grasps moved", main, lim, n)
        _moved_axes(fig, 3, f"(c) the same template, {compare}, grasps moved", other, lim, n)
        _cloud_axes(fig, 4, f"(d) true shape, its generated grasps {rgb}", T.points, gen["contact_a"][:n],
                    gen["contact_b"][:n], gen["report"][:n], lim)
        _closed_axes(fig, 5, f"(e) true shape, deformed grasps closed{_figures(row, 'deformed')}", T, main, lim, n)
        _closed_axes(fig, 6, f"(f) true shape, {compare} grasps closed{_figures(row, compare)}", T, other, lim, n)
    else:
        if main is not None:
            S = main["template"]
            g = S.grasps
            order = np.argsort(-np.asarray(g["rfc"], np.float64), kind="stable")[:n]
            _cloud_axes(fig, 2, f"(b) template {S.object_id}, its best grasps", S.points,
                        np.asarray(g["contact_a"])[order], np.asarray(g["contact_b"])[order], None, lim)
            _moved_axes(fig, 3, "(c) deformed template, grasps moved", main, lim, n)
            _closed_axes(fig, 4, f"(d) true shape, deformed grasps closed {rgb}", T, main, lim, n)
        if "rigid" in tr:
            _closed_axes(fig, 5, "(e) true shape, rigid grasps closed", T, tr["rigid"], lim, n)
        _cloud_axes(fig, 6, "(f) true shape, its generated grasps", T.points, gen["contact_a"][:n],
                    gen["contact_b"][:n], gen["report"][:n], lim)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
