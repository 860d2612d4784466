"""Every verb through the real console script, end to end.

The other tests call the command line in-process (``helpers.mpigran``,
through ``cli.main(argv)``); these, with ``script=True``, start the
``mpigran`` script that ``pip install`` put beside this Python, once per
verb, as a user's shell does: its exit code, what it prints and the files
it writes.
"""

import json

import h5py
import numpy as np
import pytest
from helpers import mpigran

from mpigran.h5io import load

JOB = """
[run]
seed = {seed}
replicas = 2
blocks = 2
[scene]
delta = 0.1  # the suite's speed; the default is smaller (docs/accuracy.md)
N = 150
Lx = 12.0
discard = 20
measure = 20
observe = ["rho", "ds", "phi", "snapshot"]
[sweep]
R = [0.0, 1.0]
"""


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two runs of the job with seeds 1 and 2, made by ``mpigran run``."""
    tmp = tmp_path_factory.mktemp("console")
    out = []
    for seed in (1, 2):
        job = tmp / f"s{seed}.toml"
        job.write_text(JOB.format(seed=seed))
        r = mpigran("run", job, "-o", tmp / f"s{seed}.h5", "--quiet", script=True)
        out.append((r, tmp / f"s{seed}.h5"))
    return tmp, out


def test_run(runs):
    _, out = runs
    for r, path in out:
        assert r.returncode == 0, r.stderr
        assert r.stderr == ""
        # the closing table and the line naming the file
        assert f"wrote {path}" in r.stdout and "s001_R1.0" in r.stdout
        d = load(path)
        # 2 replicas x 20 avalanches (measure, in 2 blocks) per scene
        assert d.status == "complete" and [int(sc.total("avalanches")) for sc in d.scenes] \
            == [40, 40]


def test_info(runs):
    _, out = runs
    r = mpigran("info", out[0][1], script=True)
    assert r.returncode == 0, r.stderr
    assert "status complete, seed 1" in r.stdout and "s001_R1.0: N=150" in r.stdout


def test_fit(runs, tmp_path):
    _, out = runs
    f = tmp_path / "a.h5"
    f.write_bytes(out[0][1].read_bytes())
    r = mpigran("fit", f, "--json", script=True)
    assert r.returncode == 0, r.stderr
    fits = json.loads(r.stdout)
    sc = load(f).scene("s001_R1.0")
    # <rho> is the file's outflow over its avalanches
    assert fits["scenes"]["s001_R1.0"]["mean_rho"] == pytest.approx(
        sc.total("rho_sum") / sc.total("avalanches"), rel=1e-15)
    with h5py.File(f) as h:
        assert "fits" in h  # written into the file


def test_diagnose(runs, tmp_path):
    _, out = runs
    r = mpigran("diagnose", out[0][1], "--json", tmp_path / "d.json", script=True)
    assert r.returncode == 0, r.stderr
    d = json.loads((tmp_path / "d.json").read_text())
    assert "s001_R1.0" in json.dumps(d) and "R_hat" in r.stdout


def test_merge(runs, tmp_path):
    _, out = runs
    m = tmp_path / "m.h5"
    r = mpigran("merge", out[0][1], out[1][1], "-o", m, script=True)
    assert r.returncode == 0, r.stderr
    a, b, merged = load(out[0][1]), load(out[1][1]), load(m)
    assert merged.seeds == [1, 2]
    for sa, sb, sm in zip(a.scenes, b.scenes, merged.scenes, strict=True):
        assert np.array_equal(sm.total("rho"), sa.total("rho") + sb.total("rho"))


def test_plot(runs, tmp_path):
    _, out = runs
    r = mpigran("plot", out[0][1], "-o", tmp_path / "figs", script=True)
    assert r.returncode == 0, r.stderr
    names = {p.name for p in (tmp_path / "figs").iterdir()}
    # Fig. 1 is drawn per scene
    assert {"fig1_s000_R0.0.png", "fig1_s001_R1.0.png", "fig2.png", "fig3.png",
            "fig4.png"} <= names
    for p in (tmp_path / "figs").iterdir():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench(tmp_path):
    # the cheapest real benchmark: the small scenes at one delta and one eps,
    # 2 replicas x 1 block of 3 avalanches
    out = tmp_path / "acc.h5"
    r = mpigran("bench", "accuracy", "--scale", "small", "--replicas", "2", "--blocks", "1",
               "--measure", "3", "--discard", "0", "--delta", "0.4", "--eps", "1e-3",
               "-o", out, "--quiet", timeout=600, script=True)
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "acc.json").read_text())["rows"]
    assert {row["base"] for row in rows} == {"fig4_R1", "fig4_R2", "fig3"}
    assert all(row["avalanches"] == 6 for row in rows)


def test_a_refusal(tmp_path):
    # bad input: one line on stderr, exit code 2, nothing written
    r = mpigran("run", tmp_path / "none.toml", "-o", tmp_path / "x.h5", cwd=tmp_path,
                script=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "none.toml" in r.stderr
    assert list(tmp_path.iterdir()) == []
