"""Speed against accuracy: ``mpigran bench accuracy``.

The paper gives neither ``delta`` (the largest move) nor ``eps`` (the
contact tolerance); both decide the statistics and the cost. This module
builds one job that runs three base scenes (the Fig. 4 bin at ``R = 1`` and
``R = 2`` and a Fig. 3 bin without a hole) at every ``delta`` of a list (at
the default ``eps``) and every ``eps`` of a list (at the default ``delta``),
and turns the file into a table of throughput and observables with jackknife
errors, a JSON file, two figures, and the defaults the numbers support.

The job is an ordinary mpigran job (``[zip]`` over the points), so the run
is resumable, mergeable and rank-independent like any other.
"""

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from . import fit
from .bin import R_GRAIN, observe_edges
from .diagnose import p_two_sided

#: The ``delta`` values of the issue's list; ``delta_max(r)`` is added.
DELTAS = (0.4, 0.2, 0.1, 0.05, 0.025, 0.0125)
#: The ``eps`` values.
EPSS = (1e-3, 1e-6, 1e-9, 1e-12)
#: The value of the other parameter along each series: ``delta`` of the eps
#: series, ``eps`` of the delta series (fixed, so that a command gives the
#: same job whatever the defaults of the code; ``bin.DELTA``, ``bin.EPS`` are
#: chosen from the benchmark).
DELTA0 = 0.1
EPS0 = 1e-6

#: Base scenes of each scale: name -> (N, Lx, Ly or None, R).
SCALES = {
    "paper": {"fig4_R1": (4000, 50.0, 200.0, 1.0), "fig4_R2": (4000, 50.0, 200.0, 2.0),
              "fig3": (625, 40.0, None, 0.0)},
    "small": {"fig4_R1": (600, 20.0, None, 1.0), "fig4_R2": (600, 20.0, None, 2.0),
              "fig3": (300, 20.0, None, 0.0)},
}

#: Observables compared between points: key -> label.
OBSERVABLES = {
    "mean_rho": "<rho>",
    "P1": "P(1)",
    "sigma_lsq": "sigma (LSQ)",
    "phi_peak": "P(phi) peak",
    "packing": "packing fraction",
    "ds_cut": "log10 Δs cut-off",
}

#: Share of the non-zero displacements below the Δs cut-off.
DS_CUT_SHARE = 1e-5


def delta_max(r=R_GRAIN):
    """The largest ``delta`` of the model: a roll of ``delta / 2r = pi/2``
    (a quarter turn about the pivot); beyond it the roll angle is capped and
    ``delta`` would only lengthen the falls."""
    return math.pi * r


def default_deltas(r=R_GRAIN):
    """``DELTAS`` and ``delta_max(r)``, largest first."""
    return tuple(sorted(set(DELTAS) | {delta_max(r)}, reverse=True))


def points(deltas, epss=EPSS):
    """The ``(delta, eps)`` points: every ``delta`` at ``EPS0``, then every
    ``eps`` at ``DELTA0``.

    An eps series (``epss`` holding a value other than ``EPS0``) always
    holds the point ``(DELTA0, EPS0)``, also when ``deltas`` leaves out
    ``DELTA0`` or ``epss`` leaves out ``EPS0``: it joins the two series, and
    without it the eps series would have no point at the default ``eps``.
    """
    pts = [(d, EPS0) for d in sorted(set(deltas), reverse=True)]
    eps_series = set(epss) | {EPS0} if set(epss) - {EPS0} else set()
    pts += [(DELTA0, e) for e in sorted(eps_series, reverse=True) if (DELTA0, e) not in pts]
    return pts


def job_text(scale="paper", deltas=None, epss=EPSS, replicas=4, blocks=4, measure=1000,
             discard="1N", seed=5005):
    """The job of the benchmark as TOML text.

    Every base scene of ``SCALES[scale]`` at every point of ``points``, each
    observing ``rho``, ``ds``, ``phi`` and ``snapshot`` (the packing
    fraction is measured on the snapshots).
    """
    bases = SCALES[scale]
    deltas = default_deltas() if deltas is None else deltas
    cols = {k: [] for k in ("N", "Lx", "Ly", "R", "delta", "eps")}
    explicit_Ly = any(b[2] is not None for b in bases.values())
    for N, Lx, Ly, R in bases.values():
        for d, e in points(deltas, epss):
            cols["N"].append(N)
            cols["Lx"].append(Lx)
            cols["Ly"].append(Ly if Ly is not None else _default_Ly(N, Lx))
            cols["R"].append(R)
            cols["delta"].append(d)
            cols["eps"].append(e)
    if not explicit_Ly:
        del cols["Ly"]  # the default height of every bin
    disc = f'"{discard}"' if isinstance(discard, str) else str(int(discard))
    lines = [
        f"{JOB_MARK} scale {scale}, base scenes {', '.join(bases)}",
        "[run]", f"seed = {int(seed)}", f"replicas = {int(replicas)}",
        f"blocks = {int(blocks)}", "", "[scene]", f"discard = {disc}",
        f"measure = {int(measure)}", 'observe = ["rho", "ds", "phi", "snapshot"]']
    # a parameter with one value for every point belongs to [scene]
    for k in [k for k, v in cols.items() if len(set(v)) == 1]:
        lines.append(f"{k} = {_toml_num(cols.pop(k)[0])}")
    lines += ["", "[zip]"]
    for k, v in cols.items():
        lines.append(f"{k} = [{', '.join(_toml_num(x) for x in v)}]")
    return "\n".join(lines) + "\n"


def _default_Ly(N, Lx, r=R_GRAIN):
    from .bin import default_Ly

    return round(float(default_Ly(N, Lx, r)), 6)


def _toml_num(x):
    return str(int(x)) if isinstance(x, int | np.integer) else repr(float(x))


# ------------------------------------------------------------- observables
def disc_area_below(t, yc, r):
    """Area of the disc of radius ``r`` centred at height ``yc`` below the
    line ``y = t`` (exact: a circular segment)."""
    u = np.clip((np.asarray(t, dtype=float) - yc) / r, -1.0, 1.0)
    return r * r * (u * np.sqrt(1.0 - u * u) + np.arcsin(u) + 0.5 * np.pi)


def packing_fraction(y, r, Lx):
    """Area fraction of the discs in the band ``4r <= y <= <y>`` across the
    whole (periodic) width: the bulk of the pile above the two ordered floor
    layers and below the surface (``<y>``, the mean centre height, lies near
    half the pile's height). Exact disc-strip areas; NaN if the band is empty.
    """
    y = np.asarray(y, dtype=float)
    y = y[np.isfinite(y)]
    if len(y) == 0:
        return float("nan")
    lo, hi = 4.0 * r, float(y.mean())
    if hi <= lo:
        return float("nan")
    area = disc_area_below(hi, y, r) - disc_area_below(lo, y, r)
    return float(area.sum() / (Lx * (hi - lo)))


def ds_cut(counts, under, edges=None, share=DS_CUT_SHARE):
    """``log10`` of the lower cut-off of P(Δs): the lower edge of the first
    bin at which the cumulative share of the non-zero displacements exceeds
    ``share`` (so a handful of rounding-sized displacements does not count).
    NaN without displacements."""
    edges = observe_edges() if edges is None else edges
    counts = np.asarray(counts, dtype=float)
    n = counts.sum() + under
    if n <= 0:
        return float("nan")
    cum = (under + np.cumsum(counts)) / n
    k = int(np.argmax(cum > share))
    return float(np.log10(edges[k]))


def _units_by_replica(scene):
    fin = scene.finished()
    reps = [j for j in range(scene.replicas) if fin[j].any()]
    if len(reps) >= 2:
        return [[(j, b) for b in np.flatnonzero(fin[j])] for j in reps]
    return [[(j, b)] for j in reps for b in np.flatnonzero(fin[j])]


def scene_row(scene, base, fits_row):
    """The benchmark's numbers of one scene (``h5io.SceneData``)."""
    p = scene.params
    fin = scene.finished()
    tot = {k: float(scene.blocks[k][fin].sum()) for k in
           ("avalanches", "moves", "attempts", "time_us", "cpu_us")}
    # the processor time of the kernel calls: on a shared machine the wall
    # time also counts the waits for a core (files before cpu_us: wall time)
    sec = (tot["cpu_us"] if tot["cpu_us"] > 0 else tot["time_us"]) * 1e-6
    row = {"base": base, "delta": p["delta"], "eps": p["eps"], "R": p["R"], "N": p["N"],
           "Lx": p["Lx"], "Ly": p.get("Ly") or _default_Ly(p["N"], p["Lx"], p["r"]),
           "replicas": int(fin.any(axis=1).sum()),
           "avalanches": int(tot["avalanches"]), "seconds": sec,
           "avalanches_per_s": tot["avalanches"] / sec if sec > 0 else None,
           "attempts_per_s": tot["attempts"] / sec if sec > 0 else None,
           "moves_per_avalanche": (tot["moves"] / tot["avalanches"]
                                   if tot["avalanches"] else None)}
    for k in ("mean_rho", "P1", "sigma_lsq"):
        row[k] = fits_row.get(k) if p["R"] > 0 else None
        row[k + "_err"] = fits_row.get(k + "_err") if p["R"] > 0 else None
    # sigma on the scene's own default range; a comparison of two points
    # refits both on the range they share (sigma_difference), from these
    # outflow units (kept in memory only: not written to the JSON)
    row["lsq_range"] = fits_row.get("lsq_range") if p["R"] > 0 else None
    if p["R"] > 0:
        row["_rho_units"] = fit.resampling_units(scene, fit.OUTFLOW_FIELDS)[0]
    # the jackknife units of every error of the row (replicas, or the blocks
    # of a single replica): an error from n units has n - 1 degrees of freedom
    row["units"] = len(fit.resampling_units(scene, ["avalanches"])[0])
    peaks = fits_row.get("phi_peaks_steady")
    if peaks:
        units, _ = fit.resampling_units(scene, ["phi"])
        row["phi_peaks"] = peaks
        row["phi_peak"] = float(np.mean(peaks))
        row["phi_peak_err"] = fit.jackknife(units, lambda u: float(np.mean(fit.phi_peaks(u))))
    # packing fraction: mean over the snapshots of a unit, jackknife over units
    if scene.snapshots is not None:
        groups = _units_by_replica(scene)
        per = np.array([[packing_fraction(scene.snapshots["y"][j, b], p["r"], p["Lx"])
                         for j, b in g] for g in groups], dtype=object)
        sums = [np.array([np.sum(v), len(v)]) for v in per]
        n_snap = np.sum([s[1] for s in sums])
        row["packing"] = float(np.sum([s[0] for s in sums]) / n_snap) if n_snap else None
        row["packing_err"] = fit.jackknife(sums, lambda u: u[0] / u[1])
    units, _ = fit.resampling_units(scene, ["ds_counts", "ds_under"])
    if units:
        total = np.sum(units, axis=0)
        row["ds_cut"] = ds_cut(total[:-1], total[-1])
        row["ds_cut_err"] = fit.jackknife(units, lambda u: ds_cut(u[:-1], u[-1]))
    return {k: fit._nan_to_none(v) for k, v in row.items()}


def rows_of(data, fits=None):
    """One row per scene of a benchmark file (``h5io.RunData``)."""
    fits = fits or fit.fit_data(data)
    bases = {}
    for v in SCALES.values():
        for base, (N, Lx, _, R) in v.items():
            bases[(N, Lx, R)] = base
    out = []
    for sc in data.scenes:
        p = sc.params
        base = bases.get((p["N"], p["Lx"], p["R"]), f"N{p['N']}_R{p['R']:g}")
        out.append(scene_row(sc, base, fits["scenes"][sc.name]))
    return out


def rows_of_files(datas):
    """The rows of every scene of the benchmark files ``datas``
    (``h5io.RunData``), in ``_order``."""
    return _order([r for d in datas for r in rows_of(d)])


# ------------------------------------------------------------- the choice
#: The observables a point is compared in with its reference.
COMPARED = ("mean_rho", "P1", "sigma_lsq", "phi_peak", "packing")

#: Family-wise error rate of the comparisons of one point with its
#: reference: of the tests for a difference (Holm), and of the bounds on it.
ALPHA = 0.05

#: Equivalence margins: how far a point may lie from its reference in an
#: observable and still count as the same. A number is absolute; a string
#: ending in "%" is a margin of the relative difference ``a / b - 1`` (see
#: ``compare_point``). None: no margin (the observable is only tested for a
#: difference).
MARGINS = {"mean_rho": "5%", "P1": 0.01, "sigma_lsq": 0.2, "phi_peak": "10%",
           "packing": 0.002}


def difference(a, b, key, relative=False):
    """The difference of rows ``a`` and ``b`` in ``key``, its error and the
    error's degrees of freedom; with ``relative``, of ``a / b - 1``.

    The error is the combined jackknife error ``sqrt(ea^2 + eb^2)``; its
    degrees of freedom those of Welch and Satterthwaite, ``(ea^2 + eb^2)^2
    / (ea^4 / (na - 1) + eb^4 / (nb - 1))`` for errors from ``na`` and
    ``nb`` units (row field ``units``), infinite where a row does not say.

    Returns
    -------
    None, str or (float, float, float)
        None if neither row has the number (it does not apply: ``<rho>``
        without a hole); ``"missing"`` if only one has it or one lacks its
        error (a number not measured is not shown to agree); else
        ``(a - b, error, degrees of freedom)``.
    """
    va, vb, ea, eb = a.get(key), b.get(key), a.get(key + "_err"), b.get(key + "_err")
    if va is None and vb is None:
        return None
    if va is None or vb is None or ea is None or eb is None:
        return "missing"
    return _pair(float(va), float(vb), float(ea), float(eb), a.get("units"), b.get("units"),
                 relative)


def _pair(va, vb, ea, eb, na, nb, relative):
    """``_combined`` of two values, or of ``va / vb - 1`` with the errors
    ``ea / |vb|`` and ``|va| eb / vb^2`` of its two terms (to first order);
    ``"missing"`` for a ratio to zero."""
    if not relative:
        return _combined(va, vb, ea, eb, na, nb)
    if vb == 0.0:
        return "missing"
    return _combined(va / vb, 1.0, ea / abs(vb), abs(va) * eb / (vb * vb), na, nb)


def _combined(va, vb, ea, eb, na, nb):
    """``(va - vb, combined error, Welch-Satterthwaite degrees of freedom)``,
    or ``"missing"`` where an error says nothing: zero (a jackknife of a
    degenerate statistic), not finite, or from fewer than 2 units."""
    ok = all(math.isfinite(e) and e > 0 for e in (ea, eb))
    if not ok or (na is not None and na < 2) or (nb is not None and nb < 2):
        return "missing"
    s = math.hypot(ea, eb)
    dof = math.inf
    if na and nb:
        dof = (ea * ea + eb * eb) ** 2 / (ea ** 4 / (na - 1) + eb ** 4 / (nb - 1))
    return va - vb, s, dof


def sigma_difference(a, b, relative=False):
    """The difference in ``sigma_lsq`` of rows ``a`` and ``b`` with both
    fitted on the range of rho they share (``[max lo, min hi]`` of their own
    ``lsq_range``): on their own ranges two points would compare the slopes
    of different parts of P(rho).

    Returns what ``difference`` returns, and the range (None if there is
    none); rows without their outflow units (``_rho_units``: rows read back
    from a report's JSON) compare the values on their own ranges.
    """
    if "_rho_units" not in a or "_rho_units" not in b:
        return difference(a, b, "sigma_lsq", relative), None
    ra, rb = a.get("lsq_range"), b.get("lsq_range")
    if ra is None and rb is None:
        return None, None
    if ra is None or rb is None:
        return "missing", None
    lo, hi = max(ra[0], rb[0]), min(ra[1], rb[1])
    if not lo <= hi:
        return "missing", None
    sa, ea = fit.sigma_lsq_units(a["_rho_units"], lo, hi)
    sb, eb = fit.sigma_lsq_units(b["_rho_units"], lo, hi)
    if not all(math.isfinite(v) for v in (sa, ea, sb, eb)):
        return "missing", [lo, hi]
    return _pair(sa, sb, ea, eb, a.get("units"), b.get("units"), relative), [lo, hi]


def margin_of(key, margins):
    """The margin of ``key`` (``MARGINS``): absolute, or for a percentage
    the fraction, a margin of the relative difference ``a / b - 1``."""
    m = margins.get(key)
    if m is None:
        return None
    if isinstance(m, str):
        return float(m.rstrip("%")) / 100.0
    return float(m)


def _quantile(p, dof):
    """The ``p`` quantile of Student's t (the normal law for infinite ``dof``)."""
    from scipy.stats import t

    return float(t.ppf(p, dof))


def compare_point(pairs, compare=COMPARED, alpha=ALPHA, margins=None):
    """Compare one point with its reference in every base scene.

    The numbers compared are the observables of ``compare`` that apply to a
    base scene (``sigma_lsq`` refitted on the range the two share:
    ``sigma_difference``); ``m`` is how many there are over all base scenes.
    Each is a difference ``d`` with error ``s`` and ``nu`` degrees of
    freedom (``difference``), ``|d|/s`` read as Student's t with ``nu``; for
    an observable whose margin is a percentage, the relative difference
    ``a / b - 1`` (its error to first order, so that it carries the
    reference's own; a reference of zero makes it missing), and its bound
    and margin are fractions.

    - Equivalence: the bound ``|d| + t s``, ``t`` the ``1 - alpha``
      quantile, exceeds the true ``|d|`` with probability at most
      ``alpha`` (the larger of two one-sided tests); an observable is
      within its margin if its bound is. The point is within the margins
      if every observable with one is: an intersection-union test, of size
      ``alpha`` without a correction for ``m`` (Berger 1982).
    - Difference: Holm's procedure at family-wise rate ``alpha`` over the
      ``m`` (the ``i``-th smallest two-sided p-value, counted from 0,
      against ``alpha / (m - i)``, until one is not).

    The point passes if it is within the margins and no observable without
    one (``margins[key]`` None) differs: a significant difference inside its
    margin is a real but small bias, which enough avalanches make
    significant however small it is. A base scene run for only one of the
    two points, a number only one of them has (or has without a usable
    error), or no number at all, fails the point.

    Parameters
    ----------
    pairs : list of (str, dict or None, dict or None)
        ``(base, row of the point, row of the reference)``, None where the
        scene was not run.

    Returns
    -------
    dict
        ``differ`` (base -> observables with a significant difference),
        ``missing`` (base -> observables one of the two rows lacks, or
        ``["not measured"]``), ``outside`` (base -> observable -> ``[bound,
        margin]`` beyond it), ``bounds`` (base -> observable -> bound),
        ``sigma_ranges`` (base -> the rho range of the sigma comparison)
        and ``passes``.
    """
    margins = MARGINS if margins is None else margins
    out = {"differ": {}, "missing": {}, "outside": {}, "bounds": {}, "sigma_ranges": {}}
    found = []
    for base, row, ref in pairs:
        if row is None or ref is None:
            out["missing"][base] = ["not measured"]
            continue
        for key in compare:
            # a margin in per cent: the relative difference, whose error
            # carries the reference's own
            rel = isinstance(margins.get(key), str)
            if key == "sigma_lsq":
                d, rng = sigma_difference(row, ref, rel)
                if rng is not None:
                    out["sigma_ranges"][base] = rng
            else:
                d = difference(row, ref, key, rel)
            if d == "missing":
                out["missing"].setdefault(base, []).append(key)
            elif d is not None:
                found.append((base, key, abs(d[0]), d[1], d[2]))
    m = len(found)
    passes = m > 0 and not out["missing"]
    pvalues = [p_two_sided(ad / se, dof) for _, _, ad, se, dof in found]
    differ = {}
    for i, (p, c) in enumerate(sorted(zip(pvalues, found, strict=True), key=lambda pc: pc[0])):
        if not p <= alpha / (m - i):
            break
        differ.setdefault(c[0], []).append(c[1])
        passes &= margins.get(c[1]) is not None
    # in the order of the base scenes and of compare, not of the test
    order = [b for b, _, _ in pairs]
    out["differ"] = {b: sorted(differ[b], key=list(compare).index)
                     for b in sorted(differ, key=order.index)}
    for base, key, ad, se, dof in found:
        bound = ad + _quantile(1.0 - alpha, dof) * se
        out["bounds"].setdefault(base, {})[key] = bound
        mg = margin_of(key, margins)
        if mg is not None and not bound <= mg:
            out["outside"].setdefault(base, {})[key] = [bound, mg]
            passes = False
    out["passes"] = bool(passes)
    return out


#: An ``eps`` must exceed the rounding unit of the largest coordinate of a
#: bin (``np.spacing(Ly)``) this many times to be chosen.
EPS_MARGIN = 1e6


def choose(rows, compare=COMPARED, alpha=ALPHA, margins=None):
    """The defaults the rows support.

    Every point is compared with its reference (``compare_point``): a point
    of the delta series (at ``EPS0``) with the smallest ``delta``, one of the
    eps series (at ``DELTA0``) with the smallest ``eps``; whether it passes
    is ``compare_point``'s rule.

    ``delta``: the largest value that passes, as do all values below it (the
    smallest passes by itself: it is the finest step measured, converged or
    not). Tested in that fixed sequence, upwards until one fails, each at
    level ``alpha``, the claim that every value up to the one chosen is
    within the margins holds with probability ``1 - alpha``. ``eps``: the
    same sequence (the reference, the smallest ``eps``, is the nearest to
    exact contacts), the largest value that passes as do all below it, at
    most ``DS_RANGE[0] / 100`` (so that the Δs cut-off at ``eps`` lies two
    decades below the fitted range) and at least ``EPS_MARGIN`` rounding
    units of the bin's height (so that rounding cannot make or break a
    contact); None if none.

    Returns
    -------
    dict
        ``delta``, ``eps``, ``alpha``, ``margins``, ``compared``,
        ``references`` (the smallest ``delta`` and ``eps``), and per point
        label (``"delta=0.1"``) what ``compare_point`` found: ``differ``,
        ``missing``, ``outside``, ``bounds``, ``sigma_ranges`` (labels with
        nothing to report left out), and ``failed``, the labels of the
        points that do not pass.
    """
    margins = MARGINS if margins is None else margins
    bases = sorted({r["base"] for r in rows})
    at = {(r["base"], r["delta"], r["eps"]): r for r in rows}
    dvals = sorted({r["delta"] for r in rows if r["eps"] == EPS0})
    evals = sorted({r["eps"] for r in rows if r["delta"] == DELTA0})
    keys = ("differ", "missing", "outside", "bounds", "sigma_ranges")
    out = {k: {} for k in keys} | {"failed": []}

    def passes(p, q, label):
        pairs = [(b, at.get((b, *p)), at.get((b, *q))) for b in bases
                 if (b, *p) in at or (b, *q) in at]
        res = compare_point(pairs, compare, alpha, margins)
        for k in keys:
            if res[k]:
                out[k][label] = res[k]
        if not res["passes"]:
            out["failed"].append(label)
        return res["passes"]

    # every comparison is made (and reported) before anything is chosen
    d_ok = [passes((d, EPS0), (dvals[0], EPS0), f"delta={d:g}") for d in dvals[1:]]
    e_ok = [passes((DELTA0, e), (DELTA0, evals[0]), f"eps={e:g}") for e in evals[1:]]
    delta = dvals[0] if dvals else None
    for d, ok in zip(dvals[1:], d_ok, strict=True):
        if not ok:
            break
        delta = d
    eps = None
    spacing = max((float(np.spacing(r.get("Ly") or 0.0)) for r in rows), default=0.0)
    for e, ok in zip(evals, [True, *e_ok], strict=True):
        if not ok:
            break
        if EPS_MARGIN * spacing <= e <= fit.DS_RANGE[0] / 100:
            eps = e
    return {"delta": delta, "eps": eps, "alpha": alpha,
            "references": {"delta": dvals[0] if dvals else None,
                           "eps": evals[0] if evals else None},
            "margins": {k: margins.get(k) for k in compare}, "compared": list(compare),
            **out}


# ------------------------------------------------------------- output
def _pm(v, e, nd=3):
    return fit._md_pm(v, e, nd, none="-")


def markdown(rows, choice=None):
    """The rows as a Markdown table (and the choice under it)."""
    head = ("| scene | delta | eps | av/s | attempts/s | moves/av | <rho> | P(1) | sigma | "
            "P(phi) peak | packing | log10 Δs cut |")
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        av = "-" if r["avalanches_per_s"] is None else f"{r['avalanches_per_s']:.3g}"
        at = "-" if r["attempts_per_s"] is None else f"{r['attempts_per_s']:.3g}"
        mv = "-" if r["moves_per_avalanche"] is None else f"{r['moves_per_avalanche']:.3g}"
        lines.append(
            f"| {r['base']} | {r['delta']:.4g} | {r['eps']:.0e} | {av} | {at} | {mv} | "
            f"{_pm(r['mean_rho'], r['mean_rho_err'], 2)} | {_pm(r['P1'], r['P1_err'])} | "
            f"{_pm(r['sigma_lsq'], r['sigma_lsq_err'], 2)} | "
            f"{_pm(r.get('phi_peak'), r.get('phi_peak_err'), 4)} | "
            f"{_pm(r.get('packing'), r.get('packing_err'), 4)} | "
            f"{_pm(r.get('ds_cut'), r.get('ds_cut_err'), 2)} |")
    if any(r.get("lsq_range") for r in rows):
        lines += ["", "sigma: each point on its own range of rho (`lsq_range`); two points "
                  "are compared with both refitted on the range they share "
                  "(`choice.sigma_ranges`)."]
    if choice is not None:
        lines += [""] + choice_lines(choice)
    return "\n".join(lines)


def _margin_text(v):
    return "none" if v is None else (v if isinstance(v, str) else f"{v:g}")


def choice_lines(choice):
    """The choice in words: the values, the rule, and per point what failed
    (the bounds themselves are in the JSON)."""
    margins = ", ".join(f"{OBSERVABLES.get(k, k)} {_margin_text(v)}"
                        for k, v in choice["margins"].items())
    a = 100 * choice["alpha"]
    lines = [f"Chosen: delta = {choice['delta']}, eps = {choice['eps']}: the largest values "
             f"that, as every value below them, differ from the finest point by less than "
             f"the margins ({100 - a:g} % upper bounds; an observable without a margin must "
             f"show no difference, Holm, family-wise {a:g} %). Margins: {margins}."]
    failed = {*choice["differ"], *choice["missing"], *choice["outside"]}
    labels = [k for k in choice["bounds"] if k in failed]
    labels += sorted(failed - set(labels))
    finest = choice["references"]["delta"]
    if choice["delta"] == finest and any(k.startswith("delta=") for k in choice["bounds"]):
        lines.append(f"No coarser delta passes: {finest:g} is the finest delta measured, "
                     "not one shown to be converged.")
    for label in labels:
        parts = []
        for what, found in (("differs", choice["differ"].get(label, {})),
                            ("missing", choice["missing"].get(label, {})),
                            ("not within the margins", choice["outside"].get(label, {}))):
            if found:
                parts.append(f"{what}: " + "; ".join(f"{b} {', '.join(keys)}"
                                                     for b, keys in found.items()))
        passed = "" if label in choice["failed"] else " (passes)"
        lines.append(f"- {label}{passed}: " + "; ".join(parts))
    return lines


def report(rows, choice, meta):
    """The JSON document of a benchmark."""
    rows = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
    return json.dumps({"meta": meta, "choice": choice, "rows": rows}, indent=1)


def plot(rows, path, axis="delta"):
    """Each observable against ``delta`` (at ``EPS0``) or ``eps`` (at
    ``DELTA0``), one colour per base scene, with error bars; the cost
    (seconds per avalanche) on a second axis, dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plot import _save

    fixed = ("eps", EPS0) if axis == "delta" else ("delta", DELTA0)
    sel = [r for r in rows if r[fixed[0]] == fixed[1]]
    bases = sorted({r["base"] for r in sel})
    colours = dict(zip(bases, ("C0", "C1", "C2", "C3", "C4"), strict=False))
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    for ax, (key, label) in zip(axes.ravel(), OBSERVABLES.items(), strict=True):
        cost = ax.twinx()
        for b in bases:
            rs = sorted((r for r in sel if r["base"] == b), key=lambda r: r[axis])
            pts = [(r[axis], r[key], r.get(key + "_err") or 0.0) for r in rs
                   if r.get(key) is not None]
            if pts:
                x, y, e = map(np.array, zip(*pts, strict=True))
                ax.errorbar(x, y, yerr=e, marker="o", ms=4, capsize=2, color=colours[b],
                            label=b)
            cs = [(r[axis], 1.0 / r["avalanches_per_s"]) for r in rs if r["avalanches_per_s"]]
            if cs:
                cx, cy = map(np.array, zip(*cs, strict=True))
                cost.plot(cx, cy, ls="--", lw=1, color=colours[b], alpha=0.6)
        ax.set_xscale("log")
        xv = sorted({r[axis] for r in sel})
        ax.set_xticks(xv, [f"{v:.3g}" for v in xv], rotation=45 if axis == "delta" else 0,
                      fontsize=8)
        ax.minorticks_off()
        cost.set_yscale("log")
        ax.set_xlabel(axis)
        ax.set_ylabel(label)
        cost.set_ylabel("seconds per avalanche (dashed)", fontsize=8)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=colours[b], marker="o", label=b) for b in bases]
    handles.append(Line2D([], [], color="grey", ls="--", label="seconds per avalanche"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=9)
    fig.suptitle(f"observables against {axis} ({fixed[0]} = {fixed[1]:g}); "
                 "error bars: jackknife over replicas (over blocks for one replica)")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return _save(fig, Path(path).parent, Path(path).name)


def write_text(path, text):
    """Write ``text`` to ``path`` atomically (temporary file, rename)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


# ------------------------------------------------------------- command line
def _floats(text, name, allow_max=False):
    from .cli import UsageError

    vals = []
    for part in text.split(","):
        part = part.strip()
        if allow_max and part == "max":
            vals.append(delta_max())
            continue
        try:
            v = float(part)
        except ValueError:
            raise UsageError(f"{name} {text!r}: {part!r} is not a number") from None
        if not (math.isfinite(v) and v > 0):
            raise UsageError(f"{name} {text!r}: every value must be a positive number")
        vals.append(v)
    return tuple(vals)


def _alpha(text):
    import argparse

    try:
        a = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 < a < 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} must lie between 0 and 1")
    return a


def _margins(text):
    """``--margins KEY=VALUE,...`` on top of ``MARGINS``."""
    import argparse

    out = dict(MARGINS)
    for part in text.split(","):
        key, sep, val = (v.strip() for v in part.partition("="))
        if not sep or key not in MARGINS:
            raise argparse.ArgumentTypeError(
                f"{part.strip()!r}: give NAME=VALUE with NAME one of {', '.join(MARGINS)}")
        if val == "none":
            out[key] = None
            continue
        num = val[:-1] if val.endswith("%") else val
        try:
            v = float(num)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(
                f"{part.strip()!r}: the margin must be a positive number, a percentage or none")
        out[key] = val if val.endswith("%") else v
    return out


def _parser():
    from .cli import _Parser

    p = _Parser(prog="mpigran bench accuracy",
                description="Throughput and observables against delta and eps.")
    p.add_argument("-o", "--output", default="accuracy.h5",
                   help="the run's HDF5 file (default accuracy.h5); the report goes beside "
                        "it: .json, .md, _delta.png, _eps.png")
    p.add_argument("--scale", choices=sorted(SCALES), default="paper",
                   help="paper: the Fig. 4 bin (N = 4000, Lx = 50) and a Fig. 3 bin "
                        "(N = 625, Lx = 40); small: N = 600 and 300 in Lx = 20")
    p.add_argument("--delta", default=None, metavar="LIST",
                   help="comma-separated delta values, 'max' for pi r (default "
                        "0.4,0.2,0.1,0.05,0.025,0.0125,max)")
    p.add_argument("--eps", default=None, metavar="LIST",
                   help="comma-separated eps values (default 1e-3,1e-6,1e-9,1e-12)")
    p.add_argument("--replicas", type=int, default=4)
    p.add_argument("--blocks", type=int, default=4)
    p.add_argument("--measure", type=int, default=1000, help="avalanches per replica")
    p.add_argument("--discard", default="1N", help='avalanches discarded, e.g. 600 or "1N"')
    p.add_argument("--seed", type=int, default=5005)
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted benchmark (its job comes from the file)")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--checkpoint-every", type=float, default=5.0, metavar="SECONDS")
    p.add_argument("--alpha", type=_alpha, default=ALPHA,
                   help=f"family-wise error rate of the comparisons of a point with its "
                        f"reference (default {ALPHA:g})")
    p.add_argument("--margins", type=_margins, default=None, metavar="LIST",
                   help="equivalence margins, e.g. P1=0.02,mean_rho=10%%,sigma_lsq=none "
                        "(absolute, %% of the reference, or none: tested for a difference "
                        "only); the others keep their defaults: " + ",".join(
                            f"{k}={_margin_text(v)}" for k, v in MARGINS.items()).replace(
                                "%", "%%"))
    p.add_argument("--report", metavar="FILE", nargs="+",
                   help="no run: only the report of existing benchmark files (several: "
                        "their rows together, e.g. a run with more delta values; the report "
                        "goes beside the first)")
    return p


def _order(rows):
    """Base scenes in the order of ``SCALES``, then the delta series (largest
    first), then the eps series."""
    names = [b for v in SCALES.values() for b in v]

    def key(r):
        b = names.index(r["base"]) if r["base"] in names else len(names)
        return (b, r["base"], r["eps"] != EPS0, -r["delta"], -r["eps"])

    return sorted(rows, key=key)


#: The first line of every job the benchmark makes (``job_text``).
JOB_MARK = "# mpigran bench accuracy:"


def report_paths(out):
    """The files a report of the benchmark file ``out`` may write beside it."""
    stem = Path(out).with_suffix("")
    return {"json": Path(f"{stem}.json"), "md": Path(f"{stem}.md"),
            "delta": Path(f"{stem}_delta.png"), "eps": Path(f"{stem}_eps.png")}


def _refuse_existing_report(out, overwrite, hint):
    """Raise ``UsageError`` if a report file of ``out`` exists and may not
    be replaced."""
    from .cli import UsageError

    if overwrite:
        return
    for p in report_paths(out).values():
        if p.exists():
            raise UsageError(f"{p}: exists ({hint})")


def _write_report(datas, out, meta, alpha=ALPHA, margins=None):
    rows = rows_of_files(datas)
    choice = choose(rows, alpha=alpha, margins=margins)
    paths = report_paths(out)
    written = [write_text(paths["json"], report(rows, choice, meta)),
               write_text(paths["md"], markdown(rows, choice) + "\n")]
    for axis in ("delta", "eps"):
        if len({r[axis] for r in rows}) > 1:
            written.append(plot(rows, paths[axis], axis=axis))
    return rows, choice, written


def cmd_bench_accuracy(argv):
    """``mpigran bench accuracy``: returns the exit code."""
    from .cli import UsageError, _launcher_rank, _run_parser, execute, terminate_unwinds
    from .h5io import FormatError, load

    args = _parser().parse_args(argv)
    if args.report:
        if _launcher_rank() != 0:
            return 0  # a report needs no ranks: rank 0 alone writes it once
        try:
            datas = [load(f) for f in args.report]
        except FormatError as err:
            raise UsageError(str(err)) from None
        seen = {}
        for f in args.report:
            key = Path(f).resolve()
            if key in seen:
                raise UsageError(f"{f}: given twice (as {seen[key]})")
            seen[key] = f
        for f, d in zip(args.report, datas, strict=True):
            if d.status != "complete":
                raise UsageError(f"{f}: is not complete ({d.blocks_done()} of "
                                 f"{d.blocks_total()} blocks): finish it with --resume "
                                 "before a report chooses from it")
            if not d.job_text.startswith(JOB_MARK):
                raise UsageError(f"{f}: is not a file of mpigran bench accuracy (its job was "
                                 "not made by the benchmark)")
        first = args.report[0]
        if not os.access(Path(first).absolute().parent, os.W_OK):
            raise UsageError(f"{first}: its folder is not writable (the report goes beside it)")
        _refuse_existing_report(first, args.overwrite, "use --overwrite to replace the report")
        with terminate_unwinds():  # no ranks at work: SIGTERM may unwind
            rows, choice, written = _write_report(datas, first, {"files": list(args.report)},
                                                  args.alpha, args.margins)
        print(markdown(rows, choice))
        for w in written:
            print(f"wrote {w}")
        return 0
    deltas = _floats(args.delta, "--delta", allow_max=True) if args.delta else None
    epss = _floats(args.eps, "--eps") if args.eps else EPSS
    text = job_text(args.scale, deltas, epss, args.replicas, args.blocks, args.measure,
                    args.discard if not args.discard.isdigit() else int(args.discard),
                    args.seed)
    # the run's own options, checked by the run's own parser
    run_args = _run_parser().parse_args(
        ["-o", args.output, "--checkpoint-every", str(args.checkpoint_every)]
        + [f"--{k}" for k in ("resume", "overwrite", "quiet") if getattr(args, k)])
    own = {p.absolute() for p in report_paths(args.output).values()}
    if Path(args.output).absolute() in own:
        raise UsageError(f"-o {args.output}: the run's report is written to that name: give "
                         "the run file another one (e.g. acc.h5)")
    _refuse_existing_report(args.output, args.overwrite,
                            "the report of the run goes there: use --overwrite, or remove it"
                            if not args.resume else
                            "the report of the run goes there: remove it to resume")
    code, results, out = execute(run_args, job_text=text)
    if args.overwrite and not args.resume and _launcher_rank() == 0:
        # the run replaced its file: a report of the old one must not stay
        # beside it (it would also stop a --resume of an interrupted run)
        for p in own:
            p.unlink(missing_ok=True)
    if code != 0 or results is None:
        return code
    meta = {"file": str(out), "scale": args.scale, "command": "mpigran bench accuracy "
            + " ".join(argv), "ranks": results.ranks}
    with terminate_unwinds():  # the run is over: SIGTERM may unwind
        rows, choice, written = _write_report([results.data()], out, meta, args.alpha,
                                              args.margins)
    print(markdown(rows, choice))
    print(f"wrote {out}")
    for w in written:
        print(f"wrote {w}")
    return 0
