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


#: no equivalence margins: the choice tests for differences alone
NO_MARGINS = {k: None for k in acc.MARGINS}


def test_choice_takes_the_largest_delta_that_passes_below():
    rows = [
        _row("a", 0.4, 1e-6, mean_rho=(3.0, 0.1)),   # 6.4 combined errors off: differs
        _row("a", 0.2, 1e-6, mean_rho=(2.3, 0.1)),   # 1.4
        _row("a", 0.1, 1e-6, mean_rho=(2.1, 0.1)),
        _row("a", 0.05, 1e-6, mean_rho=(2.1, 0.1)),  # the reference (smallest delta)
        _row("b", 0.4, 1e-6, P1=(0.40, 0.01)),
        _row("b", 0.2, 1e-6, P1=(0.40, 0.01)),
        _row("b", 0.1, 1e-6, P1=(0.45, 0.01)),       # 3.5 combined errors off
        _row("b", 0.05, 1e-6, P1=(0.40, 0.01)),
    ]
    c = acc.choose(rows, margins=NO_MARGINS)
    # b differs at 0.1, so nothing above 0.05 is chosen, even where it agrees
    assert c["delta"] == 0.05
    assert c["differ"] == {"delta=0.4": {"a": ["mean_rho"]}, "delta=0.1": {"b": ["P1"]}}
    rows[6]["P1"] = 0.41
    assert acc.choose(rows, margins=NO_MARGINS)["delta"] == 0.2
    # the same with NumPy numbers, as the rows of a file carry them
    for r in rows:
        for k in ("mean_rho", "mean_rho_err", "P1", "P1_err"):
            if k in r:
                r[k] = np.float64(r[k])
    rows[6]["P1"] = np.float64(0.45)
    assert acc.choose(rows, margins=NO_MARGINS)["delta"] == 0.05


def test_differences_are_tested_by_holm_step_down():
    """Two numbers compared per point (m = 2), rows without unit counts
    (normal law): Holm compares the larger |d|/s with the two-sided normal
    quantile of 0.05/2 (z = 2.2414) and, if it is beyond, the smaller with
    that of 0.05 (z = 1.9600). The rule before, 2 errors per number without
    a correction, called 2.1 a difference; Holm calls neither."""
    se = math.hypot(0.1, 0.1)

    def rows(za, zb):
        return [_row("a", 0.05, 1e-6, mean_rho=(2.0, 0.1)),
                _row("a", 0.1, 1e-6, mean_rho=(2.0 + za * se, 0.1)),
                _row("b", 0.05, 1e-6, P1=(0.4, 0.1)),
                _row("b", 0.1, 1e-6, P1=(0.4 - zb * se, 0.1))]

    c = acc.choose(rows(2.1, 2.0), margins=NO_MARGINS)
    assert c["delta"] == 0.1 and c["differ"] == {}
    c = acc.choose(rows(2.3, 2.0), margins=NO_MARGINS)  # 2.3 > 2.2414, then 2.0 > 1.96
    assert c["delta"] == 0.05 and c["differ"] == {"delta=0.1": {"a": ["mean_rho"],
                                                                 "b": ["P1"]}}
    c = acc.choose(rows(2.3, 1.9), margins=NO_MARGINS)  # the second stays
    assert c["differ"] == {"delta=0.1": {"a": ["mean_rho"]}}


def test_a_point_passes_only_with_its_difference_bounded_within_the_margins():
    """Bound |d| + z s with z = 1.6449, the one-sided normal quantile of
    0.05 (an intersection-union test needs no correction for the m = 2
    numbers); margins 5 % in <rho> and 0.01 in P(1). A margin in per cent
    is one of the relative difference a/b - 1, here 2.05/2 - 1 = 0.025,
    with the error sqrt((ea/b)^2 + (a eb/b^2)^2) = sqrt(0.005^2 +
    0.005125^2) = 0.0071600 for errors of 0.01."""
    rows = [_row("a", 0.05, 1e-6, mean_rho=(2.0, 0.01)),
            _row("a", 0.1, 1e-6, mean_rho=(2.05, 0.01)),
            _row("b", 0.05, 1e-6, P1=(0.40, 0.001)),
            _row("b", 0.1, 1e-6, P1=(0.405, 0.001))]
    margins = {"mean_rho": "5%", "P1": 0.01}
    c = acc.choose(rows, margins=margins)
    bounds = c["bounds"]["delta=0.1"]
    assert bounds["a"]["mean_rho"] == pytest.approx(0.025 + 1.644854 * 0.0071600,
                                                    rel=1e-5)  # 0.0368 <= 0.05
    assert bounds["b"]["P1"] == pytest.approx(0.005 + 1.644854 * math.hypot(1e-3, 1e-3),
                                              rel=1e-6)  # 0.0073 <= 0.01
    # both differences are significant (3.5 combined errors) but within
    # their margins: the point passes
    assert c["delta"] == 0.1 and c["outside"] == {} and c["failed"] == []
    assert c["differ"] == {"delta=0.1": {"a": ["mean_rho"], "b": ["P1"]}}
    assert acc.choice_lines(c)[1] == "- delta=0.1 (passes): differs: a mean_rho; b P1"
    # the same difference of <rho> with ten times the errors: not excluded
    # to be beyond the margin (0.025 + 0.118 > 0.05), though not significant
    rows[0]["mean_rho_err"] = rows[1]["mean_rho_err"] = 0.1
    c = acc.choose(rows, margins=margins)
    assert c["delta"] == 0.05 and c["differ"] == {"delta=0.1": {"b": ["P1"]}}
    assert c["failed"] == ["delta=0.1"]
    assert c["outside"]["delta=0.1"]["a"]["mean_rho"] == pytest.approx(
        [0.025 + 1.644854 * 0.071600, 0.05], rel=1e-5)
    # an absolute margin: |d| = 0.05, bound 0.05 + 1.6449 * 0.1414 = 0.283
    lines = acc.choice_lines(c)
    c2 = acc.choose(rows, margins={"mean_rho": 0.4, "P1": 0.01})
    assert c2["delta"] == 0.1 and c2["bounds"]["delta=0.1"]["a"]["mean_rho"] == pytest.approx(
        0.05 + 1.644854 * math.hypot(0.1, 0.1), rel=1e-6)
    # a relative margin about a reference of zero cannot be tested
    rows[0]["mean_rho"] = 0.0
    assert acc.choose(rows, margins=margins)["missing"] == {"delta=0.1": {"a": ["mean_rho"]}}
    assert "No coarser delta passes: 0.05 is the finest delta measured" in lines[1]
    assert lines[2] == "- delta=0.1: differs: b P1; not within the margins: a mean_rho"


def test_errors_of_few_replicas_are_read_as_student_t():
    """8 replicas on each side, equal errors: Welch-Satterthwaite gives
    (2 e^2)^2 / (2 e^4 / 7) = 14 degrees of freedom. One number compared:
    the bound is |d| + t s with t = 1.7613, the 0.95 quantile of Student's
    t with 14 (tables), where the normal quantile is 1.6449; and |d|/s =
    2.1 is significant under the normal law (p = 0.0357) but not under t
    (p = 0.0543 > 0.05)."""
    se = math.hypot(0.1, 0.1)
    ref = {**_row("a", 0.05, 1e-6, mean_rho=(2.0, 0.1)), "units": 8}
    row = {**_row("a", 0.1, 1e-6, mean_rho=(2.0 + 2.1 * se, 0.1)), "units": 8}
    d, s, dof = acc.difference(row, ref, "mean_rho")
    assert dof == pytest.approx(14.0, rel=1e-12) and s == pytest.approx(se, rel=1e-12)
    c = acc.choose([ref, row], margins=NO_MARGINS)
    assert c["delta"] == 0.1 and c["differ"] == {}
    assert c["bounds"]["delta=0.1"]["a"]["mean_rho"] == pytest.approx(
        (2.1 + 1.7613) * se, rel=1e-4)
    for r in (ref, row):
        del r["units"]  # no unit counts: the normal law
    c = acc.choose([ref, row], margins=NO_MARGINS)
    assert c["delta"] == 0.05 and c["differ"] == {"delta=0.1": {"a": ["mean_rho"]}}
    assert c["bounds"]["delta=0.1"]["a"]["mean_rho"] == pytest.approx(
        (2.1 + 1.6449) * se, rel=1e-4)


def test_a_number_not_measured_is_not_agreement():
    # A point whose number (or its error) is missing, or that was not run for
    # a base scene, used to pass: an interrupted file chose the largest delta.
    rows = [_row("a", d, 1e-6, mean_rho=(2.1, 0.1)) for d in (0.4, 0.2, 0.1)]
    rows += [_row("b", d, 1e-6, P1=(0.40, 0.01)) for d in (0.2, 0.1)]
    c = acc.choose(rows, margins=NO_MARGINS)
    assert c["delta"] == 0.2 and c["missing"] == {"delta=0.4": {"b": ["not measured"]}}
    rows[1]["mean_rho_err"] = None  # a, 0.2: no error
    c = acc.choose(rows, margins=NO_MARGINS)
    assert c["delta"] == 0.1 and c["missing"]["delta=0.2"] == {"a": ["mean_rho"]}
    rows[1]["mean_rho_err"] = 0.0  # an error of zero says nothing either
    c = acc.choose(rows, margins=NO_MARGINS)
    assert c["delta"] == 0.1 and c["missing"]["delta=0.2"] == {"a": ["mean_rho"]}
    rows[1]["mean_rho_err"] = 0.1
    rows[3]["P1"] = None  # b, 0.2 lacks P(1), which its reference has
    assert acc.choose(rows, margins=NO_MARGINS)["missing"]["delta=0.2"] == {"b": ["P1"]}
    # a number that applies to no point of a scene (<rho> without a hole) is
    # not compared; a point with no number at all does not pass
    assert acc.difference(_row("c", 0.1, 1e-6), _row("c", 0.2, 1e-6), "mean_rho") is None
    res = acc.compare_point([("c", _row("c", 0.1, 1e-6), _row("c", 0.2, 1e-6))])
    assert res["passes"] is False and res["bounds"] == {}


def test_choice_of_eps_stays_two_decades_below_the_ds_range_and_above_rounding():
    rows = [_row("a", 0.1, e, mean_rho=(2.0, 0.1)) for e in (1e-3, 1e-6, 1e-9, 1e-12)]
    for r in rows:
        r["Ly"] = 200.0  # rounding unit 2.8e-14: eps must exceed 2.8e-8
    # all agree: the largest eps <= 1e-4 / 100 is 1e-6, not 1e-3
    assert acc.choose(rows, margins=NO_MARGINS)["eps"] == 1e-6
    rows[1]["mean_rho"] = 3.0  # 1e-6 differs from the smallest, 1e-12
    c = acc.choose(rows, margins=NO_MARGINS)
    assert c["eps"] is None  # 1e-9 agrees but lies too near rounding
    assert set(c["differ"]) == {"eps=1e-06"}
    rows[1]["mean_rho"], rows[2]["mean_rho"] = 2.0, 3.0  # now 1e-9 is the odd one out
    c = acc.choose(rows, margins=NO_MARGINS)
    # tested upwards from the reference, the sequence stops at 1e-9: 1e-6,
    # though it agrees, is not chosen (as delta is not above a failure)
    assert c["eps"] is None and set(c["differ"]) == {"eps=1e-09"}
    # with the default margin (5 %, 0.1 here) errors of 0.1 bound nothing
    assert acc.choose(rows)["eps"] is None


def _outflow_units(sigma, replicas, avalanches, seed):
    """Jackknife units of an outflow scene (``fit.OUTFLOW_FIELDS``: the
    histogram, overflow, sum, avalanches) with rho drawn from a Zipf law
    P(rho) ~ rho^-sigma."""
    from mpigran.fit import RHO_BINS

    rng = np.random.default_rng(seed)
    units = []
    for _ in range(replicas):
        rho = rng.zipf(sigma, avalanches)
        h = np.bincount(np.minimum(rho, RHO_BINS), minlength=RHO_BINS + 1)
        units.append(np.concatenate([h[:RHO_BINS], [h[RHO_BINS], rho.sum(), avalanches]]))
    return units


def test_sigma_of_two_points_is_compared_on_the_range_they_share():
    from mpigran import fit

    a = {"sigma_lsq": 9.9, "sigma_lsq_err": 9.9, "units": 8, "lsq_range": [2.0, 300.0],
         "_rho_units": _outflow_units(2.2, 8, 4000, 1)}
    b = {"sigma_lsq": 0.1, "sigma_lsq_err": 0.1, "units": 8, "lsq_range": [14.5, 120.0],
         "_rho_units": _outflow_units(2.2, 8, 4000, 2)}
    (d, s, dof), rng = acc.sigma_difference(a, b)
    assert rng == [14.5, 120.0]
    sa, ea = fit.sigma_lsq_units(a["_rho_units"], 14.5, 120.0)
    sb, eb = fit.sigma_lsq_units(b["_rho_units"], 14.5, 120.0)
    # both refitted, neither the rows' own values (9.9, 0.1) on their ranges
    assert d == pytest.approx(sa - sb, rel=1e-12) and s == pytest.approx(math.hypot(ea, eb))
    # the law drawn: within 4 of their jackknife errors (8 units: Student's t
    # with 7 degrees of freedom exceeds 4 with p = 0.005) and the bias of
    # the log bins' geometric centres (below 0.02: test_fit.py); seeds 1 and
    # 2 give 2.03 +- 0.13 and 2.14 +- 0.07
    assert abs(sa - 2.2) < 4 * ea + 0.02 and abs(sb - 2.2) < 4 * eb + 0.02
    # ranges that do not overlap: sigma cannot be compared, the point fails
    b["lsq_range"] = [400.0, 900.0]
    assert acc.sigma_difference(a, b) == ("missing", None)
    res = acc.compare_point([("x", a, b)], compare=("sigma_lsq",))
    assert res["passes"] is False and res["missing"] == {"x": ["sigma_lsq"]}
    # rows read back from a report have no units: their own values
    assert acc.sigma_difference({k: a[k] for k in ("sigma_lsq", "sigma_lsq_err")},
                                b)[0][0] == pytest.approx(9.8)


def test_welch_satterthwaite_is_not_the_pooled_count():
    """na = 8, nb = 4 units, errors 0.1 and 0.2: (0.01 + 0.04)^2 /
    (1e-4 / 7 + 1.6e-3 / 3) = 4.565 degrees of freedom (pooled: 10)."""
    a = {**_row("a", 0.1, 1e-6, P1=(0.4, 0.1)), "units": 8}
    b = {**_row("a", 0.05, 1e-6, P1=(0.4, 0.2)), "units": 4}
    assert acc.difference(a, b, "P1")[2] == pytest.approx(4.5652, rel=1e-4)


def _packing_by_hand(path):
    """Per scene of a benchmark file, keyed by (N, R, delta, eps): the area
    fraction of the discs in the band ``4r <= y <= <y>`` of every snapshot
    ``[replica, block]`` (h5py and NumPy; docs/format.md, ``packing``). A
    disc whose centre lies ``d`` below a line has the area ``r^2 acos(d/r) -
    d sqrt(r^2 - d^2)`` above it (``d`` clipped to ``[-r, r]``), so the band
    holds ``above(lo) - above(hi)`` of it."""
    def above(t, yc, r):
        d = np.clip(t - yc, -r, r)
        return r * r * np.arccos(d / r) - d * np.sqrt(r * r - d * d)

    def band_fraction(y, r, Lx):
        lo, hi = 4 * r, y.mean()
        return np.sum(above(lo, y, r) - above(hi, y, r)) / (Lx * (hi - lo))

    out = {}
    with h5py.File(path, "r") as f:
        for g in f["scenes"].values():
            a = g.attrs
            r, Lx = float(a["r"]), float(a["Lx"])
            done, ys = g["blocks/done"][...], g["snapshots/y"][...]
            out[(int(a["N"]), float(a["R"]), float(a["delta"]), float(a["eps"]))] = np.array(
                [[band_fraction(ys[j, b], r, Lx) for b in range(done[j])]
                 for j in range(len(done))])
    return out


@pytest.mark.slow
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
    packing = _packing_by_hand(out)
    for row in rows:
        assert row["avalanches"] == 40 and row["seconds"] > 0
        assert row["avalanches_per_s"] == pytest.approx(40 / row["seconds"])
        # the packing fraction against the snapshots in the file: the mean
        # over the 4 snapshots, and the jackknife over the 2 replicas
        per = packing[(row["N"], row["R"], row["delta"], row["eps"])]
        assert per.shape == (2, 2) and row["units"] == 2
        assert row["packing"] == pytest.approx(per.mean(), rel=1e-12)
        assert row["packing_err"] == pytest.approx(abs(np.diff(per.mean(axis=1))[0]) / 2,
                                                   rel=1e-9, abs=1e-15)
        # and a BDRM pile's bulk: 0.739 to 0.755 for every delta and eps at
        # the paper's size (docs/accuracy.md). Single snapshots of these small
        # bins scatter by about 0.015 about it (sd of this run's 36, 0.719 to
        # 0.787; the 300 grains without a hole lie highest, their band being
        # nearest the ordered floor layers), so a mean of 4 lies within 0.05
        # of 0.747 by over 3 sd of one snapshot. A crystal (0.9069), a pile
        # with holes or a band that missed the discs falls outside.
        assert abs(row["packing"] - 0.747) < 0.05, row["packing"]
        # the Δs cut-off sits at eps (bins of a tenth of a decade)
        assert row["ds_cut"] == pytest.approx(math.log10(row["eps"]), abs=0.35)
    assert all(row["mean_rho"] is None for row in rows if row["base"] == "fig3")
    # no in-memory field reaches the JSON; sigma is compared on the range
    # the two points share
    assert not any(k.startswith("_") for row in rows for k in row)
    at = {(r["base"], r["delta"], r["eps"]): r for r in rows}
    choice = rep["choice"]
    for label, ranges in choice["sigma_ranges"].items():
        name, v = label.split("=")
        for base, rng in ranges.items():
            p = (base, float(v), 1e-6) if name == "delta" else (base, 0.1, float(v))
            q = ((base, choice["references"]["delta"], 1e-6) if name == "delta"
                 else (base, 0.1, choice["references"]["eps"]))
            a, b = at[p]["lsq_range"], at[q]["lsq_range"]
            assert rng == [max(a[0], b[0]), min(a[1], b[1])]
    assert choice["margins"] == {k: acc.MARGINS[k] for k in acc.COMPARED}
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


@pytest.mark.parametrize("opt, msg", [
    (["--margins", "P1=0.02,rho=3"], "'rho=3': give NAME=VALUE with NAME one of mean_rho"),
    (["--margins", "P1=-1"], "'P1=-1': the margin must be a positive number"),
    (["--margins", "mean_rho=x%"], "'mean_rho=x%': the margin must be a positive number"),
    (["--alpha", "1.5"], "'1.5' must lie between 0 and 1"),
])
def test_bad_margins_and_alpha_are_refused_in_one_line(tmp_path, opt, msg):
    r = mpigran("bench", "accuracy", "--report", tmp_path / "none.h5", *opt, timeout=120)
    assert r.returncode == 2 and msg in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_margins_option_keeps_the_other_defaults():
    m = acc._margins("P1=0.02, sigma_lsq=none,packing=0.5%")
    assert m == {**acc.MARGINS, "P1": 0.02, "sigma_lsq": None, "packing": "0.5%"}
    assert acc.margin_of("packing", m) == pytest.approx(0.005)
