"""The claims report: each quantitative claim of the paper beside what was measured.

Contract: :func:`report` takes the stored rows of each figure (as
:func:`openmm_chain.reproduce.reproduce` gathers them), the results file's run records and
the run's settings, and returns Markdown: a table with, for every claim, the paper's
statement, the measured value with its standard error, the criterion applied and a
verdict; then the same for the figure beyond the paper, and the run's engine, platform,
trial counts and wall time. :func:`evaluate` returns the claims as :class:`Claim` objects.
A claim whose data are not in the file is listed as "not measured", never dropped.

Definitions used throughout
---------------------------
* Deviation from the theory, in per cent: ``dev = 100 (mean dRg^2 - T) / |T|`` with
  ``T = 1/psi^2 - 1`` (paper Eq. 14). ``dev > 0``: less shrinkage than predicted, i.e.
  *above* the theory on the paper's axes (dRg^2 < 0). Its standard error is
  ``100 SE / |T|``, ``SE = sd / sqrt(n)`` over converged trials (non-converged trials are
  left out and counted).
* "About X %" is reproduced when the 2-SE interval of the measured ``|dev|`` overlaps
  ``[X/2, 3X/2]``, and the sign agrees where the paper gives one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .chain import initial_positions
from .provenance import describe
from .reproduce import FIG2_N, FIG_DMAX, P_GRID
from .stats import Summary, spearman, summarize, weighted_slope
from .theory import expected_delta_rg2, expected_ratio

__all__ = ["Claim", "evaluate", "report", "REPRODUCED", "CONSISTENT", "NOT_REPRODUCED",
           "NOT_MEASURED", "NETWORKS_PER_POINT", "regenerated_networks", "mean_degrees"]

# The grid points the claims are judged at, read from reproduce's grids (never a copy):
# the paper's dmax 0.9, its smallest and largest N of Fig. 2, "low p" (the first p > 0),
# "large p" (the three largest), and the ends of the p grid.
D9 = FIG_DMAX
N_SMALL, N_LARGE = min(FIG2_N), max(FIG2_N)
P_ZERO, P_LOW, P_ONE = P_GRID[0], P_GRID[1], P_GRID[-1]
P_HIGH = P_GRID[-3:]

REPRODUCED = "reproduced"
CONSISTENT = "consistent (within 2 SE)"
NOT_REPRODUCED = "**not reproduced**"
NOT_MEASURED = "not measured"


@dataclass(frozen=True)
class Claim:
    """One row of the report."""

    id: str
    figure: str
    paper: str
    measured: str
    criterion: str
    verdict: str


def _fmt(value, se=None, unit="%", digits=1) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    s = f"{value:+.{digits}f}"
    if se is not None and math.isfinite(se):
        s += f" ± {se:.{digits}f}"
    return s + (f" {unit}" if unit else "")


def _dev(s: Summary, dmax: float):
    """(deviation %, its SE %) of a summary from the theory at ``dmax``."""
    t = expected_delta_rg2(dmax)
    return 100.0 * (s.mean - t) / abs(t), 100.0 * s.se / abs(t)


def _about(value, se, claimed, sign=None) -> str:
    """Verdict for "about ``claimed`` %" (``sign`` +1/-1 if the paper gives a direction)."""
    if not math.isfinite(value):
        return NOT_MEASURED
    se = se if math.isfinite(se) else 0.0
    if sign is not None and sign * value < -2 * se:
        return NOT_REPRODUCED
    lo, hi = abs(value) - 2 * se, abs(value) + 2 * se
    if hi >= 0.5 * claimed and lo <= 1.5 * claimed:
        return REPRODUCED if 0.5 * claimed <= abs(value) <= 1.5 * claimed else CONSISTENT
    return NOT_REPRODUCED


def _pooled(rows) -> Summary:
    return Summary.of(rows)


def _missing(cid, fig, paper, criterion) -> Claim:
    return Claim(cid, fig, paper, "—", criterion, NOT_MEASURED)


def _at(rows, dmax=None, **params):
    out = []
    for r in rows:
        if dmax is not None and not math.isclose(r["dmax"], dmax):
            continue
        if all(math.isclose(r["params"].get(k, math.nan), v) for k, v in params.items()):
            out.append(r)
    return out


# ---------------------------------------------------------------------------------------
# the claims, figure by figure
# ---------------------------------------------------------------------------------------

def _fig1(rows) -> list[Claim]:
    from .observables import node_ratios

    paper = ("Fig. 1: the mean of x_f/x_0 over the nodes matches the theory 1/psi "
             "(\"remarkably well\", N = 2000), and x_f/x_0 < 1: the networks shrink")
    crit = "max over dmax of |mean - 1/psi| / (1/psi) <= 2 %, every mean < 1"
    rows = [r for r in rows if r["converged"] and r.get("x") is not None]
    if not rows:
        return [_missing("1", "1", paper, crit)]
    worst, worst_d, all_below = 0.0, None, True
    for r in rows:
        m = float(node_ratios(initial_positions(r["n"]), r["x"]).mean())
        theory = float(expected_ratio(r["dmax"]))
        rel = 100.0 * abs(m - theory) / theory
        all_below &= m < 1.0
        if rel >= worst:
            worst, worst_d = rel, r["dmax"]
    measured = (f"max {worst:.2f} % (at dmax = {worst_d:g}) over {len(rows)} networks; "
                f"all means < 1: {'yes' if all_below else 'no'} (one network per dmax: no SE)")
    verdict = REPRODUCED if (worst <= 2.0 and all_below) else NOT_REPRODUCED
    return [Claim("1", "1", paper, measured, crit, verdict)]


def _fig2(rows) -> list[Claim]:
    out = []
    d9 = _at(rows, D9)
    for cid, n, x in (("2a", N_LARGE, 2.0), ("2b", N_SMALL, 5.0)):
        paper = f"Fig. 2: deviation from the theory about {x:g} % at dmax = {D9:g} for N = {n}"
        crit = (f"|dev| of the mean over all rho_av (2 SE interval) overlaps "
                f"[{x / 2:g}, {1.5 * x:g}] %")
        sub = [r for r in d9 if r["n"] == n]
        s = _pooled(sub)
        if not s.count:
            out.append(_missing(cid, "2", paper, crit))
            continue
        v, e = _dev(s, D9)
        per = summarize(sub, lambda r: r["params"]["k"] // 2)
        detail = "; ".join(f"rho_av {k}: {_fmt(*_dev(p, D9))}" for k, p in per.items())
        out.append(Claim(cid, "2", paper, f"{_fmt(v, e)} (n = {s.count}; {detail})", crit,
                         _about(v, e, x)))

    paper = (f"Fig. 2: the finite-size deviation at dmax = {D9:g} shrinks as N grows "
             f"({N_SMALL} -> {N_LARGE})")
    crit = f"|dev(N={N_SMALL})| - |dev(N={N_LARGE})| > 0 by 2 SE"
    s500 = _pooled([r for r in d9 if r["n"] == N_SMALL])
    s4000 = _pooled([r for r in d9 if r["n"] == N_LARGE])
    if s500.count and s4000.count:
        (a, ea), (b, eb) = _dev(s500, D9), _dev(s4000, D9)
        diff, ed = abs(a) - abs(b), math.hypot(ea, eb)
        verdict = (REPRODUCED if diff > 2 * ed else CONSISTENT if diff > 0 else NOT_REPRODUCED)
        out.append(Claim("2c", "2", paper, f"{_fmt(diff, ed, 'percentage points')}", crit,
                         verdict))
    else:
        out.append(_missing("2c", "2", paper, crit))

    for cid, what, key, label in (("2d", "N", lambda r: r["n"], "N"),
                                  ("2e", "rho_av", lambda r: r["params"]["k"] // 2, "rho_av")):
        paper = f"Fig. 2: no major effect of {what} on dRg^2"
        crit = (f"spread (max - min) of the group means at dmax = {D9:g}, where the effects "
                "are largest, <= 5 % of |theory| (SE from the two extreme groups)")
        groups = {g: s for g, s in summarize(d9, key).items() if s.count}
        if len(groups) < 2:
            out.append(_missing(cid, "2", paper, crit))
            continue
        hi_g = max(groups, key=lambda g: groups[g].mean)
        lo_g = min(groups, key=lambda g: groups[g].mean)
        t = abs(expected_delta_rg2(D9))
        spread = 100.0 * (groups[hi_g].mean - groups[lo_g].mean) / t
        se = 100.0 * math.hypot(np.nan_to_num(groups[hi_g].se),
                                np.nan_to_num(groups[lo_g].se)) / t
        means = ", ".join(f"{g}: {s.mean:+.4f}" for g, s in groups.items())
        measured = (f"{spread:.1f} ± {se:.1f} % of |theory| (between {label} = {lo_g} and "
                    f"{hi_g}; means {means})")
        verdict = REPRODUCED if spread <= 5.0 else (CONSISTENT if spread - 2 * se <= 5.0
                                                    else NOT_REPRODUCED)
        out.append(Claim(cid, "2", paper, measured, crit, verdict))
    return out


def _fig3(rows) -> list[Claim]:
    out = []
    ns = sorted({r["n"] for r in rows})
    specs = (("3a", f"low p (p = {P_LOW:g})", [P_LOW], 7.0),
             ("3b", f"large p (p = {', '.join(f'{p:g}' for p in P_HIGH)})", P_HIGH, 2.0))
    for cid, where, ps, x in specs:
        paper = f"Fig. 3: Watts-Strogatz mean about {x:g} % above the theory at {where}"
        crit = f"dev > 0 and its 2 SE interval overlaps [{x / 2:g}, {1.5 * x:g}] %"
        if not ns:
            out.append(_missing(cid, "3", paper, crit))
            continue
        for n in ns:
            sub = [r for r in rows if r["n"] == n and any(math.isclose(r["params"]["p"], p)
                                                           for p in ps)]
            s = _pooled(sub)
            if not s.count:
                out.append(_missing(f"{cid}", "3", paper + f", N = {n}", crit))
                continue
            v, e = _dev(s, D9)
            out.append(Claim(cid, "3", paper + f", N = {n}", f"{_fmt(v, e)} (n = {s.count})",
                             crit, _about(v, e, x, sign=+1)))

    paper = "Fig. 3: the variance of dRg^2 falls as the rewiring p grows"
    crit = (f"sd(p = {P_LOW:g}) > sd(p = {P_ONE:g}) by 2 SE (SE of an sd: sd / sqrt(2(n-1))) "
            "and Spearman correlation of sd with p over p > 0 negative")
    if not ns:
        out.append(_missing("3c", "3", paper, crit))
    for n in ns:
        sub = [r for r in rows if r["n"] == n]
        by_p = {p: s for p, s in summarize(sub, lambda r: r["params"]["p"]).items()
                if s.count > 1}
        lo, hi = by_p.get(P_LOW), by_p.get(P_ONE)
        if lo is None or hi is None:
            out.append(_missing("3c", "3", paper + f", N = {n}", crit))
            continue
        e = math.hypot(lo.sd / math.sqrt(2 * (lo.count - 1)),
                       hi.sd / math.sqrt(2 * (hi.count - 1)))
        ps = [p for p in by_p if p > 0]
        rho = spearman(ps, [by_p[p].sd for p in ps])
        sd0 = by_p.get(P_ZERO)
        measured = (f"sd {lo.sd:.4f} (p = {P_LOW:g}) vs {hi.sd:.4f} (p = {P_ONE:g}), difference "
                    f"{lo.sd - hi.sd:.4f} ± {e:.4f}; Spearman {rho:+.2f}"
                    + (f"; sd at p = 0: {sd0.sd:.4f}" if sd0 else ""))
        ok = lo.sd - hi.sd > 2 * e and rho < 0
        verdict = REPRODUCED if ok else (CONSISTENT if lo.sd > hi.sd and rho < 0
                                         else NOT_REPRODUCED)
        out.append(Claim("3c", "3", paper + f", N = {n}", measured, crit, verdict))

    paper = "Fig. 3: p = 0 (ring lattice, red markers; the paper gives no number)"
    for n in ns:
        s = _pooled([r for r in rows if r["n"] == n and r["params"]["p"] == P_ZERO])
        if s.count:
            v, e = _dev(s, D9)
            out.append(Claim("3d", "3", paper + f", N = {n}", f"{_fmt(v, e)} (n = {s.count})",
                             "none (shown for reference)", "—"))
    return out


#: Networks regenerated per point (from their stored seeds) to measure the network
#: statistics the results file does not hold (mean degree, End-Hub rule counts).
NETWORKS_PER_POINT = 10


def regenerated_networks(rows, limit=NETWORKS_PER_POINT) -> dict:
    """``{point_key: [graph, ...]}``: the networks of the first ``limit`` replicates of
    each point, rebuilt from their stored seeds (the same graphs the trials relaxed)."""
    import json

    from .sweep import network_from_seed, trial_from_record

    out = {}
    for r in sorted(rows, key=lambda r: (r["point_key"], r["replicate"])):
        graphs = out.setdefault(r["point_key"], [])
        if len(graphs) >= limit:
            continue
        rec = dict(r)
        rec.setdefault("params_json", json.dumps(r["params"], sort_keys=True))
        trial = trial_from_record(rec)
        graphs.append(network_from_seed(trial.point, trial.seed_sequence()))
    return out


def mean_degrees(rows) -> dict:
    """``{exponent: mean degree}`` over the regenerated networks of ``rows`` (one N)."""
    graphs = regenerated_networks(rows)
    by_exp: dict = {}
    for r in rows:
        by_exp.setdefault(r["params"]["exponent"], set()).add(r["point_key"])
    return {e: float(np.mean([2.0 * g.number_of_edges() / g.number_of_nodes()
                              for k in keys for g in graphs[k]]))
            for e, keys in sorted(by_exp.items())}


def _fig4_reading(rows, cid, label, paper, crit) -> tuple[list[Claim], dict]:
    """Claims of one reading of Fig. 4, per N; also ``{n: (slope, se)}``."""
    out, slopes = [], {}
    for n in sorted({r["n"] for r in rows}):
        sub = [r for r in rows if r["n"] == n]
        stats = summarize(sub, lambda r: r["params"]["exponent"])
        stats = {g: s for g, s in stats.items() if s.count > 1}
        if len(stats) < 2:
            out.append(_missing(cid, "4", paper + f" ({label}), N = {n}", crit))
            continue
        devs = [_dev(s, D9) for s in stats.values()]
        b, eb = weighted_slope(list(stats), [d for d, _ in devs], [e for _, e in devs])
        slopes[n] = (b, eb)
        lo, hi = min(stats), max(stats)
        kbar = mean_degrees([r for r in sub if r["params"]["exponent"] in (lo, hi)])
        span = (f"dev {_fmt(*devs[0])} at exponent {lo:g} (mean degree {kbar[lo]:.1f}) to "
                f"{_fmt(*devs[-1])} at {hi:g} (mean degree {kbar[hi]:.1f})")
        slight = max(abs(d) for d, _ in devs) < 5.0
        verdict = (REPRODUCED if (b > 2 * eb and slight) else
                   CONSISTENT if b > 0 else NOT_REPRODUCED)
        out.append(Claim(cid, "4", paper + f" ({label}), N = {n}",
                         f"slope {_fmt(b, eb, '% per unit exponent', 2)}; {span}", crit,
                         verdict))
    return out, slopes


def _fig4(rows) -> list[Claim]:
    """Fig. 4 in both readings of the generator: minimum weight fixed (the reading of the
    figure, claim 4) and mean degree fixed (the control, claim 4b); then what carries
    the trend (4c)."""
    paper = ("Fig. 4: scale-free networks: a slight decrease of the shrinkage as the degree "
             "exponent grows")
    crit = ("weighted linear fit of dev against the exponent: slope > 0 (less shrinkage) "
            "by 2 SE, and slight (|dev| < 5 % everywhere)")
    by_min = [r for r in rows if "min_degree" in r["params"]]
    by_mean = [r for r in rows if "min_degree" not in r["params"]]
    out = []
    if by_min:
        w = sorted({r["params"]["min_degree"] for r in by_min})
        claims_min, s_min = _fig4_reading(
            by_min, "4", f"minimum weight {', '.join(f'{x:g}' for x in w)}", paper, crit)
        out += claims_min
    else:
        out.append(_missing("4", "4", paper + " (minimum weight fixed)", crit))
        s_min = {}
    if by_mean:
        m = sorted({r["params"].get("mean_degree", 6.0) for r in by_mean})
        claims_mean, s_mean = _fig4_reading(
            by_mean, "4b", f"control: mean degree held at {', '.join(f'{x:g}' for x in m)}",
            paper, crit)
        out += claims_mean
    else:
        out.append(_missing("4b", "4", paper + " (control: mean degree held fixed)", crit))
        s_mean = {}

    what = ("Fig. 4: what carries the trend: the two readings differ only in the scale of "
            "the weights, i.e. the mean degree (it falls with the exponent when the minimum "
            "weight is fixed)")
    crit_c = ("none (how to read 4 and 4b): the trend is carried by the mean degree if the "
              "slope with the minimum weight fixed exceeds the slope with the mean fixed "
              "by 2 SE")
    if not set(s_min) & set(s_mean):
        out.append(_missing("4c", "4", what, crit_c))
    for n in sorted(set(s_min) & set(s_mean)):
        (a, ea), (b, eb) = s_min[n], s_mean[n]
        d, ed = a - b, math.hypot(ea, eb)
        if d > 2 * ed:
            text = "carried by the mean degree: with the mean held fixed it " + (
                "vanishes" if abs(b) <= 2 * eb else "reverses" if b < 0 else "weakens")
        else:
            text = "not separated from the mean degree at this precision"
        out.append(Claim("4c", "4", what + f", N = {n}",
                         f"slope difference {_fmt(d, ed, '% per unit exponent', 2)}: the "
                         f"trend is {text}", crit_c, "—"))
    return out


def _fig5_reading(rows, ws_rows, suffix, label) -> list[Claim]:
    """Claims 5a-5c for one reading of End-Hub rewiring (``label``)."""
    out = []
    ns = sorted({r["n"] for r in rows})
    tag = f" ({label})"
    paper = "Fig. 5b: End-Hub networks match the theory within 4 %" + tag
    crit = "max over p and N of |dev| <= 4 % (consistent if within 2 SE of 4 %)"
    worst = None
    for n in ns:
        by_p = summarize([r for r in rows if r["n"] == n], lambda r: r["params"]["p"])
        for p, s in by_p.items():
            if s.count:
                v, e = _dev(s, D9)
                if worst is None or abs(v) > abs(worst[0]):
                    worst = (v, e, n, p)
    if worst is None:
        out.append(_missing("5a" + suffix, "5", paper, crit))
    else:
        v, e, n, p = worst
        verdict = (REPRODUCED if abs(v) <= 4 else
                   CONSISTENT if abs(v) - 2 * np.nan_to_num(e) <= 4 else NOT_REPRODUCED)
        out.append(Claim("5a" + suffix, "5", paper,
                         f"max |dev| {_fmt(v, e)} (N = {n}, p = {p:g})", crit, verdict))

    paper = "Fig. 5b: End-Hub below the theory (more shrinkage) at low p" + tag
    crit = "dev at p = 0 < 0 by 2 SE"
    if not ns:
        out.append(_missing("5b" + suffix, "5", paper, crit))
    for n in ns:
        s = _pooled([r for r in rows if r["n"] == n and r["params"]["p"] == P_ZERO])
        if not s.count:
            out.append(_missing("5b" + suffix, "5", paper + f", N = {n}", crit))
            continue
        v, e = _dev(s, D9)
        s1 = _pooled([r for r in rows if r["n"] == n and math.isclose(r["params"]["p"], P_LOW)])
        extra = f"; p = {P_LOW:g}: {_fmt(*_dev(s1, D9))}" if s1.count else ""
        verdict = (REPRODUCED if v < -2 * np.nan_to_num(e) else CONSISTENT if v < 0
                   else NOT_REPRODUCED)
        out.append(Claim("5b" + suffix, "5", paper + f", N = {n}",
                         f"p = 0: {_fmt(v, e)} (n = {s.count}){extra}", crit, verdict))

    paper = ("Figs. 3 and 5b: End-Hub and Watts-Strogatz converge to about the same value at "
             "p = 1" + tag)
    crit = "|mean(End-Hub) - mean(WS)| at p = 1 below 2 SE or below 1 % of |theory|"
    if not ns:
        out.append(_missing("5c" + suffix, "3, 5", paper, crit))
    for n in ns:
        eh = _pooled([r for r in rows if r["n"] == n and r["params"]["p"] == P_ONE])
        ws = _pooled([r for r in ws_rows if r["n"] == n and r["params"]["p"] == P_ONE])
        if not (eh.count and ws.count):
            out.append(_missing("5c" + suffix, "3, 5", paper + f", N = {n}", crit))
            continue
        t = abs(expected_delta_rg2(D9))
        diff = 100.0 * (eh.mean - ws.mean) / t
        e = 100.0 * math.hypot(np.nan_to_num(eh.se), np.nan_to_num(ws.se)) / t
        verdict = REPRODUCED if (abs(diff) < 2 * e or abs(diff) < 1.0) else NOT_REPRODUCED
        out.append(Claim("5c" + suffix, "3, 5", paper + f", N = {n}",
                         f"End-Hub - WS = {_fmt(diff, e)} of |theory|", crit, verdict))
    return out


def _fig5_side_by_side(node, hub) -> list[Claim]:
    """Claim 5d: the two readings at each p > 0, and the hub reading's rule counts."""
    what = ("Fig. 5b: the two readings of End-Hub rewiring side by side (the paper does not "
            "say which end of a rewired link stays)")
    crit = "none (shown for reference): dev per p, keep node / keep hub"
    out = []
    if not {r["n"] for r in node} & {r["n"] for r in hub}:
        out.append(_missing("5d", "5", what, crit))
    for n in sorted({r["n"] for r in node} & {r["n"] for r in hub}):
        a = summarize([r for r in node if r["n"] == n], lambda r: r["params"]["p"])
        b = summarize([r for r in hub if r["n"] == n], lambda r: r["params"]["p"])
        parts = [f"p = {p:g}: {_fmt(*_dev(a[p], D9))} / {_fmt(*_dev(b[p], D9))}"
                 for p in sorted(set(a) & set(b)) if p > 0 and a[p].count and b[p].count]
        sub = [r for r in hub if r["n"] == n and r["params"]["p"] > 0]
        graphs = [g for gs in regenerated_networks(sub).values() for g in gs]
        rule = ""
        if graphs:
            top = max(r["params"]["p"] for r in sub)
            at_top = [g for g in graphs if g.graph["p"] == top]
            skipped = np.mean([g.graph["rewirings_skipped"] for g in at_top])
            resampled = sum(g.graph["resampled"] for g in graphs)
            rule = (f"; keep hub rule, over {len(graphs)} regenerated networks: "
                    f"{skipped:.0f} rewirings skipped per network at p = {top:g} (of "
                    f"{at_top[0].number_of_edges()} links), {resampled} disconnected "
                    "samples drawn again")
        out.append(Claim("5d", "5", what + f", N = {n}", "; ".join(parts) + rule, crit, "—"))
    return out


def _fig5(rows, ws_rows) -> list[Claim]:
    """Fig. 5b in both readings: the ordinary node stays (claims 5a-5c, the generator's
    default) or the hub stays (5a-hub ... 5c-hub; p = 0, where nothing is rewired, is
    shared); then both side by side (5d)."""
    node = [r for r in rows if r["params"].get("keep", "node") == "node"]
    # At p = 0 nothing is rewired: both readings are the same model and share its trials.
    hub = ([r for r in rows if r["params"].get("keep", "node") == "hub"]
           + [r for r in node if r["params"]["p"] == P_ZERO])
    return (_fig5_reading(node, ws_rows, "", "rewiring keeps the ordinary node")
            + _fig5_reading(hub, ws_rows, "-hub", "rewiring keeps the hub")
            + _fig5_side_by_side(node, hub))


def _always_shrinks(data) -> Claim:
    paper = ("Eq. 14 and Sec. III: the prestrained networks always shrink on average "
             "(dRg^2 < 0 for every dmax in (0, 1))")
    crit = ("the mean dRg^2 of every point (network, N, parameters, dmax) of Figs. 1-5 "
            "is < 0; single trials are listed for information")
    rows = [r for f in ("1", "2", "3", "4", "5") for r in data.get(f, []) if r["converged"]]
    if not rows:
        return _missing("6", "1-5", paper, crit)
    points = summarize(rows, lambda r: r["point_key"])
    below = sum(1 for s in points.values() if s.mean < 0)
    grew = [r for r in rows if r["delta_rg2"] >= 0]
    worst = max(rows, key=lambda r: r["delta_rg2"])
    measured = (f"{below} of {len(points)} point means < 0; {len(grew)} of {len(rows)} single "
                f"trials with dRg^2 >= 0 (largest {worst['delta_rg2']:+.4f}: {worst['network']} "
                f"N = {worst['n']}, {_params_text(worst)}, dmax = {worst['dmax']:g}; theory "
                f"there {expected_delta_rg2(worst['dmax']):+.4f})")
    return Claim("6", "1-5", paper, measured, crit,
                 REPRODUCED if below == len(points) else NOT_REPRODUCED)


def _params_text(r) -> str:
    return ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}"
                     for k, v in sorted(r["params"].items()))


def _beyond(rows) -> list[Claim]:
    """Claims of the figure beyond the paper: no mean shrinkage for springs in series
    (the open chain), the parallel limit approached as networks get denser and more
    random."""
    out = []
    a = [r for r in rows if r.get("sweep") == "fig6a"]
    b = [r for r in rows if r.get("sweep") == "fig6b"]
    t = expected_delta_rg2(D9)

    paper = "Series limit: an open nearest-neighbour chain (a tree) shows no mean shrinkage"
    crit = f"|mean dRg^2| at dmax = {D9:g} below 2 SE, or below 5 % of |theory|"
    s = _pooled([r for r in a + b if r["network"] == "nn" and r["dmax"] == D9])
    if s.count:
        ok = abs(s.mean) < 2 * np.nan_to_num(s.se) or abs(s.mean) < 0.05 * abs(t)
        out.append(Claim("B1", "6", paper,
                         f"dRg^2 = {_fmt(s.mean, s.se, '', 4)} (theory {t:+.4f}; n = {s.count})",
                         crit, REPRODUCED if ok else NOT_REPRODUCED))
    else:
        out.append(_missing("B1", "6", paper, crit))

    paper = "Parallel limit: dense random networks approach the theory"
    crit = "fraction of predicted shrinkage at the largest k, p = 1, within 2 % of 1 or 2 SE"
    ws1 = [r for r in b if r["network"] == "ws" and r["params"]["p"] == P_ONE]
    if ws1:
        kmax = max(r["params"]["k"] for r in ws1)
        s = _pooled([r for r in ws1 if r["params"]["k"] == kmax])
        f, e = s.mean / t, np.nan_to_num(s.se) / abs(t)
        ok = abs(f - 1) < 0.02 or abs(f - 1) < 2 * e
        out.append(Claim("B2", "6", paper + f" (k = {kmax})", f"{f:.3f} ± {e:.3f}", crit,
                         REPRODUCED if ok else NOT_REPRODUCED))
    else:
        out.append(_missing("B2", "6", paper, crit))

    paper = "Between the limits: ring lattices (p = 0) fall short of the theory"
    crit = "fraction of predicted shrinkage at p = 0 below 1 by 2 SE (per k)"
    ws0 = summarize([r for r in b if r["network"] == "ws" and r["params"]["p"] == P_ZERO],
                    lambda r: r["params"]["k"])
    if ws0:
        parts = [f"k = {k}: {s.mean / t:.2f} ± {np.nan_to_num(s.se) / abs(t):.2f}"
                 for k, s in ws0.items()]
        short = all(1 - s.mean / t > 2 * np.nan_to_num(s.se) / abs(t) for s in ws0.values())
        out.append(Claim("B3", "6", paper, "; ".join(parts), crit,
                         REPRODUCED if short else "partly"))
    else:
        out.append(_missing("B3", "6", paper, crit))
    return out


def evaluate(data: dict) -> tuple[list[Claim], list[Claim]]:
    """The paper's claims and the beyond-the-paper findings from ``data`` (figure -> rows)."""
    paper = (_fig1(data.get("1", [])) + _fig2(data.get("2", [])) + _fig3(data.get("3", []))
             + _fig4(data.get("4", [])) + _fig5(data.get("5", []), data.get("3", []))
             + [_always_shrinks(data)])
    return paper, _beyond(data.get("6", []))


# ---------------------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------------------

#: Shown for a count or time a run did not record (it was killed before finishing).
_UNRECORDED = "—"


def _count(value) -> str:
    return _UNRECORDED if value is None else str(value)


def _seconds(value, unit=" s") -> str:
    return _UNRECORDED if value is None else f"{value:.1f}{unit}"


def _table(claims) -> list[str]:
    lines = ["| # | Fig. | Claim | Measured | Criterion | Verdict |",
             "|---|---|---|---|---|---|"]
    for c in claims:
        cells = [c.id, c.figure, c.paper, c.measured, c.criterion, c.verdict]
        lines.append("| " + " | ".join(x.replace("|", "\\|") for x in cells) + " |")
    return lines


def report(data: dict, *, runs=(), engine="reference", quick=False, seed=None,
           run_id=None) -> str:
    """The Markdown claims report (see the module docstring)."""
    from . import __version__

    paper, beyond = evaluate(data)
    rows = [r for f in data for r in data[f]]
    unique = {r["trial_id"]: r for r in rows}
    failed = [r for r in unique.values() if not r["converged"]]
    platforms = sorted({r["platform"] for r in unique.values() if r["platform"]})
    this = next((r for r in runs if r["run_id"] == run_id), None)
    compute = sum(r["wall_time_s"] or 0.0 for r in unique.values())

    counts = []
    for f in sorted(data):
        rs = data[f]
        counts.append(f"| {f} | {len(rs)} | {sum(1 for r in rs if r['converged'])} | "
                      f"{sum(1 for r in rs if not r['converged'])} |")

    verdicts = [c.verdict for c in paper]
    tally = ", ".join(f"{verdicts.count(v)} {v.strip('*')}" for v in
                      (REPRODUCED, CONSISTENT, NOT_REPRODUCED, NOT_MEASURED) if verdicts.count(v))
    lines = [
        "# Claims of the paper, measured",
        "",
        "Adam, Bagnoli, Fanelli, Mahadevan, Paoletti, *Prestrain-induced contraction in 1D "
        "random elastic chains*. Generated by `openmm-chain reproduce` from the results "
        "file; every number below is recomputed from the stored trials.",
        "",
        f"- engine: **{engine}**" + (f", platform: {', '.join(platforms)}" if platforms else
                                     ", platform: none (exact NumPy/SciPy solver on the CPU)"),
        "- mode: " + ("**quick** (reduced trial counts: a preview, not the paper)" if quick
                      else "full (the paper trial counts)"),
        f"- root seed: {_count(seed)}; openmm_chain {__version__}",
        f"- trials: {len(unique)} distinct ({len(failed)} not converged, stored with "
        "converged = 0 and left out of every mean)",
        f"- compute time of these trials: {compute:.0f} s (sum over trials, one core each)",
    ]
    if this:
        lines.append(
            f"- this run: {_count(this['trials_computed'])} trials computed, "
            f"{_count(this['trials_reused'])} reused from the results file, wall time "
            f"{_seconds(this['wall_time_s'])}, "
            + (f"scheduler {this['scheduler']}" if this["scheduler"] else
               f"{_count(this['workers'])} local worker process(es)")
            + f", host {this['host']} ({_count(this['cpu_count'])} CPUs)")
        lines.append(f"- machine: {describe(this.get('machine'))}")
    lines += [
        f"- verdicts: {tally}",
        "",
        "Deviation `dev = 100 (mean dRg^2 - T)/|T|` with `T = 1/psi^2 - 1` (Eq. 14); "
        "`dev > 0` means less shrinkage than the theory (above it on the paper's axes). "
        "Values are mean ± standard error over converged trials. \"About X %\" is "
        "reproduced when the 2-SE interval of |dev| overlaps [X/2, 3X/2].",
        "",
        "## The paper's claims",
        "",
        *_table(paper),
        "",
        "## Beyond the paper (Fig. 6)",
        "",
        "The theory replaces <L(delta) X> by <L><X> (Eq. 7), which is exact for springs in "
        "parallel and wrong for springs in series.",
        "",
        *_table(beyond),
        "",
        "## Trials per figure",
        "",
        "| Fig. | stored trials | converged | not converged |",
        "|---|---|---|---|",
        *counts,
        "",
    ]
    if runs:
        lines += ["## Runs recorded in the results file", "",
                  "| run | started (UTC) | engine | figures | quick | computed | reused | "
                  "not converged | wall time (s) |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in runs:
            lines.append(f"| {r['run_id']} | {r['started_at']} | {_count(r['engine'])} | "
                         f"{_count(r['figures'])} "
                         f"| {'yes' if r['quick'] else 'no'} | {_count(r['trials_computed'])} | "
                         f"{_count(r['trials_reused'])} | {_count(r['trials_not_converged'])} | "
                         f"{_seconds(r['wall_time_s'], unit='')} |")
        if any(r["wall_time_s"] is None or r["trials_computed"] is None for r in runs):
            lines += ["", f"{_UNRECORDED}: not recorded (the run was stopped before it "
                          "could record it, e.g. killed)."]
        lines.append("")
    return "\n".join(lines)
