"""Figures of the 2D/3D study, drawn from the stored trials.

Contract: each ``fig_*`` function takes the rows of one part (as
:func:`openmm_chain.study.study` gathers them) and returns a
:class:`matplotlib.figure.Figure`; :func:`draw_all` draws the parts given and writes each
as PNG and PDF with :func:`openmm_chain.plots.save_figure`. Means and standard errors
come from :func:`openmm_chain.study_report.f_summary` (certified trials only). No backend
is chosen here.
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from .plots import STYLE, save_figure
from .study_report import (
    f_summary,
    mechanism_rows,
    point_groups,
    topology_table,
    z_table,
)

__all__ = ["draw_all", "fig_z", "fig_size", "fig_dmax", "fig_topology", "fig_repulsion",
           "fig_mechanism", "fig_snapshot", "fig_enm", "FILES"]

FILES = {"z": "study_f_vs_z", "size": "study_f_vs_n", "dmax": "study_f_vs_dmax",
         "topology": "study_topology", "repulsion": "study_repulsion",
         "mechanism": "study_mechanism", "snapshot": "study_snapshot", "enm": "study_enm"}
DIM_COLOURS = {1: "#444444", 2: "#1f4fd1", 3: "#c2189b"}


def _errorbar(ax, xs, ss, **kw):
    xs = np.asarray(xs, dtype=float)
    kw.setdefault("marker", "o")
    ax.errorbar(xs, [s.mean for s in ss], yerr=[s.se if math.isfinite(s.se) else 0.0
                                               for s in ss], capsize=2, ms=3.5, **kw)


def fig_z(rows):
    """f against the measured mean coordination z, one panel per dmax; Maxwell's z = 2d
    dashed in each dimension's colour."""
    table = z_table(rows)
    dmaxs = sorted({k[1] for k in table})
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, len(dmaxs), figsize=(3.2 * len(dmaxs), 3.0),
                                 sharey=True, squeeze=False)
        for ax, dm in zip(axes[0], dmaxs):
            fams = sorted({(k[0], k[2]) for k in table if k[1] == dm})
            for d, fam in fams:
                if fam == "nn":
                    continue
                pts = sorted(((zm, s) for (dd, dmx, f, zp), (zm, s) in table.items()
                              if dd == d and dmx == dm and f == fam), key=lambda t: t[0])
                ls = "--" if fam == "ws p=0.7" else "-"
                _errorbar(ax, [z for z, _ in pts], [s for _, s in pts], ls=ls,
                          color=DIM_COLOURS[d], label=f"{d}D {fam}")
            for d in (1, 2, 3):
                ax.axvline(2 * d, color=DIM_COLOURS[d], ls=":", lw=1)
            ax.axhline(1.0, color="#1a9850", ls=":", lw=1.5)
            ax.axhline(0.0, color="#999999", lw=0.5)
            ax.set_xscale("log")
            ax.set_xticks([2, 3, 4, 6, 8, 12, 16])
            ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_xlabel("z (dotted: Maxwell's z = 2d)")
            ax.set_title(f"dmax = {dm:g}")
        axes[0][0].set_ylabel(r"$f = \langle\Delta R_g^2\rangle / (1/\psi^2 - 1)$")
        axes[0][-1].legend(fontsize=6.5)
        fig.tight_layout()
    return fig


def fig_size(rows):
    """f against N (log axis) for each (dimension, z)."""
    by = {}
    for rs in point_groups(rows).values():
        pt = rs[0]["point"]
        by.setdefault((pt.dim, pt.param_dict.get("z")), []).append((pt.n, f_summary(rs)))
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(4.2, 3.2))
        markers = ["o", "s", "^", "v"]
        for i, ((d, z), items) in enumerate(sorted(by.items(), key=lambda t: (t[0][0],
                                                                              t[0][1] or 99))):
            items = sorted(items, key=lambda t: t[0])
            _errorbar(ax, [n for n, _ in items], [s for _, s in items], color=DIM_COLOURS[d],
                      marker=markers[i % 4], label=f"{d}D z = {'full' if z is None else z}")
        ax.set_xscale("log")
        ns = sorted({n for items in by.values() for n, _ in items})
        # a 1-3-10 grid over the sizes (labelling every size made neighbours collide)
        ticks = [t for t in (100, 300, 1000, 3000, 10000, 30000, 100000, 300000)
                 if ns and ns[0] <= t <= ns[-1]] or ns
        ax.set_xticks(ticks, [f"{t:,}".replace(",", "\u2009") for t in ticks])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("N")
        ax.set_ylabel("f (dmax 0.9)")
        ax.axhline(1.0, color="#1a9850", ls=":", lw=1.5)
        # above the axes: inside, it covered the 2D points
        ax.legend(fontsize=6, ncol=3, loc="lower center", bbox_to_anchor=(0.5, 1.0),
                  frameon=False)
        fig.tight_layout()
    return fig


def fig_dmax(rows):
    """f against dmax (log axis) down to the linear-response limit."""
    by = {}
    for rs in point_groups(rows).values():
        pt = rs[0]["point"]
        by.setdefault((pt.dim, pt.network, pt.param_dict.get("z")), []).append(
            (pt.dmax, f_summary(rs)))
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(4.2, 3.2))
        for (d, net, z), items in by.items():
            items = sorted(items, key=lambda t: t[0])
            _errorbar(ax, [dm for dm, _ in items], [s for _, s in items],
                      color=DIM_COLOURS[d], ls="-" if z is None else "--",
                      label=f"{d}D {net} z = {'full' if z is None else z}")
        ax.set_xscale("log")
        ax.set_xlabel("dmax")
        ax.set_ylabel("f")
        ax.axhline(1.0, color="#1a9850", ls=":", lw=1.5)
        ax.legend(fontsize=6.5)
        fig.tight_layout()
    return fig


def fig_topology(rows):
    """f of each network of the topology part, by dimension."""
    table = topology_table(rows)
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(5.0, 3.4))
        labels = [f"{d}D {lab} (z={z:.1f})" for d, lab, z, _ in table]
        ys = np.arange(len(table))
        ax.barh(ys, [s.mean for *_, s in table],
                xerr=[s.se if math.isfinite(s.se) else 0 for *_, s in table],
                color=[DIM_COLOURS[d] for d, *_ in table], alpha=0.8, capsize=2)
        ax.set_yticks(ys, labels, fontsize=6.5)
        ax.axvline(1.0, color="#1a9850", ls=":", lw=1.5)
        ax.set_xlabel("f (dmax 0.9)")
        ax.invert_yaxis()
        fig.tight_layout()
    return fig


def fig_repulsion(rows):
    """f against eps (rc = a/2) and against rc (eps = 1)."""
    by = {}
    for rs in point_groups(rows).values():
        pt = rs[0]["point"]
        by.setdefault(pt.dim, []).append((pt.eps, pt.cutoff, f_summary(rs)))
    with plt.rc_context(STYLE):
        fig, (a, b) = plt.subplots(1, 2, figsize=(6.4, 3.0), sharey=True)
        for d, items in sorted(by.items()):
            e = sorted(((max(ep, 0.01), s) for ep, c, s in items if c is None),
                       key=lambda t: t[0])
            _errorbar(a, [x for x, _ in e], [s for _, s in e], color=DIM_COLOURS[d],
                      label=f"{d}D")
            c = sorted(((5.0 if cc is None else cc, s) for ep, cc, s in items if ep == 1.0),
                       key=lambda t: t[0])
            _errorbar(b, [x for x, _ in c], [s for _, s in c], color=DIM_COLOURS[d],
                      label=f"{d}D")
        a.set_xscale("log")
        a.set_xlabel("eps (0 drawn at 0.01)")
        b.set_xlabel("rc (nm; a = 10)")
        a.set_ylabel("f (dmax 0.9)")
        for ax in (a, b):
            ax.axhline(1.0, color="#1a9850", ls=":", lw=1.5)
        a.legend()
        fig.tight_layout()
    return fig


def fig_mechanism(data):
    """(a) The folding prediction lambda_pred (bonds at their rest lengths, measured
    transverse displacements) against the bonds' own scale lambda_bond (filled) and the
    nodes' affine scale lambda (open), per trial; (b) the predicted f, (lambda_pred^2 - 1
    + non-affine part) / T, against the measured f."""
    from .theory import expected_delta_rg2

    rows = [r for r in mechanism_rows(data) if r["converged"] and "lambda" in r["obs"]]
    with plt.rc_context(STYLE):
        fig, (a, b) = plt.subplots(1, 2, figsize=(6.6, 3.1))
        for d in (1, 2, 3):
            rs = [r for r in rows if r["point"].dim == d]
            if not rs:
                continue
            o = [r["obs"] for r in rs]
            pred = np.array([q["lambda_pred"] for q in o])
            a.scatter([q["lambda_bond"] for q in o], pred, s=9, color=DIM_COLOURS[d],
                      label=f"{d}D vs lambda_bond")
            a.scatter([q["lambda"] for q in o], pred, s=9, facecolors="none",
                      edgecolors=DIM_COLOURS[d], lw=0.6, label=f"{d}D vs lambda")
            t = np.array([expected_delta_rg2(r["dmax"]) for r in rs])
            f = np.array([r["delta_rg2"] for r in rs]) / t
            fp = (pred**2 - 1.0 + np.array([q["nonaffine_part"] for q in o])) / t
            b.scatter(f, fp, s=9, color=DIM_COLOURS[d], label=f"{d}D")
        a.plot([0.2, 1.1], [0.2, 1.1], color="#999999", lw=0.8)
        b.plot([-0.3, 1.5], [-0.3, 1.5], color="#999999", lw=0.8)
        a.set_xlabel(r"measured scale: $\lambda_{bond}$ (filled), $\lambda$ (open)")
        a.set_ylabel(r"$\lambda_{pred}$ (rest lengths, measured $w_\perp$)")
        b.set_xlabel("measured f")
        b.set_ylabel("folding prediction of f")
        a.legend(fontsize=5.5)
        b.legend(fontsize=6.5)
        fig.tight_layout()
    return fig


def fig_snapshot(rows):
    """A 2D network before and after relaxation, bonds coloured by strain r/l0hat - 1,
    with the non-affine displacement field (quiver)."""
    from matplotlib.collections import LineCollection

    from .observables import affine_fit

    r = next((r for r in rows if r.get("x") is not None and r["converged"]), None)
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 3, figsize=(9.6, 3.4))
        if r is None:
            for ax in axes:
                ax.text(0.5, 0.5, "no stored positions", ha="center", transform=ax.transAxes)
            return fig
        chain = r["trial"].build_chain()  # rebuilt from the stored seed
        x0 = chain.x0
        x = np.asarray(r["x"], dtype=float).reshape(x0.shape)
        fit = affine_fit(x0, x)
        c0, c = x0.mean(axis=0), x.mean(axis=0)
        xa = (x - c) @ fit.rotation  # rotate back onto x0's frame
        i, j = chain.edges[:, 0], chain.edges[:, 1]
        lhat = chain.rest_length
        lim = 0.6
        for ax, pos, title, strain in (
                (axes[0], x0 - c0, "before (strain l0/l0hat - 1)", chain.l0 / lhat - 1.0),
                (axes[1], xa, "after (strain r/l0hat - 1)",
                 np.linalg.norm(x[j] - x[i], axis=1) / lhat - 1.0)):
            segs = np.stack([pos[i], pos[j]], axis=1)
            lc = LineCollection(segs, array=np.clip(strain, -lim, lim), cmap="coolwarm",
                                linewidths=0.8)
            lc.set_clim(-lim, lim)
            ax.add_collection(lc)
            ax.set_aspect("equal")
            ax.autoscale()
            ax.set_title(title)
            ax.set_xticks([])
            ax.set_yticks([])
        fig.colorbar(lc, ax=axes[:2], shrink=0.8, label="bond strain (clipped at ±0.6)")
        u = fit.residual @ fit.rotation
        axes[2].quiver(fit.scale * (x0[:, 0] - c0[0]), fit.scale * (x0[:, 1] - c0[1]),
                       u[:, 0], u[:, 1], angles="xy", scale_units="xy", scale=1, width=0.003)
        axes[2].set_aspect("equal")
        # one scale for all three panels, so the contraction shows
        for ax in axes[1:]:
            ax.set_xlim(axes[0].get_xlim())
            ax.set_ylim(axes[0].get_ylim())
        axes[2].set_title(f"non-affine field (lambda = {fit.scale:.3f})")
        axes[2].set_xticks([])
        axes[2].set_yticks([])
        pt = r["point"]
        fig.suptitle(f"{pt.network}, N = {pt.n}, z = {pt.param_dict.get('z')}, dmax "
                     f"{pt.dmax:g}: dRg^2 = {r['delta_rg2']:.3f}", fontsize=9)
    return fig


def fig_enm(rows):
    """The villin C-alpha ENM: f against the ANM cutoff, and z against the cutoff."""
    by = {}
    for rs in point_groups(rows).values():
        pt = rs[0]["point"]
        z = float(np.mean([q["obs"]["z"] for q in rs if "z" in q["obs"]] or [math.nan]))
        by.setdefault(pt.dmax, []).append((pt.param_dict["enm_cutoff"], z, f_summary(rs)))
    with plt.rc_context(STYLE):
        fig, (a, b) = plt.subplots(1, 2, figsize=(6.4, 3.0))
        for k, (dm, items) in enumerate(sorted(by.items())):
            items = sorted(items, key=lambda t: t[0])
            _errorbar(a, [c for c, _, _ in items], [s for *_, s in items],
                      color=["#d95f02", "#7570b3"][k % 2], label=f"dmax {dm:g}")
            b.plot([c for c, _, _ in items], [z for _, z, _ in items], "o-", color="#444444")
        a.axhline(1.0, color="#1a9850", ls=":", lw=1.5, label="affine theory")
        a.set_xlabel("ANM cutoff (nm)")
        a.set_ylabel("f")
        a.legend()
        b.axhline(6, color=DIM_COLOURS[3], ls=":", lw=1)
        b.set_xlabel("ANM cutoff (nm)")
        b.set_ylabel("mean coordination z (dotted: 6)")
        fig.suptitle("villin headpiece (OpenMM test.pdb), 35 C-alpha nodes", fontsize=9)
        fig.tight_layout()
    return fig


def draw_all(data: dict, out, parts=None) -> list:
    """Draw and save the figures of ``parts`` (default all with data); return the paths."""
    parts = tuple(parts or data)
    files = []
    makers = {"z": fig_z, "size": fig_size, "dmax": fig_dmax, "topology": fig_topology,
              "repulsion": fig_repulsion, "snapshot": fig_snapshot, "enm": fig_enm}
    for part, maker in makers.items():
        if part in parts and data.get(part):
            fig = maker(data[part])
            files += save_figure(fig, out, FILES[part])
            plt.close(fig)
    if mechanism_rows(data):
        fig = fig_mechanism(data)
        files += save_figure(fig, out, FILES["mechanism"])
        plt.close(fig)
    return files
