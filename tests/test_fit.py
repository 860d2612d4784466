"""Fits against known laws: synthetic counts, the powerlaw package, hand sums."""

import math
import warnings

import numpy as np
import pytest
from scipy import optimize, special

from mpigran import fit
from mpigran.h5io import RHO_BINS


def discrete_power_law(sigma, rho_min, n, rng, cap=10**6):
    """Exact inverse-CDF samples of P(rho) = rho^-sigma / zeta(sigma, rho_min)."""
    x = np.arange(rho_min, cap + 1, dtype=float)
    cdf = np.cumsum(x**-sigma) / special.zeta(sigma, rho_min)
    u = rng.random(n)
    s = np.searchsorted(cdf, u) + rho_min
    return s[s <= cap]


def histogram(samples):
    s = np.asarray(samples)
    return np.bincount(s[s < RHO_BINS], minlength=RHO_BINS), int((s >= RHO_BINS).sum())


def _log_moments(s, a, M=20000):
    """``sum_{k >= a} (ln k)^i k^-s`` for i = 0, 1, 2, by plain NumPy sums:
    term by term up to ``M - 1``, and the rest by Euler-Maclaurin (the
    integral from ``M``, ``f(M)/2`` and ``-f'(M)/12``; the next term,
    ``f'''(M)/720``, is below 1e-20 here)."""
    k = np.arange(float(a), M)
    lk = np.log(k)
    f0 = k**-s
    b, L, q = s - 1.0, math.log(M), float(M) ** -s
    tail = (M * q / b + q / 2 + s * q / M / 12,
            M * q * (L / b + 1 / b**2) + L * q / 2 - q * (1 - s * L) / M / 12,
            M * q * (L * L / b + 2 * L / b**2 + 2 / b**3) + L * L * q / 2
            - q * (2 * L - s * L * L) / M / 12)
    return [np.sum(lk**i * f0) + t for i, t in enumerate(tail)]


def _mle_by_hand(u):
    """The censored discrete power-law MLE from 1 of a unit ``u`` (the
    histogram, then the overflow ``o``) and its observed Fisher error,
    without ``fit``: ``L(s) = -s S1 - n ln Z(s) + o ln Z_top(s)`` with ``S1 =
    sum c_k ln k``, ``n`` all samples, ``Z = sum_{k>=1} k^-s``, ``Z_top =
    sum_{k>=4097} k^-s``. Its score is ``-S1 + n <ln k> - o <ln k>_top``
    (an exponential family in ``ln k``), solved by brentq to 1e-14; ``-L''
    = n var(ln k) - o var_top(ln k)``."""
    c, o = np.asarray(u[:RHO_BINS], dtype=float), float(u[RHO_BINS])
    n = c[1:].sum() + o
    S1 = float(np.sum(c[1:] * np.log(np.arange(1, RHO_BINS))))

    def mean_var(s, a):
        z0, z1, z2 = _log_moments(s, a)
        return z1 / z0, z2 / z0 - (z1 / z0) ** 2

    def score(s):
        return -S1 + n * mean_var(s, 1)[0] - o * mean_var(s, RHO_BINS)[0]

    s = optimize.brentq(score, 1.5, 4.0, xtol=1e-14, rtol=4 * np.finfo(float).eps)
    return s, 1.0 / math.sqrt(n * mean_var(s, 1)[1] - o * mean_var(s, RHO_BINS)[1])


def test_the_hand_mle_is_the_maximum_of_the_likelihood():
    # the reference of the next test against scipy's Hurwitz zeta (its
    # normalisations) and fit.pl_loglik (at its root L is largest), on a
    # sample with avalanches past the histogram
    for s in (1.7, 2.5):
        assert _log_moments(s, 1)[0] == pytest.approx(special.zeta(s, 1), rel=1e-13)
        assert _log_moments(s, RHO_BINS)[0] == pytest.approx(special.zeta(s, RHO_BINS),
                                                              rel=1e-12)
    counts, over = histogram(discrete_power_law(1.7, 1, 3000, np.random.default_rng(1)))
    assert over > 0
    s, err = _mle_by_hand(np.append(counts, over))
    k, c = fit._tail(counts, 1)
    L = [fit.pl_loglik(x, k, c, 1, over) for x in (s - 1e-4, s, s + 1e-4)]
    assert L[1] > L[0] and L[1] > L[2]
    assert fit.pl_mle(counts, 1, over)[:2] == pytest.approx((s, err), rel=1e-6)


def test_mle_recovers_a_discrete_power_law_within_its_error():
    rng = np.random.default_rng(11)
    # five "replicas" of 4000 avalanches from sigma = 2.5, rho >= 1
    reps = [histogram(discrete_power_law(2.5, 1, 4000, rng)) for _ in range(5)]
    counts = sum(c for c, _ in reps)
    over = sum(o for _, o in reps)
    s, err, n = fit.pl_mle(counts, 1, over)
    assert n == 20000
    units = [np.append(c, o) for c, o in reps]
    # the same estimator by hand (the score equation, not fit's optimiser):
    # pl_mle's bounded Brent search stops within about 2 (sqrt(eps) |s| +
    # xatol / 3) = 7.5e-8 of the maximum (scipy's stopping rule), and its
    # error is a central difference of L with h = 1e-4 s (relative error
    # about 1e-8)
    s_hand, err_hand = _mle_by_hand(np.sum(units, axis=0))
    assert s == pytest.approx(s_hand, abs=1e-7)
    assert err == pytest.approx(err_hand, rel=1e-6)
    # 3 sigma: an unbiased estimator (the MLE's bias is O(1/n), about 1e-4
    # of err here) fails it for 0.27 % of seeds; seed 11 lies at 1.19 sigma.
    # The Fisher error at the true 2.5 is 1/sqrt(n var(ln rho)) = 1/sqrt(2e4
    # * 0.35045) = 0.011945; at s = 2.514 it is 0.012081
    assert abs(s - 2.5) < 3 * err
    # the jackknife over the five replicas against the leave-one-out formula
    # by hand, sqrt(4/5 sum (s_i - mean)^2), each s_i from the score
    # equation: a leave-one-out value of pl_mle may be off by 7.5e-8, which
    # moves the error (0.0137) by at most sqrt(4/5 * 5) 7.5e-8 = 1.5e-7, 1.1e-5
    # of it. (Against the Fisher error no tight bound exists: an error from
    # 5 units has 4 degrees of freedom, jk/err ~ sqrt(chi2_4 / 4), whose
    # central 99 % lies between 0.23 and 1.93.)
    jk = fit.jackknife(units, lambda u: fit.pl_mle(u[:RHO_BINS], 1, int(u[RHO_BINS]))[0])
    total = np.sum(units, axis=0)
    loo = np.array([_mle_by_hand(total - u)[0] for u in units])
    assert jk == pytest.approx(math.sqrt(4 / 5 * np.sum((loo - loo.mean()) ** 2)), rel=2e-5)
    rho_min, _, _ = fit.choose_rho_min(counts)
    assert rho_min <= 3  # the law holds from 1: KS must not cut deep into it
    t = fit.compare_tail(counts, rho_min, fit.pl_mle(counts, rho_min, over)[0])
    assert t["tail_model"] == "power_law", t
    assert t["lr_pl_exp"] > 0 and t["p_pl_exp"] < 1e-6


@pytest.mark.slow
def test_mle_agrees_with_the_powerlaw_package():
    powerlaw = pytest.importorskip("powerlaw")
    rng = np.random.default_rng(5)
    samples = discrete_power_law(2.1, 1, 20000, rng)
    counts, over = histogram(samples)
    for rho_min in (1, 4):
        ours = fit.pl_mle(counts, rho_min, over)[0]
        # the package fits each law when first asked for it; on a pure power
        # law the truncated law's lambda ends at the edge of its range (0) and
        # its optimiser starts outside its bounds, which it warns about:
        # expected here, so silenced
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            theirs = powerlaw.Fit(samples, discrete=True, xmin=rho_min, verbose=False)
            alpha = theirs.power_law.alpha
            R, _ = theirs.distribution_compare("power_law", "truncated_power_law")
        # powerlaw searches alpha to about 1e-4
        assert abs(ours - alpha) < 5e-4, (rho_min, ours, alpha)
        # the likelihood ratio against the truncated power law: ours is at least
        # the package's (whose optimiser may stop early) ...
        t = fit.compare_tail(counts, rho_min, ours)
        assert t["lr_tpl_pl"] >= -R - 1e-6, (R, t["lr_tpl_pl"])
        # ... and is a true likelihood: brute-force normalisation to 10^7
        k = np.arange(rho_min, RHO_BINS, dtype=float)
        c = counts[rho_min:].astype(float)
        x = np.arange(rho_min, 10**7, dtype=float)
        s, lam = t["tpl_sigma"], t["tpl_lambda"]
        logZ = math.log(np.sum(x**-s * np.exp(-lam * (x - rho_min))))
        L_tpl = np.sum(c * (-s * np.log(k) - lam * (k - rho_min))) - c.sum() * logZ
        L_pl = np.sum(c * -ours * np.log(k)) - c.sum() * math.log(special.zeta(ours, rho_min))
        assert L_tpl - L_pl == pytest.approx(t["lr_tpl_pl"], abs=1e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        auto = powerlaw.Fit(samples, discrete=True, verbose=False)
        auto_xmin, auto_D = auto.xmin, auto.power_law.D
    rho_min, s, ks = fit.choose_rho_min(counts)
    assert rho_min == auto_xmin
    assert abs(ks - auto_D) < 1e-3


def test_a_geometric_tail_is_exponential():
    rng = np.random.default_rng(3)
    p = 0.2  # P(rho) = p (1 - p)^(rho - 1): lambda = -ln(1 - p) = 0.2231
    counts, over = histogram(rng.geometric(p, 20000))
    assert over == 0
    for rho_min in (1, 5):
        t = fit.compare_tail(counts, rho_min, fit.pl_mle(counts, rho_min)[0])
        assert t["tail_model"] == "exponential", t
        assert t["lr_pl_exp"] < 0
        assert abs(t["exp_lambda"] - (-math.log(1 - p))) < 0.01
    # the KS choice of rho_min is made for power laws: on an exponential it
    # runs deep into the tail, where the few counts left decide nothing
    rho_min, s, _ = fit.choose_rho_min(counts)
    assert rho_min > 10
    assert fit.compare_tail(counts, rho_min, s)["tail_model"] != "power_law"


def test_a_truncated_power_law_is_recognised():
    rng = np.random.default_rng(8)
    x = np.arange(1, 5000, dtype=float)
    w = x**-1.5 * np.exp(-x / 50.0)
    samples = rng.choice(x.astype(int), size=30000, p=w / w.sum())
    counts, _ = histogram(samples)
    t = fit.compare_tail(counts, 1, fit.pl_mle(counts, 1)[0])
    assert t["tail_model"] == "truncated_power_law", t
    assert abs(t["tpl_sigma"] - 1.5) < 0.1
    assert abs(t["tpl_lambda"] - 0.02) < 0.005


def test_lsq_on_exact_power_law_counts():
    k = np.arange(RHO_BINS, dtype=float)
    counts = np.zeros(RHO_BINS)
    counts[1:] = np.round(1e12 * k[1:] ** -2.0)
    # a probability per integer, averaged over each log bin: the bias of the
    # geometric centre is below 0.02 in the exponent over 10..1000
    s = fit.sigma_lsq(counts, 10.0, 1000.0)
    assert abs(s - 2.0) < 0.02


def test_log_bins_count_every_integer_once():
    e = fit.rho_log_bins()
    assert e[0] == 1 and e[-1] == RHO_BINS and np.all(np.diff(e) > 0)
    counts = np.random.default_rng(0).integers(0, 5, RHO_BINS)
    _, P, n = fit.log_binned_rho(counts)
    assert n.sum() == counts[1:].sum()
    assert abs(np.sum(P * np.diff(e)) - counts[1:].sum() / counts.sum()) < 1e-12


def test_jackknife_of_a_mean_is_the_standard_error():
    rng = np.random.default_rng(2)
    # units: (sum, count) with equal counts; the jackknife of a ratio of sums
    # with equal denominators is exactly std(unit means, ddof=1) / sqrt(n)
    means = rng.normal(3.0, 0.5, 7)
    units = [np.array([m * 100, 100.0]) for m in means]
    jk = fit.jackknife(units, lambda u: u[0] / u[1])
    assert jk == pytest.approx(np.std(means, ddof=1) / math.sqrt(7), rel=1e-12)
    assert math.isnan(fit.jackknife(units[:1], lambda u: u[0]))


def test_laws_from_exact_points():
    r = 1 / math.sqrt(2)
    rows = []
    for R in (0.75, 1.0, 1.25, 1.5, 2.0):
        x = R / r
        rows.append({"R": R, "r": r, "sigma_lsq": 1.6 * x, "sigma_lsq_err": 0.1,
                     "sigma_mle": 1.2 * x, "sigma_mle_err": 0.1,
                     "mean_rho": 1.3 * math.exp(0.7 * (x - 1)), "mean_rho_err": 0.05})
    laws = fit.fit_laws(rows)
    assert laws["k"] == pytest.approx(1.6, rel=1e-12)
    assert laws["k_mle"] == pytest.approx(1.2, rel=1e-12)
    assert laws["alpha_free"] == pytest.approx(0.7, rel=1e-10)
    assert laws["A"] == pytest.approx(1.3, rel=1e-10)
    # the error of k through the origin: 1 / sqrt(sum x^2 / err^2)
    xs = np.array([row["R"] / r for row in rows])
    assert laws["k_err"] == pytest.approx(0.1 / math.sqrt(np.sum(xs**2)), rel=1e-12)
    # without the prefactor 1.3 the line cannot pass: alpha is pulled, chi2 large
    assert laws["alpha"] != pytest.approx(0.7, abs=0.01)
    assert laws["alpha_chi2_dof"] > 1


def test_extrapolation_in_inverse_root_size():
    rows = [{"Lx": L, "ds_slope": 0.97 - 2.0 * L**-0.5, "ds_slope_err": 0.01}
            for L in (20.0, 40.0, 80.0, 160.0)]
    e = fit.extrapolate_ds(rows)
    assert e["ds_slope_inf"] == pytest.approx(0.97, rel=1e-10)
    assert e["ds_slope_L_coef"] == pytest.approx(-2.0, rel=1e-10)
    assert fit.extrapolate_ds(rows[:2]) == {}


def test_ds_slope_of_an_exact_power_law_density():
    edges = 10.0 ** (np.arange(-160, 41) / 10.0)
    # counts of a density ~ ds^-0.8 integrated over each bin
    counts = np.round(1e15 * (edges[1:] ** 0.2 - edges[:-1] ** 0.2))
    assert fit.ds_slope(counts, edges, 1e-6, 1e-1) == pytest.approx(0.8, abs=1e-3)


def test_the_tail_tests_count_the_overflow_as_censored_samples():
    # Avalanches of RHO_BINS or more are stored only as a count (the
    # overflow). Left out of the tail tests, a pure power law looked cut
    # off: at sigma = 1.7 and 24000 avalanches (about 49 in the overflow)
    # every ensemble was declared a truncated power law.
    for seed in range(4):
        rng = np.random.default_rng(100 + seed)
        counts, over = histogram(discrete_power_law(1.7, 1, 24000, rng))
        assert over > 20
        s = fit.pl_mle(counts, 1, over)[0]
        t = fit.compare_tail(counts, 1, s, over)
        assert t["p_tpl_pl"] > fit.P_DECIDE, (seed, t)
        assert t["tail_model"] == "power_law", (seed, t)
    # the KS distance: at sigma = 1.3 a share zeta(1.3, 4097) / zeta(1.3) =
    # 0.07 of the law lies beyond the histogram; normalised without it the
    # empirical CDF ends 0.07 above the model's. A sample of the law lies
    # within a few 1/sqrt(n) = 0.006 of it.
    rng = np.random.default_rng(7)
    counts, over = histogram(discrete_power_law(1.3, 1, 24000, rng, cap=10**7))
    share = special.zeta(1.3, RHO_BINS) / special.zeta(1.3, 1)
    assert abs(over / 24000 - share) < 0.01
    assert fit.pl_ks(counts, 1, 1.3, over) < 0.02
    assert fit.pl_ks(counts, 1, 1.3) > 0.06  # what the overflow's omission did
    rho_min, sig, ks = fit.choose_rho_min(counts, over)
    assert abs(sig - 1.3) < 0.05 and ks < 0.02


def test_a_censored_exponential_tail_keeps_its_rate():
    # geometric avalanches of mean 2000: a share (1 - p)^4096 = 0.129 of them
    # lies beyond the histogram. Their omission made lambda 1.45 times
    # too large; as censored samples the estimate is -ln(1 - p) = 5.0e-4.
    rng = np.random.default_rng(4)
    p = 0.0005
    counts, over = histogram(rng.geometric(p, 20000))
    assert abs(over / 20000 - (1 - p) ** (RHO_BINS - 1)) < 0.01
    t = fit.compare_tail(counts, 1, fit.pl_mle(counts, 1, over)[0], over)
    assert abs(t["exp_lambda"] / -math.log(1 - p) - 1) < 0.03, t
    assert t["tail_model"] == "exponential", t


@pytest.mark.parametrize("s, lam, rho_min", [(1.5, 1e-5, 3), (1.2, 1e-4, 1), (0.8, 1e-4, 1),
                                             (2.0, 0.3, 1), (2.5, 0.0, 2)])
def test_tpl_normalisation_equals_the_sum_of_all_its_terms(s, lam, rho_min):
    # NumPy sum of every term up to where e^{-lam (k - rho_min)} < e^{-60} (6e6
    # terms at lam = 1e-5), plus the zeta remainder, summed in chunks by fsum.
    # The former bound of the tail beyond 65536 terms by zeta(s, end)
    # e^{-lam (end - rho_min)} was off by 2.3e-3 at (1.5, 1e-5, 3), about 55
    # log-likelihood units for 24000 avalanches, by 1.6e-4 at (1.2, 1e-4, 1),
    # and left the tail out for s <= 1 (-7.3e-5 at (0.8, 1e-4, 1)).
    n = int(60 / lam) if lam > 0 else 10**7
    parts = [np.exp(-s * np.log(x) - lam * (x - rho_min)).sum()
             for x in (np.arange(a, min(a + 2**22, rho_min + n), dtype=float)
                       for a in range(rho_min, rho_min + n, 2**22))]
    end = rho_min + n
    total = math.fsum(parts) + (special.zeta(s, end) * math.exp(-lam * (end - rho_min))
                                if s > 1 else 0.0)
    assert fit._tpl_logZ(s, lam, rho_min) == pytest.approx(math.log(total), abs=1e-12)


def test_tpl_normalisation_diverges_without_cut_off_below_s_1():
    assert fit._tpl_logZ(1.0, 0.0, 1) == math.inf
    assert fit._tpl_logZ(0.5, 0.0, 3) == math.inf


@pytest.mark.parametrize("s, lam, rho_min", [
    (2.5, 0.01, 1),
    pytest.param(0.0, 0.5, 1, marks=pytest.mark.slow),
    pytest.param(1.5, 0.05, 3, marks=pytest.mark.slow),
    pytest.param(1.0, 0.3, 1, marks=pytest.mark.slow),
])
def test_the_truncated_power_law_fit_reaches_the_maximum_likelihood(s, lam, rho_min):
    # The fit used to stop where it started: L-BFGS-B's first step went to the
    # corner (s, lam) = (-2, 0) of its bounds, where the law has no
    # normalisation, and gave up. Reference: the likelihood in NumPy (the
    # normalisation summed to 2e5, beyond which every term here is below
    # e^-1000) maximised by a grid and Nelder-Mead from its best point.
    rng = np.random.default_rng(1)
    x = np.arange(1, 200000, dtype=float)
    w = x**-s * np.exp(-lam * x)
    counts, over = histogram(rng.choice(len(x), size=2000, p=w / w.sum()) + 1)
    assert over == 0
    k, c = fit._tail(counts, rho_min)
    xs = x[x >= rho_min]

    def L(p):
        lw = -p[0] * np.log(xs) - p[1] * (xs - rho_min)
        m = lw.max()
        return float(np.sum(c * (-p[0] * np.log(k) - p[1] * (k - rho_min)))
                     - c.sum() * (m + math.log(np.exp(lw - m).sum())))

    grid = [(a, b) for a in np.linspace(-1.0, 4.0, 26) for b in np.geomspace(1e-4, 2.0, 30)]
    start = max(grid, key=L)
    ref = optimize.minimize(lambda p: -L(p) if p[1] >= 0 else math.inf, start,
                            method="Nelder-Mead",
                            options={"xatol": 1e-9, "fatol": 1e-11, "maxiter": 4000})
    t = fit.compare_tail(counts, rho_min, fit.pl_mle(counts, rho_min)[0])
    got = L((t["tpl_sigma"], t["tpl_lambda"]))  # the reported parameters' likelihood
    assert got >= -ref.fun - 1e-3, (t["tpl_sigma"], t["tpl_lambda"], got, ref.x, -ref.fun)
    # the reported ratio is that of the reported parameters
    lam_e = t["exp_lambda"]
    L_exp = float(np.sum(c * ((math.log(-math.expm1(-lam_e))) - lam_e * (k - rho_min))))
    assert t["lr_tpl_exp"] == pytest.approx(got - L_exp, abs=1e-6)


def test_a_scene_without_an_error_is_named_where_the_laws_leave_it_out():
    # Two replicas with the same outflow sum give <rho> an error of exactly 0:
    # the weighted fits cannot use it, and the table used to drop it silently.
    r = 1 / math.sqrt(2)
    rows = [dict(R=R, r=r, mean_rho=m, mean_rho_err=e, sigma_lsq=3.0 - R, sigma_lsq_err=0.2,
                 sigma_mle=3.2 - R, sigma_mle_err=0.3)
            for R, m, e in ((1.0, 2.115, 0.0), (1.5, 4.0, 0.3), (2.0, 12.0, 2.0))]
    laws = fit.fit_laws(rows)
    assert laws["alpha_points"] == 2 and laws["k_points"] == 3
    notes = fit.law_notes({"scenes": {f"s00{i}": row for i, row in enumerate(rows)}})
    assert len(notes) == 1 and notes[0].startswith("s000: left out of alpha: no error"), notes
