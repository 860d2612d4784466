"""Figures like the paper's, drawn only from what an mpigran file holds.

``mpigran plot FILE.h5 -o DIR`` writes, where the file holds what they need:

``fig1_<scene>.png``
    The saved configuration of the first replica of a scene that has one:
    discs of radius ``r`` to scale, grains that never moved since the
    initial pile dark, the others light; the floor and the hole.
``fig2.png``
    P(phi) of the contact vectors: the initial piles (dots) and the steady
    state of every scene observing ``phi`` (open circles).
``fig3.png``, ``fig3_extrapolation.png``
    P(Δs) of every scene observing ``ds`` with the fitted slope over its
    range; the slopes against ``Lx^-1/2`` with their extrapolation to an
    infinite bin, when it was fitted.
``fig4.png``
    P(rho) of every outflow scene (``rho`` observed, ``R > 0``) on integer
    log bins with jackknife error bars, and the least-squares lines.
``sigma.png``, ``mean_rho.png``
    The exponents and the mean outflow against ``R/r`` with the fitted laws.

Every PNG is written atomically (a temporary file in ``DIR``, then renamed),
so no half-written figure remains. Numbers come from ``fit.fit_data``.
"""

import math
import os
import re
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import EllipseCollection  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.ticker import FuncFormatter  # noqa: E402

from . import fit  # noqa: E402
from .bin import observe_edges  # noqa: E402
from .h5io import load  # noqa: E402
from .kernels.observe import PHI_EDGES  # noqa: E402

#: Resolution of the PNGs.
DPI = 150

#: Parameters that tell scenes apart in legends, in this order.
_LABEL_KEYS = ("R", "N", "Lx", "r", "delta", "eps")

_NAMES = {"R": "R", "N": "N", "Lx": "Lx", "r": "r", "delta": "δ", "eps": "ε"}

#: Shades of the grains in Fig. 1.
_STILL, _MOVED = "#3a3a3a", "#d9d9d9"


# ----------------------------------------------------------------- helpers
def _finite(v):
    """True for a finite number (not None, not NaN)."""
    return v is not None and isinstance(v, int | float | np.number) and math.isfinite(v)


def _num(v):
    """A number, or NaN for None."""
    return float(v) if _finite(v) else float("nan")


def _err(v):
    """An error bar: the number, or 0 where there is none."""
    return float(v) if _finite(v) else 0.0


def _fmt(v):
    """A parameter value for a legend or a title."""
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _pm(v, e, digits=3):
    """``v ± e`` (``v`` alone without a finite error)."""
    if _finite(e):
        return f"{v:.{digits}g} ± {e:.2g}"
    return f"{v:.{digits}g}"


def _label(scene, scenes, always=()):
    """Legend text of ``scene``: the parameters in ``always`` and those that
    differ among ``scenes``."""
    keys = [k for k in _LABEL_KEYS
            if k in always or len({_fmt(s.params.get(k)) for s in scenes}) > 1]
    return ", ".join(f"{_NAMES[k]} = {_fmt(scene.params.get(k))}" for k in keys)


def _length_unit(scenes):
    """Axis text of the length unit of ``scenes``."""
    radii = sorted({float(s.params["r"]) for s in scenes})
    if len(radii) == 1:
        return f"grid units; grain radius r = {radii[0]:.3g}"
    return "grid units"


def _filename(name):
    """A scene name made safe as part of a file name."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", name)


#: The resolution of the figures being drawn (``plot_file(..., dpi=)``).
_dpi = [DPI]


#: While ``plot_file`` draws, the figures written to temporary files and not
#: yet renamed, as (temporary file, final path); None outside it.
_pending = [None]


def _save(fig, outdir, name):
    """Write ``fig`` as ``outdir/name`` atomically and close it (inside
    ``plot_file``: to a temporary file that it renames with the others)."""
    path = Path(outdir) / name
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=outdir)
    os.close(fd)
    try:
        fig.savefig(tmp, format="png", dpi=_dpi[0], bbox_inches="tight", pad_inches=0.08)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; a figure is not
        if _pending[0] is None:
            os.replace(tmp, path)
        else:
            _pending[0].append((tmp, path))
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    finally:
        plt.close(fig)
    return path


def _outflow_scenes(data):
    """Scenes with an outflow histogram and a hole."""
    return [s for s in data.scenes
            if "rho" in s.observe and s.params["R"] > 0 and s.total("rho").sum() > 0]


def _law_groups(fits, kind, members):
    """The groups of scenes the laws of ``kind`` (``"rho"`` or ``"ds"``) were
    fitted over: ``(scene names, dict of the law's numbers)`` pairs.

    One group (every scene in ``members``, the top-level numbers) unless the
    fits list several in ``groups``.
    """
    if fits.get("groups"):
        return [(list(g["scenes"]), g) for g in fits["groups"] if g.get("kind") == kind]
    return [(list(members), fits)] if members else []


def _line_through(x, y, slope):
    """Intercept of the least-squares line of fixed ``slope`` through
    ``(x, y)`` (an unweighted least-squares line passes through the centroid)."""
    return float(np.mean(y) - slope * np.mean(x))


def _fitted_line(ax, centre, P, shown, exponent, err, rng, label, scale=1.0, **style):
    """Draw ``P ~ x^-exponent`` over the fitted range ``rng = [lo, hi]``,
    through the fitted bins (the shown ones with centre in the range), times
    ``scale``, labelled ``label`` with ``{}`` replaced by ``exponent ± err``;
    nothing when the fit has no exponent or fewer than two bins."""
    if not _finite(exponent) or rng is None:
        return
    lo, hi = rng
    sel = shown & (centre >= lo) & (centre <= hi)
    if sel.sum() < 2:
        return
    a = _line_through(np.log10(centre[sel]), np.log10(P[sel]), -exponent)
    xx = np.array([lo, hi])
    ax.plot(xx, scale * 10.0**a * xx**-exponent, label=label.format(_pm(exponent, err)),
            **style)


# ----------------------------------------------------------------- numbers
def rho_binned_jackknife(units, edges=None, overflow=False):
    """P(rho) on integer log bins with a jackknife error per bin.

    Parameters
    ----------
    units : sequence of array of int
        The resampling units of a scene (``fit.resampling_units(scene,
        ["rho"])[0]``): one count vector ``counts[k]`` per replica or block.
    edges : array of int, optional
        Bin edges (``fit.rho_log_bins`` of the histogram's length by default).
    overflow : bool
        The last entry of each vector counts the avalanches past the
        histogram (``["rho", "rho_overflow"]``): they count in the
        normalisation of ``P`` as they do in ``<rho>``.

    Returns
    -------
    centre, P, n, err : ndarray
        ``fit.log_binned_rho`` of the summed units and, per bin, the
        jackknife error of ``P`` (``fit.jackknife`` of that bin's ``P``
        over the units; NaN with fewer than two units).
    """
    units = np.asarray(units, dtype=np.int64)
    if units.ndim != 2 or len(units) == 0:
        raise ValueError("units must be a non-empty list of count vectors of one length")
    total = units.sum(axis=0)
    K = units.shape[1] - 1 if overflow else units.shape[1]

    def binned(v):
        return fit.log_binned_rho(v[:K], edges, total=int(v.sum()))

    centre, P, n = binned(total)
    m = len(units)
    if m < 2:
        return centre, P, n, np.full(len(P), np.nan)
    loo = np.array([binned(total - u)[1] for u in units])
    err = np.sqrt((m - 1) / m * np.sum((loo - loo.mean(axis=0)) ** 2, axis=0))
    return centre, P, n, err


# ----------------------------------------------------------------- figures
def fig_configuration(scene, outdir):
    """Fig. 1: the saved configuration of the first replica that has one.

    Returns
    -------
    pathlib.Path or None
        The PNG written, or None if the scene has no saved state.
    """
    have = np.asarray(scene.state["have"], dtype=bool)
    if not have.any():
        return None
    j = int(np.flatnonzero(have)[0])
    x = np.asarray(scene.state["x"][j], dtype=float)
    y = np.asarray(scene.state["y"][j], dtype=float)
    moved = np.asarray(scene.state["moved"][j], dtype=bool)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y, moved = x[ok], y[ok], moved[ok]
    p = scene.params
    Lx, r, R = float(p["Lx"]), float(p["r"]), float(p["R"])
    xh = Lx / 2.0  # the hole's centre (Bin: "half-width of the hole at x = Lx/2")
    fin = scene.finished()[j]
    run = int(scene.discard + scene.blocks["avalanches"][j][fin].sum())

    # periodic in x: the discs that cross a side are drawn on the other side too
    xs, ys, ms = [x], [y], [moved]
    for shift, near in ((Lx, x < r), (-Lx, x > Lx - r)):
        xs.append(x[near] + shift)
        ys.append(y[near])
        ms.append(moved[near])
    xs, ys, ms = np.concatenate(xs), np.concatenate(ys), np.concatenate(ms)

    top = float(np.max(y) + r) if len(y) else 4.0 * r
    ylo, yhi = -3.0 * r, top + 2.0 * r
    width = 6.4  # the axes get about 5.4 inches of it
    height = float(np.clip(5.4 * (yhi - ylo) / Lx + 1.4, 3.0, 14.0))
    fig, ax = plt.subplots(figsize=(width, height))
    d = np.full(len(xs), 2.0 * r)
    coll = EllipseCollection(d, d, np.zeros(len(xs)), units="xy",
                             offsets=np.column_stack([xs, ys]), offset_transform=ax.transData,
                             facecolors=np.where(ms[:, None], matplotlib.colors.to_rgba(_MOVED),
                                                 matplotlib.colors.to_rgba(_STILL)),
                             edgecolors="#202020", linewidths=0.2)
    ax.add_collection(coll)
    if R > 0:
        ax.plot([0.0, xh - R], [0.0, 0.0], color="black", lw=1.5)
        ax.plot([xh + R, Lx], [0.0, 0.0], color="black", lw=1.5)
        ax.plot([xh - R, xh + R], [0.0, 0.0], color="tab:red", lw=3.0, solid_capstyle="butt")
        ax.plot([xh - R, xh + R], [0.0, 0.0], "|", color="tab:red", ms=8, mew=1.5)
    else:
        ax.plot([0.0, Lx], [0.0, 0.0], color="black", lw=1.5)
    ax.set_xlim(0.0, Lx)
    ax.set_ylim(ylo, yhi)
    ax.set_aspect("equal")
    unit = _length_unit([scene])
    ax.set_xlabel(f"x ({unit})")
    ax.set_ylabel("y (grid units)")
    ax.set_title(f"N = {p['N']}, Lx = {Lx:g}, R = {R:g}: after {run} avalanches\n"
                 f"({scene.discard} discarded + {run - scene.discard} measured, replica {j})",
                 fontsize=9)
    handles = [Patch(facecolor=_STILL, edgecolor="#202020",
                     label=f"never moved ({int((~moved).sum())})"),
               Patch(facecolor=_MOVED, edgecolor="#202020", label=f"moved ({int(moved.sum())})")]
    if R > 0:
        handles.append(Line2D([], [], color="tab:red", lw=3.0,
                              label=f"hole, x = Lx/2 ± R = {xh:g} ± {R:g}"))
    ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.9)
    fig.tight_layout()
    return _save(fig, outdir, f"fig1_{_filename(scene.name)}.png")


def fig_phi(data, outdir):
    """Fig. 2: P(phi) of the initial piles and of the steady states.

    Returns
    -------
    pathlib.Path or None
    """
    scenes = [s for s in data.scenes if "phi" in s.observe]
    init = np.zeros(len(PHI_EDGES) - 1, dtype=np.int64)
    for s in scenes:
        init += s.phi_initial()
    steady = [(s, s.total("phi")) for s in scenes]
    steady = [(s, c) for s, c in steady if c.sum() > 0]
    if init.sum() == 0 and not steady:
        return None
    centre = 0.5 * (PHI_EDGES[:-1] + PHI_EDGES[1:])
    width = np.diff(PHI_EDGES)
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    if init.sum() > 0:
        ax.plot(centre, init / width / init.sum(), ".", color="black", ms=3,
                label=f"initial piles ({int(init.sum())} contact vectors)")
    for s, c in steady:
        lab = _label(s, [t for t, _ in steady])
        lab = f"steady state, {lab}" if lab else "steady state"
        ax.plot(centre, c / width / c.sum(), "-o", mfc="none", ms=3, lw=0.8, markevery=2,
                label=lab)
    ax.set_xlim(0.0, 360.0)
    ax.set_xticks(np.arange(0, 361, 60))
    ax.set_xlabel("φ, angle of the contact vector to +x (degrees)")
    ax.set_ylabel("P(φ) (probability per degree)")
    ax.set_ylim(bottom=0.0)
    # below the axes: inside, it would hide one of the six peaks
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2,
              frameon=False)
    fig.tight_layout()
    return _save(fig, outdir, "fig2.png")


def fig_ds(data, fits, outdir):
    """Fig. 3: P(Δs) of every scene observing ``ds`` with its fitted slope,
    and the slopes' extrapolation in ``Lx^-1/2`` when it was fitted.

    Returns
    -------
    list of pathlib.Path
    """
    edges = observe_edges()
    scenes = [s for s in data.scenes if "ds" in s.observe and s.total("ds_counts").sum() > 0]
    if not scenes:
        return []
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    for s in scenes:
        counts = s.total("ds_counts")
        centre, P = fit.ds_density(counts, edges)
        m = counts > 0
        lab = _label(s, scenes, always=("N", "Lx"))
        # markers only: a line would bridge the empty bins between the
        # rounding-level displacements (~1e-16) and those above eps
        (line,) = ax.loglog(centre[m], P[m], "o", ms=2.5, label=lab)
        f = fits["scenes"].get(s.name, {})
        slope = f.get("ds_slope")
        _fitted_line(ax, centre, P, m, slope, f.get("ds_slope_err"), f.get("ds_range"),
                     "slope −{} (×3)", scale=3.0, ls="-", color=line.get_color(), lw=1.0)
    ax.set_xlabel(f"Δs, displacement in one avalanche ({_length_unit(scenes)})")
    ax.set_ylabel("P(Δs) (per grid unit)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    out = [_save(fig, outdir, "fig3.png")]
    p = _fig_ds_extrapolation(data, fits, scenes, outdir)
    if p is not None:
        out.append(p)
    return out


def _fig_ds_extrapolation(data, fits, scenes, outdir):
    groups = [(names, g) for names, g in _law_groups(fits, "ds", [s.name for s in scenes])
              if _finite(g.get("ds_slope_inf"))]
    if not groups:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    allx = []
    for names, g in groups:
        rows = [fits["scenes"][n] for n in names if n in fits["scenes"]]
        pts = [(r["Lx"] ** -0.5, r["ds_slope"], _err(r.get("ds_slope_err"))) for r in rows
               if _finite(r.get("ds_slope"))]
        if not pts:
            continue
        x, y, e = map(np.array, zip(*pts, strict=True))
        allx.extend(x)
        a, ae = g["ds_slope_inf"], g.get("ds_slope_inf_err")
        b = g.get("ds_slope_L_coef")
        if not _finite(b):  # the top-level fits do not keep the line's slope
            b = fit.extrapolate_ds(rows).get("ds_slope_L_coef")
        suffix = ""
        if len(groups) > 1:
            suffix = " (" + _label(data.scene(names[0]), data.scenes) + ")"
        eb = ax.errorbar(x, y, yerr=e, fmt="o", capsize=3, label="fitted slopes" + suffix)
        if _finite(b):
            xx = np.linspace(0.0, 1.1 * x.max(), 50)
            ax.plot(xx, a + b * xx, "-", color=eb[0].get_color(), lw=1,
                    label=f"a + b Lx^-1/2, slope at Lx → ∞: {_pm(a, ae)}")
        ax.errorbar([0.0], [a], yerr=[_err(ae)], fmt="s", mfc="none", capsize=3,
                    color=eb[0].get_color())
    if not allx:
        plt.close(fig)
        return None
    ax.set_xlim(-0.04 * max(allx), 1.15 * max(allx))
    ax.axvline(0.0, color="0.7", lw=0.6)
    ax.set_xlabel("Lx^-1/2 (grid units^-1/2)")
    ax.set_ylabel("slope of P(Δs) (minus the log-log slope)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, outdir, "fig3_extrapolation.png")


def fig_rho(data, fits, outdir):
    """Fig. 4: P(rho) of every outflow scene, log-binned, with jackknife
    error bars and the least-squares line over its range.

    Empty bins are left out; a lower error bar that would reach zero is cut
    at a tenth of the point (the axis is logarithmic).

    Returns
    -------
    pathlib.Path or None
    """
    scenes = _outflow_scenes(data)
    if not scenes:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    for s in scenes:
        units, kind = fit.resampling_units(s, ["rho", "rho_overflow"])
        centre, P, n, err = rho_binned_jackknife(units, overflow=True)
        m = n > 0
        e = np.where(np.isfinite(err), err, 0.0)[m]
        lower = np.minimum(e, 0.9 * P[m])  # a bar reaching zero is cut at P/10 (log axis)
        lab = _label(s, scenes, always=("R",))
        eb = ax.errorbar(centre[m], P[m], yerr=[lower, e], fmt="o-", ms=3, lw=0.8,
                         capsize=2, label=f"{lab} ({len(units)} {kind}s)")
        colour = eb[0].get_color()
        f = fits["scenes"].get(s.name, {})
        sig = f.get("sigma_lsq")
        _fitted_line(ax, centre, P, m, sig, f.get("sigma_lsq_err"), f.get("lsq_range"),
                     "σ_lsq = {}", ls="--", color=colour, lw=1.4)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("ρ, grains flowed out in one avalanche (grains)")
    ax.set_ylabel("P(ρ) (probability per grain)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, outdir, "fig4.png")


def fig_laws(data, fits, outdir):
    """``sigma.png`` and ``mean_rho.png``: the exponents and the mean outflow
    against ``R/r`` with the fitted laws.

    Returns
    -------
    list of pathlib.Path
    """
    scenes = _outflow_scenes(data)
    groups = _law_groups(fits, "rho", [s.name for s in scenes])
    out = []
    rows = {s.name: fits["scenes"].get(s.name, {}) for s in scenes}
    several = len(groups) > 1

    def group_suffix(names):
        return " (" + _label(data.scene(names[0]), scenes) + ")" if several else ""

    def xs(names, key):
        pts = [(rows[n]["R"] / rows[n]["r"], rows[n][key], _err(rows[n].get(key + "_err")))
               for n in names if n in rows and _finite(rows[n].get(key))]
        return tuple(map(np.array, zip(*pts, strict=True))) if pts else None

    # sigma against R/r
    if any(_finite(r.get(k)) for r in rows.values() for k in ("sigma_lsq", "sigma_mle")):
        fig, ax = plt.subplots(figsize=(6.4, 4.4))
        xmax = 0.0
        for names, g in groups:
            sfx = group_suffix(names)
            for key, law, fmt, shift in (("sigma_lsq", "k", "o", -0.01),
                                         ("sigma_mle", "k_mle", "s", 0.01)):
                p = xs(names, key)
                if p is None:
                    continue
                x, y, e = p
                xmax = max(xmax, float(x.max()))
                tag = key.split("_")[1]
                eb = ax.errorbar(x * (1 + shift), y, yerr=e, fmt=fmt, mfc="none", capsize=3,
                                 label=f"σ_{tag}{sfx}")
                k = g.get(law)
                if _finite(k):
                    xx = np.linspace(0.0, 1.1 * float(x.max()), 20)
                    ax.plot(xx, k * xx, "--" if tag == "lsq" else ":", color=eb[0].get_color(),
                            lw=1, label=f"σ_{tag} = k R/r, k = {_pm(k, g.get(law + '_err'))}")
        ax.set_xlim(0.0, 1.1 * xmax if xmax > 0 else None)
        ax.set_ylim(bottom=0.0)
        ax.set_xlabel("R/r, hole half-width over grain radius")
        ax.set_ylabel("σ, exponent of P(ρ) ~ ρ^-σ")
        ax.legend(fontsize=7)
        fig.tight_layout()
        out.append(_save(fig, outdir, "sigma.png"))

    # <rho> against R/r
    if any(_finite(r.get("mean_rho")) and r["mean_rho"] > 0 for r in rows.values()):
        fig, ax = plt.subplots(figsize=(6.4, 4.4))
        for names, g in groups:
            p = xs(names, "mean_rho")
            if p is None:
                continue
            x, y, e = p
            sfx = group_suffix(names)
            lower = np.minimum(e, 0.9 * y)
            eb = ax.errorbar(x, y, yerr=[lower, e], fmt="o", capsize=3, label=f"⟨ρ⟩{sfx}")
            c = eb[0].get_color()
            xx = np.linspace(max(0.0, float(x.min()) - 0.1), float(x.max()) + 0.1, 50)
            alpha = g.get("alpha")
            if _finite(alpha):
                ax.plot(xx, np.exp(alpha * (xx - 1.0)), "--", color=c, lw=1,
                        label=f"exp(α (R/r − 1)), α = {_pm(alpha, g.get('alpha_err'))}")
            af, A = g.get("alpha_free"), g.get("A")
            if _finite(af) and _finite(A):
                ax.plot(xx, A * np.exp(af * (xx - 1.0)), ":", color=c, lw=1.2,
                        label=f"A exp(α (R/r − 1)), A = {_pm(A, g.get('A_err'))}, "
                              f"α = {_pm(af, g.get('alpha_free_err'))}")
        ax.set_yscale("log")
        plain = FuncFormatter(lambda v, _: f"{v:g}")
        ax.yaxis.set_major_formatter(plain)
        lo, hi = ax.get_ylim()
        if hi < 30.0 * lo:  # under about a decade and a half: label the minor ticks too
            ax.yaxis.set_minor_formatter(plain)
        ax.set_xlabel("R/r, hole half-width over grain radius")
        ax.set_ylabel("⟨ρ⟩, mean outflow per avalanche (grains)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        out.append(_save(fig, outdir, "mean_rho.png"))
    return out


# ----------------------------------------------------------------- entry points
def plot_file(path, outdir, fits=None, dpi=DPI):
    """Draw every figure an mpigran file holds what it needs for.

    Parameters
    ----------
    path : str or path-like
        The HDF5 file of a run (or a checkpoint, or a merge).
    outdir : str or path-like
        Folder of the PNGs; made if missing (its parent must exist).
    fits : dict, optional
        The result of ``fit.fit_data`` of the file (default: the fits stored
        in the file by ``mpigran fit``, else computed afresh).
    dpi : float
        Resolution of the PNGs (dots per inch).

    Returns
    -------
    list of pathlib.Path
        The PNGs written, in the order written.

    Raises
    ------
    h5io.FormatError
        For a missing, unreadable, truncated or foreign file.
    FileNotFoundError
        If the parent folder of ``outdir`` does not exist.
    NotADirectoryError
        If ``outdir`` exists and is not a folder.
    """
    outdir = Path(outdir)
    _check_outdir(outdir)
    data = load(path)
    if fits is None:
        fits = data.fits if data.fits is not None else fit.fit_data(data)
    made = not outdir.exists()
    outdir.mkdir(exist_ok=True)
    _dpi[0] = dpi
    written = []
    # all figures or none: each is drawn to a temporary file, and only when
    # every one is written are they renamed (a full disk keeps the old set)
    _pending[0] = []
    try:
        for s in data.scenes:
            p = fig_configuration(s, outdir)
            if p is not None:
                written.append(p)
        p = fig_phi(data, outdir)
        if p is not None:
            written.append(p)
        written.extend(fig_ds(data, fits, outdir))
        p = fig_rho(data, fits, outdir)
        if p is not None:
            written.append(p)
        written.extend(fig_laws(data, fits, outdir))
        for tmp, path in _pending[0]:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in _pending[0]:
            Path(tmp).unlink(missing_ok=True)
        if made and not any(outdir.iterdir()):
            outdir.rmdir()
        raise
    finally:
        _pending[0] = None
    return written


def _check_outdir(outdir):
    outdir = Path(outdir)
    parent = outdir.absolute().parent
    if outdir.exists() and not outdir.is_dir():
        raise NotADirectoryError(f"{outdir}: exists and is not a folder")
    if not outdir.exists() and not parent.is_dir():
        raise FileNotFoundError(f"{outdir}: the folder {outdir.parent} does not exist")


def _plot_parser():
    from .cli import _Parser

    p = _Parser(prog="mpigran plot",
                description="Draw the paper's figures (PNG) from an mpigran file.")
    p.add_argument("file", help="HDF5 file of a run, a checkpoint or a merge")
    p.add_argument("-o", "--output",
                   help="folder of the PNGs (made if missing); default: FILE_plots "
                        "beside the file")
    p.add_argument("--dpi", type=float, default=DPI,
                   help=f"resolution of the PNGs in dots per inch (default {DPI})")
    return p


def cmd_plot(argv):
    """``mpigran plot FILE.h5 [-o DIR]``: returns the exit code.

    Raises
    ------
    cli.UsageError
        One line, for a bad file or output folder; nothing is written then.
    """
    from .cli import UsageError
    from .h5io import FormatError

    args = _plot_parser().parse_args(argv)
    if not 10 <= args.dpi <= 1200:
        raise UsageError(f"--dpi {args.dpi:g}: must lie in [10, 1200]")
    src = Path(args.file)
    outdir = Path(args.output) if args.output else src.with_name(src.stem + "_plots")
    try:
        _check_outdir(outdir)
    except OSError as err:
        raise UsageError(str(err)) from None
    if not os.access(outdir if outdir.is_dir() else outdir.absolute().parent, os.W_OK):
        raise UsageError(f"{outdir}: is not writable")
    existed = outdir.exists()
    try:
        written = plot_file(src, outdir, dpi=args.dpi)
    except FormatError as err:
        raise UsageError(str(err)) from None

    if not written:
        if not existed and outdir.is_dir() and not any(outdir.iterdir()):
            outdir.rmdir()
        raise UsageError(f"{src}: nothing to draw (no finished block, and no initial pile "
                         "measured, of what a figure needs)")
    for p in written:
        print(f"wrote {p}")
    return 0


def running_means_figure(data, path):
    """Every replica's running ``<rho>`` against the avalanches it measured,
    one panel per outflow scene with a hole (``mpigran diagnose --figure``).

    Parameters
    ----------
    data : h5io.RunData
    path : str or Path
        The PNG to write (atomically).

    Returns
    -------
    Path
    """
    from .diagnose import running_means

    scenes = [sc for sc in data.scenes if "rho" in sc.observe and sc.params["R"] > 0]
    if not scenes:
        raise ValueError("no scene with a hole observes rho")
    cols = min(3, len(scenes))
    rows = math.ceil(len(scenes) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.4 * cols, 3.3 * rows), squeeze=False)
    for ax, sc in zip(axes.flat, scenes, strict=False):
        curves = running_means(sc)
        for j, av, mean in curves:
            ax.plot(av, mean, lw=1.0, marker=".", ms=3, label=f"{j}")
        ax.set_xlabel("avalanches measured")
        ax.set_ylabel(r"running $\langle\rho\rangle$")
        ax.set_title(f"{sc.name}: R = {sc.params['R']:g}, discard {sc.discard}", fontsize=9)
        if 1 < len(curves) <= 12:
            ax.legend(title="replica", fontsize=7, title_fontsize=7, ncol=2)
    for ax in axes.flat[len(scenes):]:
        ax.set_visible(False)
    fig.tight_layout()
    path = Path(path)
    return _save(fig, path.parent, path.name)
