"""What stopping at a target error does to <rho> and to its error bar.

Run on demand (not part of the tests)::

    python benchmarks/target_rule.py [--trials 2000] [--json docs/target_rule.json]

A run with ``--target-error`` stops a scene after the first complete round
of blocks whose jackknife error over replicas passes ``fit.target_reached``.
A rule that stops on an estimated error stops where the estimate came out
low, and in a heavy-tailed outflow a low error comes with a low mean. This
script measures both effects on synthetic scenes whose truth is known: every
replica draws ``--avalanches`` outflows a block, independently, from a
truncated power law ``P(rho) ~ rho^-2 exp(-rho/33)`` (``<rho>`` = 2.33,
about the outflow at ``R = 1``), for at most ``--blocks`` blocks. Replica
disorder is left out: where replicas settle at levels of their own
(docs/results.md, "Replicas settle apart") the error stops falling with
more blocks, and a target below it is not reached at all. For each
number of replicas ``m`` the target is ``0.2 / sqrt(m)`` (the error of about
three rounds). The errors are the project's own, ``fit.jackknife`` over
replicas of ``fit._mean_rho``, and two rules decide on them: ``factor 1``
stops as soon as the error is below the target (the rule before this
version), ``confidence`` once ``error * fit.target_factor(m)`` is below it
(the rule of ``fit.target_reached``, which also asks for
``job.TARGET_MIN_REPLICAS`` replicas; the 4-replica rows show why).

It prints, per rule and ``m``: the mean stop round, the bias of ``<rho>`` at
the stop (with its standard error over the trials), the true rms error of
the stopped ``<rho>`` against the target, the mean reported error against
that true error, and how often the reported error covers the truth (the
nominal value for ``m`` units is that of Student's t with ``m - 1`` degrees
of freedom, 0.61 for 4 units, 0.65 for 8, 0.67 for 16).
"""

import argparse
import math
import sys

import numpy as np
from bench_parts import write_json
from scipy import stats

from mpigran import fit
from mpigran.h5io import RHO_BINS

KMAX = 20000


def law(sigma, lam):
    """CDF and mean of ``rho^-sigma exp(-lam rho)`` on 1 ... KMAX."""
    k = np.arange(1, KMAX + 1)
    p = k ** (-sigma) * np.exp(-lam * k)
    p /= p.sum()
    return np.cumsum(p), float((k * p).sum())


def unit(rho_sum, avalanches):
    """An outflow unit (``fit.OUTFLOW_FIELDS``) holding only what ``_mean_rho`` reads."""
    u = np.zeros(RHO_BINS + 3, dtype=np.int64)
    u[RHO_BINS + 1] = rho_sum
    u[RHO_BINS + 2] = avalanches
    return u


def one_trial(rng, cdf, m, blocks, avalanches, target, factor):
    """Run one scene of ``m`` replicas to its stop; return (rounds, <rho>, error)."""
    sums = np.zeros(m, dtype=np.int64)
    for b in range(1, blocks + 1):
        for j in range(m):
            sums[j] += int((np.searchsorted(cdf, rng.random(avalanches)) + 1).sum())
        units = [unit(s, b * avalanches) for s in sums]
        e = fit.jackknife(units, fit._mean_rho)
        v = fit._mean_rho(np.sum(units, axis=0))
        if b == blocks or (math.isfinite(e) and e * factor < target):
            break
    return b, v, e


def scenes(args, m):
    """Every trial's (rounds, value, error) for one ``m``, per rule."""
    cdf, _ = law(2.0, 1 / 33)
    out = {}
    for rule, factor in (("factor 1", 1.0), ("confidence", fit.target_factor(m))):
        rng = np.random.default_rng([args.seed, m])
        out[rule] = (factor, np.array([
            one_trial(rng, cdf, m, args.blocks, args.avalanches, 0.2 / math.sqrt(m), factor)
            for _ in range(args.trials)]))
    return out


def summary(rows, m, target, truth):
    b, v, e = rows.T
    d = v - truth
    rms = float(np.sqrt(np.mean(d ** 2)))
    return {"m": m, "target": target, "rounds_mean": float(b.mean()),
            "bias_percent": float(100 * d.mean() / truth),
            "bias_percent_se": float(100 * d.std(ddof=1) / math.sqrt(len(d)) / truth),
            "rms_error": rms, "rms_over_target": rms / target,
            "reported_mean": float(e.mean()), "reported_over_rms": float(e.mean() / rms),
            "coverage": float(np.mean(np.abs(d) < e)),
            "coverage_nominal": float(2 * stats.t.cdf(1.0, m - 1) - 1)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=2000)
    p.add_argument("--blocks", type=int, default=40)
    p.add_argument("--avalanches", type=int, default=200)
    p.add_argument("--replicas", type=int, nargs="+", default=[4, 8, 16])
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json")
    args = p.parse_args(argv)
    given = sys.argv[1:] if argv is None else argv
    res = {"command": "python benchmarks/target_rule.py " + " ".join(given),
           "confidence": fit.TARGET_CONFIDENCE, "rows": []}
    _, truth = law(2.0, 1 / 33)
    res["true_mean_rho"] = truth
    print(f"<rho> = {truth:.4f}; {args.trials} trials of at most {args.blocks} blocks of "
          f"{args.avalanches} avalanches per replica")
    print(f"{'rule':>11} {'m':>3} {'factor':>6} {'rounds':>7} {'bias %':>14} "
          f"{'rms/target':>10} {'reported/rms':>12} {'coverage':>9} {'nominal':>7}")
    for m in args.replicas:
        target = 0.2 / math.sqrt(m)
        for rule, (factor, rows) in scenes(args, m).items():
            s = summary(rows, m, target, truth)
            s.update(rule=rule, factor=factor)
            res["rows"].append(s)
            print(f"{rule:>11} {m:>3} {factor:>6.3f} {s['rounds_mean']:>7.2f} "
                  f"{s['bias_percent']:>+7.2f} +- {s['bias_percent_se']:.2f} "
                  f"{s['rms_over_target']:>10.3f} {s['reported_over_rms']:>12.3f} "
                  f"{s['coverage']:>9.3f} {s['coverage_nominal']:>7.3f}", flush=True)
    if args.json:
        write_json(res, args.json)


if __name__ == "__main__":
    main()
