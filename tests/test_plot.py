"""The figures of ``mpigran plot``, drawn from small real runs."""

import math
import subprocess
import sys
from pathlib import Path

import h5py
import matplotlib
import matplotlib.image as mpimg
import numpy as np
import pytest
from helpers import mpigran

from mpigran import fit, plot
from mpigran.cli import UsageError
from mpigran.h5io import load

MAIN_JOB = """\
[run]
seed = 5
replicas = 2
blocks = 2
[scene]
delta = 0.1  # the suite's speed; the default is smaller (docs/accuracy.md)
N = 300
Lx = 20.0
discard = 50
measure = 100
observe = ["rho", "ds", "phi"]
[sweep]
R = [0.0, 1.0, 1.5]
"""

RHO_JOB = """\
[run]
seed = 9
replicas = 1
blocks = 2
[scene]
delta = 0.1  # the suite's speed; the default is smaller (docs/accuracy.md)
N = 300
Lx = 20.0
discard = 50
measure = 100
observe = ["rho"]
[sweep]
R = [1.0, 1.5]
"""

# three sizes with no hole: the Δs slopes and their extrapolation in Lx^-1/2
SIZES_JOB = """\
[run]
seed = 7
replicas = 2
blocks = 1
[scene]
delta = 0.1  # the suite's speed; the default is smaller (docs/accuracy.md)
R = 0.0
discard = 20
measure = 60
observe = ["ds"]
[zip]
N = [100, 150, 200]
Lx = [10.0, 14.0, 20.0]
"""


def _run(folder, name, text):
    job = folder / f"{name}.toml"
    job.write_text(text)
    out = folder / f"{name}.h5"
    p = mpigran("run", job, "-o", out, "--quiet")
    assert p.returncode == 0, p.stderr
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("runs")
    return {"main": _run(folder, "main", MAIN_JOB)}


@pytest.fixture(scope="module")
def main_figures(runs, tmp_path_factory):
    """The figures of the main run: the folder, the PNGs written, and the
    matplotlib Figure of each PNG by file name (recorded on its way through
    ``plot._save``, the one writer of every figure, which is then called
    unchanged: the files are those of a plain ``plot_file``)."""
    out = tmp_path_factory.mktemp("figs") / "figures"
    drawn = {}
    save = plot._save

    def recording(fig, outdir, name):
        drawn[name] = fig
        return save(fig, outdir, name)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(plot, "_save", recording)
        written = plot.plot_file(runs["main"], out)
    return out, written, drawn


def _check_png(path):
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200, img.shape
    flat = img[..., :3].reshape(-1, 3)
    assert np.ptp(flat, axis=0).max() > 0.5, f"{path.name} is (nearly) one colour"
    # more than a blank canvas: a good share of the pixels is not white
    assert np.mean(flat.min(axis=1) < 0.9) > 0.01, f"{path.name} is nearly blank"


def test_figures_of_a_full_run(main_figures):
    out, written, drawn = main_figures
    names = {p.name for p in written}
    # sigma.png needs a fitted sigma_lsq (two log bins between max(2, <rho>)
    # and the last with 5 avalanches), mean_rho.png a <rho> > 0: both hold
    # for any 200 avalanches at R = 1 and 1.5 (seed 5: sigma_lsq 2.67 and
    # 2.28); a run too short for a sigma would drop sigma.png
    assert names == {"fig1_s000_R0.0.png", "fig1_s001_R1.0.png", "fig1_s002_R1.5.png",
                     "fig2.png", "fig3.png", "fig4.png", "sigma.png", "mean_rho.png"}
    assert len(written) == len(names)
    assert {p.name for p in out.iterdir()} == names  # no temporary file left behind
    assert set(drawn) == names  # every PNG went through the recorded writer
    for p in written:
        assert p.parent == out
        _check_png(p)


def _sorted_rows(a):
    """The rows of ``a`` in lexicographic order (the order of drawing is not
    the file's: the periodic images come last)."""
    a = np.asarray(a)
    return a[np.lexsort(a.T[::-1])]


@pytest.mark.parametrize("name", ["s000_R0.0", "s001_R1.0", "s002_R1.5"])
def test_configuration_is_drawn_to_scale(runs, main_figures, name):
    # the discs of Fig. 1 against the file read with h5py: the first replica
    # with a saved state, every grain once at its centre and, within r of a
    # side, once more shifted by the period Lx; radius r in data units on
    # axes of one scale in x and y; shaded by state/moved
    _, _, drawn = main_figures
    with h5py.File(runs["main"], "r") as f:
        g = f["scenes"][name]
        j = int(np.flatnonzero(g["state/have"][...])[0])
        x, y = g["state/x"][j], g["state/y"][j]
        moved = g["state/moved"][j].astype(bool)
        N, Lx, r, R = int(g.attrs["N"]), g.attrs["Lx"], g.attrs["r"], g.attrs["R"]
        done = int(g["blocks/done"][j])
        run = int(g.attrs["discard_avalanches"] + g["blocks/avalanches"][j, :done].sum())
    assert len(x) == N and np.all(np.isfinite(x) & np.isfinite(y))
    left, right = x < r, x > Lx - r
    expect = np.concatenate([np.column_stack([x, y, moved]),
                             np.column_stack([x[left] + Lx, y[left], moved[left]]),
                             np.column_stack([x[right] - Lx, y[right], moved[right]])])

    ax = drawn[f"fig1_{name}.png"].axes[0]
    (discs,) = ax.collections
    centres = discs.get_offsets()
    colours = discs.get_facecolor()
    still = matplotlib.colors.to_rgba(plot._STILL)
    light = matplotlib.colors.to_rgba(plot._MOVED)
    assert np.mean(still[:3]) < 0.3 < 0.7 < np.mean(light[:3])  # dark and light
    is_light = np.all(colours == light, axis=1)
    assert np.all(is_light | np.all(colours == still, axis=1))
    got = np.column_stack([centres, is_light])
    assert len(got) == N + left.sum() + right.sum()
    assert np.array_equal(_sorted_rows(got), _sorted_rows(expect))
    # to scale: diameter 2r in data units, and a data unit is as many pixels
    # across as up, so every disc is a circle of the grains' size
    assert discs._units == "xy"
    assert np.all(discs.get_widths() == 2 * r) and np.all(discs.get_heights() == 2 * r)
    (x0, y0), (x1, y1) = ax.transData.transform([(0.0, 0.0), (1.0, 1.0)])
    assert x1 - x0 == pytest.approx(y1 - y0, rel=1e-9)
    assert ax.get_xlim() == (0.0, Lx)
    lo, hi = ax.get_ylim()
    assert lo < 0.0 and hi >= y.max() + r  # the floor and the top grain inside
    # the floor at y = 0 and the hole in red over x = Lx/2 -+ R
    segs = {(tuple(line.get_xdata()), matplotlib.colors.to_hex(line.get_color()))
            for line in ax.lines if np.all(line.get_ydata() == 0.0)}
    red, black = matplotlib.colors.to_hex("tab:red"), "#000000"
    if R > 0:
        assert segs == {((0.0, Lx / 2 - R), black), ((Lx / 2 + R, Lx), black),
                        ((Lx / 2 - R, Lx / 2 + R), red)}
    else:
        assert segs == {((0.0, Lx), black)}
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts[:2] == [f"never moved ({(~moved).sum()})", f"moved ({moved.sum()})"]
    assert f"after {run} avalanches" in ax.get_title()


def _rho_edges():
    """Integer log bins of P(rho) by hand: the distinct ceil(10^(k/10)) below
    4097, and 4097 (docs/format.md, ``sigma_lsq``: 10 per decade)."""
    e = sorted({math.ceil(round(10.0 ** (k / 10), 9)) for k in range(37)})
    return np.array([v for v in e if v < 4097] + [4097])


def test_histograms_are_the_file_s_counts(runs, main_figures):
    # the points of Figs. 2, 3 and 4 against the totals of the file (h5py)
    _, _, drawn = main_figures
    with h5py.File(runs["main"], "r") as f:
        sc = {k: f["scenes"][k] for k in ("s000_R0.0", "s001_R1.0", "s002_R1.5")}

        # Fig. 2: P(phi) per degree, the initial piles (all scenes) and each
        # scene's steady state, at the centres of the 1-degree bins
        ax = drawn["fig2.png"].axes[0]
        init = sum(g["phi/initial"][...] for g in sc.values())
        first = next(line for line in ax.lines if line.get_label().startswith("initial"))
        assert np.array_equal(first.get_xdata(), np.arange(360) + 0.5)
        assert np.allclose(first.get_ydata(), init / init.sum(), rtol=1e-12, atol=0)
        steady = [line for line in ax.lines if line.get_label().startswith("steady")]
        assert len(steady) == 3 and len(ax.lines) == 4
        for line, g in zip(steady, sc.values(), strict=True):
            c = g["phi/steady"][...]
            assert c.sum() > 0
            assert f"R = {g.attrs['R']:g}" in line.get_label()
            assert np.allclose(line.get_ydata(), c / c.sum(), rtol=1e-12, atol=0)

        # Fig. 3: P(Δs) per unit length at the geometric bin centres, the
        # non-empty bins only (one marker series per scene, then its line)
        ax = drawn["fig3.png"].axes[0]
        marks = [line for line in ax.lines if line.get_linestyle() == "None"]
        assert len(marks) == 3
        for line, g in zip(marks, sc.values(), strict=True):
            c, e = g["ds/counts"][...], g["ds/edges"][...]
            m = c > 0
            assert np.allclose(line.get_xdata(), np.sqrt(e[:-1] * e[1:])[m], rtol=1e-12)
            assert np.allclose(line.get_ydata(), (c / np.diff(e) / c.sum())[m], rtol=1e-12)

        # Fig. 4: P(rho) per integer on the log bins, normalised by all
        # avalanches (the overflow too), with the jackknife over the two
        # replicas: P_j of the other replica alone, err = |P_0 - P_1| / 2
        ax = drawn["fig4.png"].axes[0]
        edges = _rho_edges()
        assert np.array_equal(edges, fit.rho_log_bins())
        width = np.diff(edges)
        centre = np.sqrt(edges[:-1] * (edges[1:] - 1.0))

        def binned(counts, n_all):
            return np.add.reduceat(counts[:4097], edges[:-1]) / width / n_all

        assert len(ax.containers) == 2  # the two scenes with a hole
        for eb, g in zip(ax.containers, (sc["s001_R1.0"], sc["s002_R1.5"]), strict=True):
            done = g["blocks/done"][...]
            assert list(done) == [2, 2]
            u = g["blocks/rho"][:, :2].sum(axis=1)
            o = g["blocks/rho_overflow"][:, :2].sum(axis=1)
            total = u.sum(axis=0)
            assert np.array_equal(total, g["rho"][...])
            P = binned(total, total.sum() + o.sum())
            loo = [binned(total - u[j], total.sum() - u[j].sum() + o.sum() - o[j])
                   for j in (0, 1)]
            err = np.abs(loo[0] - loo[1]) / 2
            n = np.add.reduceat(total, edges[:-1])
            shown = n > 0
            # not an empty comparison: the bins 1, 2, 3, 4, 5-6 fill in any
            # 200 avalanches through a hole of R >= r (the rarest, rho = 5 or
            # 6, has P = 0.06 at R = 1, 12 of seed 5's 200: none in 200 has a
            # chance of 0.94^200 = 4e-6); seed 5's run fills 9 and 13 bins
            assert shown.sum() >= 5
            data, _, (bars,) = eb.lines
            assert np.allclose(data.get_xdata(), centre[shown], rtol=1e-12)
            assert np.allclose(data.get_ydata(), P[shown], rtol=1e-12, atol=0)
            seg = np.array(bars.get_segments())  # [point, (low, high), (x, y)]
            p, e = P[shown], err[shown]
            assert np.allclose(seg[:, 1, 1], p + e, rtol=1e-12, atol=1e-15)
            # a lower bar reaching zero is cut at P/10 on the log axis
            assert np.allclose(seg[:, 0, 1], p - np.minimum(e, 0.9 * p), rtol=1e-12,
                               atol=1e-15)


def test_no_state_no_configuration(runs, tmp_path):
    sc = load(runs["main"]).scenes[1]
    sc.state["have"][:] = False
    assert plot.fig_configuration(sc, tmp_path) is None
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_rho_only_file_has_no_phi_or_ds_figures(tmp_path, capsys):
    h5 = _run(tmp_path, "rho", RHO_JOB)
    out = tmp_path / "figs"
    assert plot.cmd_plot([str(h5), "-o", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert "fig2.png" not in names and "fig3.png" not in names
    assert {"fig1_s000_R1.0.png", "fig1_s001_R1.5.png", "fig4.png"} <= names
    assert names <= {"fig1_s000_R1.0.png", "fig1_s001_R1.5.png", "fig4.png", "sigma.png",
                     "mean_rho.png"}
    lines = capsys.readouterr().out.splitlines()
    assert sorted(lines) == sorted(f"wrote {out / n}" for n in names)


@pytest.mark.slow
def test_size_sweep_draws_the_extrapolation(tmp_path):
    h5 = _run(tmp_path, "sizes", SIZES_JOB)
    fits = fit.fit_data(load(h5))
    assert fits["ds_slope_inf"] is not None
    written = plot.plot_file(h5, tmp_path / "figs", fits=fits)
    names = {p.name for p in written}
    assert {"fig3.png", "fig3_extrapolation.png"} <= names
    assert not names & {"fig2.png", "fig4.png", "sigma.png", "mean_rho.png"}
    _check_png(tmp_path / "figs" / "fig3_extrapolation.png")


# ----------------------------------------------------------------- bad input
def _usage(argv):
    with pytest.raises(UsageError) as info:
        plot.cmd_plot(argv)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def test_missing_file(tmp_path):
    out = tmp_path / "figs"
    msg = _usage([str(tmp_path / "nope.h5"), "-o", str(out)])
    assert str(tmp_path / "nope.h5") in msg
    assert not out.exists()


def test_not_hdf5(tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_text("not an HDF5 file\n")
    out = tmp_path / "figs"
    msg = _usage([str(bad), "-o", str(out)])
    assert str(bad) in msg
    assert not out.exists()


def test_truncated_file(runs, tmp_path):
    data = runs["main"].read_bytes()
    cut = tmp_path / "cut.h5"
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "figs"
    msg = _usage([str(cut), "-o", str(out)])
    assert str(cut) in msg
    assert not out.exists()


def test_missing_output_parent(runs, tmp_path):
    out = tmp_path / "no" / "figs"
    msg = _usage([str(runs["main"]), "-o", str(out)])
    assert str(tmp_path / "no") in msg
    assert not (tmp_path / "no").exists()


def test_output_is_a_file(runs, tmp_path):
    out = tmp_path / "figs"
    out.write_text("")
    msg = _usage([str(runs["main"]), "-o", str(out)])
    assert str(out) in msg
    assert out.read_text() == ""


def test_bad_arguments():
    _usage([])


def test_a_file_with_nothing_to_draw_is_refused_and_makes_no_folder(runs, tmp_path):
    # a checkpoint before any block ended and before any replica kept its
    # state (so no initial pile was measured): no figure has data
    src = tmp_path / "empty.h5"
    src.write_bytes(runs["main"].read_bytes())
    with h5py.File(src, "r+") as f:
        for g in f["scenes"].values():
            g["blocks/done"][...] = 0
            g["state/have"][...] = False
    out = tmp_path / "figs"
    msg = _usage([str(src), "-o", str(out)])
    assert "nothing to draw" in msg and str(src) in msg
    assert not out.exists()


def test_failed_save_leaves_nothing(tmp_path, monkeypatch):
    import matplotlib.figure
    import matplotlib.pyplot as plt

    def broken(self, fname, **kw):
        Path(fname).write_bytes(b"\x89PNG half")
        raise RuntimeError("disk full")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", broken)
    fig = plt.figure()
    with pytest.raises(RuntimeError):
        plot._save(fig, tmp_path, "fig4.png")
    assert list(tmp_path.iterdir()) == []
    assert not plt.fignum_exists(fig.number)


@pytest.mark.slow
def test_sigterm_while_figures_are_written_leaves_no_temporary_file(runs, tmp_path):
    # SIGTERM used to end the process at once, leaving the .tmp files of the
    # figures drawn so far; now it unwinds through the writers' cleanup
    out = tmp_path / "figs"
    script = f"""
import os, signal, sys
import matplotlib.figure
from mpigran import cli
real = matplotlib.figure.Figure.savefig
calls = []
def savefig(self, fname, **kw):
    real(self, fname, **kw)
    calls.append(fname)
    if len(calls) == 2:
        os.kill(os.getpid(), signal.SIGTERM)
matplotlib.figure.Figure.savefig = savefig
before = signal.getsignal(signal.SIGTERM)
code = cli.main(["plot", {str(runs["main"])!r}, "-o", {str(out)!r}])
assert signal.getsignal(signal.SIGTERM) is before
sys.exit(code)
"""
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 128 + 15, (p.returncode, p.stderr)
    assert p.stderr.strip().splitlines()[-1] == "mpigran: terminated by SIGTERM"
    assert "Traceback" not in p.stderr
    left = list(out.iterdir()) if out.exists() else []
    assert left == [], left  # all figures or none, and no .tmp


# ----------------------------------------------------------------- numbers
def test_rho_jackknife_against_numpy():
    rng = np.random.default_rng(3)
    units = [np.bincount(rng.zipf(2.2, size=n).clip(max=4096), minlength=4097)
             for n in (400, 700, 550)]
    units[1][0] = 0
    centre, P, n, err = plot.rho_binned_jackknife(units)

    # directly: bins [e_b, e_b+1) of the integers, leave-one-replica-out
    edges = fit.rho_log_bins()
    U = np.array(units)
    total = U.sum(axis=0)

    def binned(c):
        return np.array([c[a:b].sum() / (b - a) / c.sum()
                         for a, b in zip(edges[:-1], edges[1:], strict=True)])

    assert np.allclose(P, binned(total))
    assert np.array_equal(n, [total[a:b].sum() for a, b in zip(edges[:-1], edges[1:],
                                                                strict=True)])
    loo = np.array([binned(total - u) for u in U])
    expect = np.sqrt(2.0 / 3.0 * ((loo - loo.mean(axis=0)) ** 2).sum(axis=0))
    assert np.allclose(err, expect, rtol=1e-12, atol=1e-15)
    # and the same as fit.jackknife of each bin's P
    for b in (0, 3, 10, 20):
        jk = fit.jackknife(units, lambda u, b=b: fit.log_binned_rho(u)[1][b])
        assert err[b] == pytest.approx(jk, rel=1e-12, abs=1e-15)
    assert np.all(err[n == 0] == 0)


def test_rho_jackknife_one_unit():
    c = np.zeros(4097, dtype=np.int64)
    c[[1, 2, 5]] = [10, 4, 1]
    centre, P, n, err = plot.rho_binned_jackknife([c])
    c0, P0, n0 = fit.log_binned_rho(c)
    assert np.array_equal(centre, c0) and np.array_equal(P, P0) and np.array_equal(n, n0)
    assert np.all(np.isnan(err))
