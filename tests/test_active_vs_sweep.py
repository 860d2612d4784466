"""The active set is the same dynamics as the paper's full sweep, in distribution.

MODEL.md ("Time and the avalanche"): visiting only the grains that can move,
in key order, must give, in distribution, what visiting all N grains in a
fresh random order gives. The two use different random streams, so they are
compared as distributions, never bit for bit. Deferring grains woken in the
middle of a step to the next step would cut the moves per avalanche by 30 to
50 %; both tiers below see far less than that.

Two tiers:

- fast (``test_naive_sweep_*``): the kernels' active set against a full
  sweep written in plain NumPy (``naive.sweep_avalanche``: its own trigger,
  moves and redeposition, nothing of the kernels but the starting pile), in
  a tiny bin;
- slow (``@pytest.mark.slow``, ``test_slow_*``): the kernels' active set
  against the kernels' full sweep (``Bin(sweep=True)``) in a small bin,
  sized to see a 5 % shift of the mean moves per avalanche and of ``<rho>``
  with 90 % power, with two-sample tests of P(rho) and of P(Δs).

Both are deterministic given their seeds; the design (the significance
levels below) keeps the chance that a correct implementation fails under
1 in 1000 runs of fresh seeds.

The design of both: replicas of one scene settle into different steady
states (in the slow tier's bin their mean moves per avalanche differ by 10
to 12 %, twice the error of a replica's mean over 300 avalanches; in the
fast tier's, P(rho = 1) differs by up to 0.1), so the comparison is
paired: from each
replica's steady state, clones run with the two schemes over the same
number of avalanches, each clone with its own stream. Under the hypothesis
that the schemes are one dynamics, every clone of a replica is a draw of
the same process from the same start, so a clone's mean has the same
distribution whatever its scheme, stationary or not, and however the
avalanches of a clone are correlated (they are, weakly: a large avalanche
is followed by smaller ones, lag-1 autocorrelation of the moves -0.13).
All errors come from the spread between replicas or between clones, never
from a count of avalanches taken as independent.
"""

import naive
import numpy as np
import pytest
from scipy import stats

from mpigran import Bin
from mpigran.bin import R_GRAIN, observe_edges

# -------------------------------------------------------------- statistics


def paired_t(active, sweep):
    """A paired t-test of the replicas' means of the two schemes.

    Parameters
    ----------
    active, sweep : ndarray, shape (n,)
        Per replica, the mean of a quantity under each scheme.

    Returns
    -------
    (float, float, float)
        The mean difference, its standard error from the spread of the
        ``n`` differences, and the two-sided p-value (t with ``n - 1``
        degrees of freedom).
    """
    d = np.asarray(active, dtype=float) - np.asarray(sweep, dtype=float)
    n = len(d)
    se = d.std(ddof=1) / np.sqrt(n)
    t = d.mean() / se
    return d.mean(), se, 2.0 * stats.t.sf(abs(t), n - 1)


def t_power(shift, se, n, alpha):
    """The power of the two-sided paired t-test of level ``alpha``.

    Parameters
    ----------
    shift : float
        A true difference of the means.
    se : float
        The standard error of the mean difference.
    n : int
        Replicas (pairs).
    alpha : float
        Significance level.

    Returns
    -------
    float
        The chance that the test rejects when the difference is ``shift``
        (noncentral t with ``n - 1`` degrees of freedom).
    """
    df = n - 1
    tc = stats.t.isf(0.5 * alpha, df)
    nc = abs(shift) / se
    # the far tail (a rejection of the wrong sign) is negligible here, and
    # scipy's noncentral t returns nan for it once it underflows
    far = stats.nct.cdf(-tc, df, nc)
    return float(stats.nct.sf(tc, df, nc) + (far if np.isfinite(far) else 0.0))


def paired_table_test(count_a, count_s):
    """Two-sample test of homogeneity of a 2 x K table pooled over replicas.

    The table is ``count_a.sum(0)`` against ``count_s.sum(0)``. Its cells
    are not independent draws: avalanches of one replica are correlated,
    the grains of one avalanche (for Δs) far more so, and the replicas'
    distributions differ. So the covariance of the difference of the two
    pooled distributions is taken from the replicas: each replica ``i``
    adds ``u_i = (a_i - p n_ai) / N_a - (s_i - p n_si) / N_s`` to it
    (``p`` the pooled distribution of both schemes, ``n_ai`` the replica's
    total, ``N_a`` the scheme's), the sum of the ``u_i`` is exactly
    ``p_a - p_s``, and the ``u_i`` are independent with mean zero under
    the hypothesis (each replica runs both schemes from one start, in the
    same proportion of avalanches). The test is Hotelling's one-sample T^2
    of the ``u_i`` (the last category dropped: the ``K`` components sum to
    0), the Wald form of the chi-square test of the table with the
    multinomial covariance replaced by the replicas' one, referred to
    ``F(K - 1, n - K + 1)``. Pearson's uncorrected X^2 of the pooled table
    is returned beside it, with the mean design effect (how much larger
    the real variance is than the multinomial one).

    Parameters
    ----------
    count_a, count_s : ndarray, shape (n, K)
        Counts per replica and category for each scheme.

    Returns
    -------
    dict
        ``p`` (the p-value of the T^2 test), ``T2``, ``df`` ((K - 1,
        n - K + 1)), ``X2`` (Pearson's, for comparison), ``deff`` (mean
        design effect), ``pa``, ``ps`` (the pooled distributions) and ``V``
        (the covariance of ``pa - ps`` in the first K - 1 categories).
    """
    a = np.asarray(count_a, dtype=float)
    s = np.asarray(count_s, dtype=float)
    n, K = a.shape
    Na, Ns = a.sum(), s.sum()
    pooled = (a.sum(0) + s.sum(0)) / (Na + Ns)
    u = ((a - np.outer(a.sum(1), pooled)) / Na - (s - np.outer(s.sum(1), pooled)) / Ns)[:, :-1]
    S = np.cov(u, rowvar=False, ddof=1).reshape(K - 1, K - 1)
    diff = u.sum(0)  # = pa - ps, first K - 1 categories
    T2 = float(n * (diff / n) @ np.linalg.solve(S, diff / n))  # n ubar' S^-1 ubar
    q = K - 1
    F = (n - q) / (q * (n - 1)) * T2
    p = float(stats.f.sf(F, q, n - q))
    table = np.vstack([a.sum(0), s.sum(0)])
    X2 = float(stats.chi2_contingency(table, correction=False)[0])
    P0 = (1.0 / Na + 1.0 / Ns) * (np.diag(pooled[:-1]) - np.outer(pooled[:-1], pooled[:-1]))
    V = n * S  # the covariance of pa - ps
    deff = float(np.trace(np.linalg.solve(P0, V)) / q)
    return dict(p=p, T2=T2, df=(q, n - q), X2=X2, deff=deff, pa=a.sum(0) / Na,
                ps=s.sum(0) / Ns, V=V)


def rho_categories(rho):
    """Counts of ``rho = 1, 2, 3, >= 4`` along the last axis of ``rho``."""
    rho = np.asarray(rho)
    return np.stack([(rho == 1).sum(-1), (rho == 2).sum(-1), (rho == 3).sum(-1),
                     (rho >= 4).sum(-1)], axis=-1)


def ds_groups(pooled, per_group=5, min_share=0.02):
    """Merge the Δs histogram's bins into groups for a chi-square test.

    Bins are first joined ``per_group`` at a time (``DS_EDGES`` has 10 a
    decade: half-decades). Then the end groups are merged inwards until
    each holds at least ``min_share`` of the pooled count (the sparse
    tails: a few rounding-level displacements below 1e-14, those of the
    order of ``eps`` to 1e-3, the few of several diameters), and every
    inner group below ``min_share`` is merged with the smaller of its two
    neighbours.

    Parameters
    ----------
    pooled : ndarray
        The pooled counts of both schemes, one per bin of ``DS_EDGES``.
    per_group : int
        Bins joined at first.
    min_share : float
        Smallest share of the pooled count a group may hold.

    Returns
    -------
    list of (int, int)
        Half-open ranges of bin indices, one per group, in order, covering
        every bin from the first non-empty one to the last.
    """
    nz = np.flatnonzero(pooled)
    lo, hi = nz[0], nz[-1] + 1
    groups = [[b, min(b + per_group, hi)] for b in range(lo - lo % per_group, hi, per_group)]
    groups[0][0] = lo
    total = pooled.sum()

    def share(g):
        return pooled[g[0]:g[1]].sum() / total

    while len(groups) > 1 and share(groups[0]) < min_share:
        first = groups.pop(0)
        groups[0][0] = first[0]
    while len(groups) > 1 and share(groups[-1]) < min_share:
        last = groups.pop()
        groups[-1][1] = last[1]
    i = 1
    while i < len(groups) - 1:
        if share(groups[i]) < min_share:
            j = i + 1 if share(groups[i + 1]) < share(groups[i - 1]) else i - 1
            a, b = sorted((i, j))
            groups[a:b + 1] = [[groups[a][0], groups[b][1]]]
        else:
            i += 1
    return [tuple(g) for g in groups]


def grouped(counts, groups):
    """Counts summed over each group of bins (last axis)."""
    return np.stack([counts[..., a:b].sum(-1) for a, b in groups], axis=-1)


# --------------------------------------------------------------- fast tier
#: the tiny bin: 30 grains, about 6 floor layers (a shallower pile runs out
#: of grains beside the hole, docs/limits.md); delta = 0.4 (a roll turns at
#: most 0.28 rad) keeps the avalanche to about 13 steps
FAST = dict(N=30, Lx=7.0, R=0.75, delta=0.4, eps=1e-6)
FAST_SEED = 20240
FAST_REPLICAS = 3
FAST_DISCARD = 100
#: naive avalanches per replica (about 18 ms each on one core)
FAST_AVALANCHES = 200
#: kernel clones per replica, each over FAST_AVALANCHES avalanches
FAST_CLONES = 24
#: two-sided level of each of the three comparisons: 3e-4 together, and with
#: the slow tier's 6e-4 below 1e-3 for the whole file
FAST_ALPHA = 1e-4
#: visits of a naive run checked against naive.propose: this share of the
#: moves, and this of the other visits
CHECK_MOVES = 0.01
CHECK_OTHERS = 0.002


@pytest.fixture(scope="module")
def fast_runs():
    """Per replica: the naive sweep's avalanches and the kernel clones'.

    Returns
    -------
    dict
        ``naive`` (replicas, avalanches, 3): rho, moves, steps of the plain
        NumPy full sweep; ``kernel`` (replicas, clones, avalanches, 3): the
        same of the kernels' active set; ``checks`` and ``mismatches`` of
        ``quick_propose`` against ``propose``.
    """
    g = FAST
    nv, kr = [], []
    checked = [0]
    mismatches = []
    pick = np.random.default_rng([FAST_SEED, 99])  # which visits to check

    def visit(x, y, n, out):
        moving = out[0] in ("fall", "roll", "out")
        if pick.random() >= (CHECK_MOVES if moving else CHECK_OTHERS):
            return
        checked[0] += 1
        ref = naive.propose(x, y, n, R_GRAIN, g["eps"], g["Lx"], g["R"], g["delta"])
        if (ref[0] != out[0] or abs(naive.min_image(ref[1] - out[1], g["Lx"])) > 1e-9
                or abs(ref[2] - out[2]) > 1e-9):
            mismatches.append((n, out, ref))

    for i in range(FAST_REPLICAS):
        b = Bin(**g, seed=[FAST_SEED, i]).deposit_pile()
        b.run(FAST_DISCARD)
        st = b.state()
        x, y = st["x"].copy(), st["y"].copy()
        rng = np.random.default_rng([FAST_SEED, i, 1])
        nv.append([naive.sweep_avalanche(x, y, rng, R_GRAIN, g["eps"], g["Lx"], g["R"],
                                         g["delta"], visit=visit)
                   for _ in range(FAST_AVALANCHES)])
        clones = []
        for j in range(FAST_CLONES):
            o = b.clone(seed=[FAST_SEED, i, 2, j]).run(FAST_AVALANCHES)
            assert not o.censored.any()
            clones.append(np.stack([o.rho, o.moves, o.steps], axis=-1))
        kr.append(clones)
    return dict(naive=np.array(nv), kernel=np.array(kr), checks=checked[0],
                mismatches=mismatches)


def test_naive_sweep_moves_as_reference(fast_runs):
    """The naive sweep's moves agree with ``naive.propose``, the move reference."""
    print(f"\n{fast_runs['checks']} visits checked, {len(fast_runs['mismatches'])} differ")
    assert fast_runs["checks"] >= 300
    assert fast_runs["mismatches"] == []


@pytest.mark.parametrize("name", ["mean rho", "mean moves", "P(rho = 1)"])
def test_naive_sweep_same_distribution(fast_runs, name):
    """Mean rho, mean moves per avalanche and P(rho = 1): naive sweep = active set.

    From each replica's steady state the naive sweep runs ``FAST_AVALANCHES``
    avalanches and ``FAST_CLONES`` kernel clones run as many each. Under
    the hypothesis, the naive run's statistic ``T_i`` and the clones'
    ``K_ij`` are draws of one distribution, so ``d_i = T_i - mean_j K_ij``
    has mean 0 and variance ``s_i^2 (1 + 1/FAST_CLONES)``, ``s_i`` the
    clones' spread (autocorrelation and non-stationarity included). The
    sum of the ``d_i`` over its error is referred to t with
    ``FAST_REPLICAS (FAST_CLONES - 1)`` degrees of freedom, at the two-sided
    level ``FAST_ALPHA = 1e-4`` (critical t 4.13; the three statistics
    together: 3e-4). With 600 naive avalanches (these seeds) the error of
    the mean moves is 2.6 % of it, of ``<rho>`` 2.1 %, of P(1) 0.019 (4.5 %
    of its 0.41): shifts of 14 %, 12 % and 0.10 are found with 90 % power
    (deferring woken grains: 30 to 50 % of the moves). The run costs about
    15 s on one core (600 naive avalanches of 18 to 24 ms, 14400 of the
    kernels, about 1000 checks against ``naive.propose``).
    """
    stat = {"mean rho": lambda a: a[..., 0].mean(-1),
            "mean moves": lambda a: a[..., 1].mean(-1),
            "P(rho = 1)": lambda a: (a[..., 0] == 1).mean(-1)}[name]
    t_i = stat(fast_runs["naive"])  # (replicas,)
    k_ij = stat(fast_runs["kernel"])  # (replicas, clones)
    J = k_ij.shape[1]
    d = t_i - k_ij.mean(1)
    var = k_ij.var(1, ddof=1) * (1.0 + 1.0 / J)
    se = np.sqrt(var.sum())
    z = d.sum() / se
    df = len(d) * (J - 1)
    p = 2.0 * stats.t.sf(abs(z), df)
    ref = k_ij.mean()
    print(f"\n{name}: naive sweep {t_i.mean():.4g}, active set {ref:.4g}, difference "
          f"{d.mean():+.3g} +- {se / len(d):.2g} ({d.mean() / ref:+.2%} +- "
          f"{se / len(d) / ref:.2%}), p = {p:.3g}")
    assert p > FAST_ALPHA
    # the comparison resolves the effect of deferring woken grains
    if name == "mean moves":
        assert (stats.t.isf(0.5 * FAST_ALPHA, df) + 1.3) * se / len(d) < 0.2 * ref


# --------------------------------------------------------------- slow tier
#: the small bin: N = 150 in Lx = 12 (18 floor layers), R = 1, delta = 0.1
SLOW = dict(N=150, Lx=12.0, R=1.0, delta=0.1, eps=1e-6)
SLOW_SEED = 31415
SLOW_REPLICAS = 64
#: the steady state: 2N avalanches thrown away, as the paper does
SLOW_DISCARD = 2 * SLOW["N"]
#: avalanches of each clone
SLOW_AVALANCHES = 300
#: active-set clones per replica (one sweep clone): the active set costs
#: 1.3 ms an avalanche, the sweep 7.9 ms, and with the discard (1.3 ms an
#: avalanche) three clones minimise the cost at a given error
SLOW_ACTIVE_CLONES = 3
#: two-sided level of each of the four tests: 6e-4 together (with the power
#: checks' 4e-5 and the fast tier's 3e-4, below 1e-3 for the whole file)
SLOW_ALPHA = 1.5e-4
#: the smallest shift of the means the tests must see with 90 % power
SHIFT = 0.05


@pytest.fixture(scope="module")
def slow_runs():
    """Per replica, the avalanches of the active clones and of the sweep clone.

    Returns
    -------
    dict
        ``a_rho``, ``a_moves``, ``a_attempts`` (replicas, clones,
        avalanches) and ``a_ds`` (replicas, clones, bins: the Δs histogram
        of each clone), and ``s_rho``, ``s_moves``, ``s_attempts``
        (replicas, avalanches), ``s_ds`` (replicas, bins) of the sweep.
    """
    names = ("rho", "moves", "attempts", "ds")
    out = {f"{s}_{q}": [] for s in "as" for q in names}

    def clone_run(b, seed, sweep):
        o = b.clone(seed=seed, sweep=sweep).run(SLOW_AVALANCHES, observe=("rho", "ds"))
        assert not o.censored.any()
        return o.rho, o.moves, o.attempts, o.ds_counts[0]

    for i in range(SLOW_REPLICAS):
        b = Bin(**SLOW, seed=[SLOW_SEED, i]).deposit_pile()
        b.run(SLOW_DISCARD)
        act = [clone_run(b, [SLOW_SEED, i, 1, j], False) for j in range(SLOW_ACTIVE_CLONES)]
        swp = clone_run(b, [SLOW_SEED, i, 2], True)
        for k, q in enumerate(names):
            out["a_" + q].append([c[k] for c in act])
            out["s_" + q].append(swp[k])
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.slow
@pytest.mark.timeout(3600)
@pytest.mark.parametrize("name", ["moves", "rho"])
def test_slow_same_mean(slow_runs, name):
    """Mean moves per avalanche and ``<rho>``: a paired t-test over replicas.

    Per replica ``i``: ``d_i`` = the mean of the quantity over the
    ``SLOW_ACTIVE_CLONES`` active clones' avalanches minus its mean over
    the sweep clone's (each ``SLOW_AVALANCHES`` long). The ``d_i`` are
    independent, with mean 0 under the hypothesis; their spread holds
    every source of error (between clones of one start, the avalanches'
    correlation, non-stationarity), while the replicas' different steady
    states cancel. Two-sided t-test with ``n - 1`` degrees of freedom at
    ``SLOW_ALPHA = 1.5e-4``.

    The power calculation, from a pilot run of the same design with other
    seeds (20 replicas): within a replica, moves per avalanche have SD
    2390 at a mean of 2470 (CV 0.97), rho SD 2.07 at 2.43 (CV 0.85); the
    mean of one clone (300 avalanches) spreads between clones of one start
    by 132 moves (5.3 % of the mean; 138 if the avalanches were
    independent) and 0.133 in rho (5.5 %); the replicas' means spread by
    295 moves (12 %) and 0.34 in rho (14 %), the part that the pairing
    removes. So ``sd(d_i) = 132 sqrt(1 + 1/3) = 152`` moves and 0.154 in
    rho, and a 5 % shift is 0.81 and 0.79 of it: noncentrality ``0.79
    sqrt(n)``. The two-sided t-test at ``alpha = 1.5e-4`` has 90 % power
    from ``n = 49`` on (noncentral t, 48 degrees of freedom, critical t
    4.12). ``SLOW_REPLICAS = 64`` gives 98.5 % at the pilot's spread,
    94.8 % if the true spread is 10 % larger and 88 % if 20 % larger. The
    test checks its own power: with the spread it measures, a 5 % shift
    must still be found with at least 70 % power, which a spread 38 %
    above the pilot's would fail (by chance, at the pilot's spread:
    P = 2e-5, a chi-square with 63 degrees of freedom).

    Cost on one core: 64 replicas of a discard (0.4 s), three active
    clones (1.2 s) and a sweep clone (2.4 s), about 4 minutes (245 s
    measured on a shared host).
    """
    a = slow_runs["a_" + name].astype(float)  # (n, clones, avalanches)
    s = slow_runs["s_" + name].astype(float)  # (n, avalanches)
    ma, ms = a.mean(axis=(1, 2)), s.mean(1)
    diff, se, p = paired_t(ma, ms)
    mean = ms.mean()
    n = len(ma)
    clone_sd = np.sqrt(a.mean(2).var(1, ddof=1).mean())
    power = t_power(SHIFT * mean, se, n, SLOW_ALPHA)
    print(f"\n{name}: active {ma.mean():.5g}, sweep {mean:.5g}, difference {diff:+.4g} +- "
          f"{se:.3g} ({diff / mean:+.2%} +- {se / mean:.2%}), p = {p:.3g}; replicas' means "
          f"spread {ms.std(ddof=1) / mean:.1%}, a clone's mean {clone_sd / mean:.1%}; power "
          f"at a {SHIFT:.0%} shift {power:.3f}")
    assert p > SLOW_ALPHA
    assert power >= 0.7


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_slow_same_rho_distribution(slow_runs):
    """P(rho) for rho = 1, 2, 3, >= 4: a chi-square test of the 2 x 4 table.

    Counts pooled over replicas (57600 avalanches of the active set, 19200
    of the sweep); the covariance from the replicas (``paired_table_test``:
    Hotelling's T^2 of the replicas' contributions, F(3, 61)), so the
    correlation of successive avalanches and the replicas' different
    distributions are accounted for (the pilot's design effect is 1.02:
    the avalanches' rho are nearly independent, and the plain X^2 would
    do). Level ``SLOW_ALPHA = 1.5e-4``. Power, from the pilot's
    covariance scaled to 64 replicas (noncentrality 37.0 needed for 90 %):
    a shift of P(1) by 0.021 (4.9 % of its 0.43), the other categories
    scaled to match, or of P(>= 4) by 0.020 (11 % of its 0.19).
    """
    res = paired_table_test(rho_categories(slow_runs["a_rho"]).sum(1),
                            rho_categories(slow_runs["s_rho"]))
    print(f"\nP(rho = 1, 2, 3, >= 4): active {np.round(res['pa'], 4)}, sweep "
          f"{np.round(res['ps'], 4)}; T^2 = {res['T2']:.3g}, F{res['df']}, p = {res['p']:.3g} "
          f"(Pearson X^2 = {res['X2']:.3g} on 3 df, design effect {res['deff']:.2f})")
    assert res["p"] > SLOW_ALPHA


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_slow_same_ds_distribution(slow_runs):
    """P(Δs) of the grains that moved: a chi-square test of the binned counts.

    The Δs histogram (``Bin.run(n, observe=("rho", "ds")).ds_counts[0]``,
    zeros left out: the shape of P(Δs) of the grains that moved, whose
    slope the paper fits), in half-decade groups, the sparse tails merged
    (``ds_groups``: every group holds at least 2 % of the pooled count).
    The pilot's groups, 7 of them (F(6, 58) here): below 3.2e-3 (3.7 % of
    the grains that moved), half-decades up to 1 and everything above 1
    (22 %). A grain count is far from a multinomial draw (one avalanche
    moves hundreds of grains together: the design effect is 13 in the
    pilot and 24 with these seeds, where Pearson's X^2 is 110 on 6 degrees
    of freedom: the plain test would reject a correct kernel), so the
    covariance comes
    from the replicas (``paired_table_test``), at level ``SLOW_ALPHA =
    1.5e-4``. Power, from the pilot's covariance scaled to 64 replicas
    (noncentrality 45.8 needed for 90 %): a change of the slope of
    log P(Δs) against log Δs by 0.015 (P(Δs) multiplied by Δs^0.015,
    renormalised).
    """
    pooled = slow_runs["a_ds"].sum(axis=(0, 1)) + slow_runs["s_ds"].sum(0)
    groups = ds_groups(pooled)
    res = paired_table_test(grouped(slow_runs["a_ds"].sum(1), groups),
                            grouped(slow_runs["s_ds"], groups))
    edges = observe_edges()
    print(f"\nΔs groups from {[f'{edges[a]:.3g}' for a, _ in groups]} up; active "
          f"{np.round(res['pa'], 4)}, sweep {np.round(res['ps'], 4)}; T^2 = {res['T2']:.3g}, "
          f"F{res['df']}, p = {res['p']:.3g} (Pearson X^2 = {res['X2']:.3g}, design effect "
          f"{res['deff']:.1f})")
    assert 5 <= len(groups) <= 10
    assert res["p"] > SLOW_ALPHA


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_slow_active_set_visits_fewer_grains(slow_runs):
    """The point of the active set: it visits fewer grains than the sweep.

    The sweep visits all N grains in every step; the active set only those
    that may move. In this small bin the ratio is 0.46 (3388 against 7314
    visits an avalanche); it falls as N grows, since the sweep's visits
    grow with N and the active set's do not.
    """
    a, s = slow_runs["a_attempts"].mean(), slow_runs["s_attempts"].mean()
    print(f"\nvisits per avalanche: active set {a:.4g}, sweep {s:.4g}")
    assert a < 0.6 * s
