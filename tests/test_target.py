"""``--target-error``: a scene stops at the first complete round of blocks
whose jackknife error is below the target with 84 % confidence
(``fit.target_reached``), on any number of ranks."""

import math
from dataclasses import replace

import numpy as np
import pytest
from helpers import mpigran

from mpigran import fit
from mpigran.h5io import TIMING_FIELDS, load

JOB = """
[run]
seed = 7
replicas = 8
blocks = 8
[scene]
delta = 0.1  # the suite's speed; the default is smaller (docs/accuracy.md)
N = 150
Lx = 12.0
discard = 100
measure = 800
observe = ["rho"]
[sweep]
R = [0.0, 1.0, 1.5]
"""
#: reached by R = 1 in round 4 of seed 7's run (the 84 % bound of its
#: error: 0.279, 0.317, 0.287, 0.260, then below), never by R = 1.5 (1.98
#: and more). Why this number: it lies between round 4's bound and the
#: lowest of rounds 1 to 3 (0.260 < 0.27 < 0.279), so that a scene stops
#: after rounds that did not (the checks of the earlier rounds are not
#: empty) and before its last (blocks are left unrun, which the merge and
#: `info` tests need). A number of this job's trajectory, not a property:
#: any change to the kernels' random stream or moves (or to delta, the job,
#: fit.jackknife or fit.target_factor) changes the outflows and with them the
#: bounds. Re-derive by running JOB without a target (`mpigran run t.toml -o
#: t.h5`) and printing, for each scene with a hole and k = 1..8,
#:     _, e, m = fit.main_number(_truncated(sc, k), "mean_rho")
#:     e * fit.target_factor(m)
#: then take a value below the lowest bound of rounds 1 to k - 1 and above
#: round k's, for some k from 2 to 7.
TARGET = 0.27


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The job run with the target in one process: (folder, job, {1: file})."""
    tmp = tmp_path_factory.mktemp("target")
    job = tmp / "t.toml"
    job.write_text(JOB)
    out = {1: tmp / "r1.h5"}
    r = mpigran("run", job, "-o", out[1], "--target-error", TARGET, "--quiet")
    assert r.returncode == 0, r.stderr
    return tmp, job, out


@pytest.fixture(scope="module")
def two_ranks(runs):
    """The same run on two ranks (``mpiexec -n 2``)."""
    tmp, job, _ = runs
    out = tmp / "r2.h5"
    r = mpigran("run", job, "-o", out, "--target-error", TARGET, "--quiet", ranks=2)
    assert r.returncode == 0, r.stderr
    return out


def _truncated(sc, b):
    return replace(sc, done=np.minimum(sc.done, b))


@pytest.mark.slow
def test_scene_stops_at_the_first_round_below_the_target(runs):
    _, _, out = runs
    d = load(out[1])
    assert d.target_error == TARGET and d.target == "mean_rho" and d.status == "complete"
    no_hole, hole, big = d.scenes
    # the scene without a hole has no mean outflow to aim at: it runs all 8 blocks
    assert no_hole.target_blocks == 0 and (no_hole.done == 8).all()
    stopped = [sc for sc in (hole, big) if sc.target_blocks]
    assert stopped, "no scene reached the target"
    for sc in (hole, big):
        b = sc.target_blocks or 8
        assert (sc.done == b).all()  # every replica stopped in the same round
        for k in range(1, b):  # no earlier round reached the target
            _, e, units = fit.main_number(_truncated(sc, k), "mean_rho")
            assert units == 8 and not fit.target_reached(e, units, TARGET)
        if sc.target_blocks:
            v, e, units = fit.main_number(sc, "mean_rho")
            assert units == 8 and e * fit.target_factor(8) < TARGET
            assert (v, e) == (sc.target_value, sc.target_err)
            # the fit reports the same number and error
            row = fit.fit_data(d)["scenes"][sc.name]
            assert row["mean_rho"] == v and math.isclose(row["mean_rho_err"], e, rel_tol=1e-12)
            assert row["avalanches"] == 8 * b * 100


@pytest.mark.slow
def test_two_ranks_stop_where_one_does(runs, two_ranks):
    _, _, out = runs
    a, b = load(out[1]), load(two_ranks)
    for sa, sb in zip(a.scenes, b.scenes, strict=True):
        assert sa.target_blocks == sb.target_blocks
        assert (sa.done == sb.done).all()
        for k in set(sa.blocks) - set(TIMING_FIELDS):
            assert np.array_equal(sa.blocks[k], sb.blocks[k]), (sa.name, k)
    r = mpigran("info", two_ranks)
    assert f"target: standard error of mean_rho below {TARGET:g}" in r.stdout
    assert "target reached after" in r.stdout


@pytest.mark.slow
def test_resume_after_a_fault_stops_where_an_uninterrupted_run_does(runs, tmp_path):
    _, job, out = runs
    part = tmp_path / "part.h5"
    r = mpigran("run", job, "-o", part, "--target-error", TARGET, "--quiet",
                "--checkpoint-every", "0", env={"MPIGRAN_TEST_FAULT": "0:10"})
    assert r.returncode == 1 and "injected fault" in r.stderr
    assert load(part).status == "running"
    r = mpigran("run", "--resume", "-o", part, "--quiet")
    assert r.returncode == 0, r.stderr
    a, p = load(out[1]), load(part)
    assert p.target_error == TARGET and p.status == "complete"
    for sa, sp in zip(a.scenes, p.scenes, strict=True):
        assert sa.target_blocks == sp.target_blocks
        for k in set(sa.blocks) - set(TIMING_FIELDS):
            assert np.array_equal(sa.blocks[k], sp.blocks[k]), (sa.name, k)


@pytest.mark.slow
def test_main_number_is_the_fit_s_number(runs):
    _, _, out = runs
    d = load(out[1])
    fits = fit.fit_data(d)["scenes"]
    for sc in d.scenes[1:]:
        row = fits[sc.name]
        for target, key in (("mean_rho", "mean_rho"), ("P1", "P1"), ("sigma", "sigma_lsq")):
            v, e, units = fit.main_number(sc, target)
            assert v == pytest.approx(row[key], rel=1e-12), target
            assert e == pytest.approx(row[key + "_err"], rel=1e-12), target
            assert units == 8


@pytest.mark.parametrize("args, text, words", [
    (["--target-error", "0.1"], JOB.replace("replicas = 8", "replicas = 2"),
     "at least 8 replicas"),
    (["--target-error", "0.1"], JOB.replace("replicas = 8", "replicas = 7"),
     "at least 8 replicas"),
    # blocks of one replica miss the spread between replicas: no error to stop on
    (["--target-error", "0.1"], JOB.replace("replicas = 8", "replicas = 1")
     .replace("blocks = 8", "blocks = 20"), "at least 8 replicas"),
    (["--target-error", "0.1"], JOB.replace("R = [0.0, 1.0, 1.5]", "R = [0.0]"),
     "applies to no scene"),
    (["--target-error", "0.1", "--target", "ds_slope"], JOB, "applies to no scene"),
    (["--target-error", "-1"], JOB, "must be a positive number"),
    (["--target-error", "nan"], JOB, "must be a positive number"),
    (["--target", "sigma"], JOB, "give both"),
    (["--target-error", "0.1", "--target", "bogus"], JOB, "invalid choice"),
    ([], JOB.replace("blocks = 8", "blocks = 8\ntarget_error = 0"), "target_error = 0"),
    ([], JOB.replace("blocks = 8", "blocks = 8\ntarget_error = 0.1\ntarget = 'P2'"),
     "target = 'P2'"),
])
def test_bad_targets_are_refused_in_one_line(tmp_path, args, text, words):
    job = tmp_path / "t.toml"
    job.write_text(text)
    out = tmp_path / "o.h5"
    r = mpigran("run", job, "-o", out, *args)
    assert r.returncode == 2, r.stderr
    assert words in r.stderr and r.stderr.strip().count("\n") == 0
    assert not out.exists()


@pytest.mark.slow
def test_resume_keeps_its_target(runs, tmp_path):
    _, _, out = runs
    r = mpigran("run", "--resume", "-o", out[1], "--target-error", "0.5")
    assert r.returncode == 2 and "keeps its target" in r.stderr


@pytest.mark.slow
def test_job_key_equals_the_option(runs, tmp_path):
    _, _, out = runs
    job = tmp_path / "k.toml"
    job.write_text(JOB.replace("blocks = 8", f"blocks = 8\ntarget_error = {TARGET}"))
    o = tmp_path / "k.h5"
    r = mpigran("run", job, "-o", o, "--quiet")
    assert r.returncode == 0, r.stderr
    a, k = load(out[1]), load(o)
    for sa, sk in zip(a.scenes, k.scenes, strict=True):
        assert sa.target_blocks == sk.target_blocks
        assert np.array_equal(sa.blocks["rho"], sk.blocks["rho"])


def test_target_factor_is_the_confidence_bound_of_a_chi2_variance():
    # sqrt(7 / q) with q = 3.4547, the 16 % quantile of chi2 with 7 degrees of
    # freedom (scipy.stats.chi2.ppf(0.16, 7)): 1.4235
    assert fit.target_factor(8) == pytest.approx(math.sqrt(7 / 3.4547006), rel=1e-7)
    # the meaning: for 8 normal units, the true error of their mean lies below
    # factor * (its estimate) in 84 % of the samples
    rng = np.random.default_rng(3)
    x = rng.standard_normal((200000, 8))
    est = x.std(axis=1, ddof=1) / math.sqrt(8)
    covered = np.mean(1 / math.sqrt(8) < est * fit.target_factor(8))
    assert covered == pytest.approx(0.84, abs=0.003)
    with pytest.raises(ValueError):
        fit.target_factor(1)


def test_target_reached_needs_the_factor_and_eight_replicas():
    T = 0.1
    assert not fit.target_reached(0.9 * T, 8, T)  # below T, not with 84 % confidence
    assert fit.target_reached(0.7 * T, 8, T)  # 0.7 * 1.4235 = 0.996 < 1
    assert not fit.target_reached(0.01 * T, 7, T)
    assert not fit.target_reached(float("nan"), 8, T)


def test_stopping_at_the_target_keeps_the_true_error_below_it():
    """Sequential stops on synthetic heavy-tailed outflows of known mean.

    Every replica draws 200 outflows a block from P(rho) ~ rho^-2 e^(-rho/33)
    (the scenes of ``benchmarks/target_rule.py``); 1000 scenes of 8 replicas
    run until ``target_reached`` or 40 blocks. Stopping as soon as the error is
    below the target lets the true rms error exceed it (1.03, 1.08 and 1.04
    times the target with seeds 11, 12 and 13); the 84 % rule keeps it below
    (0.76, 0.84 and 0.81 times).
    """
    k = np.arange(1, 20001)
    p = k ** -2.0 * np.exp(-k / 33)
    p /= p.sum()
    cdf, truth = np.cumsum(p), float((k * p).sum())
    m, A, T = 8, 200, 0.2 / math.sqrt(8)
    rng = np.random.default_rng(11)
    n = 1000
    sums = np.concatenate([(np.searchsorted(cdf, rng.random((100, m, 40, A))) + 1).sum(axis=3)
                           for _ in range(n // 100)])
    means = np.cumsum(sums, axis=2) / (A * np.arange(1, 41))  # replica means after b blocks
    err = means.std(axis=1, ddof=1) / math.sqrt(m)  # = the jackknife of a mean of equal units
    units = [np.r_[np.zeros(4097, np.int64), 0, sums[0, j, 0], A] for j in range(m)]
    assert fit.jackknife(units, fit._mean_rho) == pytest.approx(err[0, 0], rel=1e-12)

    def rms_at_stop(stop):
        b = np.array([next((i for i in range(40) if stop(err[t, i])), 39) for t in range(n)])
        return math.sqrt(np.mean((means.mean(axis=1)[np.arange(n), b] - truth) ** 2))

    old, new = rms_at_stop(lambda e: e < T), rms_at_stop(lambda e: fit.target_reached(e, m, T))
    assert old > 0.95 * T
    assert new < 0.88 * T


@pytest.mark.slow
def test_a_merge_of_targeted_runs_plans_what_its_runs_planned(runs, tmp_path):
    _, job, out = runs
    other = tmp_path / "s8.h5"
    r = mpigran("run", job, "-o", other, "--target-error", TARGET, "--seed", "8", "--quiet")
    assert r.returncode == 0, r.stderr
    m = tmp_path / "m.h5"
    r = mpigran("merge", out[1], other, "-o", m)
    assert r.returncode == 0, r.stderr
    a, b, d = load(out[1]), load(other), load(m)
    # the blocks a stopped scene did not need are planned by neither run
    assert d.blocks_total() == a.blocks_total() + b.blocks_total() < 2 * 3 * 8 * 8
    assert d.blocks_done() == d.blocks_total() and d.status == "complete"
    assert all(sc.target_blocks == 0 for sc in d.scenes)  # each run's stop is its own
    assert f"of {d.blocks_total()} blocks" in mpigran("info", m).stdout
