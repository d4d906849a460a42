"""The study's findings: each question of the 2D/3D study, the number measured, the
criterion applied and whether it held, recomputed from the stored trials.

Contract: :func:`report` takes the stored rows of each part (as
:func:`openmm_chain.study.study` gathers them: results-store rows with ``point`` and
``obs``), the run records and the run's settings, and returns Markdown. :func:`evaluate`
returns the findings as :class:`Finding` objects; :func:`f_summary` is the one place the
contraction ratio is averaged. A finding whose trials are not in the file reads "not
measured", never dropped.

Definitions
-----------
* ``T(dmax) = 1/psi^2 - 1`` (the affine, springs-in-parallel theory, paper Eq. 14) and
  the contraction ratio ``f = <dRg^2> / T``: 1 where the theory holds, 0 for no mean
  contraction, > 1 for more contraction than the theory. Mean and standard error
  ``sd/sqrt(n)`` over the certified trials of a point (same dmax), ``SE_f = SE / |T|``.
  A trial that is not a certified minimum is counted and left out.
* "differs" means the 2-SE intervals do not overlap; ``|a - b| < 2 sqrt(SE_a^2 +
  SE_b^2)`` is "no difference detected".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .provenance import describe
from .stats import Summary, weighted_line, weighted_slope
from .theory import expected_delta_rg2, psi

__all__ = ["Finding", "f_summary", "obs_summary", "point_groups", "mechanism_rows", "evaluate",
           "report", "HELD",
           "NOT_HELD", "INCONCLUSIVE", "NOT_MEASURED"]

#: The "small dmax" of the linear-response finding.
SMALL_DMAX = 0.2

#: Trials with 1 - lambda below this are left out of the predicted/measured ratio.
MIN_CONTRACTION = 0.05

HELD = "held"
NOT_HELD = "**did not hold**"
INCONCLUSIVE = "inconclusive"
NOT_MEASURED = "not measured"

#: An earlier small pilot, for comparison (N = 500 lattice patches, dmax 0.9, 3-8 trials).
PILOT_Z = {(2, 2.5): 0.06, (2, 3.0): 0.64, (2, 4.0): 0.93, (2, 5.0): 1.10, (2, None): 1.16,
           (3, 4.0): 0.92, (3, 6.0): 1.20, (3, None): 1.33}


@dataclass(frozen=True)
class Finding:
    id: str
    part: str
    question: str
    measured: str
    criterion: str
    verdict: str


def f_summary(rows) -> Summary:
    """Mean and SE of ``f = dRg^2 / T(dmax)`` over the certified rows (see the module
    notes); the rows of one group share dmax."""
    return Summary.of([{"delta_rg2": r["delta_rg2"] / expected_delta_rg2(r["dmax"])
                        if r["converged"] else math.nan, "converged": r["converged"]}
                       for r in rows])


def obs_summary(rows, name) -> Summary:
    """Mean and SE of the stored observable ``name`` over the certified rows."""
    return Summary.of([{"delta_rg2": r["obs"].get(name, math.nan),
                        "converged": r["converged"] and name in r["obs"]} for r in rows])


def _pm(s: Summary, digits=2) -> str:
    if s is None or s.count == 0:
        return "—"
    se = "" if not math.isfinite(s.se) else f" ± {s.se:.{digits}f}"
    fail = f" ({s.failed} not certified)" if s.failed else ""
    return f"{s.mean:.{digits}f}{se} (n={s.count}){fail}"


def _differs(a: Summary, b: Summary) -> bool | None:
    if a.count < 2 or b.count < 2:
        return None
    return abs(a.mean - b.mean) > 2.0 * math.hypot(a.se, b.se)


def point_groups(rows) -> dict:
    """Rows by point key, in the order the points were defined."""
    out: dict = {}
    for r in rows:
        out.setdefault(r["point"].key, []).append(r)
    return out


def _select(rows, network=None, dmax=None, n=None, **params) -> list:
    out = []
    for r in rows:
        pt = r["point"]
        if network is not None and pt.network != network:
            continue
        if dmax is not None and not math.isclose(pt.dmax, dmax):
            continue
        if n is not None and pt.n != n:
            continue
        pd = pt.param_dict
        if all(pd.get(k) == v for k, v in params.items()):
            out.append(r)
    return out


_LATTICE = {2: "triangular", 3: "fcc"}


def _zlabel(z):
    return "full" if z is None else f"{z:g}"


def _z_of(rows) -> float:
    vals = [r["obs"]["z"] for r in rows if "z" in r["obs"]]
    return float(np.mean(vals)) if vals else math.nan


# ---------------------------------------------------------------------------------------
# tables
# ---------------------------------------------------------------------------------------

def z_table(rows) -> dict:
    """``{(d, dmax, family, z_param): (z measured, Summary of f)}`` of the z sweep."""
    out = {}
    for rs in point_groups(rows).values():
        pt = rs[0]["point"]
        fam = pt.network if pt.network != "ws" else f"ws p={pt.param_dict['p']:g}"
        zp = pt.param_dict.get("z", pt.param_dict.get("k"))
        out[(pt.dim, pt.dmax, fam, zp)] = (_z_of(rs), f_summary(rs))
    return out


def _onset(curve) -> float:
    """z at which the mean f first reaches 0.5 along increasing z (linear interpolation);
    NaN if it never does or already does at the first point."""
    pts = sorted((z, s.mean) for z, s in curve if math.isfinite(s.mean))
    for (z0, f0), (z1, f1) in zip(pts, pts[1:]):
        if f0 < 0.5 <= f1:
            return z0 + (0.5 - f0) * (z1 - z0) / (f1 - f0)
    return math.nan


# ---------------------------------------------------------------------------------------
# the findings
# ---------------------------------------------------------------------------------------

def _z_findings(rows) -> list[Finding]:
    out = []
    if not rows:
        return [Finding("Z", "z", "f against z", "—", "—", NOT_MEASURED)]
    table = z_table(rows)
    dmaxs = sorted({k[1] for k in table})
    d9 = max(dmaxs)
    for d in (2, 3):
        full = table.get((d, d9, _LATTICE[d], None))
        if full is None:
            continue
        s = full[1]
        held = abs(s.mean - 1.0) > 2.0 * s.se if s.count > 1 else None
        out.append(Finding(
            f"Z{d}a", "z", f"{d}D full lattice (z = {full[0]:.2f}), dmax {d9:g}: is f "
            "different from 1 (the affine theory)?", f"f = {_pm(s)}",
            "|f - 1| > 2 SE", INCONCLUSIVE if held is None else HELD if held else NOT_HELD))
        onsets, at_maxwell = [], []
        for dm in dmaxs:
            curve = [(zm, s) for (dd, dmx, fam, zp), (zm, s) in table.items()
                     if dd == d and dmx == dm and fam == _LATTICE[d]]
            onsets.append((dm, _onset(curve)))
            mx = [(zm, s) for zm, s in curve if abs(zm - 2 * d) < 0.26]
            if mx:
                at_maxwell.append((dm, mx[0][1]))
        text = "; ".join(f"dmax {dm:g}: z_1/2 = {z:.2f}" if math.isfinite(z) else
                         f"dmax {dm:g}: z_1/2 not bracketed" for dm, z in onsets)
        finite = [z for _, z in onsets if math.isfinite(z)]
        moves = (max(finite) - min(finite)) if len(finite) > 1 else math.nan
        maxwell = ", ".join(f"dmax {dm:g}: {_pm(s)}" for dm, s in at_maxwell)
        out.append(Finding(
            f"Z{d}b", "z", f"{d}D: is the loss of contraction at Maxwell's z = {2 * d}?",
            text + f"; f at z = {2 * d}: " + maxwell,
            "z_1/2 = z where the mean f(z) first crosses 0.5 (linear interpolation between "
            "grid points, no SE); at Maxwell if |z_1/2 - 2d| <= 0.5 at every dmax",
            INCONCLUSIVE if not finite else
            HELD if all(abs(z - 2 * d) <= 0.5 for z in finite) else NOT_HELD))
        out.append(Finding(
            f"Z{d}c", "z", f"{d}D: does the onset move with dmax (the pilot said it does)?",
            text + (f"; span {moves:.2f}" if math.isfinite(moves) else ""),
            "moves if z_1/2 spans >= 0.5 across the dmax grid",
            INCONCLUSIVE if not math.isfinite(moves) else HELD if moves >= 0.5 else NOT_HELD))
    # 1D
    for p in (0.0, 0.7):
        fam = f"ws p={p:g}"
        items = sorted(((zp, s) for (dd, dmx, f, zp), (zm, s) in table.items()
                        if dd == 1 and dmx == d9 and f == fam), key=lambda t: t[0])
        if items:
            out.append(Finding(
                f"Z1{'l' if p == 0 else 's'}", "z",
                f"1D Watts-Strogatz {('ring lattice' if p == 0 else 'small world')} "
                f"(p = {p:g}), dmax {d9:g}: f against z = k",
                "; ".join(f"z = {zp:g}: {_pm(s)}" for zp, s in items),
                "f <= 1 within 2 SE at every z (1D contracts no more than the theory, "
                "unlike the 2D/3D patches)",
                HELD if all(s.mean - 2 * s.se <= 1 for _, s in items
                            if math.isfinite(s.se)) else NOT_HELD))
    tree = [(k, v) for k, v in table.items() if k[2] == "nn" and k[1] == d9]
    if tree:
        s = tree[0][1][1]
        out.append(Finding("Z1t", "z", f"1D open chain (a tree), dmax {d9:g}: f = 0?",
                           f"f = {_pm(s, 3)}", "|f| < 2 SE or |f| < 0.02",
                           HELD if abs(s.mean) < max(2 * s.se, 0.02) else NOT_HELD))
    return out


def _pilot_rows(rows) -> list[str]:
    table = z_table(rows) if rows else {}
    lines = ["| d | z | pilot f | measured f | agrees? |", "|---|---|---|---|---|"]
    for (d, z), pf in PILOT_Z.items():
        got = table.get((d, 0.9, _LATTICE[d], z))
        if got is None:
            lines.append(f"| {d} | {_zlabel(z)} | {pf:.2f} | not measured | — |")
            continue
        s = got[1]
        # the pilot's own error was not recorded (3-8 trials): agreement within 2 SE of
        # this run or 10 % of the value, whichever is larger
        ok = abs(s.mean - pf) <= max(2 * s.se, 0.1 * abs(s.mean)) if s.count > 1 else None
        lines.append(f"| {d} | {_zlabel(z)} ({got[0]:.2f}) | {pf:.2f} | {_pm(s)} | "
                     f"{'—' if ok is None else 'yes' if ok else '**no**'} |")
    for d in (2, 3):
        vals = [(zp, s) for (dd, dmx, fam, zp), (zm, s) in table.items()
                if dd == d and math.isclose(dmx, 0.5) and fam == _LATTICE[d]]
        if vals:
            zp, s = max(vals, key=lambda t: t[1].mean)
            claim = "up to 2.1" if d == 2 else "3.0-4.3"
            lines.append(f"| {d} | dmax 0.5, largest (z = {_zlabel(zp)}) | {claim} | "
                         f"{_pm(s)} | — |")
    return lines


def _size_findings(rows) -> list[Finding]:
    if not rows:
        return [Finding("S", "size", "f against N", "—", "—", NOT_MEASURED)]
    out = []
    by = {}
    for rs in point_groups(rows).values():
        pt = rs[0]["point"]
        by.setdefault((pt.dim, pt.param_dict.get("z")), []).append((pt.n, f_summary(rs)))
    for (d, z), items in sorted(by.items(), key=lambda t: (t[0][0], t[0][1] or 99)):
        items = sorted(items, key=lambda t: t[0])
        ok = [(n, s) for n, s in items if s.count > 1 and math.isfinite(s.se)]
        text = "; ".join(f"N = {n}: {_pm(s)}" for n, s in items)
        if len(ok) >= 3:
            # SEs from 2-4 trials are themselves noisy: weight by the pooled sd over the
            # sizes, se_N = sd_pooled / sqrt(n_N)
            dof = sum(s.count - 1 for _, s in ok)
            sd = math.sqrt(sum((s.count - 1) * s.sd ** 2 for _, s in ok) / dof)
            ns = np.array([n for n, _ in ok], dtype=float)
            means = [s.mean for _, s in ok]
            ses = [max(sd / math.sqrt(s.count), 1e-6) for _, s in ok]
            b, e = weighted_slope(np.log(ns), means, ses)
            text += f"; slope df/dlnN = {b:.3f} ± {e:.3f} (pooled sd {sd:.3f})"
            if len(ok) >= 4:
                # two readings of a drift: log N growth (a random-stress field) or a
                # boundary correction ~ N^(-1/d) (the surface fraction) saturating at f_inf
                *_, chi_log = weighted_line(np.log(ns), means, ses)
                f_inf, se_inf, _, _, chi_surf = weighted_line(ns ** (-1.0 / d), means, ses)
                text += (f"; fits (chi^2, {len(ok) - 2} dof): a + b lnN {chi_log:.1f}, "
                         f"f_inf + c N^(-1/{d}) {chi_surf:.1f} with f_inf = "
                         f"{f_inf:.3f} ± {se_inf:.3f}")
            verdict = HELD if abs(b) <= 2 * e else NOT_HELD
        else:
            verdict = INCONCLUSIVE
        out.append(Finding(f"S{d}-{_zlabel(z)}", "size",
                           f"{d}D, z = {_zlabel(z)}, dmax 0.9: is f independent of N?", text,
                           "slope of f against ln N (weights from the pooled sd) within "
                           "2 SE of 0",
                           verdict))
    return out


def _dmax_findings(rows) -> list[Finding]:
    if not rows:
        return [Finding("D", "dmax", "f against dmax", "—", "—", NOT_MEASURED)]
    out = []
    by = {}
    for rs in point_groups(rows).values():
        pt = rs[0]["point"]
        by.setdefault((pt.dim, pt.network, pt.param_dict.get("z")), []).append(
            (pt.dmax, f_summary(rs)))
    for (d, net, z), items in by.items():
        items = sorted(items, key=lambda t: t[0])
        text = "; ".join(f"dmax {dm:g}: {_pm(s)}" for dm, s in items)
        small = [(dm, s) for dm, s in items if dm <= SMALL_DMAX and s.count > 1]
        crit = (f"a finite limit: the weighted slope df/dln(dmax) over dmax <= "
                f"{SMALL_DMAX:g} within 2 SE of 0 (negative: f grows as dmax -> 0)")
        if len(small) >= 3:
            b, e = weighted_slope(np.log([dm for dm, _ in small]), [s.mean for _, s in small],
                                  [max(s.se, 1e-6) for _, s in small])
            text += f"; slope df/dln(dmax) = {b:.2f} ± {e:.2f}"
            verdict = HELD if abs(b) <= 2 * e else NOT_HELD
        else:
            verdict = INCONCLUSIVE
        out.append(Finding(f"D{d}-{_zlabel(z)}", "dmax",
                           f"{d}D {net}, z = {_zlabel(z)}: is f finite as dmax -> 0?", text,
                           crit, verdict))
    return out


def _label(pt) -> str:
    pd = pt.param_dict
    if pt.network == "random":
        if pd.get("join") == "radius":
            return f"dense random (radius {pd['radius']:g})"
        return f"random Delaunay, z = {_zlabel(pd.get('z'))}"
    z = pd.get("z")
    if z is not None and z < 2.0:
        return "spanning tree"
    if pd.get("p"):
        return f"{pt.network} rewired p = {pd['p']:g}"
    return f"{pt.network} patch"


def topology_table(rows) -> list:
    """``[(d, label, z measured, Summary of f)]`` of the topology part."""
    out = []
    for rs in point_groups(rows).values():
        pt = rs[0]["point"]
        out.append((pt.dim, _label(pt), _z_of(rs), f_summary(rs)))
    return out


def _topology_findings(rows) -> list[Finding]:
    if not rows:
        return [Finding("T", "topology", "lattice vs random vs rewired", "—", "—",
                        NOT_MEASURED)]
    out = []
    table = topology_table(rows)
    for d in (2, 3):
        items = [t for t in table if t[0] == d]
        if not items:
            continue
        lat = next((t for t in items if t[1].endswith("patch")), None)
        rnd = next((t for t in items if t[1].startswith("random Delaunay")), None)
        if lat and rnd:
            diff = _differs(lat[3], rnd[3])
            out.append(Finding(
                f"T{d}a", "topology", f"{d}D at z = {lat[2]:.1f}: do the lattice patch and "
                "random Delaunay points contract alike?",
                f"patch {_pm(lat[3])}; Delaunay {_pm(rnd[3])}",
                "no difference beyond 2 combined SE",
                INCONCLUSIVE if diff is None else NOT_HELD if diff else HELD))
        rew = [t for t in items if "rewired" in t[1]]
        if lat and rew:
            out.append(Finding(
                f"T{d}b", "topology", f"{d}D: does rewiring (long links) change f?",
                "; ".join(f"{t[1]}: {_pm(t[3])}" for t in rew),
                "differs from the patch beyond 2 combined SE at the largest p",
                {None: INCONCLUSIVE, True: HELD, False: NOT_HELD}[_differs(lat[3], rew[-1][3])]))
        tree = next((t for t in items if t[1] == "spanning tree"), None)
        if tree:
            s = tree[3]
            out.append(Finding(f"T{d}t", "topology", f"{d}D spanning tree: f = 0 (pilot)?",
                               f"f = {_pm(s, 3)}", "|f| < max(2 SE, 0.02)",
                               HELD if abs(s.mean) < max(2 * s.se, 0.02) else NOT_HELD))
        dense = next((t for t in items if t[1].startswith("dense")), None)
        if dense:
            s = dense[3]
            out.append(Finding(
                f"T{d}d", "topology", f"{d}D dense random network (z = {dense[2]:.1f}): "
                "f close to 1, the mean-field limit (pilot: 0.96-0.99)?", f"f = {_pm(s)}",
                "|f - 1| < 0.1", HELD if abs(s.mean - 1) < 0.1 else NOT_HELD))
    return out


def _repulsion_findings(rows) -> list[Finding]:
    if not rows:
        return [Finding("R", "repulsion", "eps and rc", "—", "—", NOT_MEASURED)]
    out = []
    by = {}
    for rs in point_groups(rows).values():
        pt = rs[0]["point"]
        by.setdefault(pt.dim, []).append((pt.eps, pt.cutoff, f_summary(rs)))
    for d, items in sorted(by.items()):
        base = next((s for e, c, s in items if e == 1.0 and c is None), None)
        for axis in ("eps", "rc"):
            # the default rc (None) is a/2 = 5, beside an explicit rc = 5: the same model
            # on other seeds, a replicate check
            sel = ([(e, s, f"{e:g}") for e, c, s in items if c is None] if axis == "eps" else
                   [(5.0 if c is None else c, s, "a/2 = 5 (default)" if c is None else f"{c:g}")
                    for e, c, s in items if e == 1.0])
            sel = sorted(sel, key=lambda t: t[0])
            if len(sel) < 2 or base is None:
                continue
            diffs = [_differs(base, s) for _, s, _ in sel]
            verdict = (INCONCLUSIVE if any(v is None for v in diffs) else
                       NOT_HELD if any(diffs) else HELD)
            out.append(Finding(
                f"R{d}{axis}", "repulsion",
                f"{d}D, {'eps (rc = a/2)' if axis == 'eps' else 'rc (eps = 1)'}: is f "
                "insensitive to the repulsion?",
                "; ".join(f"{axis} {lab}: {_pm(s)}" for _, s, lab in sel),
                "every value within 2 combined SE of eps = 1, rc = a/2", verdict))
    return out


def mechanism_table(rows) -> dict:
    """Per dimension, over the certified trials of ``rows``: Summaries of the affine part,
    the non-affine part, r/l0hat, and the predicted/measured contraction."""
    out = {}
    for d in (1, 2, 3):
        rs = [r for r in rows if r["point"].dim == d and r["obs"].get("lambda") is not None]
        if not rs:
            continue
        def ratio(top, bottom, rs=rs):
            # trials that hardly contract (1 - lambda < MIN_CONTRACTION) give a ratio of
            # two small numbers: left out of the ratio (counted in its "failed")
            out = []
            for r in rs:
                o = r["obs"]
                c = 1.0 - o[bottom]
                ok = bool(r["converged"]) and c >= MIN_CONTRACTION
                out.append({"converged": ok,
                            "delta_rg2": (1.0 - o[top]) / c if ok else math.nan})
            return Summary.of(out)

        out[d] = {
            "trials": len(rs), "f": f_summary(rs),
            "affine": obs_summary(rs, "affine_part"),
            "nonaffine": obs_summary(rs, "nonaffine_part"),
            "lambda": obs_summary(rs, "lambda"), "lambda_bond": obs_summary(rs, "lambda_bond"),
            "lambda_pred": obs_summary(rs, "lambda_pred"),
            "lambda_rest": obs_summary(rs, "lambda_rest"),
            "r_over_rest": obs_summary(rs, "r_over_rest_mean"),
            "r_over_rest_rms": obs_summary(rs, "r_over_rest_rms"),
            "wperp2": obs_summary(rs, "wperp2"), "inverted": obs_summary(rs, "inverted"),
            "pred_ratio": ratio("lambda_pred", "lambda"),
            "pred_bond_ratio": ratio("lambda_pred", "lambda_bond"),
            "bond_ratio": ratio("lambda_bond", "lambda"),
        }
    return out


def _ratio(s: Summary) -> str:
    """A ratio Summary; its "failed" are the trials left out for too little contraction."""
    if s.count == 0:
        return "—"
    se = f" ± {s.se:.3f}" if math.isfinite(s.se) else ""
    left = f", {s.failed} left out (1 - lambda < {MIN_CONTRACTION:g})" if s.failed else ""
    return f"{s.mean:.3f}{se} (n={s.count}{left})"


def mechanism_rows(data) -> list:
    """The trials the mechanism is tested on: the z sweep at its largest dmax (lattice
    patches at every z, and the 1D networks with loops)."""
    z = data.get("z", [])
    d9 = max((r["point"].dmax for r in z), default=0.9)
    return [r for r in z if math.isclose(r["point"].dmax, d9) and r["point"].network != "nn"]


def _mechanism_findings(data) -> list[Finding]:
    rows = mechanism_rows(data)
    if not rows:
        return [Finding("M", "mechanism", "affine split and folding", "—", "—", NOT_MEASURED)]
    table = mechanism_table(rows)
    out = []
    for d, t in table.items():
        out.append(Finding(
            f"M{d}a", "mechanism", f"{d}D: split of dRg^2 into affine (lambda^2 - 1) and "
            "non-affine parts", f"affine {_pm(t['affine'], 3)}; non-affine "
            f"{_pm(t['nonaffine'], 3)}", "(exact identity; reported)", HELD))
        s = t["r_over_rest"]
        out.append(Finding(
            f"M{d}b", "mechanism", f"{d}D: do the bonds end at their rest lengths (pilot: "
            "mean r/l0hat = 1.00)?",
            f"mean r/l0hat {_pm(s, 3)}; rms(r/l0hat - 1) {_pm(t['r_over_rest_rms'], 3)}",
            "|mean r/l0hat - 1| < 0.05 and rms < 0.1",
            HELD if abs(s.mean - 1) < 0.05 and t["r_over_rest_rms"].mean < 0.1 else NOT_HELD))
        pb = t["pred_bond_ratio"]
        expect = (" (1D has no transverse direction: expected NOT to hold)" if d == 1 else "")
        out.append(Finding(
            f"M{d}c", "mechanism", f"{d}D: do bonds folded at their rest lengths predict the "
            "bonds' contraction? lambda_pred (from l0hat and the measured transverse "
            "displacements) against lambda_bond (the bond vectors' least-squares scale)",
            f"(1 - lambda_pred)/(1 - lambda_bond) = {_ratio(pb)}; lambda_pred "
            f"{_pm(t['lambda_pred'], 3)}, lambda_bond {_pm(t['lambda_bond'], 3)}, "
            f"no folding lambda_rest {_pm(t['lambda_rest'], 3)}; <w_perp^2/l0^2> "
            f"{_pm(t['wperp2'], 3)}",
            "mean ratio (trials with 1 - lambda_bond >= 0.05) within 0.9-1.1: the predicted "
            "contraction within 10 % of the measured one" + expect,
            HELD if 0.9 <= pb.mean <= 1.1 else NOT_HELD))
        rigid = mechanism_table([r for r in rows if r["point"].dim == d
                                 and r["point"].network in _LATTICE.values()
                                 and r["point"].param_dict.get("z") is None]).get(d)
        pr = t["pred_ratio"]
        text = (f"all z: (1 - lambda_pred)/(1 - lambda) = {_ratio(pr)}, (1 - lambda_bond)/"
                f"(1 - lambda) = {_ratio(t['bond_ratio'])}; lambda {_pm(t['lambda'], 3)}")
        if rigid:
            text = (f"full lattice: (1 - lambda_pred)/(1 - lambda) = "
                    f"{_ratio(rigid['pred_ratio'])}, lambda {_pm(rigid['lambda'], 3)}, "
                    f"lambda_bond {_pm(rigid['lambda_bond'], 3)}; " + text)
        if d > 1:
            out.append(Finding(
                f"M{d}d", "mechanism", f"{d}D: does the folding prediction give the network's "
                "affine contraction lambda (node positions, Kabsch)?", text,
                "on the full lattice (rigid), the mean ratio within 0.9-1.1",
                INCONCLUSIVE if not rigid else
                HELD if 0.9 <= rigid["pred_ratio"].mean <= 1.1 else NOT_HELD))
    return out


def _enm_findings(rows) -> list[Finding]:
    if not rows:
        return [Finding("E", "enm", "ENM against the cutoff", "—", "—", NOT_MEASURED)]
    out = []
    by = {}
    for rs in point_groups(rows).values():
        pt = rs[0]["point"]
        by.setdefault(pt.dmax, []).append((pt.param_dict["enm_cutoff"], _z_of(rs),
                                           f_summary(rs)))
    for dm, items in sorted(by.items()):
        items = sorted(items, key=lambda t: t[0])
        out.append(Finding(
            f"E{dm:g}", "enm", f"villin C-alpha ENM, dmax {dm:g}: f against the ANM cutoff",
            "; ".join(f"{c:g} nm (z = {z:.1f}): {_pm(s)}" for c, z, s in items),
            "at the largest cutoff (densest network) |f - 1| < 0.1, as the dense 2D/3D "
            "networks would suggest if they were mean-field",
            HELD if abs(items[-1][2].mean - 1) < 0.1 else NOT_HELD))
    return out


def evaluate(data: dict) -> list[Finding]:
    return (_z_findings(data.get("z", [])) + _size_findings(data.get("size", []))
            + _dmax_findings(data.get("dmax", [])) + _topology_findings(data.get("topology", []))
            + _repulsion_findings(data.get("repulsion", [])) + _mechanism_findings(data)
            + _enm_findings(data.get("enm", [])))


def _table(findings) -> list[str]:
    lines = ["| # | Question | Measured | Criterion | Verdict |", "|---|---|---|---|---|"]
    for f in findings:
        cells = [f.id, f.question, f.measured, f.criterion, f.verdict]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return lines


def _z_full_table(rows) -> list[str]:
    table = z_table(rows)
    lines = ["| d | network | z (param) | z (measured) | dmax | f |", "|---|---|---|---|---|---|"]
    for (d, dm, fam, zp), (zm, s) in sorted(
            table.items(), key=lambda t: (t[0][0], t[0][2], t[0][1], t[1][0])):
        lines.append(f"| {d} | {fam} | {_zlabel(zp)} | {zm:.2f} | {dm:g} | {_pm(s)} |")
    return lines


def _mechanism_point_table(rows) -> list[str]:
    if not rows:
        return ["not measured"]
    lines = ["| d | network | z | f | f_pred | theory 1/psi | lambda | lambda_pred | "
             "lambda_bond | non-affine | mean r/l0hat | <w_perp^2/l0^2> |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    groups = sorted(point_groups(rows).values(), key=lambda rs: (rs[0]["point"].dim,
                                                            rs[0]["point"].network,
                                                            _z_of(rs)))
    for rs in groups:
        pt = rs[0]["point"]
        fam = pt.network if pt.network != "ws" else f"ws p={pt.param_dict['p']:g}"
        cells = [obs_summary(rs, k) for k in ("lambda", "lambda_pred", "lambda_bond",
                                              "nonaffine_part", "r_over_rest_mean", "wperp2")]
        # the folding prediction of f: (lambda_pred^2 - 1 + measured non-affine part) / T
        f_pred = Summary.of([{"converged": r["converged"], "delta_rg2": (
            r["obs"]["lambda_pred"] ** 2 - 1.0 + r["obs"]["nonaffine_part"])
            / expected_delta_rg2(r["dmax"])} for r in rs])
        lines.append(f"| {pt.dim} | {fam} | {_z_of(rs):.2f} | {_pm(f_summary(rs))} | "
                     f"{_pm(f_pred)} | {1.0 / psi(pt.dmax):.3f} | "
                     + " | ".join(f"{c.mean:.3f} ± {c.se:.3f}" if c.count > 1 else "—"
                                  for c in cells) + " |")
    return lines


def report(data: dict, *, runs=(), engine="openmm", quick=False, seed=None, run_id=None,
           figures=()) -> str:
    """The Markdown findings (see the module docstring)."""
    from . import __version__

    findings = evaluate(data)
    rows = {r["trial_id"]: r for rs in data.values() for r in rs}
    failed = [r for r in rows.values() if not r["converged"]]
    kinds = {}
    for r in failed:
        k = r["obs"].get("kind") or (r["error"] or "error").split(":")[0]
        kinds[k] = kinds.get(k, 0) + 1
    compute = sum(r["wall_time_s"] or 0.0 for r in rows.values())
    this = next((r for r in runs if r["run_id"] == run_id), None)
    verdicts = [f.verdict for f in findings]
    tally = ", ".join(f"{verdicts.count(v)} {v.strip('*')}" for v in
                      (HELD, NOT_HELD, INCONCLUSIVE, NOT_MEASURED) if verdicts.count(v))
    lines = [
        "# Prestrained networks in 1D, 2D and 3D: findings",
        "",
        "Generated by `openmm-chain study` from its results file; every number is "
        "recomputed from the stored trials.",
        "",
        f"- engine: **{engine}**",
        "- mode: " + ("**quick** (a small grid, 2 trials per point: a preview, not the "
                      "study)" if quick else "full"),
        f"- root seed: {seed}; openmm_chain {__version__}",
        f"- trials: {len(rows)} distinct; {len(failed)} not certified minima (stored with "
        "converged = 0, counted and left out of every mean)"
        + (": " + ", ".join(f"{v} {k}" for k, v in sorted(kinds.items())) if kinds else ""),
        f"- compute time of these trials: {compute:.0f} s (sum over trials, one core each)",
    ]
    if this:
        lines.append(f"- this run: {this['trials_computed']} computed, {this['trials_reused']} "
                     f"reused, wall time {this['wall_time_s'] or 0:.0f} s, "
                     + (f"scheduler {this['scheduler']}" if this["scheduler"] else
                        f"{this['workers']} local worker(s)")
                     + f", {this['cpu_count']} CPUs")
        lines.append(f"- machine: {describe(this.get('machine'))} (the last bits of a 2D/3D "
                     "trial depend on it; the seeds fix the networks and prestrains "
                     "everywhere)")
    lines += [
        f"- verdicts: {tally}",
        "",
        "`f = <dRg^2> / (1/psi^2 - 1)`: 1 is the affine (springs-in-parallel) theory, "
        "0 no mean contraction, > 1 more contraction than the theory. Mean ± SE over "
        "certified trials (each its own network and prestrain); n = trials.",
        "",
        "## Findings",
        "",
        *_table(findings),
        "",
        "## The pilot against this run",
        "",
        *_pilot_rows(data.get("z", [])),
        "",
        "## f against z (every point of the z sweep)",
        "",
        *(_z_full_table(data["z"]) if data.get("z") else ["not measured"]),
        "",
        "## Mechanism, point by point (z sweep, largest dmax)",
        "",
        "lambda: best-fit affine scale (Kabsch); lambda_pred: the scale predicted from "
        "the rest lengths l0hat and the measured transverse displacements w_perp "
        "(bonds at rest length, folded: `sum l0 sqrt(l0hat^2 - w_perp^2) / sum l0^2`); "
        "lambda_bond: the same with the measured lengths r (exact for the bond vectors); "
        "non-affine: the non-affine part of dRg^2; f_pred = (lambda_pred^2 - 1 + "
        "non-affine) / (1/psi^2 - 1), the folding prediction of f.",
        "",
        *_mechanism_point_table(mechanism_rows(data)),
        "",
        "## Topology (dmax 0.9)",
        "",
        "| d | network | z | f |", "|---|---|---|---|",
        *[f"| {d} | {lab} | {z:.2f} | {_pm(s)} |" for d, lab, z, s in
          topology_table(data.get("topology", []))],
        "",
    ]
    if runs:
        lines += ["## Runs recorded in the results file", "",
                  "| run | started (UTC) | parts | quick | workers | computed | reused | "
                  "not certified | wall time (s) |", "|---|---|---|---|---|---|---|---|---|"]
        for r in runs:
            def cell(v, fmt="{}"):
                return "—" if v is None else fmt.format(v)
            lines.append(f"| {r['run_id']} | {r['started_at']} | {cell(r['figures'])} | "
                         f"{'yes' if r['quick'] else 'no'} | {cell(r['workers'])} | "
                         f"{cell(r['trials_computed'])} | {cell(r['trials_reused'])} | "
                         f"{cell(r['trials_not_converged'])} | "
                         f"{cell(r['wall_time_s'], '{:.0f}')} |")
        total = sum(r["wall_time_s"] or 0.0 for r in runs)
        lines += ["", f"Total recorded wall time: {total:.0f} s ({total / 60:.1f} min); "
                  "— marks a run stopped before it could record it (its finished trials are "
                  "kept and were reused).", ""]
    if figures:
        lines += ["## Figures", ""] + [f"- [{p.name}]({p.name})" for p in figures
                                       if str(p).endswith(".png")] + [""]
    return "\n".join(lines)
