"""``--target-error``: a scene stops at the first complete round of blocks
whose jackknife error is below the target, on any number of ranks."""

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
replicas = 4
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
TARGET = 0.2


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("target")
    job = tmp / "t.toml"
    job.write_text(JOB)
    out = {}
    for ranks in (1, 2):
        out[ranks] = tmp / f"r{ranks}.h5"
        r = mpigran("run", job, "-o", out[ranks], "--target-error", TARGET, "--quiet",
                    ranks=ranks if ranks > 1 else None)
        assert r.returncode == 0, r.stderr
    return tmp, job, out


def _truncated(sc, b):
    return replace(sc, done=np.minimum(sc.done, b))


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
        for k in range(1, b):  # every earlier round was above the target
            _, e, _ = fit.main_number(_truncated(sc, k), "mean_rho")
            assert not e < TARGET
        if sc.target_blocks:
            v, e, units = fit.main_number(sc, "mean_rho")
            assert units == 4 and e < TARGET
            assert (v, e) == (sc.target_value, sc.target_err)
            # the fit reports the same number and error
            row = fit.fit_data(d)["scenes"][sc.name]
            assert row["mean_rho"] == v and math.isclose(row["mean_rho_err"], e, rel_tol=1e-12)
            assert row["avalanches"] == 4 * b * 100


def test_two_ranks_stop_where_one_does(runs):
    _, _, out = runs
    a, b = load(out[1]), load(out[2])
    for sa, sb in zip(a.scenes, b.scenes, strict=True):
        assert sa.target_blocks == sb.target_blocks
        assert (sa.done == sb.done).all()
        for k in set(sa.blocks) - set(TIMING_FIELDS):
            assert np.array_equal(sa.blocks[k], sb.blocks[k]), (sa.name, k)
    r = mpigran("info", out[2])
    assert "target: standard error of mean_rho below 0.2" in r.stdout
    assert "target reached after" in r.stdout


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
            assert units == 4


@pytest.mark.parametrize("args, text, words", [
    (["--target-error", "0.1"], JOB.replace("replicas = 4", "replicas = 2"),
     "at least 4 replicas"),
    (["--target-error", "0.1"], JOB.replace("replicas = 4", "replicas = 1")
     .replace("blocks = 8", "blocks = 3"), "at least 4 replicas"),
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


def test_resume_keeps_its_target(runs, tmp_path):
    _, _, out = runs
    r = mpigran("run", "--resume", "-o", out[1], "--target-error", "0.5")
    assert r.returncode == 2 and "keeps its target" in r.stderr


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
