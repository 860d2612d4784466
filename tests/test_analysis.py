"""fit, merge and info on real files of a small job (one process)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import ROOT, mpigran, run_group, run_job

from mpigran import fit
from mpigran.h5io import TIMING_FIELDS, load, write_data

JOB = """
[run]
seed = {seed}
replicas = 2
blocks = 2
[scene]
delta = 0.1  # the suite's speed; the default is smaller (docs/accuracy.md)
N = 300
Lx = 20.0
discard = 50
measure = 120
observe = ["rho", "ds", "phi"]
[sweep]
R = [0.0, 1.0, 1.5]
"""


def run_seed(tmp, seed, text=JOB):
    return run_job(tmp, text.format(seed=seed), stem=f"run{seed}")[1]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("analysis")
    return tmp, run_seed(tmp, 1), run_seed(tmp, 2)


def test_fit_json_has_every_key_and_writes_fits_into_the_file(runs, tmp_path):
    _, a, _ = runs
    f = tmp_path / "a.h5"
    f.write_bytes(a.read_bytes())
    before = load(f)
    r = mpigran("fit", f, "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    keys = {"R", "N", "avalanches", "mean_rho", "mean_rho_err", "P1", "sigma_lsq",
            "sigma_lsq_err", "sigma_mle", "sigma_mle_err", "rho_min", "tail_model",
            "ds_slope", "ds_slope_err"}
    for name, s in out["scenes"].items():
        assert keys <= set(s), (name, keys - set(s))
    for k in ("k", "k_err", "alpha", "alpha_err", "ds_slope_inf", "ds_slope_inf_err"):
        assert k in out
    no_hole = out["scenes"]["s000_R0.0"]
    assert no_hole["sigma_lsq"] is None and no_hole["mean_rho"] == 1.0  # R = 0: rho = 1
    assert no_hole["ds_slope"] is not None and no_hole["replicas"] == 2
    hole = out["scenes"]["s001_R1.0"]
    sc = before.scene("s001_R1.0")
    n = int(sc.total("avalanches"))
    assert hole["avalanches"] == n == 240
    assert hole["mean_rho"] == pytest.approx(sc.total("rho_sum") / n, rel=1e-15)
    # the error: jackknife over the 2 replicas of a ratio; by hand
    m = [sc.blocks["rho_sum"][j].sum() / sc.blocks["avalanches"][j].sum() for j in (0, 1)]
    w = [sc.blocks["avalanches"][j].sum() for j in (0, 1)]
    loo = [m[1], m[0]]  # leaving one of two replicas out leaves the other
    assert hole["mean_rho_err"] == pytest.approx(np.sqrt(0.5 * np.sum(
        (np.array(loo) - np.mean(loo)) ** 2)), rel=1e-12)
    assert w == [120, 120]
    # two outflow scenes: alpha and k (from sigma_mle) exist; one displacement
    # size per hole: no extrapolation, no groups
    assert out["alpha"] is not None and out["k_mle"] is not None
    assert out["ds_slope_inf"] is None and "groups" not in out
    after = load(f)
    assert after.fits["scenes"]["s001_R1.0"]["mean_rho"] == hole["mean_rho"]
    assert after.fits["k"] == out["k"]
    for s0, s1 in zip(before.scenes, after.scenes, strict=True):
        for k in s0.blocks:
            assert np.array_equal(s0.blocks[k], s1.blocks[k])
    r = mpigran("info", f)
    assert "/fits: present" in r.stdout
    table = mpigran("fit", f, "--no-write").stdout
    # every number says what it rests on: replicas per scene, scenes per law
    assert f"alpha (<rho> = exp(alpha (R/r-1))): {out['alpha']:.3f}+-{out['alpha_err']:.3f} " \
        f"(over {out['alpha_points']} scenes)" in table
    assert "rep: how many" in table
    md = mpigran("fit", f, "--markdown", "--no-write").stdout
    row = next(ln for ln in md.splitlines() if ln.startswith("| s001_R1.0 | 1 |"))
    assert f"{hole['mean_rho']:.3f} ± {hole['mean_rho_err']:.3f}" in row
    assert "| <rho> = exp(alpha (R/r - 1)) |" in md


@pytest.mark.slow
def test_plot_draws_from_stored_fits_as_from_fresh_ones(runs, tmp_path):
    # the fits read back from /fits give the figures fresh fits give
    from mpigran.plot import plot_file

    _, a, _ = runs
    f = tmp_path / "a.h5"
    f.write_bytes(a.read_bytes())
    r = mpigran("fit", f, "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    stored = sorted(p.name for p in plot_file(f, tmp_path / "stored"))
    fresh = sorted(p.name for p in plot_file(f, tmp_path / "fresh", fits=out))
    assert stored == fresh and "sigma.png" in stored and "mean_rho.png" in stored


def test_merge_equals_the_sum_of_its_runs(runs, tmp_path):
    tmp, a, b = runs
    m = tmp_path / "m.h5"
    r = mpigran("merge", a, b, "-o", m)
    assert r.returncode == 0, r.stderr
    A, B, M = load(a), load(b), load(m)
    assert M.seeds == [1, 2] and M.status == "complete"
    assert [s["seed"] for s in M.sources] == [1, 2]
    assert [Path(s["file"]).name for s in M.sources] == ["run1.h5", "run2.h5"]
    for sa, sb, sm in zip(A.scenes, B.scenes, M.scenes, strict=True):
        assert sm.replicas == 4
        assert list(sm.replica_seed) == [1, 1, 2, 2]
        for k in sa.blocks:
            assert np.array_equal(sm.blocks[k][:2], sa.blocks[k])
            assert np.array_equal(sm.blocks[k][2:], sb.blocks[k])
            assert np.array_equal(sm.total(k), sa.total(k) + sb.total(k))
        assert np.array_equal(sm.state["x"][2:], sb.state["x"])
    with h5py.File(m) as f, h5py.File(a) as fa, h5py.File(b) as fb:
        g = "scenes/s001_R1.0/rho"
        assert np.array_equal(f[g][()], fa[g][()] + fb[g][()])
        assert f[g].attrs["sum"] == fa[g].attrs["sum"] + fb[g].attrs["sum"]
    # the merge is a valid input of fit (4 replicas), plot and another merge
    fits = fit.fit_data(M)
    assert fits["scenes"]["s001_R1.0"]["replicas"] == 4
    from mpigran.plot import plot_file

    names = {p.name for p in plot_file(m, tmp_path / "figs", fits=fits)}
    assert {"fig2.png", "fig3.png", "fig4.png", "sigma.png"} <= names
    c = run_seed(tmp_path, 3)
    m2 = tmp_path / "m2.h5"
    assert mpigran("merge", m, c, "-o", m2).returncode == 0
    M2 = load(m2)
    assert M2.seeds == [1, 2, 3] and len(M2.sources) == 3
    assert np.array_equal(M2.scenes[1].total("rho"), M.scenes[1].total("rho")
                          + load(c).scenes[1].total("rho"))
    r = mpigran("run", "--resume", "-o", m2)
    assert r.returncode == 2 and "is a merge of 3 runs" in r.stderr


def test_merge_takes_the_finished_blocks_of_a_checkpoint(runs, tmp_path):
    _, a, b = runs
    B = load(b)
    for sc in B.scenes:
        sc.done[1] = 1  # replica 1 interrupted after its first block
    B.status = "running"
    empty = tmp_path / "empty.h5"  # a checkpoint in which one scene has no block yet
    B.scenes[2].done[:] = 0
    write_data(empty, B)
    r = mpigran("fit", empty, "--json", "--no-write")
    assert r.returncode == 0, r.stderr
    s2 = json.loads(r.stdout)["scenes"]["s002_R1.5"]
    assert s2["avalanches"] == 0 and s2["mean_rho"] is None and s2["ds_slope"] is None
    assert "<rho>=" not in mpigran("info", empty).stdout.splitlines()[3]
    B.scenes[2].done[:] = [2, 1]
    part = tmp_path / "part.h5"
    write_data(part, B)
    m = tmp_path / "m.h5"
    r = mpigran("merge", a, part, "-o", m)
    assert r.returncode == 0, r.stderr
    M, A = load(m), load(a)
    assert M.status == "partial"
    for sa, sb, sm in zip(A.scenes, load(b).scenes, M.scenes, strict=True):
        want = sa.total("avalanches") + sb.blocks["avalanches"][0].sum() \
            + sb.blocks["avalanches"][1, 0]
        assert sm.total("avalanches") == want


def _copy(src, dst, edit=None):
    dst.write_bytes(Path(src).read_bytes())
    if edit:
        with h5py.File(dst, "r+") as f:
            edit(f)
    return dst


def _replace(path, value):
    def edit(f):
        del f[path]
        f[path] = value
    return edit


@pytest.mark.parametrize("case, words", [
    ("same", ["share seed 1", "the same data twice"]),
    ("delta", ["scene s000_R0.0 differs in delta", "0.1 and 0.05"]),
    ("scenes", ["the scenes differ"]),
    ("blocks", ["blocks differ"]),
    ("edges", ["Δs bin edges differ"]),
    ("version", ["written by mpigran"]),
    ("foreign", ["not an mpigran file"]),
    ("truncated", ["not a readable HDF5 file"]),
    ("missing", ["no such file"]),
    ("one", ["at least two files"]),
    ("exists", ["exists (use --overwrite"]),
    ("nofolder", ["does not exist"]),
])
def test_merge_refusals(runs, tmp_path, case, words):
    tmp, a, b = runs
    out = tmp_path / "m.h5"
    other = {
        "same": lambda: a,
        "delta": lambda: _copy(b, tmp_path / "x.h5", lambda f: [
            f[f"scenes/{n}"].attrs.__setitem__("delta", 0.05) for n in f["scenes"]]),
        "scenes": lambda: _copy(b, tmp_path / "x.h5", lambda f: f.move(
            "scenes/s002_R1.5", "scenes/s002_R1.6")),
        # a real run in 3 blocks (an edited attribute alone is a damaged file)
        "blocks": lambda: run_seed(tmp_path, 3, JOB.replace("blocks = 2", "blocks = 3")),
        "edges": lambda: _copy(b, tmp_path / "x.h5", _replace(
            "scenes/s000_R0.0/ds/edges", np.linspace(0, 1, 201))),
        "version": lambda: _copy(b, tmp_path / "x.h5", lambda f: f.attrs.__setitem__(
            "mpigran_version", "0.0.1")),
        "foreign": lambda: _copy(b, tmp_path / "x.h5", lambda f: f.attrs.__delitem__("job")),
        "truncated": lambda: (tmp_path / "x.h5").write_bytes(Path(b).read_bytes()[:5000])
        and tmp_path / "x.h5",
        "missing": lambda: tmp_path / "nothere.h5",
    }
    args = [a]
    if case in other:
        args.append(other[case]())
    elif case == "exists":
        out.write_bytes(b"keep")
        args.append(b)
    elif case == "nofolder":
        out = tmp_path / "no" / "m.h5"
        args.append(b)
    r = mpigran("merge", *args, "-o", out)
    assert r.returncode == 2, (r.stdout, r.stderr)
    msg = r.stderr.strip()
    assert "\n" not in msg and "Traceback" not in msg
    for w in words:
        assert w in msg, (w, msg)
    if case == "exists":
        assert out.read_bytes() == b"keep"
    else:
        assert not out.exists()
    assert not list(tmp_path.glob(".*.tmp"))


def _closed_pipe(args, closed, timeout=300):
    """Run ``python -m mpigran ARGS`` with the read end of its stdout or
    stderr (``closed``) shut before it writes, as ``| head`` leaves it;
    return (exit code, what the other stream got)."""
    p = subprocess.Popen([sys.executable, "-m", "mpigran", *map(str, args)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT)
    shut, other = (p.stdout, p.stderr) if closed == "stdout" else (p.stderr, p.stdout)
    shut.close()
    try:
        got = other.read()
        p.wait(timeout=timeout)
    finally:
        p.kill()
    return p.returncode, got.decode()


@pytest.mark.slow
def test_a_closed_pipe_ends_a_verb_quietly(runs):
    # ``mpigran info F.h5 | head -1``: the output's reader is gone; the
    # command stops as one ended by SIGPIPE does (exit 128 + 13), with no
    # traceback on stderr
    _, a, _ = runs
    for args in (("info", a), ("fit", a, "--no-write"), ("diagnose", a), ("--help",)):
        code, err = _closed_pipe(args, "stdout")
        assert (code, err) == (141, ""), args


def test_analysis_verbs_under_a_launcher_run_on_rank_0_alone(runs, tmp_path):
    # ``mpiexec -n 2 mpigran fit F.h5``: one table, one write of /fits
    _, a, _ = runs
    one = mpigran("info", a)
    two = mpigran("info", a, ranks=2, timeout=120)
    assert two.returncode == 0 and one.stdout.count("status") == 1
    assert two.stdout == one.stdout
    r = mpigran("info", tmp_path / "none.h5", ranks=2, timeout=120)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0


@pytest.mark.slow
def test_a_run_goes_on_when_its_progress_lines_cannot_be_written(runs, tmp_path):
    # ``mpigran run JOB 2>&1 | head -1`` must not lose the run: the progress
    # lines stop, the run completes and says so on stdout
    tmp, _, b = runs
    out = tmp_path / "s2.h5"
    code, text = _closed_pipe(("run", tmp / "run2.toml", "-o", out), "stderr")
    assert code == 0 and f"wrote {out}" in text
    # ``mpigran run JOB | head -1``: the table cannot be written, but the
    # file was complete before it
    out2 = tmp_path / "s2b.h5"
    code2, err = _closed_pipe(("run", tmp / "run2.toml", "-o", out2, "--quiet"), "stdout")
    assert (code2, err) == (141, "")
    for f in (out, out2):
        S, B = load(f), load(b)
        assert S.status == "complete"
        for s0, s1 in zip(S.scenes, B.scenes, strict=True):
            for k in set(s1.blocks) - set(TIMING_FIELDS):
                assert np.array_equal(s0.blocks[k], s1.blocks[k]), k


def test_fit_and_info_refuse_bad_files_in_one_line(tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_text("not hdf5")
    for verb in ("fit", "info"):
        for f, word in ((bad, "not a readable HDF5 file"), (tmp_path / "none.h5", "no such")):
            r = mpigran(verb, f)
            assert r.returncode == 2 and word in r.stderr and "\n" not in r.stderr.strip()
    r = mpigran("fit", bad, "--lsq-range", "5")
    assert r.returncode == 2 and "--lsq-range" in r.stderr
    assert bad.read_text() == "not hdf5"


@pytest.mark.parametrize("case, words", [
    ("no rho", "scene s001_R1.0: blocks/rho is missing"),
    ("short done", "scene s001_R1.0: blocks/avalanches has shape (2, 2), not (3, 2)"),
    ("done too large", "scene s001_R1.0: blocks/done must lie in [0, 2]"),
    ("short state", "scene s001_R1.0: state/x has shape (2, 299), not (2, 300)"),
    ("folder", "is a folder, not a file"),
])
def test_every_verb_refuses_a_damaged_file_in_one_line(runs, tmp_path, case, words):
    # a file with a dataset missing or of the wrong shape is refused by the
    # layout check of h5io.load, before any verb reads it
    tmp, a, b = runs
    s = "scenes/s001_R1.0/"
    bad = tmp_path / "bad.h5"
    if case == "folder":
        bad.mkdir()
    else:
        _copy(a, bad, {
            "no rho": lambda f: f.__delitem__(s + "blocks/rho"),
            "short done": _replace(s + "blocks/done", np.array([2, 2, 2])),
            "done too large": _replace(s + "blocks/done", np.array([2, 3])),
            "short state": _replace(s + "state/x", np.zeros((2, 299))),
        }[case])
        before = bad.read_bytes()
    for args in (["info", bad], ["fit", bad], ["diagnose", bad],
                 ["plot", bad, "-o", tmp_path / "figs"],
                 ["merge", bad, b, "-o", tmp_path / "m.h5"]):
        r = mpigran(*args)
        assert r.returncode == 2, (args, r.stderr)
        msg = r.stderr.strip()
        assert "\n" not in msg and "Traceback" not in msg and words in msg, (args, msg)
    assert not (tmp_path / "figs").exists() and not (tmp_path / "m.h5").exists()
    if case != "folder":
        assert bad.read_bytes() == before


@pytest.mark.slow
def test_seed_option_is_the_job_with_that_seed_and_resumes_with_it(runs, tmp_path):
    import os

    tmp, a, b = runs
    job = tmp / "run1.toml"  # seed = 1 in the text
    out = tmp_path / "s2.h5"
    r = mpigran("run", job, "--seed", "2", "-o", out, "--quiet")
    assert r.returncode == 0, r.stderr
    S, B = load(out), load(b)  # b: the same job with seed = 2 in its text
    assert S.seeds == [2]
    for ss, sb in zip(S.scenes, B.scenes, strict=True):
        for k in set(sb.blocks) - set(TIMING_FIELDS):
            assert np.array_equal(ss.blocks[k], sb.blocks[k]), k
    r = mpigran("merge", b, out, "-o", tmp_path / "m.h5")
    assert r.returncode == 2 and "share seed 2" in r.stderr
    # interrupted after two blocks, then resumed: the seed comes from the file
    part = tmp_path / "part.h5"
    env = dict(os.environ, MPIGRAN_TEST_FAULT="0:2")
    p = subprocess.run([sys.executable, "-m", "mpigran", "run", str(job), "--seed", "2", "-o",
                        str(part), "--quiet", "--checkpoint-every", "0"], capture_output=True,
                       text=True, timeout=300, cwd=ROOT, env=env)
    assert p.returncode == 1 and "injected fault" in p.stderr
    assert load(part).status == "running"
    r = mpigran("run", "--resume", "-o", part, "--quiet")
    assert r.returncode == 0, r.stderr
    P = load(part)
    assert P.seeds == [2] and P.status == "complete"
    for sp, sb in zip(P.scenes, B.scenes, strict=True):
        for k in set(sb.blocks) - set(TIMING_FIELDS):
            assert np.array_equal(sp.blocks[k], sb.blocks[k]), k
    r = mpigran("run", job, "--seed", "-3", "-o", tmp_path / "x.h5")
    assert r.returncode == 2 and "--seed -3" in r.stderr
    r = mpigran("run", "--resume", "--seed", "3", "-o", part)
    assert r.returncode == 2 and "exclude each other" in r.stderr


def _file_size_limit(nbytes):
    """A ``preexec_fn`` that caps the size of every file the process writes."""
    def limit():
        import resource

        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    return limit


@pytest.mark.parametrize("verb", [pytest.param("fit", marks=pytest.mark.slow), "merge",
                                  pytest.param("plot", marks=pytest.mark.slow), "diagnose"])
def test_a_write_that_fails_ends_in_one_line_and_leaves_nothing(runs, tmp_path, verb):
    # a file-size limit of 1000 bytes: every output of these verbs is larger,
    # and its write fails with EFBIG as on a full disk
    _, a, b = runs
    f = tmp_path / "a.h5"
    f.write_bytes(a.read_bytes())
    before = f.read_bytes()
    args = {"fit": ["fit", f], "merge": ["merge", f, b, "-o", tmp_path / "m.h5"],
            "plot": ["plot", f, "-o", tmp_path / "figures"],
            "diagnose": ["diagnose", f, "--json", tmp_path / "d.json"]}[verb]
    r = run_group([sys.executable, "-m", "mpigran", *map(str, args)], 300, cwd=ROOT,
                  preexec_fn=_file_size_limit(1000))
    assert r.returncode == 1, r.stderr
    assert "File too large" in r.stderr and r.stderr.strip().count("\n") == 0, r.stderr
    assert f.read_bytes() == before
    # no output, no folder, no temporary file
    assert [p.name for p in tmp_path.iterdir()] == ["a.h5"]


def test_a_named_pipe_is_refused_not_waited_on(tmp_path):
    pipe = tmp_path / "p.h5"
    os.mkfifo(pipe)
    for args in (["info", pipe], ["fit", pipe], ["run", pipe, "-o", tmp_path / "o.h5"],
                 ["run", "--resume", "-o", pipe]):
        r = mpigran(*args, timeout=120)
        assert r.returncode == 2, (args, r.stderr)
        assert "not a regular file" in r.stderr and r.stderr.strip().count("\n") == 0


def test_a_file_whose_scenes_are_no_group_is_refused_in_one_line(runs, tmp_path):
    _, a, _ = runs
    f = tmp_path / "bad.h5"
    f.write_bytes(a.read_bytes())
    with h5py.File(f, "r+") as h:
        del h["scenes"]
        h["scenes"] = np.zeros(3)
    for verb in ("info", "fit", "diagnose", "plot"):
        r = mpigran(verb, f)
        assert r.returncode == 2, (verb, r.stderr)
        assert "incomplete mpigran file" in r.stderr and r.stderr.strip().count("\n") == 0


def test_a_file_from_before_the_timing_fields_reads_with_zeros(runs, tmp_path):
    # files written before blocks/time_us (and blocks/cpu_us) existed read
    # with zeros there, and a benchmark row falls back from processor time
    # to wall time where only the latter was written
    import shutil

    from mpigran import accuracy

    _, a, _ = runs
    old = tmp_path / "old.h5"
    shutil.copy(a, old)
    with h5py.File(old, "r+") as f:
        for name in f["scenes"]:
            del f[f"scenes/{name}/blocks/cpu_us"]
    d = load(old)
    sc = d.scenes[1]
    assert (sc.blocks["cpu_us"] == 0).all() and (sc.blocks["time_us"] > 0).all()
    row = accuracy.scene_row(sc, "x", {})
    fin = sc.finished()
    assert row["seconds"] == pytest.approx(sc.blocks["time_us"][fin].sum() * 1e-6)
    # with both fields the processor time is the cost
    sc_new = load(a).scenes[1]
    row = accuracy.scene_row(sc_new, "x", {})
    assert row["seconds"] == pytest.approx(sc_new.blocks["cpu_us"][fin].sum() * 1e-6)
    r = mpigran("info", old)
    assert r.returncode == 0, r.stderr
