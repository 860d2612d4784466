"""The figures of ``mpigran plot``, drawn from small real runs."""

import subprocess
import sys
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from mpigran import fit, plot
from mpigran.cli import UsageError
from mpigran.h5io import load

ROOT = Path(__file__).resolve().parents[1]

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
    p = subprocess.run([sys.executable, str(ROOT / "run_ensemble.py"), str(job), "-o", str(out),
                        "--quiet"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("runs")
    return {"main": _run(folder, "main", MAIN_JOB)}


@pytest.fixture(scope="module")
def main_figures(runs, tmp_path_factory):
    out = tmp_path_factory.mktemp("figs") / "figures"
    return out, plot.plot_file(runs["main"], out)


def _check_png(path):
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200, img.shape
    flat = img[..., :3].reshape(-1, 3)
    assert np.ptp(flat, axis=0).max() > 0.5, f"{path.name} is (nearly) one colour"
    # more than a blank canvas: a good share of the pixels is not white
    assert np.mean(flat.min(axis=1) < 0.9) > 0.01, f"{path.name} is nearly blank"


def test_figures_of_a_full_run(main_figures):
    out, written = main_figures
    names = {p.name for p in written}
    assert names == {"fig1_s000_R0.0.png", "fig1_s001_R1.0.png", "fig1_s002_R1.5.png",
                     "fig2.png", "fig3.png", "fig4.png", "sigma.png", "mean_rho.png"}
    assert len(written) == len(names)
    assert {p.name for p in out.iterdir()} == names  # no temporary file left behind
    for p in written:
        assert p.parent == out
        _check_png(p)


def test_configuration_is_drawn_to_scale(main_figures):
    out, _ = main_figures
    img = mpimg.imread(out / "fig1_s002_R1.5.png")[..., :3]
    # grains that never moved are dark, the others light: both are present
    grey = img.mean(axis=2)
    assert np.mean(grey < 0.3) > 0.02
    assert np.mean(np.abs(grey - 0.85) < 0.03) > 0.05
    # the hole is marked in red
    red = (img[..., 0] > 0.7) & (img[..., 1] < 0.3) & (img[..., 2] < 0.3)
    assert red.sum() > 20


def test_no_state_no_configuration(runs, tmp_path):
    sc = load(runs["main"]).scenes[1]
    sc.state["have"][:] = False
    assert plot.fig_configuration(sc, tmp_path) is None
    assert list(tmp_path.iterdir()) == []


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
    import h5py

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
