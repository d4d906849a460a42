"""The paper's figures 1-5, one beyond it, and a one-call look at a single relaxed state.

Contract: each ``fig*`` function takes the stored rows of its trials (dicts as returned by
:meth:`openmm_chain.store.ResultsStore.rows`: ``network``, ``n``, ``params``, ``dmax``,
``delta_rg2``, ``converged``, and ``x`` for Fig. 1), draws the figure as the paper does
and returns the :class:`matplotlib.figure.Figure`; :func:`save_figure` writes it as PNG
(300 dpi) and PDF, and :func:`draw` does both by figure name (the command line's path).
Every function takes ``ax=``: one ``Axes`` for a one-panel figure, a sequence of them for
a figure of several panels (the order is in each docstring); then it draws into them and
leaves figure-wide titles, legends and layout to the caller. Means and standard errors
are over converged trials only (:func:`openmm_chain.stats.summarize`); the number left
out is printed on the figure when it is not zero.

This module never chooses a matplotlib backend: in a notebook the figures show inline;
the command line (:func:`openmm_chain.cli.main`) selects the headless Agg backend.

Colours follow the paper: theory dotted green, N = 1000 blue, N = 2000 magenta, p = 0
(Fig. 3) and histogram means (Fig. 1) red.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Arc

from .chain import initial_positions
from .observables import node_ratios, radial_ratios
from .stats import summarize
from .theory import expected_delta_rg2, expected_ratio

__all__ = ["draw", "save_figure", "plot_state", "fig1", "fig2", "fig3", "fig4", "fig5",
           "fig6", "FIGURE_FILES", "STYLE"]

#: Base name of each figure's files.
FIGURE_FILES = {"1": "fig1_histograms", "2": "fig2_dmax", "3": "fig3_ws_rewiring",
                "4": "fig4_scale_free", "5": "fig5_end_hub", "6": "fig6_series_to_parallel"}

THEORY = dict(color="#1a9850", ls=":", lw=2.0)
N_COLOURS = {500: "#d95f02", 1000: "#1f4fd1", 2000: "#c2189b", 4000: "#444444"}
RED = "#d7191c"

#: rcParams of every figure: sizes for a two-column paper at print size.
STYLE = {
    "font.size": 9, "axes.labelsize": 10, "axes.titlesize": 10, "legend.fontsize": 8,
    "xtick.labelsize": 8.5, "ytick.labelsize": 8.5, "axes.linewidth": 0.8,
    "xtick.direction": "in", "ytick.direction": "in", "xtick.top": True, "ytick.right": True,
    "legend.frameon": False, "savefig.bbox": "tight", "savefig.pad_inches": 0.04,
    "pdf.fonttype": 42, "figure.dpi": 100, "mathtext.fontset": "dejavusans",
}

DRG2 = r"$\Delta R_g^2 = (R_{g,f}^2 - R_{g,0}^2)/R_{g,0}^2$"


def save_figure(fig, out, name) -> list[Path]:
    """Write ``fig`` as ``out/name.png`` (300 dpi) and ``out/name.pdf``; return the paths.

    ``out`` is created if needed. The figure is closed in pyplot afterwards (the object
    stays usable).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{name}.png", out / f"{name}.pdf"]
    with plt.rc_context(STYLE):
        fig.savefig(paths[0], dpi=300)
        fig.savefig(paths[1])
    plt.close(fig)
    return paths


def _panels(ax, count: int, **subplots):
    """``(fig, axes, own)``: new axes (``own`` True: the function may decorate the whole
    figure) or the caller's ``ax`` (one Axes, or a sequence of ``count``), checked."""
    if ax is None:
        fig, axes = plt.subplots(**subplots, squeeze=False)
        return fig, list(axes.ravel()), True
    axes = [ax] if isinstance(ax, Axes) else list(ax) if np.iterable(ax) else [ax]
    if not all(isinstance(a, Axes) for a in axes):
        raise TypeError(f"ax: expected a matplotlib Axes or a sequence of {count}, found "
                        f"{type(ax).__name__}")
    if len(axes) != count:
        raise ValueError(f"ax: expected {count} Axes for this figure, found {len(axes)}")
    return axes[0].figure, axes, False


def _failed_note(ax, rows):
    failed = sum(1 for r in rows if not r["converged"])
    if failed:
        ax.text(0.99, 0.01, f"{failed} trial(s) not converged, left out",
                transform=ax.transAxes, ha="right", va="bottom", fontsize=7, color=RED)


def _counts(rows, key) -> str:
    """'6 trials' or '4-6 trials' per point: the converged counts, as plotted."""
    counts = [s.count for s in summarize(rows, key).values()]
    if not counts:
        return "no trials"
    lo, hi = min(counts), max(counts)
    return f"{lo} trials" if lo == hi else f"{lo}-{hi} trials"


def _empty(message, ax=None):
    """A figure that says why it has no data (into the caller's first axes, if any)."""
    with plt.rc_context(STYLE):
        if ax is None:
            fig, ax = plt.subplots(figsize=(4, 2))
        else:
            ax = ax if isinstance(ax, Axes) else list(ax)[0]
            fig = ax.figure
        ax.axis("off")
        ax.text(0.5, 0.5, message, ha="center", va="center", transform=ax.transAxes)
        return fig


def draw(figure: str, rows, out) -> list[Path]:
    """Draw figure ``figure`` ("1" ... "6") from ``rows`` and write it into ``out``
    (:func:`save_figure`, named by :data:`FIGURE_FILES`); return the two paths."""
    funcs = {"1": fig1, "2": fig2, "3": fig3, "4": fig4, "5": fig5, "6": fig6}
    if figure not in funcs:
        raise ValueError(f"figure: expected one of {', '.join(funcs)}, found {figure!r}")
    return save_figure(funcs[figure](rows), out, FIGURE_FILES[figure])


# ---------------------------------------------------------------------------------------
# One relaxed state
# ---------------------------------------------------------------------------------------

def plot_state(state, chain, *, ax=None, exclude: float = 0.05, bins: int = 40):
    """Look at one relaxation in one call: positions before and after, and the
    histogram of ``x_f/x_0`` over the masses against the theory ``1/psi``.

    Parameters
    ----------
    state : RelaxedState
        The result of :func:`openmm_chain.relax`.
    chain : Chain
        The chain it relaxed (start positions ``chain.x0``, prestrain ``chain.delta``).
    ax : sequence of two matplotlib Axes, optional
        (positions, histogram); default a new figure.
    exclude : float
        Masses with ``|x0| < exclude * max|x0|`` are left out of the histogram
        (:func:`~openmm_chain.observables.node_ratios`).
    bins : int
        Histogram bins.

    Returns
    -------
    matplotlib.figure.Figure

    Notes
    -----
    Left: final against initial position; a chain that did not move lies on the
    diagonal, one that shrank as the theory says on the line of slope ``1/psi``. With
    the uniform law ``psi = ln((1+d)/(1-d)) / (2 d)`` for ``d = chain.dmax``; for another
    law the sample value ``psi = mean(1/(1+delta))`` of the chain's own prestrain is
    used (the definition ``psi = E[1/(1+delta)]``).
    Positions of shape (n, d) with d = 2 or 3 are drawn as the network before and after
    (the first two coordinates), and the ratio is then ``|x_f|/|x_0|`` about the centre
    (:func:`~openmm_chain.observables.radial_ratios`).

    Examples
    --------
    >>> import openmm_chain as oc
    >>> chain = oc.make_chain(oc.watts_strogatz(40, k=4, p=0.5, rng=1), dmax=0.5, rng=2)
    >>> fig = plot_state(oc.relax(chain, engine="reference"), chain)
    >>> [a.get_xlabel() for a in fig.axes]
    ['initial position $x_0$ (nm)', '$x_{f}/x_{0}$ per mass']
    """
    x0 = np.asarray(chain.x0, dtype=float)
    x = np.asarray(state.x, dtype=float)
    if x.shape != x0.shape:
        raise ValueError(f"state: expected positions of the chain's shape {x0.shape}, found "
                         f"{x.shape} (is it the state of this chain?)")
    if not np.all(np.isfinite(x)):
        raise ValueError("state: expected finite positions, found NaN (the relaxation "
                         "diverged; see state.converged)")
    if chain.prestrain == "uniform" and chain.dmax:
        ratio = expected_ratio(chain.dmax)
        label = rf"theory $1/\psi$, $\delta_{{max}}$ = {chain.dmax:g}"
    else:
        ratio = 1.0 / float(np.mean(1.0 / (1.0 + chain.delta)))
        label = r"$1/\psi$ of this prestrain"
    with plt.rc_context(STYLE):
        fig, (a, b), own = _panels(ax, 2, ncols=2, figsize=(7.4, 3.2))
        if x.ndim == 1:
            ratios = node_ratios(x0, x, exclude=exclude)
            a.plot(x0, x0, color="0.6", lw=0.8, ls="--", label="no change")
            a.plot(x0, ratio * x0, label=label, **THEORY)
            a.plot(x0, x, ".", color="#1f4fd1", ms=3, label="relaxed")
            a.set_xlabel("initial position $x_0$ (nm)")
            a.set_ylabel("final position $x_f$ (nm)")
        else:
            ratios = radial_ratios(x0, x, exclude=exclude)
            _network_before_after(a, chain.edges, x0, x)
            a.set_xlabel("x (nm)")
            a.set_ylabel("y (nm)")
        a.legend(loc="upper left", fontsize=7)
        lo, hi = float(ratios.min()), float(ratios.max())
        if hi - lo < 1e-6 * abs(hi):  # all equal up to round-off: one visible bar
            lo, hi = lo - 1e-3 * abs(lo), hi + 1e-3 * abs(hi)
        b.hist(ratios, bins=bins, range=(lo, hi), color="0.35")
        b.axvline(ratio, label=label, **THEORY)
        b.axvline(float(np.mean(ratios)), color=RED, lw=1.2,
                  label=f"mean {np.mean(ratios):.4f}")
        b.set_xlabel("$x_{f}/x_{0}$ per mass" if x.ndim == 1 else r"$|x_f|/|x_0|$ per mass")
        b.set_ylabel("masses")
        b.legend(loc="upper right", fontsize=7)
        status = "converged" if state.converged else "NOT converged"
        a.set_title(f"N = {x0.shape[0]}, {status}: " + rf"$\Delta R_g^2$ = {state.delta_rg2:.4f}",
                    fontsize=9)
        b.set_title(f"{ratios.size} masses (|x0| >= {exclude:g} max|x0|)", fontsize=9)
        if own:
            fig.tight_layout()
        return fig


def _network_before_after(ax, edges, x0, x):
    """Springs as segments, before (grey) and after (blue), first two coordinates."""
    from matplotlib.collections import LineCollection

    for pos, colour, name in ((x0, "0.7", "before"), (x, "#1f4fd1", "after")):
        xy = pos[:, :2]
        ax.add_collection(LineCollection(xy[np.asarray(edges)], colors=colour, lw=0.5,
                                         label=name))
        ax.plot(xy[:, 0], xy[:, 1], ".", color=colour, ms=2)
    ax.set_aspect("equal")
    ax.autoscale_view()


# ---------------------------------------------------------------------------------------
# Fig. 1
# ---------------------------------------------------------------------------------------

def fig1(rows, *, ax=None):
    """Histograms of x_f/x_0 over the nodes, one network per dmax (paper Fig. 1).

    Main panel: the histograms in 3D (dmax, x_f/x_0, nodes per bin) in black, theory
    1/psi dotted green and the histogram means as red dots on the floor; inset: the top
    view (dmax against x_f/x_0, the bins' counts as grey levels).

    ``ax``: optional (main, top view) Axes, the main one with ``projection="3d"``.
    """
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the projection)

    rows = sorted((r for r in rows if r["converged"] and r.get("x") is not None),
                  key=lambda r: (r["dmax"], r["replicate"]))
    if not rows:
        return _empty("Fig. 1: no stored positions", ax)
    # One network per dmax, as the paper.
    per_dmax = {}
    for r in rows:
        per_dmax.setdefault(r["dmax"], r)
    dmaxs = np.array(sorted(per_dmax))
    ratios = {}
    for d in dmaxs:
        r = per_dmax[d]
        x0 = initial_positions(r["n"])  # the paper's start
        ratios[d] = node_ratios(x0, r["x"])
    # Range of the bulk (0.5 % tails clipped into the end bins: nodes near the centre,
    # where x_f/x_0 is a ratio of small numbers, would otherwise set the scale).
    lo = min(float(np.percentile(v, 0.5)) for v in ratios.values())
    hi = max(float(np.percentile(v, 99.5)) for v in ratios.values())
    lo, hi = np.floor(lo * 20) / 20, np.ceil(hi * 20) / 20
    bins = np.linspace(lo, hi, 61)
    centres = 0.5 * (bins[1:] + bins[:-1])
    hists = {d: np.histogram(np.clip(ratios[d], lo, hi), bins)[0] for d in dmaxs}
    means = np.array([ratios[d].mean() for d in dmaxs])
    dfine = np.linspace(0.0, 0.95, 200)
    n = per_dmax[dmaxs[0]]["n"]
    params = per_dmax[dmaxs[0]]["params"]

    with plt.rc_context(STYLE):
        if ax is None:
            fig, own = plt.figure(figsize=(7.4, 4.4)), True
            ax = fig.add_axes([-0.04, -0.02, 0.72, 1.04], projection="3d")
            inset = fig.add_axes([0.75, 0.36, 0.21, 0.44])
        else:
            fig, (ax, inset), own = _panels(ax, 2)
            if ax.name != "3d":
                raise ValueError("ax: expected the first Axes with projection='3d', found "
                                 f"projection {ax.name!r}")
        for d in dmaxs:
            ax.plot(np.full(centres.size, d), centres, hists[d], color="black", lw=0.9)
        ax.plot(dfine, expected_ratio(dfine), np.zeros_like(dfine), label=r"theory $1/\psi$",
                **THEORY)
        ax.scatter(dmaxs, means, np.zeros_like(means), color=RED, s=14, depthshade=False,
                   label="mean of each histogram", zorder=5)
        ax.set_xlabel(r"maximum prestrain $\delta_{max}$", labelpad=2)
        ax.set_ylabel(r"$x_{f,i}/x_{0,i}$", labelpad=2)
        ax.set_zlabel("nodes per bin", labelpad=4)
        ax.set_xlim(0.0, 0.95)
        ax.set_ylim(lo, hi)
        ax.set_zlim(0, None)
        ax.set_box_aspect((1.25, 1.0, 0.8))
        ax.view_init(elev=22, azim=-58)
        if own:
            fig.legend(*ax.get_legend_handles_labels(), loc="lower left",
                       bbox_to_anchor=(0.70, 0.08))
        else:
            ax.legend(loc="upper left", fontsize=7)
        title = (f"Watts–Strogatz N = {n}, k = {params.get('k')}, p = {params.get('p')}: "
                 r"histograms of $x_f/x_0$ over the nodes, one network per $\delta_{max}$")
        if own:
            fig.suptitle(title, fontsize=9.5, x=0.5, y=0.97)
        else:
            ax.set_title(title, fontsize=8)

        ax.yaxis.set_major_locator(matplotlib.ticker.MaxNLocator(5))
        img = np.array([hists[d] for d in dmaxs], dtype=float).T
        half = 0.5 * (dmaxs[1] - dmaxs[0]) if dmaxs.size > 1 else 0.05
        inset.imshow(img, origin="lower", aspect="auto", cmap="Greys",
                     extent=(dmaxs[0] - half, dmaxs[-1] + half, lo, hi), vmax=0.5 * img.max())
        inset.plot(dfine, expected_ratio(dfine), **{**THEORY, "lw": 1.4})
        inset.plot(dmaxs, means, "o", color=RED, ms=3)
        inset.set_xlim(0.0, 0.95)
        inset.set_ylim(lo, hi)
        inset.set_xticks([0.0, 0.3, 0.6, 0.9])
        inset.set_xlabel(r"$\delta_{max}$", labelpad=1)
        inset.set_ylabel(r"$x_f/x_0$", labelpad=2)
        inset.yaxis.set_label_position("right")
        inset.yaxis.tick_right()
        inset.tick_params(left=True, labelleft=False)
        inset.set_title("top view", fontsize=9, pad=3)
        return fig


# ---------------------------------------------------------------------------------------
# Fig. 2
# ---------------------------------------------------------------------------------------

def fig2(rows, *, ax=None):
    """dRg^2 against dmax for N = 500, 2000, 4000 and several rho_av (paper Fig. 2).

    ``ax``: optional Axes, one per chain size N in the rows (ascending N).
    """
    ns = sorted({r["n"] for r in rows})
    if not ns:
        return _empty("Fig. 2: no stored trials", ax)
    ks = sorted({r["params"]["k"] for r in rows})
    cmap = plt.get_cmap("viridis")
    colours = {k: cmap(0.1 + 0.8 * i / max(1, len(ks) - 1)) for i, k in enumerate(ks)}
    dfine = np.linspace(0.0, 0.92, 200)
    with plt.rc_context(STYLE):
        fig, axes, own = _panels(ax, len(ns), ncols=len(ns),
                                 figsize=(2.6 * len(ns) + 0.6, 3.3), sharey=True)
        axes = [axes]  # one row
        for ax, n, letter in zip(axes[0], ns, "abcdef"):
            sub = [r for r in rows if r["n"] == n]
            ax.plot(dfine, expected_delta_rg2(dfine), label=r"theory $1/\psi^2 - 1$", **THEORY)
            ins = ax.inset_axes([0.1, 0.1, 0.47, 0.36])
            ins.axhline(0.0, color="0.5", lw=0.6)
            for i, k in enumerate(ks):
                stats = summarize([r for r in sub if r["params"]["k"] == k],
                                  lambda r: r["dmax"])
                if not stats:
                    continue
                d = np.array(list(stats))
                m = np.array([s.mean for s in stats.values()])
                se = np.nan_to_num([s.se for s in stats.values()])
                ax.errorbar(d, m, yerr=se, color=colours[k], lw=1.1, marker="o", ms=2.8,
                            capsize=1.8, elinewidth=0.8, label=rf"$\rho_{{av}}$ = {k // 2}")
                shift = (i - (len(ks) - 1) / 2) * 0.008  # side by side, readable bars
                ins.errorbar(d + shift, m - expected_delta_rg2(d), yerr=se, color=colours[k],
                             lw=0.8, marker="o", ms=1.6, capsize=0, elinewidth=0.6)
            ins.set_xlim(0.0, 0.95)
            ins.set_xticks([0.0, 0.3, 0.6, 0.9])
            ins.tick_params(labelsize=6.5, pad=1.5)
            ins.set_xlabel(r"$\delta_{max}$", fontsize=7, labelpad=0.5)
            ins.set_ylabel(r"$\Delta R_g^2 - \langle\Delta R_g^2\rangle$", fontsize=6.5,
                           labelpad=1.5)
            ins.yaxis.set_label_position("right")
            ins.yaxis.tick_right()
            per_point = _counts(sub, lambda r: (r["params"]["k"], r["dmax"]))
            ax.set_title(f"({letter}) N = {n}, {per_point} per point", fontsize=9)
            ax.set_xlabel(r"maximum prestrain $\delta_{max}$")
            ax.set_xlim(0.0, 0.95)
            _failed_note(ax, sub)
        axes[0][0].set_ylabel(DRG2)
        axes[0][0].set_ylim(min(-0.7, axes[0][0].get_ylim()[0]), 0.03)
        if not own:
            axes[0][0].legend(loc="lower left", fontsize=7)
            return fig
        fig.suptitle(f"Watts–Strogatz networks, p = {rows[0]['params']['p']}: mean ± standard "
                     "error; inset: deviation from the theory", y=0.99, fontsize=9.5)
        fig.tight_layout(w_pad=0.6, rect=(0, 0.07, 1, 1))
        handles, labels = axes[0][0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=len(labels), handlelength=2.2,
                   bbox_to_anchor=(0.5, 0.0))
        return fig


# ---------------------------------------------------------------------------------------
# Figs. 3-5: dRg^2 against a network parameter at dmax = 0.9
# ---------------------------------------------------------------------------------------

def _vs_parameter(ax, rows, param, *, red_zero=False, offset=0.012):
    """Scatter (pale), mean ± SE per N, and the theory line, against ``param``."""
    ns = sorted({r["n"] for r in rows})
    xs = sorted({r["params"][param] for r in rows})
    span = (max(xs) - min(xs)) or 1.0
    dx = offset * span
    rng = np.random.default_rng(0)  # fixed jitter: the same figure every time
    for j, n in enumerate(ns):
        sub = [r for r in rows if r["n"] == n]
        side = (j - (len(ns) - 1) / 2) * 2 * dx
        c = N_COLOURS.get(n, "k")
        stats = summarize(sub, lambda r: r["params"][param])
        for x, s in stats.items():
            jitter = rng.uniform(-0.6 * dx, 0.6 * dx, s.values.size)
            ax.plot(x + side + jitter, s.values, ".", color=c, alpha=0.3, ms=4, mew=0,
                    zorder=1)
        x = np.array(list(stats))
        m = np.array([s.mean for s in stats.values()])
        se = np.nan_to_num([s.se for s in stats.values()])
        keep = ~((x == 0) & red_zero)
        ax.errorbar(x[keep] + side, m[keep], yerr=se[keep], color=c, marker="o", ms=3.5,
                    lw=1.1, capsize=2, elinewidth=0.9, zorder=3,
                    label=f"N = {n} ({_counts(sub, lambda r: r['params'][param])})")
        if red_zero and np.any(~keep):
            ax.errorbar(x[~keep] + side, m[~keep], yerr=se[~keep], color=RED, marker="o",
                        ms=4, lw=0, capsize=2, elinewidth=0.9, zorder=4,
                        label="p = 0 (ring lattice)" if j == len(ns) - 1 else None)
    lo, hi = min(xs) - 3 * dx, max(xs) + 3 * dx
    ax.plot([lo, hi], [expected_delta_rg2(rows[0]["dmax"])] * 2,
            label=rf"theory, $\delta_{{max}}$ = {rows[0]['dmax']}", **THEORY)
    ax.set_xlim(lo, hi)
    ax.set_ylabel(DRG2)
    _failed_note(ax, rows)


def _legend_below(ax):
    """Legend under the x label: the data fill the axes, the legend must not cover them."""
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, columnspacing=1.2,
              handlelength=1.8)


def fig3(rows, *, ax=None):
    """Watts-Strogatz dRg^2 against the rewiring p at dmax = 0.9 (paper Fig. 3)."""
    if not rows:
        return _empty("Fig. 3: no stored trials", ax)
    with plt.rc_context(STYLE):
        fig, (ax,), _ = _panels(ax, 1, figsize=(4.8, 3.5))
        _vs_parameter(ax, rows, "p", red_zero=True)
        ax.set_xlabel("rewiring probability $p$")
        rewired = [r for r in rows if r["params"]["p"] > 0]
        if rewired and len(rewired) < len(rows):
            # The ring lattice's spread sets the scale; zoom on p > 0 where it is empty.
            ins = ax.inset_axes([0.3, 0.56, 0.67, 0.4])
            _vs_parameter(ins, rewired, "p")
            for t in list(ins.texts):  # the "not converged" note belongs to the main axes
                t.remove()
            ins.set_ylabel("")
            vals = [r["delta_rg2"] for r in rewired if r["converged"]]
            lo, hi = np.percentile(vals, [1, 99])
            pad = 0.15 * (hi - lo)
            ins.set_ylim(lo - pad, hi + 2.5 * pad)  # room for the label at the top
            ins.tick_params(labelsize=7)
            ins.text(0.5, 0.96, "zoom on p > 0", transform=ins.transAxes, ha="center",
                     va="top", fontsize=7.5)

        ax.set_title(rf"Watts–Strogatz, $\rho_{{av}}$ = {rows[0]['params']['k'] // 2}: "
                     "trials (pale), mean ± standard error", fontsize=9)
        _legend_below(ax)
        return fig


def _mean_degree_labels(ax, rows):
    """The mean degree of the networks at each exponent, along the top of ``ax``
    (from the regenerated networks of the first trials: see :mod:`openmm_chain.claims`)."""
    from .claims import mean_degrees

    ns = sorted({r["n"] for r in rows})
    kbar = mean_degrees([r for r in rows if r["n"] == ns[-1]])
    for e, k in kbar.items():
        ax.text(e, 0.97, f"{k:.1f}", transform=ax.get_xaxis_transform(), ha="center",
                va="top", fontsize=7, color="0.3")
    ax.text(0.0, 1.005, rf"$\langle k\rangle$ (N = {ns[-1]}):", transform=ax.transAxes,
            ha="left", va="bottom", fontsize=7, color="0.3")


def fig4(rows, *, ax=None):
    """Scale-free dRg^2 against the degree exponent at dmax = 0.9 (paper Fig. 4), in the
    two readings of the generator: (a) minimum weight fixed, the mean degree falling with
    the exponent (the reading of the figure); (b) the mean degree held fixed (control).
    ``ax``: optional Axes, one per reading present in ``rows`` (a, b)."""
    if not rows:
        return _empty("Fig. 4: no stored trials", ax)
    readings = [
        ("(a) scale-free, minimum weight {}: the mean degree falls with the exponent",
         [r for r in rows if "min_degree" in r["params"]], "min_degree"),
        ("(b) control: scale-free, mean degree held at {}",
         [r for r in rows if "min_degree" not in r["params"]], "mean_degree"),
    ]
    readings = [(t, rs, key) for t, rs, key in readings if rs]
    with plt.rc_context(STYLE):
        fig, axes, own = _panels(ax, len(readings), nrows=len(readings),
                                 figsize=(4.8, 3.3 * len(readings)), sharex=True,
                                 sharey=True)
        for a, (title, sub, key) in zip(axes, readings):
            _vs_parameter(a, sub, "exponent")
            value = sorted({r["params"].get(key, 6.0) for r in sub})
            a.set_title(title.format(", ".join(f"{v:g}" for v in value)), fontsize=8.5,
                        pad=12)
            _mean_degree_labels(a, sub)
            a.set_xticks(sorted({r["params"]["exponent"] for r in rows}))
        axes[-1].set_xlabel(r"degree exponent $\gamma$ of $P(k) \sim k^{-\gamma}$")
        _legend_below(axes[-1])  # the same N and theory in every panel
        if own:
            fig.tight_layout(h_pad=1.5)
        return fig


def _end_hub_sketch(ax, n=8, hubs=1):
    """Nodes at their initial positions on the line, each spring an arc above it."""
    from .networks import end_hub

    g = end_hub(n, hubs, 0.0)
    x0 = initial_positions(n)
    span = x0[-1] - x0[0]
    rise = 0.42  # arc height / arc width: wide springs rise high, short ones stay low
    for i, j in sorted(g.edges()):
        i, j = min(i, j), max(i, j)
        left = i < hubs  # the link belongs to a left hub (a hub-hub link too)
        ax.add_patch(Arc(((x0[i] + x0[j]) / 2, 0.0), x0[j] - x0[i], 2 * rise * (x0[j] - x0[i]),
                         theta1=0, theta2=180, color="#1f4fd1" if left else "#c2189b",
                         lw=1.3, alpha=0.9))
    hub_nodes = set(range(hubs)) | set(range(n - hubs, n))
    ax.axhline(0.0, color="0.6", lw=0.6, zorder=0)
    for i, x in enumerate(x0):
        hub = i in hub_nodes
        ax.plot(x, 0, "o", ms=9 if hub else 6.5, color="black" if hub else "white",
                mec="black", mew=1.0, zorder=3)
        ax.text(x, -0.06 * span, str(i), ha="center", va="top", fontsize=8)
    ax.set_xlim(x0[0] - 0.06 * span, x0[-1] + 0.06 * span)
    ax.set_ylim(-0.16 * span, rise * span * 1.32)  # room above the arcs for the legend
    ax.set_aspect("equal")
    ax.set_xlabel("initial position $x_0$ (nm)")
    ax.set_yticks([])
    for side in ("left", "right", "top"):
        ax.spines[side].set_visible(False)
    ax.tick_params(top=False, right=False)
    ax.set_title(f"(a) End-Hub network, N = {n}, H = {hubs} hub per end", fontsize=9)
    ax.plot([], [], color="#1f4fd1", label="springs of the left hub")
    ax.plot([], [], color="#c2189b", label="springs of the right hub")
    ax.plot([], [], "o", color="black", label="hub", ls="")
    ax.legend(loc="upper center", ncol=3, fontsize=7, handlelength=1.5, columnspacing=1.0)


def fig5(rows, *, ax=None):
    """(a) sketch of an End-Hub network, N = 8, H = 1; (b, c) End-Hub H = 3 dRg^2 against
    the rewiring p at dmax = 0.9 (paper Fig. 5), in the two readings of the rewiring:
    (b) the ordinary node of a rewired link stays, (c) the hub stays (p = 0, where nothing
    is rewired, shared). ``ax``: optional Axes, the sketch and one per reading present."""
    readings = [("rewiring keeps the ordinary node", "node"),
                ("rewiring keeps the hub", "hub")]
    parts = []
    for label, keep in readings:
        own_rows = [r for r in rows if r["params"].get("keep", "node") == keep]
        if not own_rows:
            continue
        # At p = 0 nothing is rewired: the other readings share the default's trials.
        shared = [r for r in rows if keep != "node" and "keep" not in r["params"]
                  and r["params"]["p"] == 0.0]
        parts.append((label, own_rows + shared))
    parts = parts or [("", [])]
    with plt.rc_context(STYLE):
        fig, axes, own = _panels(
            ax, 1 + len(parts), nrows=1 + len(parts), figsize=(4.8, 2.5 + 3.2 * len(parts)),
            gridspec_kw={"height_ratios": [1.0] + [1.45] * len(parts)})
        _end_hub_sketch(axes[0])
        lims = []
        for letter, a, (label, sub) in zip("bcd", axes[1:], parts):
            if sub:
                _vs_parameter(a, sub, "p")
                a.set_title(f"({letter}) End-Hub, H = {sub[0]['params']['hubs']} hubs per "
                            f"end, {label}: trials (pale), mean ± SE", fontsize=8.5)
                lims.append(a.get_ylim())
            else:
                a.text(0.5, 0.5, "no stored trials", ha="center", transform=a.transAxes)
            a.set_xlabel("rewiring probability $p$")
        for a in axes[1:]:  # one y scale, so the two readings compare by eye
            if lims:
                a.set_ylim(min(lo for lo, _ in lims), max(hi for _, hi in lims))
        if lims:
            _legend_below(axes[-1])  # the same N and theory in every panel
        if own:
            fig.tight_layout(h_pad=1.2)
        return fig


# ---------------------------------------------------------------------------------------
# Fig. 6: beyond the paper
# ---------------------------------------------------------------------------------------

_SERIES_STYLE = [("#000000", "s"), ("#8c510a", "v"), ("#d95f02", "^"), ("#1f4fd1", "o"),
                 ("#7b3294", "D")]


def _series_label(network, params) -> str:
    if network == "nn":
        return "open chain: springs in series"
    k, p = params["k"], params["p"]
    if p == 0:
        return f"ring lattice, k = {k}"
    if p == 1:
        return f"random (WS p = 1), k = {k}"
    return f"Watts–Strogatz k = {k}, p = {p:g}"


def fig6(rows, *, ax=None):
    """Where the theory holds: from springs in series (no mean shrinkage) through denser
    and more random networks to the parallel limit, where ``1/psi^2 - 1`` is exact.

    (a) dRg^2 against dmax for each network family; (b) at dmax = 0.9, the fraction of
    the predicted shrinkage, dRg^2 / (1/psi^2 - 1), against the mean degree.
    ``ax``: optional (a, b) Axes.
    """
    a_rows = [r for r in rows if r.get("sweep") == "fig6a"]
    b_rows = [r for r in rows if r.get("sweep") == "fig6b"]
    if not rows:
        return _empty("Fig. 6: no stored trials", ax)
    dfine = np.linspace(0.0, 0.92, 200)
    with plt.rc_context(STYLE):
        fig, (a, b), own = _panels(ax, 2, ncols=2, figsize=(7.6, 3.8))
        groups = {}
        for r in a_rows:
            groups.setdefault((r["network"], tuple(sorted(r["params"].items()))), []).append(r)
        order = sorted(groups, key=lambda g: (g[0] != "nn", dict(g[1]).get("p", 0) > 0,
                                              dict(g[1]).get("k", 0)))
        a.axhline(0.0, color="0.55", lw=0.8, ls="--")
        a.plot(dfine, expected_delta_rg2(dfine), label=r"theory $1/\psi^2-1$ (parallel limit)",
               **THEORY)
        for (net, params), (c, mk) in zip(order, _SERIES_STYLE * 3):
            stats = summarize(groups[(net, params)], lambda r: r["dmax"])
            d = np.array(list(stats))
            m = np.array([s.mean for s in stats.values()])
            se = np.nan_to_num([s.se for s in stats.values()])
            a.errorbar(d, m, yerr=se, color=c, marker=mk, ms=3.2, lw=1.0, capsize=1.8,
                       elinewidth=0.8, label=_series_label(net, dict(params)))
        n_a = a_rows[0]["n"] if a_rows else ""
        a.set_xlabel(r"maximum prestrain $\delta_{max}$")
        a.set_ylabel(DRG2)
        a.set_xlim(0.0, 0.95)
        a.set_title(f"(a) N = {n_a}, {_counts(a_rows, lambda r: (r['point_key']))} per point: "
                    "mean ± SE", fontsize=9)
        a.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, fontsize=7,
                 columnspacing=1.0, handlelength=1.8)
        _failed_note(a, a_rows)

        if b_rows:
            dmax = b_rows[0]["dmax"]
            theory = expected_delta_rg2(dmax)
            b.axhline(1.0, **{**THEORY, "lw": 1.6}, label="theory = parallel limit")
            b.axhline(0.0, color="0.55", lw=0.8, ls="--", label="springs in series")
            ws = [r for r in b_rows if r["network"] == "ws"]
            ps = sorted({r["params"]["p"] for r in ws})
            cols = {p: c for p, c in zip(ps, ["#d95f02", "#1f4fd1", "#7b3294", "#1b7837"])}
            for p in ps:
                stats = summarize([r for r in ws if r["params"]["p"] == p],
                                  lambda r: r["params"]["k"])
                k = np.array(list(stats))
                m = np.array([s.mean for s in stats.values()]) / theory
                se = np.nan_to_num([s.se for s in stats.values()]) / abs(theory)
                b.errorbar(k, m, yerr=se, color=cols[p], marker="o", ms=3.2, lw=1.0,
                           capsize=2, elinewidth=0.8, label=f"Watts–Strogatz p = {p:g}")
            nn = [r for r in b_rows if r["network"] == "nn"]
            if nn:
                s = summarize(nn, lambda r: 0)[0]
                kbar = 2.0 * (nn[0]["n"] - 1) / nn[0]["n"]
                b.errorbar([kbar], [s.mean / theory], yerr=[np.nan_to_num(s.se) / abs(theory)],
                           color="black", marker="s", ms=4, capsize=2, lw=0,
                           elinewidth=0.8, label="open chain")
            b.set_xscale("log")
            ticks = sorted({2, *{r["params"]["k"] for r in ws}})
            b.set_xticks(ticks)
            b.set_xticklabels([str(t) for t in ticks])
            b.minorticks_off()
            b.set_xlabel(r"mean degree $\langle k\rangle$ (springs per mass)")
            b.set_ylabel("fraction of the predicted shrinkage\n"
                         r"$\Delta R_g^2 \,/\, (1/\psi^2 - 1)$")
            b.set_title(rf"(b) N = {b_rows[0]['n']}, $\delta_{{max}}$ = {dmax}, "
                        f"{_counts(b_rows, lambda r: r['point_key'])} per point: mean ± SE",
                        fontsize=9)
            b.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, fontsize=7,
                     columnspacing=1.0, handlelength=1.8)
            _failed_note(b, b_rows)
        if own:
            fig.suptitle("Beyond the paper: the theory is exact for springs in parallel and "
                         "fails for springs in series", fontsize=9.5, y=1.0)
            fig.tight_layout(w_pad=1.5)
        return fig
