"""Ensemble diagnostics: steady state, replica scatter, and how many bins a
number needs (``mpigran diagnose``).

Replicas of one scene can settle into different steady states (``docs/
results.md``). For every outflow scene with a hole and every observable
(``<rho>``, ``P(1)``, ``sigma_lsq``) this module splits the scatter of the
replicas' values into the part their own blocks explain and the part they
do not, computes the Gelman-Rubin potential scale reduction over replicas,
tests every replica (and the replicas together) for a drift between their
early and late blocks, and says how many replicas, of how many avalanches,
a requested standard error needs.

Notation (per scene and observable): ``m`` replicas with ``n`` finished
blocks each (the smallest count; a replica's later blocks are left out so
that every replica enters alike), ``A`` avalanches per replica in those
blocks; ``theta_j`` the value of replica ``j`` (its blocks summed) and
``v_j`` its own variance, the jackknife over its blocks.

- within ``W = mean_j v_j``: the variance of one replica's value that its
  blocks explain (shrinks as ``1/A``).
- between ``B = var_j theta_j`` (ddof 1): the observed scatter of the
  replicas; ``sigma_b^2 = max(0, B - W)`` the part of it that does not
  shrink with longer runs (different steady states).
- ``R_hat = sqrt((n - 1)/n + B / (n W))``: the potential scale reduction
  of Gelman et al., Bayesian Data Analysis (3rd ed., sec. 11.4), without
  the split of each chain, with the blocks as draws (``n W`` is the mean
  variance of a replica's blocks, ``B`` the variance of the replica means).
  Gelman and Rubin (1992) multiply ``B/n`` by ``1 + 1/m``, which adds
  ``B / (m n W)`` under the root. 1 when the replicas agree within their
  own scatter.
- the standard error of the ensemble value ``sqrt(B / m)``; with ``m'``
  replicas of ``A'`` avalanches it becomes ``sqrt((sigma_b^2 + W A / A')
  / m')``, so a target error ``e`` needs ``m' >= (sigma_b^2 + W A / A') /
  e^2`` replicas, and never fewer than ``sigma_b^2 / e^2`` however long
  they run.
- drift: the difference of a replica's value over its late and its early
  half of blocks (``n // 2`` each, the middle block of an odd ``n`` left
  out), over the error of that difference from the two halves' jackknife
  errors, is ``z_j`` (Student's t with Welch-Satterthwaite degrees of
  freedom); the replicas' mean difference over its standard error across
  replicas is the pooled ``z`` (t with ``m - 1``). Two-sided p-values; a
  replica fails at ``p < 0.01 / m`` (Bonferroni), the pool at ``p < 0.01``.
"""

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from .fit import jackknife, lsq_range_default, sigma_lsq

#: R_hat above this says the replicas disagree beyond their own scatter
#: (Gelman et al., Bayesian Data Analysis, 3rd ed., sec. 11.4)
RHAT_WARN = 1.1
#: a drift test fails at a two-sided p below this (per replica: divided by
#: the number of replicas, Bonferroni)
P_DRIFT = 0.01
#: blocks a replica needs for the drift test (two in each half)
MIN_DRIFT_BLOCKS = 4


@dataclass
class Diagnosis:
    """The diagnostics of one observable of one scene (see the module)."""

    scene: str
    observable: str
    replicas: int
    blocks: int
    avalanches_per_replica: int
    skip: int = 0
    discard: int = 0
    value: float = float("nan")
    se: float = float("nan")
    within: float = float("nan")
    between: float = float("nan")
    sigma_b2: float = float("nan")
    rhat: float = float("nan")
    drift_z: list = field(default_factory=list)
    drift_pooled_z: float = float("nan")
    drift_pooled_p: float = float("nan")
    drifting: list = field(default_factory=list)
    target_error: float | None = None
    replicas_needed: int | None = None
    replicas_needed_min: int | None = None
    avalanches_needed: int | None = None
    warnings: list = field(default_factory=list)

    def as_dict(self):
        """Plain numbers (JSON); NaN as ``None``."""
        return {k: _none(v) for k, v in asdict(self).items()}


def _none(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, list):
        return [_none(x) for x in v]
    return v


def p_two_sided(z, nu):
    """Two-sided p-value of ``z`` under Student's t with ``nu`` degrees of
    freedom (the errors come from few blocks or replicas)."""
    from scipy.stats import t

    return float(2.0 * t.sf(abs(z), nu))


def components(theta, v, n):
    """Variance components and R_hat of replica values.

    Parameters
    ----------
    theta : array_like, shape (m,)
        The replicas' values.
    v : array_like, shape (m,)
        Each value's own variance (from its blocks).
    n : int
        Blocks per replica.

    Returns
    -------
    dict
        ``within``, ``between``, ``sigma_b2``, ``rhat``, ``se`` (module
        docstring); NaN where ``m < 2`` or ``within`` is not positive.
    """
    theta = np.asarray(theta, dtype=float)
    v = np.asarray(v, dtype=float)
    m = len(theta)
    nan = float("nan")
    if m < 2 or not np.all(np.isfinite(theta)):
        return {"within": nan, "between": nan, "sigma_b2": nan, "rhat": nan, "se": nan}
    B = float(np.var(theta, ddof=1))
    W = float(np.mean(v)) if np.all(np.isfinite(v)) else nan
    rhat = math.sqrt((n - 1) / n + B / (n * W)) if W > 0 else nan
    return {"within": W, "between": B, "sigma_b2": max(0.0, B - W) if W == W else nan,
            "rhat": rhat, "se": math.sqrt(B / m)}


def needed(sigma_b2, within, m, A, e):
    """Replicas and avalanches a standard error ``e`` needs.

    Returns
    -------
    (int, int, int or None)
        Replicas of ``A`` avalanches each; replicas however long they run
        (at least 1); avalanches per replica with ``m`` replicas (None if
        ``m`` replicas cannot reach ``e``: ``sigma_b2 / m >= e^2``).
    """
    e2 = e * e
    m_now = max(1, math.ceil((sigma_b2 + within) / e2))
    m_min = max(1, math.ceil(sigma_b2 / e2))
    spare = m * e2 - sigma_b2
    a_need = math.ceil(within * A / spare) if spare > 0 else None
    return m_now, m_min, a_need


def drift(early, late, h):
    """``z`` of the difference late - early of two values with errors, each
    from ``h`` blocks, and its Welch-Satterthwaite degrees of freedom.

    Parameters
    ----------
    early, late : (float, float)
        Value and standard error of each half.
    h : int
        Blocks in each half.
    """
    d = late[0] - early[0]
    a, b = early[1] ** 2, late[1] ** 2
    if not a + b > 0:
        return float("nan"), float("nan")
    return d / math.sqrt(a + b), (a + b) ** 2 * (h - 1) / (a * a + b * b)


def _ratio(u):
    """``u[0] / u[1]`` of a summed unit (NaN if ``u[1]`` is 0)."""
    return u[0] / u[1] if u[1] > 0 else float("nan")


def observables(scene, skip=0):
    """The observables of an outflow scene.

    Parameters
    ----------
    scene : h5io.SceneData
    skip : int
        Blocks left out at the start of every replica (a longer discard,
        after the fact).

    Returns
    -------
    n : int
        Blocks per replica: the fewest finished blocks of any replica with
        more than ``skip``, less ``skip``.
    reps : list of int
        The replicas used.
    obs : dict
        name -> (units, statistic): ``units[i]`` is an int64 array
        ``[block, ...]`` of the ``n`` blocks after ``skip`` of replica
        ``reps[i]``, and the statistic maps a sum of such rows to the
        observable.
    """
    done = scene.done[scene.done > skip]
    end = int(done.min()) if len(done) else 0
    reps = [j for j in range(scene.replicas) if end and scene.done[j] >= end]
    n = end - skip if end else 0
    b = scene.blocks

    def units(*cols):
        return [np.stack([np.asarray(c[j, skip:end], dtype=np.int64) for c in cols], axis=-1)
                for j in reps]

    out = {"mean_rho": (units(b["rho_sum"], b["avalanches"]), _ratio),
           "P1": (units(b["rho"][..., 1], b["avalanches"]), _ratio)}
    if scene.params["R"] > 0 and n:
        total = scene.total("rho")
        if total.sum() > 0:
            lo, hi = lsq_range_default(
                total, mean=scene.total("rho_sum") / scene.total("avalanches"))
            out["sigma"] = ([np.asarray(b["rho"][j, skip:end], dtype=np.int64) for j in reps],
                            lambda u: sigma_lsq(u, lo, hi))
    return n, reps, out


def _value_err(blocks, stat):
    """Value of ``stat`` over summed blocks and its jackknife error."""
    return stat(np.sum(blocks, axis=0)), jackknife(blocks, stat)


def diagnose_scene(scene, target_error=None, skip=0, only=None):
    """The diagnostics of every observable of one outflow scene.

    Parameters
    ----------
    scene : h5io.SceneData
        With ``rho`` observed.
    target_error : float, optional
        A standard error to plan for.
    skip : int
        Blocks left out at the start of every replica.
    only : str, optional
        Diagnose this observable alone.

    Returns
    -------
    list of Diagnosis
    """
    n, reps, obs = observables(scene, skip)
    # the discard in effect: the job's, and the blocks left out
    discard = scene.discard + (int(scene.blocks["avalanches"][reps[0], :skip].sum())
                               if reps else 0)
    rho_units = obs["mean_rho"][0]  # per replica [block, (rho_sum, avalanches)]
    A = int(rho_units[0][:, 1].sum()) if rho_units else 0  # equal blocks in every replica
    out = []
    for name, (units, stat) in obs.items():
        if only is not None and name != only:
            continue
        m = len(units)
        d = Diagnosis(scene.name, name, m, n, A, skip=skip, discard=discard,
                      target_error=target_error)
        out.append(d)
        if m == 0:
            d.warnings.append("no finished block yet")
            continue
        ve = [_value_err(u, stat) for u in units]
        theta = [t for t, _ in ve]
        v = [e * e for _, e in ve]
        d.value = stat(np.sum([u.sum(axis=0) for u in units], axis=0))
        for k, x in components(theta, v, n).items():
            setattr(d, k, x)
        if m < 2:
            d.se = math.sqrt(v[0])
            d.warnings.append("one replica: no between-replica variance, no R_hat; the "
                              "error comes from its blocks alone and cannot show a spread of "
                              "steady states")
        elif d.rhat > RHAT_WARN:
            d.warnings.append(
                f"R_hat = {d.rhat:.2f} > {RHAT_WARN}: the replicas disagree beyond their "
                f"own scatter (between-replica share of the variance of one replica's "
                f"value {d.sigma_b2 / d.between:.0%}); each is one draw from a spread of "
                "steady states, so quote the error across replicas and add replicas, "
                "not avalanches")
        elif n < 2:
            d.warnings.append("one block per replica: no within-replica variance, so no "
                              "R_hat (needs 2 blocks)")
        elif not d.value == d.value:
            d.warnings.append("too few avalanches for this number")
        elif not d.rhat == d.rhat:
            d.warnings.append("R_hat undefined (no scatter within the replicas)")
        if n >= MIN_DRIFT_BLOCKS:
            h = n // 2
            pairs = [(_value_err(u[:h], stat), _value_err(u[n - h:], stat)) for u in units]
            tests = [drift(a, b, h) for a, b in pairs]
            d.drift_z = [z for z, _ in tests]
            diffs = np.array([b[0] - a[0] for a, b in pairs])
            if m >= 2 and np.all(np.isfinite(diffs)):
                s = float(np.std(diffs, ddof=1)) / math.sqrt(m)
                if s > 0:
                    d.drift_pooled_z = float(diffs.mean() / s)
                    d.drift_pooled_p = p_two_sided(d.drift_pooled_z, m - 1)
            cut = P_DRIFT / m
            d.drifting = [reps[i] for i, (z, nu) in enumerate(tests)
                          if z == z and p_two_sided(z, nu) < cut]
            if d.drifting:
                d.warnings.append(
                    f"replica(s) {', '.join(map(str, d.drifting))} drift between their early "
                    f"and late blocks (p < {cut:.2g} each): not stationary after discard "
                    f"{discard}; discard more")
            if d.drift_pooled_p == d.drift_pooled_p and d.drift_pooled_p < P_DRIFT:
                d.warnings.append(
                    f"the replicas drift together (pooled z = {d.drift_pooled_z:.1f}, p = "
                    f"{d.drift_pooled_p:.2g}): the transient outlasts discard "
                    f"{discard}; discard more")
        else:
            d.warnings.append(f"{n} blocks per replica: no drift test (needs "
                              f"{MIN_DRIFT_BLOCKS})")
        if target_error is not None and m >= 2 and d.within == d.within:
            d.replicas_needed, d.replicas_needed_min, d.avalanches_needed = needed(
                d.sigma_b2, d.within, m, A, target_error)
    return out


def outflow_scenes(data):
    """The scenes with a hole that observe ``rho`` (with ``R = 0`` every
    avalanche has ``rho = 1``: there is nothing to diagnose)."""
    return [sc for sc in data.scenes if "rho" in sc.observe and sc.params["R"] > 0]


def diagnose(data, target_error=None, skip=0):
    """Diagnostics of every outflow scene of a file (``h5io.RunData``)."""
    out = []
    for sc in outflow_scenes(data):
        out += diagnose_scene(sc, target_error, skip)
    return out


def discard_scan(scene, observable="mean_rho"):
    """The drift tests of ``observable`` with 0, 1, 2, ... blocks left out.

    Returns
    -------
    list of dict
        Per ``skip`` (while at least ``MIN_DRIFT_BLOCKS`` remain): ``skip``,
        ``discard`` (avalanches before the blocks used), ``pooled_z``,
        ``pooled_p``, ``drifting`` (replicas failing), ``passes`` (neither
        test fails).
    """
    rows = []
    skip = 0
    while True:
        ds = diagnose_scene(scene, skip=skip, only=observable)
        if not ds or ds[0].blocks < MIN_DRIFT_BLOCKS:
            return rows
        d = ds[0]
        ok = not d.drifting and not (d.drift_pooled_p < P_DRIFT)
        rows.append({"skip": skip, "discard": d.discard, "pooled_z": d.drift_pooled_z,
                     "pooled_p": d.drift_pooled_p, "drifting": d.drifting, "passes": ok})
        skip += 1


def scan_text(data, observable="mean_rho"):
    """``mpigran diagnose --scan-discard``: the drift tests against the
    discard, per scene, and the shortest discard after which every later one
    passes."""
    lines = []
    for sc in outflow_scenes(data):
        rows = discard_scan(sc, observable)
        lines.append(f"{sc.name} (R = {sc.params['R']:g}), {observable}: drift tests against "
                     "the discard (blocks left out at the start of every replica)")
        lines.append(f"  {'skip':>4} {'discard':>8} {'pooled z':>8} {'pooled p':>9} "
                     f"{'drifting':>8} {'passes':>6}")
        for r in rows:
            lines.append(f"  {r['skip']:>4d} {r['discard']:>8d} {_g(r['pooled_z'], 3):>8} "
                         f"{_g(r['pooled_p'], 2):>9} {len(r['drifting']):>8d} "
                         f"{'yes' if r['passes'] else 'no':>6}")
        first = next((r for i, r in enumerate(rows) if all(q["passes"] for q in rows[i:])),
                     None)
        if not rows:
            lines.append(f"  no drift test: fewer than {MIN_DRIFT_BLOCKS} blocks per replica")
        else:
            lines.append("  stationary from discard " + (str(first["discard"]) if first else
                                                         "- (no tested discard passes)"))
    return "\n".join(lines)


def _g(v, nd=4):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}g}"


def text(diags):
    """What ``mpigran diagnose`` prints."""
    lines = [f"{'scene':<22} {'obs':<8} {'rep':>4} {'blk':>4} {'value':>9} {'se':>9} "
             f"{'within':>9} {'between':>9} {'sigma_b2':>9} {'R_hat':>6} {'drift z':>7} "
             f"{'drifting':>8} {'need':>6} {'need_min':>8} {'aval_need':>9}"]
    for d in diags:
        lines.append(
            f"{d.scene:<22} {d.observable:<8} {d.replicas:>4d} {d.blocks:>4d} "
            f"{_g(d.value):>9} {_g(d.se, 2):>9} {_g(d.within, 3):>9} {_g(d.between, 3):>9} "
            f"{_g(d.sigma_b2, 3):>9} {_g(d.rhat, 3):>6} {_g(d.drift_pooled_z, 2):>7} "
            f"{len(d.drifting):>8d} {_g(d.replicas_needed):>6} {_g(d.replicas_needed_min):>8} "
            f"{_g(d.avalanches_needed, 6):>9}")
    warn = [f"{d.scene} {d.observable}: {w}" for d in diags for w in d.warnings]
    if warn:
        lines += ["", "warnings:"] + [f"  {w}" for w in warn]
    if diags and diags[0].target_error is not None:
        lines.append(f"for a standard error of {diags[0].target_error:g}: need = replicas "
                     "of the present length; need_min = replicas however long they run; "
                     "aval_need = avalanches per replica with the present replicas ('-': "
                     "they cannot reach it)")
    return "\n".join(lines)


def running_means(scene):
    """The running mean outflow of every replica, at the ends of its blocks.

    Returns
    -------
    list of (int, ndarray, ndarray)
        Per replica with finished blocks: its index, the avalanches measured
        by the end of each finished block, and ``<rho>`` over them.
    """
    out = []
    for j in range(scene.replicas):
        n = int(scene.done[j])
        if n == 0:
            continue
        av = np.cumsum(scene.blocks["avalanches"][j, :n])
        out.append((j, av, np.cumsum(scene.blocks["rho_sum"][j, :n]) / av))
    return out


#: the window near the hole of ``replica_table``'s packing: centres within
#: ``R + HOLE_WINDOW_X`` of ``x_h`` horizontally and below ``HOLE_WINDOW_Y``
#: (in units of ``r``)
HOLE_WINDOW_X = 4.0
HOLE_WINDOW_Y = 8.0


def _from_hole(x, Lx):
    """Horizontal offsets of centres ``x`` from the hole's centre ``Lx/2``,
    minimum images in ``[-Lx/2, Lx/2)``."""
    return np.asarray(x, dtype=float) % Lx - 0.5 * Lx


def floor_gap(x, y, Lx, R, r, eps):
    """Free width between the innermost floor grains beyond the trigger's
    reach on either side of the hole: ``d_left + d_right - 2r`` with
    ``d`` the smallest ``|x - x_h| > R + 2r`` of a grain with ``y - r <=
    eps`` on that side (NaN if a side has none)."""
    dx = _from_hole(x, Lx)
    floor = np.asarray(y) - r <= eps
    d = []
    for side in (-1.0, 1.0):
        v = dx[floor] * side
        v = v[v > R + 2.0 * r]
        if len(v) == 0:
            return float("nan")
        d.append(float(v.min()))
    return d[0] + d[1] - 2.0 * r


def replica_table(scene):
    """What differs between the replicas of a scene, beside their outflow.

    Per replica with finished blocks: ``mean_rho`` and ``P1`` over its
    blocks; ``never_moved``, the share of grains that have not moved since
    the initial pile (the paper's undisturbed cone; final state);
    ``never_moved_hole``, the same share among the grains of the window near
    the hole (``|x - x_h| < R + 4r``, ``y < 8r``; final state);
    ``floor_gap``, the free width between the innermost grains resting on
    the floor beyond the trigger's reach (``|x - x_h| > R + 2r``) on the two
    sides of the hole: such grains are stable for ever (they rest on the
    floor and are never a trigger's candidate), so this aperture can only
    shrink, when a grain comes to rest in a floor gap beyond that reach
    (final state); and, from
    the snapshots at block ends where the scene takes them, ``floor_gap_first``
    (the same at the end of the first block), the mean centre
    height ``mean_y`` (about half the pile's height) and ``packing_hole``,
    the grains' area ``pi r^2`` per area of that window (averaged over the
    snapshots).

    Returns
    -------
    list of dict
    """
    p = scene.params
    r, Lx, R = p["r"], p["Lx"], p["R"]
    wx, wy = R + HOLE_WINDOW_X * r, HOLE_WINDOW_Y * r

    def window(x, y):
        return (np.abs(_from_hole(x, Lx)) < wx) & (y < wy)

    rows = []
    b = scene.blocks
    for j in range(scene.replicas):
        n = int(scene.done[j])
        if n == 0:
            continue
        av = int(b["avalanches"][j, :n].sum())
        row = {"replica": j, "blocks": n, "mean_rho": int(b["rho_sum"][j, :n].sum()) / av,
               "P1": int(b["rho"][j, :n, 1].sum()) / av}
        st = scene.state
        if st and st["have"][j]:
            moved = np.asarray(st["moved"][j], dtype=bool)
            x, y = np.asarray(st["x"][j]), np.asarray(st["y"][j])
            row["never_moved"] = float(1.0 - moved.mean())
            w = window(x, y)
            row["never_moved_hole"] = float(1.0 - moved[w].mean()) if w.any() else float("nan")
            row["floor_gap"] = floor_gap(x, y, Lx, R, r, p["eps"])
        if scene.snapshots is not None:
            xs, ys = scene.snapshots["x"][j, :n], scene.snapshots["y"][j, :n]
            row["floor_gap_first"] = floor_gap(xs[0], ys[0], Lx, R, r, p["eps"])
            row["mean_y"] = float(np.mean(ys))
            counts = [window(x, y).sum() for x, y in zip(xs, ys, strict=True)]
            row["packing_hole"] = float(np.mean(counts) * np.pi * r * r / (2 * wx * wy))
        rows.append(row)
    return rows


def correlations(rows, against="mean_rho"):
    """Pearson correlation of ``against`` with every other number of
    ``replica_table`` rows across replicas, and its two-sided p-value.

    Returns
    -------
    dict
        name -> (r, p); NaN with fewer than 3 replicas or no scatter.
    """
    from scipy.stats import pearsonr

    out = {}
    keys = [k for k in (rows[0] if rows else {}) if k not in ("replica", "blocks", against)]
    a = np.array([row[against] for row in rows], dtype=float)
    for k in keys:
        v = np.array([row.get(k, np.nan) for row in rows], dtype=float)
        ok = np.isfinite(a) & np.isfinite(v)
        if ok.sum() < 3 or np.ptp(v[ok]) == 0 or np.ptp(a[ok]) == 0:
            out[k] = (float("nan"), float("nan"))
            continue
        res = pearsonr(a[ok], v[ok])
        out[k] = (float(res.statistic), float(res.pvalue))
    return out


def replica_text(data):
    """``mpigran diagnose --replicas``: per scene, every replica's numbers
    and their correlation with its mean outflow."""
    lines = []
    for sc in outflow_scenes(data):
        rows = replica_table(sc)
        if not rows:
            continue
        keys = [k for k in rows[0] if k != "replica"]
        lines.append(f"{sc.name} (R = {sc.params['R']:g}, discard {sc.discard}):")
        lines.append("  " + f"{'replica':>7} " + " ".join(f"{k:>16}" for k in keys))
        for row in rows:
            lines.append("  " + f"{row['replica']:>7d} " + " ".join(
                f"{_g(row.get(k), 5):>16}" for k in keys))
        cor = correlations(rows)
        lines.append("  correlation with mean_rho across replicas (Pearson r, p): " + ", ".join(
            f"{k} {_g(c, 2)} ({_g(pv, 2)})" for k, (c, pv) in cor.items()))
    return "\n".join(lines)
