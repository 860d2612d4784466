"""``mpigran bench accuracy``: its observables, its choice, its command line."""

import json
import math
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest
from helpers import mpigran

from mpigran import accuracy as acc
from mpigran.bin import observe_edges
from mpigran.job import parse_job


def test_disc_area_below_is_the_circular_segment():
    r = 0.7
    # nothing below the disc, half at its centre, all above it
    assert acc.disc_area_below(-1.0, 0.0, r) == 0.0
    assert acc.disc_area_below(0.0, 0.0, r) == pytest.approx(math.pi * r * r / 2, rel=1e-15)
    assert acc.disc_area_below(5.0, 0.0, r) == pytest.approx(math.pi * r * r, rel=1e-15)
    # a segment of height h = r/2: r^2 acos((r-h)/r) - (r-h) sqrt(2rh - h^2)
    h = r / 2
    seg = r * r * math.acos((r - h) / r) - (r - h) * math.sqrt(2 * r * h - h * h)
    assert acc.disc_area_below(-r + h, 0.0, r) == pytest.approx(seg, rel=1e-14)


def test_packing_fraction_agrees_with_a_pixel_count():
    """Random non-overlapping discs; the reference counts the points of a
    fine grid in the band 4r <= y <= <y> that lie in a disc (NumPy)."""
    rng = np.random.default_rng(3)
    r, Lx = 0.5, 8.0
    xs, ys = [], []
    while len(xs) < 60:
        x, y = rng.uniform(0, Lx), rng.uniform(r, 12.0)
        d = [np.hypot(min(abs(x - a), Lx - abs(x - a)), y - b) for a, b in zip(xs, ys, strict=True)]
        if not d or min(d) >= 2 * r:
            xs.append(x)
            ys.append(y)
    x, y = np.array(xs), np.array(ys)
    lo, hi = 4 * r, y.mean()
    gx, gy = np.meshgrid(np.linspace(0, Lx, 1600, endpoint=False) + Lx / 3200,
                         np.linspace(lo, hi, 1200, endpoint=False) + (hi - lo) / 2400)
    inside = np.zeros(gx.shape, dtype=bool)
    for a, b in zip(x, y, strict=True):
        dx = np.abs(gx - a)
        dx = np.minimum(dx, Lx - dx)
        inside |= dx * dx + (gy - b) ** 2 < r * r
    assert acc.packing_fraction(y, r, Lx) == pytest.approx(inside.mean(), abs=2e-3)
    # a square lattice of spacing 2r filling whole periods of the band: pi/4
    yy = np.repeat(r + 2 * r * np.arange(9), 4)  # <y> = 9r: the band [2, 4.5] holds
    assert acc.packing_fraction(yy, r, 4.0) == pytest.approx(math.pi / 4, abs=0.03)


def test_ds_cut_skips_rounding_sized_displacements():
    edges = observe_edges()
    counts = np.zeros(len(edges) - 1)
    k6 = int(np.argmin(np.abs(edges - 1e-6)))  # the bin starting at 1e-6
    counts[k6:k6 + 50] = 1e4  # 5e5 displacements from 1e-6 on
    counts[5] = 3  # three of order 1e-15: a share of 6e-6 < 1e-5
    assert acc.ds_cut(counts, 0) == pytest.approx(-6.0)
    counts[5] = 30  # a share of 6e-5: now they count
    assert acc.ds_cut(counts, 0) == pytest.approx(math.log10(edges[5]))
    assert math.isnan(acc.ds_cut(np.zeros(len(edges) - 1), 0))


def test_job_has_every_point_of_every_base_scene():
    text = acc.job_text("paper")
    job = parse_job(text, source="bench")
    pts = acc.points(acc.default_deltas())
    # 7 deltas at eps = 1e-6 and 3 more eps at delta = 0.1, for 3 base scenes
    assert len(pts) == 10 and len(job.scenes) == 30
    assert (math.pi / math.sqrt(2), 1e-6) in pts  # delta_max = pi r, r = 1/sqrt(2)
    got = {(s.params["N"], s.params["R"], s.params["delta"], s.params["eps"])
           for s in job.scenes}
    for N, R in ((4000, 1.0), (4000, 2.0), (625, 0.0)):
        for d, e in pts:
            assert (N, R, d, e) in got
    assert all(s.params["observe"] == ["rho", "ds", "phi", "snapshot"] for s in job.scenes)
    assert all(s.params["Ly"] == 200.0 for s in job.scenes if s.params["N"] == 4000)


def test_the_two_series_always_meet_at_the_default_point():
    # without delta = 0.1 in the list the eps series had no point at eps =
    # 1e-6, and the report could choose no eps
    pts = acc.points((0.2, 0.05), (1e-3, 1e-9))
    assert pts == [(0.2, 1e-6), (0.05, 1e-6), (0.1, 1e-3), (0.1, 1e-6), (0.1, 1e-9)]
    pts = acc.points((0.1, 0.05), (1e-3,))
    assert pts == [(0.1, 1e-6), (0.05, 1e-6), (0.1, 1e-3)]
    # no eps series (the docs' run of one fine delta): nothing is added
    assert acc.points((0.00625,), (1e-6,)) == [(0.00625, 1e-6)]


def _row(base, delta, eps, **obs):
    r = {"base": base, "delta": delta, "eps": eps}
    for k, (v, e) in obs.items():
        r[k], r[k + "_err"] = v, e
    return r


def test_choice_takes_the_largest_delta_that_agrees_below():
    rows = [
        _row("a", 0.4, 1e-6, mean_rho=(3.0, 0.1)),   # 5 sigma off: disagrees
        _row("a", 0.2, 1e-6, mean_rho=(2.3, 0.1)),   # 1.4 sigma: agrees
        _row("a", 0.1, 1e-6, mean_rho=(2.1, 0.1)),
        _row("a", 0.05, 1e-6, mean_rho=(2.1, 0.1)),  # the reference (smallest delta)
        _row("b", 0.4, 1e-6, P1=(0.40, 0.01)),
        _row("b", 0.2, 1e-6, P1=(0.40, 0.01)),
        _row("b", 0.1, 1e-6, P1=(0.45, 0.01)),       # 3.5 sigma off the reference
        _row("b", 0.05, 1e-6, P1=(0.40, 0.01)),
    ]
    c = acc.choose(rows)
    # b disagrees at 0.1, so nothing above 0.05 is chosen, even where it agrees
    assert c["delta"] == 0.05
    assert set(c["disagree"]) == {"a delta=0.4", "b delta=0.1"}
    rows[6]["P1"] = 0.41
    assert acc.choose(rows)["delta"] == 0.2
    # the same with NumPy numbers, as the rows of a file carry them
    for r in rows:
        for k in ("mean_rho", "mean_rho_err", "P1", "P1_err"):
            if k in r:
                r[k] = np.float64(r[k])
    rows[6]["P1"] = np.float64(0.45)
    assert acc.choose(rows)["delta"] == 0.05


def test_a_number_not_measured_is_not_agreement():
    # A point whose number (or its error) is missing, or that was not run for
    # a base scene, used to pass: an interrupted file chose the largest delta.
    rows = [_row("a", d, 1e-6, mean_rho=(2.1, 0.1)) for d in (0.4, 0.2, 0.1)]
    rows += [_row("b", d, 1e-6, P1=(0.40, 0.01)) for d in (0.2, 0.1)]
    c = acc.choose(rows)
    assert c["delta"] == 0.2 and c["disagree"] == {"b delta=0.4": ["not measured"]}
    rows[1]["mean_rho_err"] = None  # a, 0.2: no error
    c = acc.choose(rows)
    assert c["delta"] == 0.1 and c["disagree"]["a delta=0.2"] == ["mean_rho"]
    rows[1]["mean_rho_err"] = 0.1
    rows[3]["P1"] = None  # b, 0.2 lacks P(1), which its reference has
    assert acc.choose(rows)["disagree"]["b delta=0.2"] == ["P1"]
    # a number that applies to no point of a scene (<rho> without a hole) is
    # not compared
    assert acc.agree(_row("c", 0.1, 1e-6), _row("c", 0.2, 1e-6), "mean_rho") is None


def test_choice_of_eps_stays_two_decades_below_the_ds_range_and_above_rounding():
    rows = [_row("a", 0.1, e, mean_rho=(2.0, 0.1)) for e in (1e-3, 1e-6, 1e-9, 1e-12)]
    for r in rows:
        r["Ly"] = 200.0  # rounding unit 2.8e-14: eps must exceed 2.8e-8
    # all agree: the largest eps <= 1e-4 / 100 is 1e-6, not 1e-3
    assert acc.choose(rows)["eps"] == 1e-6
    rows[1]["mean_rho"] = 3.0  # 1e-6 disagrees with the smallest, 1e-12
    c = acc.choose(rows)
    assert c["eps"] is None  # 1e-9 agrees but lies too near rounding
    assert set(c["disagree"]) == {"a eps=1e-06"}
    rows[1]["mean_rho"], rows[2]["mean_rho"] = 2.0, 3.0  # now 1e-9 is the odd one out
    c = acc.choose(rows)
    assert c["eps"] == 1e-6 and set(c["disagree"]) == {"a eps=1e-09"}


def test_bench_accuracy_runs_reports_and_refuses(tmp_path):
    out = tmp_path / "acc.h5"
    args = ["bench", "accuracy", "--scale", "small", "--replicas", "2", "--blocks", "2",
            "--measure", "20", "--discard", "10", "--delta", "0.4,0.1", "--eps", "1e-3,1e-6",
            "-o", out, "--quiet"]
    r = mpigran(*args, timeout=600)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "acc.json").read_text())
    rows = rep["rows"]
    # 3 base scenes x (2 deltas + 1 more eps)
    assert len(rows) == 9
    assert {r["base"] for r in rows} == {"fig4_R1", "fig4_R2", "fig3"}
    for row in rows:
        assert row["avalanches"] == 40 and row["seconds"] > 0
        assert row["avalanches_per_s"] == pytest.approx(40 / row["seconds"])
        assert 0.5 < row["packing"] < 0.91  # below the hexagonal 0.9069
        # the Δs cut-off sits at eps (bins of a tenth of a decade)
        assert row["ds_cut"] == pytest.approx(math.log10(row["eps"]), abs=0.35)
    assert all(row["mean_rho"] is None for row in rows if row["base"] == "fig3")
    assert (tmp_path / "acc.md").read_text().startswith("| scene | delta |")
    for name in ("acc_delta.png", "acc_eps.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a second run refuses to overwrite; a report redoes the report only
    before = out.read_bytes()
    r = mpigran(*args, timeout=600)
    assert r.returncode == 2 and "exists" in r.stderr and r.stderr.count("\n") == 1
    assert out.read_bytes() == before
    # the report files beside it are not replaced without --overwrite
    (tmp_path / "acc.json").unlink()
    md = (tmp_path / "acc.md").read_bytes()
    r = mpigran("bench", "accuracy", "--report", out, timeout=600)
    assert r.returncode == 2 and "acc.md: exists" in r.stderr, r.stderr
    assert not (tmp_path / "acc.json").exists() and (tmp_path / "acc.md").read_bytes() == md
    # under a launcher of two ranks rank 0 alone writes the report, once
    r = mpigran("bench", "accuracy", "--report", out, "--overwrite", ranks=2, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("wrote ") == 4 and r.stdout.count("acc.json") == 1, r.stdout
    assert json.loads((tmp_path / "acc.json").read_text())["rows"] == rows
    assert out.read_bytes() == before
    # nor does a new run write over a report file already beside its output:
    # refused before it starts
    (tmp_path / "acc2.json").write_text("mine\n")
    r = mpigran(*[str(tmp_path / "acc2.h5") if a == out else a for a in args], timeout=600)
    assert r.returncode == 2 and "acc2.json: exists" in r.stderr, r.stderr
    assert r.stderr.strip().count("\n") == 0
    assert not (tmp_path / "acc2.h5").exists()
    assert (tmp_path / "acc2.json").read_text() == "mine\n"
    # a run named like its own report would be overwritten by it: refused
    r = mpigran(*[str(tmp_path / "acc3.json") if a == out else a for a in args], timeout=600)
    assert r.returncode == 2 and "the run's report is written to that name" in r.stderr
    assert not (tmp_path / "acc3.json").exists()
    # a file given twice would count every point twice; an unfinished one
    # lacks points, which must not pass for agreement
    r = mpigran("bench", "accuracy", "--report", out, out, "--overwrite", timeout=600)
    assert r.returncode == 2 and "given twice" in r.stderr, r.stderr
    part = tmp_path / "part.h5"
    shutil.copy(out, part)
    with h5py.File(part, "r+") as f:
        f.attrs["status"] = "running"
    r = mpigran("bench", "accuracy", "--report", part, timeout=600)
    assert r.returncode == 2 and "is not complete" in r.stderr, r.stderr
    assert not (tmp_path / "part.json").exists()
    # SIGTERM while the report draws its figures: one line, exit 143, and no
    # temporary file left beside the run (it used to end the process at once)
    script = f"""
import os, signal, sys
import matplotlib.figure
from mpigran import cli
real = matplotlib.figure.Figure.savefig
def savefig(self, fname, **kw):
    real(self, fname, **kw)
    os.kill(os.getpid(), signal.SIGTERM)
matplotlib.figure.Figure.savefig = savefig
sys.exit(cli.main(["bench", "accuracy", "--report", {str(out)!r}, "--overwrite"]))
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 128 + 15, (r.returncode, r.stderr)
    assert r.stderr.strip() == "mpigran: terminated by SIGTERM"
    assert not list(tmp_path.glob(".*.tmp")), list(tmp_path.iterdir())


def test_a_report_of_a_file_that_is_not_the_benchmark_is_refused(tmp_path):
    job = tmp_path / "plain.toml"
    job.write_text("[run]\nseed = 3\nreplicas = 1\nblocks = 1\n"
                   "[scene]\nN = 100\nLx = 10.0\nR = 1.0\ndelta = 0.1\ndiscard = 0\n"
                   "measure = 3\n")
    out = tmp_path / "plain.h5"
    assert mpigran("run", job, "-o", out, "--quiet").returncode == 0
    (tmp_path / "plain.json").write_text("mine\n")
    r = mpigran("bench", "accuracy", "--report", out, "--overwrite")
    assert r.returncode == 2 and "is not a file of mpigran bench accuracy" in r.stderr
    assert r.stderr.strip().count("\n") == 0
    assert (tmp_path / "plain.json").read_text() == "mine\n"
    assert not (tmp_path / "plain.md").exists()


@pytest.mark.parametrize("args, words", [
    (["bench"], "name the benchmark"),
    (["bench", "speed"], "name the benchmark"),
    (["bench", "accuracy", "--delta", "0.1,x"], "'x' is not a number"),
    (["bench", "accuracy", "--eps=1e-6,-1e-9"], "positive"),
    (["bench", "accuracy", "--eps", "0"], "positive"),
    (["bench", "accuracy", "--scale", "huge"], "invalid choice"),
    (["bench", "accuracy", "--report", "NOFILE"], "no such file"),
    (["bench", "accuracy", "--replicas", "0"], "replicas"),
    (["bench", "accuracy", "-o", "/no/such/folder/a.h5"], "does not exist"),
])
def test_bench_refuses_bad_input_in_one_line(tmp_path, args, words):
    args = [a.replace("NOFILE", str(tmp_path / "none.h5")) for a in args]
    r = mpigran(*args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert words in r.stderr and r.stderr.strip().count("\n") == 0
    assert list(tmp_path.iterdir()) == []
