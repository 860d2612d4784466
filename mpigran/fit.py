"""Fits of the paper's laws, with error bars, from an mpigran file.

Reads only the file (``h5io.load``), never the kernels. For every outflow
scene (``rho`` observed, ``R > 0``):

- ``sigma_lsq``: the paper's method, a least-squares line through the
  log-binned ``log10 P(rho)`` against ``log10 rho`` over the tail;
- ``sigma_mle``: maximum likelihood of a discrete power law
  ``P(rho) = rho^-sigma / zeta(sigma, rho_min)`` on the integer counts, with
  ``rho_min`` chosen by the Kolmogorov-Smirnov distance (Clauset, Shalizi and
  Newman, SIAM Review 51, 661 (2009)), and likelihood ratios of the tail
  against an exponential and a truncated power law.

Then ``k`` from ``sigma = k R/r``, ``alpha`` from ``<rho> = exp(alpha (R/r - 1))``
(and with a free prefactor). For displacement scenes (``ds`` observed): the
slope of ``log P(Δs)`` per size and its extrapolation in ``Lx^-1/2``.

Errors: jackknife over the replicas of a scene (each replica's blocks summed
inside it); with one replica, over its blocks. Every scene's entry says how
many replicas (``replicas``) and resampling units (``units``) it rests on.
The laws across scenes (``k``, ``alpha``, the extrapolation) are weighted
least squares of the per-scene numbers with those errors; their errors are
scaled by ``sqrt(chi2/dof)`` when that exceeds one.
"""

import math
import warnings

import numpy as np
from scipy import integrate, optimize, special, stats

from .h5io import RHO_BINS

#: Default tail of the least-squares fit of P(rho): from ``<rho>`` (at least
#: 2) to the last log bin holding at least ``LSQ_MIN_COUNT`` avalanches.
LSQ_MIN_COUNT = 5

#: Fewest avalanches in a tail for the maximum-likelihood fit.
MLE_MIN_TAIL = 50

#: Default range of the Δs slope fit (length units of the bin).
DS_RANGE = (1e-4, 1e-1)

#: A likelihood-ratio test decides when its p-value is below this.
P_DECIDE = 0.01

#: A scene stops at its target error once its true error is below the target
#: with this confidence (``target_factor``).
TARGET_CONFIDENCE = 0.84

#: Sum cap of the truncated power law's normalisation (beyond: zeta tail).
_TPL_CAP = 1 << 16


# ----------------------------------------------------------------- binning
def rho_log_bins(per_decade=10, top=RHO_BINS):
    """Integer log bins for P(rho): edges ``[lo, hi)`` with ``lo`` the distinct
    values of ``ceil(10^(k/per_decade))``, from 1 up to ``top``.

    Returns
    -------
    ndarray of int64
        The edges; bin ``b`` holds the integers ``edges[b] <= rho < edges[b+1]``.
    """
    k = np.arange(0, int(math.ceil(per_decade * math.log10(top))) + 1)
    e = np.unique(np.ceil(10.0 ** (k / per_decade) - 1e-9).astype(np.int64))
    e = e[e < top]
    return np.append(e, top)


def log_binned_rho(counts, edges=None, total=None):
    """P(rho) on integer log bins.

    Parameters
    ----------
    counts : array of int
        ``counts[k]``: avalanches with outflow ``k`` (``k < RHO_BINS``).
    edges : array of int, optional
        Bin edges (``rho_log_bins()`` by default).
    total : int, optional
        All avalanches, those past the histogram included (default:
        ``counts.sum()``).

    Returns
    -------
    centre, P, n : ndarray
        Geometric centre of the integers of each bin, the probability per
        integer (count in the bin / integers in the bin / all avalanches),
        and the count in each bin.
    """
    counts = np.asarray(counts)
    if edges is None:
        edges = rho_log_bins(top=len(counts))
    total = counts.sum() if total is None else total
    csum = np.concatenate([[0], np.cumsum(counts)])
    n = csum[edges[1:]] - csum[edges[:-1]]
    width = edges[1:] - edges[:-1]
    centre = np.sqrt(edges[:-1] * (edges[1:] - 1.0))
    P = n / np.maximum(width, 1) / max(total, 1)
    return centre, P, n


def ds_density(counts, edges):
    """P(Δs) per unit length on the fixed log bins (zeros excluded).

    Returns
    -------
    centre, P : ndarray
        Geometric bin centres and ``counts / width / sum(counts)``.
    """
    counts = np.asarray(counts, dtype=float)
    edges = np.asarray(edges, dtype=float)
    centre = np.sqrt(edges[:-1] * edges[1:])
    P = counts / np.diff(edges) / max(counts.sum(), 1.0)
    return centre, P


# ----------------------------------------------------------------- lines
def line_fit(x, y, w=None):
    """Weighted least-squares line ``y = a + b x``.

    Returns
    -------
    a, b, cov, chi2 : float, float, ndarray (2, 2), float
        ``cov`` from the weights (``1/variance``); unweighted: the residual
        variance (so ``cov`` is the usual OLS covariance).
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    weighted = w is not None
    w = np.ones_like(x) if w is None else np.asarray(w, float)
    A = np.stack([np.ones_like(x), x], axis=1)
    M = A.T @ (A * w[:, None])
    cov = np.linalg.inv(M)
    a, b = cov @ (A.T @ (w * y))
    res = y - a - b * x
    chi2 = float(np.sum(w * res**2))
    if not weighted:
        dof = max(len(x) - 2, 1)
        cov = cov * chi2 / dof
    return float(a), float(b), cov, chi2


def _through_origin(x, y, err):
    """``y = k x`` weighted by ``1/err^2``: k, its error (scaled by
    sqrt(chi2/dof) when above one) and chi2/dof."""
    x, y, err = (np.asarray(v, float) for v in (x, y, err))
    w = 1.0 / err**2
    S = np.sum(w * x * x)
    k = np.sum(w * x * y) / S
    dof = len(x) - 1
    chi2 = float(np.sum(w * (y - k * x) ** 2))
    scale = max(1.0, math.sqrt(chi2 / dof)) if dof > 0 else 1.0
    return float(k), float(scale / math.sqrt(S)), (chi2 / dof if dof > 0 else None)


# ----------------------------------------------------------------- resampling
def jackknife(units, statistic):
    """Jackknife error of ``statistic`` over resampling units.

    Parameters
    ----------
    units : list of ndarray
        One count array per unit (a replica, or a block).
    statistic : callable
        Maps a summed count array to a float (may return NaN).

    Returns
    -------
    float
        ``sqrt((n-1)/n sum (t_i - mean t)^2)`` over the leave-one-out values;
        NaN with fewer than two units or if a leave-one-out value is NaN.
    """
    n = len(units)
    if n < 2:
        return float("nan")
    total = np.sum(units, axis=0)
    t = np.array([statistic(total - u) for u in units], dtype=float)
    if not np.all(np.isfinite(t)):
        return float("nan")
    return float(math.sqrt((n - 1) / n * np.sum((t - t.mean()) ** 2)))


def resampling_units(scene, fields):
    """The jackknife units of a scene: per replica (blocks summed) when two
    or more replicas have finished blocks, else the finished blocks.

    Parameters
    ----------
    scene : h5io.SceneData
    fields : list of str
        Per-block fields to stack, concatenated into one vector per unit.

    Returns
    -------
    units : list of ndarray
    kind : str
        ``"replica"`` or ``"block"``.
    """
    fin = scene.finished()

    def vec(sel):
        return np.concatenate([np.atleast_1d(scene.blocks[f][sel].sum(axis=0)).astype(np.int64)
                               for f in fields])

    reps = [j for j in range(scene.replicas) if fin[j].any()]
    if len(reps) >= 2:
        return [vec((j, fin[j])) for j in reps], "replica"
    units = []
    for j in reps:
        for b in np.flatnonzero(fin[j]):
            units.append(vec((j, slice(b, b + 1))))
    return units, "block"


#: The per-block fields of an outflow unit, concatenated: the histogram
#: (``RHO_BINS``), then the overflow, the outflow sum and the avalanches.
OUTFLOW_FIELDS = ["rho", "rho_overflow", "rho_sum", "avalanches"]


def _mean_rho(u):
    """<rho> of an outflow unit (``OUTFLOW_FIELDS``)."""
    return u[RHO_BINS + 1] / u[RHO_BINS + 2] if u[RHO_BINS + 2] > 0 else float("nan")


def _p1(u):
    """P(1) of an outflow unit (``OUTFLOW_FIELDS``)."""
    return u[1] / u[RHO_BINS + 2] if u[RHO_BINS + 2] > 0 else float("nan")


def main_number(scene, target):
    """The value of ``target`` for a scene and its jackknife error.

    Parameters
    ----------
    scene : h5io.SceneData
    target : str
        A key of ``TARGETS``.

    Returns
    -------
    (float, float, int)
        Value, jackknife error (NaN with fewer than two units) and the
        number of resampling units (replicas, or blocks of one replica).
    """
    K = RHO_BINS
    if target == "ds_slope":
        from .bin import observe_edges

        edges = observe_edges()
        units, _ = resampling_units(scene, ["ds_counts"])
        if not units:
            return float("nan"), float("nan"), 0
        lo, hi = DS_RANGE
        total = np.sum(units, axis=0)
        return (ds_slope(total, edges, lo, hi),
                jackknife(units, lambda u: ds_slope(u, edges, lo, hi)), len(units))
    units, _ = resampling_units(scene, OUTFLOW_FIELDS)
    if not units:
        return float("nan"), float("nan"), 0
    total = np.sum(units, axis=0)
    if target == "mean_rho":
        f = _mean_rho
    elif target == "P1":
        f = _p1
    elif target == "sigma":
        lo, hi = lsq_range_default(total[:K], mean=_mean_rho(total))

        def f(u):
            return sigma_lsq(u[:K], lo, hi)
    else:
        raise ValueError(f"unknown target {target!r}")
    return float(f(total)), jackknife(units, f), len(units)


def target_factor(units, confidence=TARGET_CONFIDENCE):
    """How far below a target a jackknife error over ``units`` units must lie
    for the true error to be below the target with ``confidence``.

    A variance estimated from ``m`` independent units scatters as
    ``sigma^2 chi2_(m-1) / (m - 1)``, so ``e * sqrt((m - 1) / q)``, with
    ``q`` the ``1 - confidence`` quantile of ``chi2_(m-1)``, is an upper
    confidence bound of the true ``sigma``: it lies above ``sigma`` with
    probability ``confidence``. A scene stops when that bound is below the
    target.

    Parameters
    ----------
    units : int
        Resampling units of the error (at least 2).
    confidence : float
        In (0, 1).

    Returns
    -------
    float
        The factor (above 1 for a ``confidence`` above about one half): 1.89
        for 4 units, 1.42 for 8 and 1.25 for 16 at the default 0.84.
    """
    m = int(units)
    if m < 2:
        raise ValueError(f"target_factor needs at least 2 units, got {units}")
    return math.sqrt((m - 1) / stats.chi2.ppf(1.0 - confidence, m - 1))


def target_reached(err, units, target_error):
    """Whether a scene may stop: its error over ``units`` replicas, times
    ``target_factor(units)``, is below ``target_error``."""
    from .job import TARGET_MIN_REPLICAS

    return (units >= TARGET_MIN_REPLICAS and math.isfinite(err)
            and err * target_factor(units) < target_error)


# ----------------------------------------------------------------- power laws
def _tail(counts, rho_min):
    k = np.arange(rho_min, len(counts), dtype=float)
    c = np.asarray(counts[rho_min:], dtype=float)
    m = c > 0
    return k[m], c[m]


def pl_loglik(sigma, k, c, rho_min, overflow=0, top=RHO_BINS):
    """Log-likelihood of the discrete power law on the tail ``k >= rho_min``
    (``overflow`` samples known only to be ``>= top``)."""
    Z = special.zeta(sigma, rho_min)
    L = -sigma * np.sum(c * np.log(k)) - c.sum() * math.log(Z)
    if overflow:
        L += overflow * math.log(special.zeta(sigma, top) / Z)
    return float(L)


def pl_mle(counts, rho_min, overflow=0):
    """Maximum-likelihood exponent of the discrete power law for
    ``rho >= rho_min``.

    Returns
    -------
    sigma, err, n : float, float, int
        The exponent, its asymptotic error ``1/sqrt(-d2L/dsigma2)`` (for
        fixed ``rho_min``) and the number of samples in the tail.
    """
    k, c = _tail(counts, rho_min)
    n = int(c.sum()) + int(overflow)
    if n == 0:
        return float("nan"), float("nan"), 0
    top = len(counts)

    def neg(s):
        return -pl_loglik(s, k, c, rho_min, overflow, top)

    r = optimize.minimize_scalar(neg, bounds=(1.0 + 1e-6, 30.0), method="bounded",
                                 options={"xatol": 1e-10})
    s = float(r.x)
    h = 1e-4 * max(1.0, s)
    d2 = (neg(s + h) - 2 * neg(s) + neg(s - h)) / h**2
    err = 1.0 / math.sqrt(d2) if d2 > 0 else float("nan")
    return s, err, n


def pl_ks(counts, rho_min, sigma, overflow=0):
    """Kolmogorov-Smirnov distance between the tail ``rho >= rho_min`` of the
    counts and the discrete power law (both CDFs on ``rho_min .. top-1``;
    the ``overflow`` samples, ``>= top``, count in the empirical CDF's
    normalisation as the model's tail beyond ``top`` does in its CDF)."""
    c = np.asarray(counts[rho_min:], dtype=float)
    emp = np.cumsum(c) / (c.sum() + overflow)
    x = np.arange(rho_min, len(counts), dtype=float)
    model = 1.0 - special.zeta(sigma, x + 1.0) / special.zeta(sigma, rho_min)
    return float(np.max(np.abs(emp - model)))


def choose_rho_min(counts, overflow=0, min_tail=MLE_MIN_TAIL, max_candidates=400):
    """``rho_min`` minimising the KS distance of the power-law fit (Clauset
    et al. 2009), over the observed values whose tail holds at least
    ``min_tail`` avalanches (the ``overflow`` ones, ``>= len(counts)``,
    included in every tail, its fit and its KS distance).

    Returns
    -------
    rho_min, sigma, ks : int, float, float
        ``(None, nan, nan)`` if no candidate has a tail that large.
    """
    counts = np.asarray(counts)
    tail = np.cumsum(counts[::-1])[::-1] + overflow
    cand = np.flatnonzero((counts > 0) & (tail >= min_tail))
    cand = cand[cand >= 1][:max_candidates]
    best = (None, float("nan"), float("inf"))
    for m in cand:
        s, _, _ = pl_mle(counts, int(m), overflow)
        d = pl_ks(counts, int(m), s, overflow)
        if d < best[2]:
            best = (int(m), s, d)
    if best[0] is None:
        return None, float("nan"), float("nan")
    return best


def _exp_pointwise(k, rho_min, lam):
    """log P of the discrete exponential ``(1 - e^-lam) e^{-lam (k - rho_min)}``."""
    return math.log(-math.expm1(-lam)) - lam * (k - rho_min)


def _exp_mle(k, c, rho_min, overflow=0, top=0):
    """The discrete exponential's ``lam`` by maximum likelihood, with
    ``overflow`` samples known only to be ``>= top`` (censored: each adds
    ``top - rho_min`` to the sum of the excesses and nothing to the count)."""
    S = np.sum(c * (k - rho_min)) + overflow * (top - rho_min)
    return math.log1p(c.sum() / S) if S > 0 else 50.0


def _tpl_logZ(sigma, lam, rho_min):
    """``log sum_{k >= rho_min} k^-sigma e^{-lam (k - rho_min)}``.

    The first ``_TPL_CAP`` terms are summed; the rest, from ``end = rho_min +
    _TPL_CAP`` on, is the Hurwitz zeta function at ``lam = 0`` and otherwise
    the Euler-Maclaurin sum ``integral + f(end)/2 - f'(end)/12`` with the
    integral by quadrature: within 1e-12 of a NumPy sum of every term
    (``tests/test_fit.py``). Infinite where the sum diverges (``lam = 0``,
    ``sigma <= 1``).
    """
    x = np.arange(rho_min, rho_min + _TPL_CAP, dtype=float)
    lw = -sigma * np.log(x) - lam * (x - rho_min)
    mx = lw.max()
    s = np.exp(lw - mx).sum()
    end = rho_min + _TPL_CAP
    if lam == 0.0:
        if sigma <= 1.0:
            return math.inf
        tail = special.zeta(sigma, end) * end ** sigma  # in units of f(end)
    else:
        # integral_end^inf f / f(end), f(x) = x^-sigma e^{-lam x}: with x = end t,
        # or with u = lam end (t - 1) once the exponential sets the scale
        a = lam * end
        if a < 1.0:
            tail, _ = integrate.quad(lambda t: t ** -sigma * math.exp(-a * (t - 1.0)),
                                     1.0, math.inf, limit=200)
            tail *= end
        else:
            tail, _ = integrate.quad(lambda u: (1.0 + u / a) ** -sigma * math.exp(-u),
                                     0.0, math.inf, limit=200)
            tail /= lam
        tail += 0.5 + (sigma / end + lam) / 12.0
    s += tail * math.exp(-sigma * math.log(end) - lam * (end - rho_min) - mx)
    return mx + math.log(s)


#: the smallest cut-off the truncated power law's fit tries: at lam = 1e-10
#: the law differs from the power law by less than the rounding of its
#: likelihood over any tail of this file (rho below 10^6)
_TPL_LAM_MIN = 1e-10


def _tpl_fit(k, c, rho_min, sigma0, lam0, overflow=0, top=0):
    """The truncated power law's ``(s, lam)`` by maximum likelihood and its
    log-likelihood.

    ``rho^-s e^{-lam rho}`` is an exponential family in ``(s, lam)`` (the
    sufficient statistics ``log rho`` and ``rho``), so without censored
    samples its log-likelihood is concave and a local maximum is the global
    one. It is maximised over ``(s, log lam)``, which keeps ``lam > 0``
    without a bound on which the law has no normalisation (``lam = 0, s <=
    1``), from the two nested laws: the exponential (``s = 0``, ``lam =
    lam0``) and the power law (``s = sigma0``, ``lam`` near 0).
    """
    n = c.sum() + overflow
    slk = np.sum(c * np.log(k))
    sk = np.sum(c * (k - rho_min))

    def neg(p):  # minus the log-likelihood
        s, mu = p
        lam = math.exp(mu)
        L = s * slk + lam * sk + n * _tpl_logZ(s, lam, rho_min)
        if overflow:  # each overflow sample: log of the law's weight beyond top
            L -= overflow * (_tpl_logZ(s, lam, top) - lam * (top - rho_min))
        return L

    lo, hi = math.log(_TPL_LAM_MIN), math.log(50.0)
    starts = [(0.0, lam0)]
    if sigma0 > 1.0:
        starts.append((sigma0, 1e-6))
    best = None
    for s0, l0 in starts:
        x0 = np.array([s0, min(max(math.log(max(l0, _TPL_LAM_MIN)), lo), hi)])
        with warnings.catch_warnings():
            # the quadrature of the normalisation's tail may warn far from
            # the optimum (s <= 1, lam tiny); the value stays finite
            warnings.simplefilter("ignore")
            r = optimize.minimize(neg, x0, method="L-BFGS-B", bounds=[(-2.0, 30.0), (lo, hi)],
                                  options={"ftol": 1e-13, "gtol": 1e-8, "maxiter": 2000})
        if best is None or r.fun < best.fun:
            best = r
    s, mu = best.x
    return float(s), float(math.exp(mu)), float(-best.fun)


def compare_tail(counts, rho_min, sigma, overflow=0):
    """Likelihood ratios of the tail ``rho >= rho_min``: power law against
    an exponential (Vuong's normalised ratio, two-sided p-value) and against
    the truncated power law ``rho^-s e^{-lam rho}`` (nested at ``lam = 0``),
    and the exponential against the truncated power law (nested at ``s = 0``).
    A test decides when its p-value is below ``P_DECIDE``. The ``overflow``
    samples, known only to be ``>= top = len(counts)``, enter every
    likelihood as censored samples: each with the log of its law's weight
    beyond ``top`` (left out, the largest avalanches would look like a
    cut-off and favour the truncation).

    Returns
    -------
    dict
        ``lr_pl_exp`` (> 0 favours the power law), ``p_pl_exp``,
        ``lr_tpl_pl`` (>= 0, gain of the truncation), ``p_tpl_pl``,
        ``lr_tpl_exp``, ``p_tpl_exp``, ``exp_lambda``, ``tpl_sigma``,
        ``tpl_lambda`` and ``tail_model``: ``power_law``, ``exponential``,
        ``truncated_power_law`` or ``undecided``.
    """
    k, c = _tail(counts, rho_min)
    top = len(counts)
    nc = int(overflow)
    n = c.sum() + nc
    logZ = math.log(special.zeta(sigma, rho_min))
    lpl = -sigma * np.log(k) - logZ
    lam = _exp_mle(k, c, rho_min, nc, top)
    lexp = _exp_pointwise(k, rho_min, lam)
    d = lpl - lexp
    # a censored sample's log-likelihood under each law: log P(rho >= top)
    spl = math.log(special.zeta(sigma, top)) - logZ if nc else 0.0
    sexp = -lam * (top - rho_min)
    dc = spl - sexp
    R = float(np.sum(c * d) + nc * dc)
    var = float((np.sum(c * (d - R / n) ** 2) + nc * (dc - R / n) ** 2) / n)
    p_pl_exp = float(special.erfc(abs(R) / math.sqrt(2 * n * var))) if var > 0 else 1.0
    Lpl = float(np.sum(c * lpl) + nc * spl)
    Lexp = float(np.sum(c * lexp) + nc * sexp)
    ts, tl, Ltpl = _tpl_fit(k, c, rho_min, sigma, lam, nc, top)
    # both are special cases of the truncated law: where one of them is at
    # least as likely (the power law, whose lam = 0 the fit only approaches),
    # it is the truncated law's maximum, with its parameters
    if Lpl >= Ltpl:
        ts, tl, Ltpl = float(sigma), 0.0, Lpl
    if Lexp > Ltpl:
        ts, tl, Ltpl = 0.0, float(lam), Lexp
    lr_tpl_pl = Ltpl - Lpl
    lr_tpl_exp = Ltpl - Lexp
    # lam = 0 lies on the boundary of the truncated law's range: 2 LR is then
    # distributed as chi2(1) / 2 + (point mass at 0) / 2 (Chernoff 1954),
    # hence the factor 1/2; s = 0 is inside its range (plain chi2(1)).
    p_tpl_pl = 0.5 * float(stats.chi2.sf(2 * lr_tpl_pl, 1))
    p_tpl_exp = float(stats.chi2.sf(2 * lr_tpl_exp, 1))
    if p_tpl_pl < P_DECIDE:
        model = "truncated_power_law" if p_tpl_exp < P_DECIDE else "exponential"
    elif p_pl_exp < P_DECIDE:
        model = "power_law" if R > 0 else "exponential"
    else:
        model = "undecided"
    return {"lr_pl_exp": R, "p_pl_exp": p_pl_exp, "lr_tpl_pl": lr_tpl_pl,
            "p_tpl_pl": p_tpl_pl, "lr_tpl_exp": lr_tpl_exp, "p_tpl_exp": p_tpl_exp,
            "exp_lambda": lam, "tpl_sigma": ts, "tpl_lambda": tl, "tail_model": model}


# ----------------------------------------------------------------- scenes
def _nan_to_none(v):
    if v is None:
        return None
    if isinstance(v, list):
        return [_nan_to_none(e) for e in v]
    if isinstance(v, float | np.floating) and not math.isfinite(v):
        return None
    return v


def lsq_range_default(counts, edges=None, mean=None):
    """Default tail of the least-squares fit: bins whose centre is at least
    ``max(2, <rho>)``, up to the last bin with ``LSQ_MIN_COUNT`` avalanches.

    ``mean`` is ``<rho>`` over all avalanches (``rho_sum / avalanches``,
    with the overflow); without it, the mean of ``counts`` alone.
    """
    counts = np.asarray(counts)
    if mean is None:
        mean = float(np.sum(np.arange(len(counts)) * counts) / counts.sum())
    centre, _, nb = log_binned_rho(counts, edges)
    ok = np.flatnonzero(nb >= LSQ_MIN_COUNT)
    hi = float(centre[ok[-1]]) if len(ok) else 1.0
    return max(2.0, mean), hi


def sigma_lsq(counts, lo, hi):
    """The paper's exponent: minus the slope of a least-squares line through
    ``log10 P(rho)`` against ``log10 rho`` on the log bins with centre in
    ``[lo, hi]`` and a non-zero count (NaN with fewer than 3 such bins)."""
    centre, P, nb = log_binned_rho(counts)
    m = (centre >= lo) & (centre <= hi) & (nb > 0)
    if m.sum() < 3:
        return float("nan")
    _, b, _, _ = line_fit(np.log10(centre[m]), np.log10(P[m]))
    return -b


def sigma_lsq_units(units, lo, hi):
    """``sigma_lsq`` of the summed outflow units (``OUTFLOW_FIELDS``) on
    ``[lo, hi]`` and its jackknife error (NaN, NaN where it is not defined)."""
    K = RHO_BINS
    s = sigma_lsq(np.sum(units, axis=0)[:K], lo, hi)
    if not math.isfinite(s):
        return s, float("nan")
    return s, jackknife(units, lambda u: sigma_lsq(u[:K], lo, hi))


def fit_outflow(scene, lsq_range=None):
    """The numbers of one outflow scene (``rho`` observed).

    Parameters
    ----------
    scene : h5io.SceneData
    lsq_range : (float, float), optional
        Range of rho of the least-squares fit (default ``lsq_range_default``).

    Returns
    -------
    dict
        See ``docs/format.md`` (``fit``).
    """
    K = RHO_BINS
    units, kind = resampling_units(scene, OUTFLOW_FIELDS)
    if not units:  # a checkpoint in which the scene has no finished block yet
        return {"units": 0, "resampled": kind, "replicas": 0, "avalanches": 0}
    total = np.sum(units, axis=0)
    counts, over, rsum, nav = total[:K], int(total[K]), int(total[K + 1]), int(total[K + 2])
    out = {"units": len(units), "resampled": kind,
           "replicas": int(sum(scene.finished().any(axis=1))),
           "avalanches": nav, "overflow": over}
    if nav == 0:
        return out

    out["mean_rho"] = rsum / nav
    out["mean_rho_err"] = jackknife(units, _mean_rho)
    out["P1"] = counts[1] / nav
    out["P1_err"] = jackknife(units, _p1)
    if scene.params["R"] <= 0:
        return out
    lo, hi = (lsq_range if lsq_range is not None
              else lsq_range_default(counts, mean=rsum / nav))
    out["lsq_range"] = [float(lo), float(hi)]
    out["sigma_lsq"], out["sigma_lsq_err"] = sigma_lsq_units(units, lo, hi)
    rho_min, sig, ks = choose_rho_min(counts, over)
    if rho_min is None:
        return out
    s, err_stat, ntail = pl_mle(counts, rho_min, over)
    out.update({"rho_min": rho_min, "sigma_mle": s, "ks": ks, "n_tail": ntail,
                "sigma_mle_err_fisher": err_stat})
    out["sigma_mle_err"] = jackknife(units, lambda u: pl_mle(u[:K], rho_min, int(u[K]))[0])
    out.update(compare_tail(counts, rho_min, s, over))
    # the same comparison on the least-squares tail (the paper's straight
    # part), which the KS choice may cut short
    m = max(1, int(math.ceil(lo)))
    if counts[m:].sum() + over >= MLE_MIN_TAIL:
        sm = pl_mle(counts, m, over)[0]
        out["tail_from_lsq"] = {"rho_min": m, "sigma_mle": sm,
                                **compare_tail(counts, m, sm, over)}
    return out


def ds_slope(counts, edges, lo, hi):
    """Minus the slope of ``log10 P(Δs)`` against ``log10 Δs`` (least
    squares on the log bins with centre in ``[lo, hi]`` and a non-zero count)."""
    centre, P = ds_density(counts, edges)
    m = (centre >= lo) & (centre <= hi) & (np.asarray(counts) > 0)
    if m.sum() < 3:
        return float("nan")
    _, b, _, _ = line_fit(np.log10(centre[m]), np.log10(P[m]))
    return -b


def fit_displacement(scene, edges, ds_range=DS_RANGE):
    """Δs (and |Δx|, |Δy|) slopes of one displacement scene with errors."""
    out = {}
    lo, hi = ds_range
    out["ds_range"] = [float(lo), float(hi)]
    for q in ("ds", "dx", "dy"):
        units, kind = resampling_units(scene, [f"{q}_counts"])
        if not units:
            return {"units": 0, "resampled": kind, "replicas": 0}
        total = np.sum(units, axis=0)
        s = ds_slope(total, edges, lo, hi)
        key = "ds_slope" if q == "ds" else f"{q}_slope"
        out[key] = s
        out[key + "_err"] = jackknife(units, lambda u: ds_slope(u, edges, lo, hi))
        out.setdefault("units", len(units))
        out.setdefault("resampled", kind)
    out["replicas"] = int(sum(scene.finished().any(axis=1)))
    return out


#: The angles of the paper's Fig. 2 peaks (degrees).
PHI_PEAKS = (0, 60, 120, 180, 240, 300)


def phi_peaks(counts):
    """P(phi) per degree over ``[a - 1, a + 1)`` for every ``a`` of
    ``PHI_PEAKS`` (two bins, since contacts of a hexagonal packing fall on
    either side of the bin edge at ``a``)."""
    counts = np.asarray(counts, dtype=float)
    n = counts.sum()
    if n == 0:
        return [float("nan")] * len(PHI_PEAKS)
    return [float((counts[(a - 1) % 360] + counts[a % 360]) / (2 * n)) for a in PHI_PEAKS]


def fit_phi(scene):
    """Fig. 2's peak heights of the initial piles and the steady state,
    with jackknife errors over the replicas (over blocks for the steady
    state of a single replica)."""
    out = {"phi_peak_angles": list(PHI_PEAKS)}
    have = np.asarray(scene.state["have"], dtype=bool)
    init = [u for u in scene.state["phi_initial"][have]]
    if init:
        tot = np.sum(init, axis=0)
        out["phi_peaks_initial"] = phi_peaks(tot)
        out["phi_peaks_initial_err"] = [
            jackknife(init, lambda u, i=i: phi_peaks(u)[i]) for i in range(len(PHI_PEAKS))]
    units, _ = resampling_units(scene, ["phi"])
    if units and np.sum(units) > 0:
        out["phi_peaks_steady"] = phi_peaks(np.sum(units, axis=0))
        out["phi_peaks_steady_err"] = [
            jackknife(units, lambda u, i=i: phi_peaks(u)[i]) for i in range(len(PHI_PEAKS))]
    return out


def _group_key(params, free):
    return tuple(sorted((k, v if not isinstance(v, list | tuple) else tuple(v))
                        for k, v in params.items()
                        if k not in free and k not in ("observe", "measure", "discard")))


def fit_laws(rows):
    """``k``, ``alpha`` (with and without a free prefactor) from the outflow
    scenes ``rows`` (dicts with ``R``, ``r`` and the scene numbers); a law
    needs two scenes with finite errors (three for the free prefactor)."""
    out = {}
    for src, key in (("sigma_lsq", "k"), ("sigma_mle", "k_mle")):
        pts = [(r["R"] / r["r"], r[src], r.get(src + "_err")) for r in rows
               if _finite(r.get(src)) and _finite(r.get(src + "_err"))
               and r[src + "_err"] > 0]
        if len(pts) >= 2:
            x, y, e = map(np.array, zip(*pts, strict=True))
            k, ke, c = _through_origin(x, y, e)
            out.update({key: k, key + "_err": ke, key + "_chi2_dof": c, key + "_points": len(x)})
    pts = [(r["R"] / r["r"], r["mean_rho"], r["mean_rho_err"]) for r in rows
           if _finite(r.get("mean_rho")) and _finite(r.get("mean_rho_err"))
           and r["mean_rho_err"] > 0]
    if len(pts) >= 2:
        x, m, e = map(np.array, zip(*pts, strict=True))
        y, ey = np.log(m), e / m
        a, ae, c = _through_origin(x - 1.0, y, ey)
        out.update({"alpha": a, "alpha_err": ae, "alpha_chi2_dof": c, "alpha_points": len(x)})
        if len(x) >= 3:
            lnA, b, cov, chi2 = line_fit(x - 1.0, y, 1.0 / ey**2)
            dof = len(x) - 2
            sc = max(1.0, math.sqrt(chi2 / dof))
            out.update({"alpha_free": b, "alpha_free_err": sc * math.sqrt(cov[1, 1]),
                        "A": math.exp(lnA), "A_err": math.exp(lnA) * sc * math.sqrt(cov[0, 0]),
                        "alpha_free_chi2_dof": chi2 / dof, "alpha_free_points": len(x)})
    return out


def extrapolate_ds(rows):
    """``ds_slope = a + b Lx^-1/2``, weighted by the slopes' errors: ``a`` is
    the infinite-size slope."""
    pts = [(r["Lx"], r["ds_slope"], r["ds_slope_err"]) for r in rows
           if _finite(r.get("ds_slope")) and _finite(r.get("ds_slope_err"))
           and r["ds_slope_err"] > 0]
    if len(pts) < 3:
        return {}
    L, s, e = map(np.array, zip(*pts, strict=True))
    a, b, cov, chi2 = line_fit(L**-0.5, s, 1.0 / e**2)
    dof = len(L) - 2
    sc = max(1.0, math.sqrt(chi2 / dof))
    return {"ds_slope_inf": a, "ds_slope_inf_err": sc * math.sqrt(cov[0, 0]),
            "ds_slope_L_coef": b, "ds_slope_inf_chi2_dof": chi2 / dof,
            "ds_slope_inf_points": len(L)}


def _finite(v):
    return v is not None and isinstance(v, int | float | np.floating) and math.isfinite(v)


#: Keys of every scene's entry (``null`` where a number does not apply).
SCENE_KEYS = ("R", "r", "N", "Lx", "replicas", "avalanches", "censored", "mean_rho", "mean_rho_err",
              "P1", "P1_err", "sigma_lsq", "sigma_lsq_err", "lsq_range", "sigma_mle",
              "sigma_mle_err", "sigma_mle_err_fisher", "rho_min", "n_tail", "ks",
              "tail_model", "lr_pl_exp", "p_pl_exp", "lr_tpl_pl", "p_tpl_pl",
              "lr_tpl_exp", "p_tpl_exp", "exp_lambda", "tpl_sigma", "tpl_lambda",
              "ds_slope", "ds_slope_err", "dx_slope", "dx_slope_err", "dy_slope",
              "dy_slope_err", "ds_range", "tail_from_lsq", "phi_peak_angles",
              "phi_peaks_initial", "phi_peaks_initial_err", "phi_peaks_steady",
              "phi_peaks_steady_err")

#: Keys of the laws across scenes.
LAW_KEYS = ("k", "k_err", "k_chi2_dof", "k_mle", "k_mle_err", "alpha", "alpha_err",
            "alpha_chi2_dof", "alpha_free", "alpha_free_err", "A", "A_err",
            "ds_slope_inf", "ds_slope_inf_err", "ds_slope_L_coef")


def fit_data(data, lsq_range=None, ds_range=DS_RANGE):
    """Every fit of a file.

    Parameters
    ----------
    data : h5io.RunData
    lsq_range : (float, float), optional
        rho range of the least-squares fits (default: per scene,
        ``lsq_range_default``).
    ds_range : (float, float)
        Δs range of the displacement slopes.

    Returns
    -------
    dict
        ``{"scenes": {name: {...}}, "k", "k_err", "alpha", ...}`` with every
        key of ``SCENE_KEYS`` and ``LAW_KEYS`` (``None`` where a number does
        not apply), plus ``groups`` when the laws are fitted over several
        groups of scenes that differ in more than ``R`` (or ``N``, ``Lx``).
    """
    from .bin import observe_edges

    scenes = {}
    for sc in data.scenes:
        p = sc.params
        row = {k: None for k in SCENE_KEYS}
        row.update({"R": p["R"], "r": p["r"], "N": p["N"], "Lx": p["Lx"],
                    "avalanches": int(sc.total("avalanches")),
                    "censored": int(sc.total("censored"))})
        if "rho" in sc.observe:
            row.update(fit_outflow(sc, lsq_range))
        if "ds" in sc.observe:
            row.update(fit_displacement(sc, observe_edges(), ds_range))
        if "phi" in sc.observe:
            row.update(fit_phi(sc))
        row["replicas"] = int(sum(sc.finished().any(axis=1)))
        scenes[sc.name] = {k: _nan_to_none(v) for k, v in row.items()}
    out = {"scenes": scenes, "method": {
        "errors": "jackknife over replicas (blocks summed inside), over blocks with one",
        "sigma_lsq": "least squares of log10 P(rho) on integer log bins (10 per decade)",
        "sigma_mle": "discrete power-law MLE, rho_min by KS distance (Clauset et al. 2009)",
        "k": "sigma_lsq = k R/r, weighted least squares through the origin",
        "k_mle": "sigma_mle = k R/r, weighted least squares through the origin",
        "alpha": "ln<rho> = alpha (R/r - 1), weighted least squares",
        "alpha_free": "ln<rho> = ln A + alpha (R/r - 1), weighted least squares",
        "ds_slope": "least squares of log10 P(ds) on the fixed log bins",
        "ds_slope_inf": "ds_slope = a + b Lx^-1/2, weighted least squares, a",
        "law_errors": "scaled by sqrt(chi2/dof) where above 1",
        "lsq_range": "default" if lsq_range is None else list(lsq_range),
        "ds_range": list(ds_range)}}
    names = [sc.name for sc in data.scenes]
    outflow = [n for n, sc in zip(names, data.scenes, strict=True)
               if "rho" in sc.observe and sc.params["R"] > 0]
    disp = [n for n, sc in zip(names, data.scenes, strict=True) if "ds" in sc.observe]
    groups = {}
    for n in outflow:
        groups.setdefault(("rho", _group_key(data.scene(n).params, {"R", "Ly"})), []).append(n)
    for n in disp:
        groups.setdefault(("ds", _group_key(data.scene(n).params, {"N", "Lx", "Ly"})),
                          []).append(n)
    laws = {k: None for k in LAW_KEYS}
    per_group = []
    for (kind, _), members in groups.items():
        if len(members) < 2:
            continue  # no law from one scene
        rows = [scenes[n] for n in members]
        g = fit_laws(rows) if kind == "rho" else extrapolate_ds(rows)
        per_group.append({"kind": kind, "scenes": members,
                          **{k: _nan_to_none(v) for k, v in g.items()}})
    kinds = [g["kind"] for g in per_group]
    for g in per_group:
        if kinds.count(g["kind"]) == 1:
            for k, v in g.items():
                if k in laws or k.endswith("_chi2_dof") or k.endswith("_points"):
                    laws[k] = v
    out.update(laws)
    if any(kinds.count(k) > 1 for k in kinds):
        out["groups"] = per_group
    return out


def _fmt(v, e=None, nd=3):
    if v is None:
        return "-"
    if e is None:
        return f"{v:.{nd}f}"
    return f"{v:.{nd}f}+-{e:.{nd}f}"


def table(fits):
    """The fits as a plain-text table (what ``mpigran fit`` prints)."""
    lines = [f"{'scene':<22} {'R/r':>5} {'rep':>3} {'avalanches':>10} {'<rho>':>15} "
             f"{'P(1)':>13} {'sigma_lsq':>13} {'sigma_mle':>13} {'rho_min':>7} "
             f"{'tail':>19} {'ds_slope':>13}"]
    for name, s in fits["scenes"].items():
        x = s["R"] / s["r"]
        rm = "-" if s["rho_min"] is None else str(s["rho_min"])
        lines.append(
            f"{name:<22} {x:>5.2f} {s['replicas']:>3d} {s['avalanches']:>10d} "
            f"{_fmt(s['mean_rho'], s['mean_rho_err']):>15} {_fmt(s['P1'], s['P1_err']):>13} "
            f"{_fmt(s['sigma_lsq'], s['sigma_lsq_err']):>13} "
            f"{_fmt(s['sigma_mle'], s['sigma_mle_err']):>13} {rm:>7} "
            f"{s['tail_model'] or '-':>19} {_fmt(s['ds_slope'], s['ds_slope_err']):>13}")
    lines += censored_notes(fits)
    lines += law_notes(fits)
    laws = [("k (sigma_lsq = k R/r)", "k"), ("k (sigma_mle = k R/r)", "k_mle"),
            ("alpha (<rho> = exp(alpha (R/r-1)))", "alpha"),
            ("alpha (<rho> = A exp(alpha (R/r-1)))", "alpha_free"),
            ("ds slope at Lx -> infinity (in Lx^-1/2)", "ds_slope_inf")]
    for label, key in laws:
        if fits.get(key) is not None:
            extra = ""
            if key == "alpha_free":
                extra = f", A = {_fmt(fits['A'], fits['A_err'])}"
            pts = fits.get(key + "_points")
            over = f" (over {pts} scenes)" if pts else ""
            lines.append(f"{label}: {_fmt(fits[key], fits[key + '_err'])}{extra}{over}")
    if "groups" in fits:
        lines.append(f"{len(fits['groups'])} groups of scenes: the laws per group are in the "
                     "JSON output and in /fits/groups")
    lines.append("errors: jackknife over replicas (rep: how many; over blocks where a scene "
                 "has one); laws: weighted fits over the scenes' numbers; tail: "
                 f"likelihood ratios from rho_min (decided at p < {P_DECIDE})")
    return "\n".join(lines)


def law_notes(fits):
    """One line for every outflow scene left out of a law for want of an
    error: a value whose error is 0 or not finite (replicas that agree
    exactly, or too few units to resample) carries no weight in a fit."""
    out = []
    for name, s in fits["scenes"].items():
        if not s.get("R"):
            continue
        gone = [label for label, key in (("k", "sigma_lsq"), ("k_mle", "sigma_mle"),
                                         ("alpha", "mean_rho"))
                if _finite(s.get(key)) and not (_finite(s.get(key + "_err"))
                                                and s[key + "_err"] > 0)]
        if gone:
            out.append(f"{name}: left out of {', '.join(gone)}: no error to weigh it by (the "
                       "error of its value is 0 or undefined: too few replicas or blocks, or "
                       "replicas that agree exactly)")
    return out


def censored_notes(fits):
    """One warning line for every scene with censored avalanches."""
    return [f"{name}: {s['censored']} of {s['avalanches']} avalanches censored (cut off at "
            "max_rho or max_steps): its <rho> is a lower bound and its P(rho) lacks the "
            "longest avalanches" for name, s in fits["scenes"].items() if s.get("censored")]


def _md_pm(v, e, nd=3, none="–"):
    """``v ± e`` with ``nd`` decimals (``none`` where there is no value)."""
    if v is None:
        return none
    if e is None:
        return f"{v:.{nd}f}"
    return f"{v:.{nd}f} ± {e:.{nd}f}"


def _md_lr(lr, p):
    if lr is None:
        return "–"
    return f"{lr:+.1f} (p = {p:.2g})"


def markdown(fits):
    """The fits as Markdown tables (``mpigran fit --markdown``): outflow,
    tail tests, displacement, contact-angle peaks, and the laws."""
    sc = fits["scenes"]
    out = []
    rows = [s for s in sc.items() if s[1]["mean_rho"] is not None and s[1]["R"] > 0]
    if rows:
        out += ["| scene | R | R/r | replicas | avalanches | <rho> | P(1) | sigma_lsq "
                "(range) | sigma_mle | rho_min | tail (from rho_min) | tail (from the LSQ "
                "range) |", "|---" * 12 + "|"]
        for name, s in rows:
            rng = s["lsq_range"]
            rng = "" if rng is None else f" ({rng[0]:.3g}–{rng[1]:.3g})"
            t = s.get("tail_from_lsq") or {}
            out.append(
                f"| {name} | {s['R']:g} | {s['R'] / s['r']:.3f} | {s['replicas']} | "
                f"{s['avalanches']} | {_md_pm(s['mean_rho'], s['mean_rho_err'])} | "
                f"{_md_pm(s['P1'], s['P1_err'])} | "
                f"{_md_pm(s['sigma_lsq'], s['sigma_lsq_err'], 2)}{rng} | "
                f"{_md_pm(s['sigma_mle'], s['sigma_mle_err'], 2)} | "
                f"{'–' if s['rho_min'] is None else s['rho_min']} | "
                f"{s['tail_model'] or '–'} | {t.get('tail_model', '–')} |")
        notes = censored_notes(fits)
        if notes:
            out += ["", *notes]
        out += ["", "Log-likelihood ratios on the tail (p-values in brackets): power law "
                "against exponential (> 0 favours the power law), truncated power law "
                "against power law and against exponential.", "",
                "| scene | from | n | PL vs exp | TPL vs PL | TPL vs exp | TPL exponent, "
                "lambda |", "|---" * 7 + "|"]
        for name, s in rows:
            cands = [("rho_min", s)]
            if s.get("tail_from_lsq"):
                cands.append(("LSQ range", s["tail_from_lsq"]))
            for label, t in cands:
                if t.get("lr_pl_exp") is None:
                    continue
                n = s["n_tail"] if label == "rho_min" else "–"
                out.append(
                    f"| {name} | {label} = {t['rho_min']} | {n} | "
                    f"{_md_lr(t['lr_pl_exp'], t['p_pl_exp'])} | "
                    f"{_md_lr(t['lr_tpl_pl'], t['p_tpl_pl'])} | "
                    f"{_md_lr(t['lr_tpl_exp'], t['p_tpl_exp'])} | "
                    f"{t['tpl_sigma']:.2f}, {t['tpl_lambda']:.3f} |")
    rows = [s for s in sc.items() if s[1]["ds_slope"] is not None]
    if rows:
        out += ["", "| scene | N | Lx | replicas | Δs slope | abs(Δx) slope | abs(Δy) slope |",
                "|---" * 7 + "|"]
        for name, s in rows:
            out.append(f"| {name} | {s['N']} | {s['Lx']:g} | {s['replicas']} | "
                       f"{_md_pm(s['ds_slope'], s['ds_slope_err'])} | "
                       f"{_md_pm(s['dx_slope'], s['dx_slope_err'])} | "
                       f"{_md_pm(s['dy_slope'], s['dy_slope_err'])} |")
    rows = [s for s in sc.items() if s[1].get("phi_peaks_initial") is not None]
    if rows:
        # each contact gives two vectors, phi and phi + 180: three peaks suffice
        out += ["", "P(phi) per degree at the peaks (phi and phi + 180 are equal by "
                "construction):", "",
                "| scene | state | 0° | 60° | 120° |", "|---" * 5 + "|"]
        for name, s in rows:
            for st in ("initial", "steady"):
                v, e = s.get(f"phi_peaks_{st}"), s.get(f"phi_peaks_{st}_err")
                if v is None:
                    continue
                e = e or [None] * len(v)
                cells = " | ".join(_md_pm(v[i], e[i], 4) for i in range(3))
                out.append(f"| {name} | {st} | {cells} |")
    laws = [("sigma_lsq = k R/r", "k"), ("sigma_mle = k R/r", "k_mle"),
            ("<rho> = exp(alpha (R/r - 1))", "alpha"),
            ("<rho> = A exp(alpha (R/r - 1))", "alpha_free"),
            ("Δs slope = a + b Lx^-1/2, a", "ds_slope_inf")]
    got = [(lab, k) for lab, k in laws if fits.get(k) is not None]
    if got:
        out += ["", "| law | value | chi2/dof | scenes |", "|---" * 4 + "|"]
        for lab, k in got:
            c = fits.get(f"{k}_chi2_dof")
            val = _md_pm(fits[k], fits[k + "_err"])
            if k == "alpha_free":
                val += f", A = {_md_pm(fits['A'], fits['A_err'])}"
            out.append(f"| {lab} | {val} | {'–' if c is None else f'{c:.2f}'} | "
                       f"{fits.get(k + '_points', '–')} |")
    return "\n".join(out)
