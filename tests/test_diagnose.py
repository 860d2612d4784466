"""Ensemble diagnostics (``mpigran diagnose``) on synthetic block data with
known variance components, and on a run."""

import json
import math

import numpy as np
import pytest
from helpers import mpigran, run_job

from mpigran import diagnose as dg
from mpigran.fit import fit_data
from mpigran.h5io import SceneData, load

K = 1000  # avalanches per block


def scene(y, p1=None, R=0.0, discard=0, done=None):
    """A scene whose block ``b`` of replica ``j`` has mean outflow
    ``y[j, b]`` (to 1/K) over K avalanches and ``P(1) = p1[j, b]``."""
    y = np.asarray(y, dtype=float)
    m, n = y.shape
    p1 = np.full_like(y, 0.4) if p1 is None else np.asarray(p1)
    rho = np.zeros((m, n, 2), dtype=np.int64)  # bins 0 and 1: all a scene at R = 0 reads
    rho[..., 1] = np.round(p1 * K)
    blocks = {"avalanches": np.full((m, n), K, dtype=np.int64),
              "rho_sum": np.round(y * K).astype(np.int64), "rho": rho}
    return SceneData(name="s000", index=0, params={"R": R, "observe": ["rho"]},
                     discard=discard, done=np.full(m, n) if done is None else np.asarray(done),
                     blocks=blocks, state={}, snapshots=None,
                     replica_seed=np.zeros(m, dtype=np.int64),
                     replica_index=np.arange(m))


def by_name(diags, name):
    return next(d for d in diags if d.observable == name)


def test_components_recover_the_within_and_between_variance():
    # y = 5 + a_j + e_jb, a_j ~ N(0, 0.3^2), e_jb ~ N(0, 0.5^2), m = 2000, n = 20:
    # within W = 0.5^2 / 20 = 0.0125 (a replica mean's variance from its
    # blocks), sigma_b^2 = 0.09, B = 0.1025, R_hat = sqrt(19/20 + B/(n W)) =
    # sqrt(0.95 + 0.41) = 1.1662. Sampling errors: W 0.7 %, B 3.2 %.
    rng = np.random.default_rng(1)
    m, n = 2000, 20
    y = 5.0 + rng.normal(0, 0.3, (m, 1)) + rng.normal(0, 0.5, (m, n))
    d = by_name(dg.diagnose_scene(scene(y)), "mean_rho")
    assert d.replicas == m and d.blocks == n and d.avalanches_per_replica == n * K
    assert d.within == pytest.approx(0.0125, rel=0.03)
    assert d.sigma_b2 == pytest.approx(0.09, abs=0.013)
    assert d.between == pytest.approx(0.1025, abs=0.013)
    assert d.rhat == pytest.approx(1.1662, abs=0.02)
    # NumPy reference of the same data: the jackknife over blocks of a ratio
    # with equal denominators is the variance of the block means over n
    yq = np.round(y * K) / K
    assert d.within == pytest.approx(np.mean(yq.var(axis=1, ddof=1) / n), rel=1e-9)
    assert d.between == pytest.approx(yq.mean(axis=1).var(ddof=1), rel=1e-9)
    assert d.se == pytest.approx(math.sqrt(d.between / m), rel=1e-12)
    assert any("R_hat" in w for w in d.warnings)


def test_replicas_that_agree_have_rhat_one_and_no_warning():
    # no between-replica part: B = W within sampling, R_hat = 1 (+-0.01 for
    # m = 400: B/W has a relative error of sqrt(2/399) = 7 %, R_hat^2 moves by
    # 0.07/20)
    rng = np.random.default_rng(2)
    y = 3.0 + rng.normal(0, 0.4, (400, 20))
    d = by_name(dg.diagnose_scene(scene(y)), "mean_rho")
    assert d.rhat == pytest.approx(1.0, abs=0.01)
    assert d.sigma_b2 < 0.2 * d.within
    assert not any("R_hat" in w for w in d.warnings)
    assert d.drifting == []


def test_replicas_in_two_steady_states_are_flagged():
    # the R = 1.5 observation: nine replicas near 3.7 and near 5.8,
    # each stationary with block scatter 0.1
    rng = np.random.default_rng(3)
    level = np.array([3.7] * 5 + [5.8] * 4)[:, None]
    y = level + rng.normal(0, 0.1, (9, 12))
    d = by_name(dg.diagnose_scene(scene(y)), "mean_rho")
    assert d.rhat > 5
    assert d.sigma_b2 == pytest.approx(np.var([3.7] * 5 + [5.8] * 4, ddof=1), rel=0.2)
    w = " ".join(d.warnings)
    assert "R_hat" in w and "add replicas, not avalanches" in w
    assert d.drifting == [] and not any("drift" in x for x in d.warnings)


def _drift_by_hand(y):
    """The drift statistics of ``diagnose`` in plain NumPy (module docstring
    of ``mpigran.diagnose``) for blocks of K avalanches with mean outflows
    ``y`` (stored to 1/K): per replica the late half's mean minus the early
    half's, each half's error ``std(ddof=1) / sqrt(h)`` (the jackknife of a
    mean of equal blocks), ``z_j`` = difference / the two errors in
    quadrature; pooled: the replicas' mean difference over
    ``std(ddof=1) / sqrt(m)``."""
    from scipy.stats import t

    yq = np.round(np.asarray(y) * K) / K
    m, n = yq.shape
    h = n // 2
    early, late = yq[:, :h], yq[:, n - h:]
    diff = late.mean(axis=1) - early.mean(axis=1)
    se2 = (early.var(axis=1, ddof=1) + late.var(axis=1, ddof=1)) / h
    z_pooled = diff.mean() / (diff.std(ddof=1) / math.sqrt(m))
    return diff, diff / np.sqrt(se2), z_pooled, 2 * t.sf(abs(z_pooled), m - 1)


def test_a_drifting_replica_is_flagged_and_a_stationary_one_is_not():
    # replica 3 rises by 0.05 a block: late half - early half = 0.5 exactly,
    # plus noise of sd sqrt(2 * 0.1^2 / 10) = 0.045. Its halves' errors also
    # hold the rise within each half (variance of 0.05 b over 10 blocks:
    # 0.0229, besides the noise's 0.01), so z_3 is expected near 0.5 /
    # sqrt(2 (0.01 + 0.0229) / 10) = 6.2 (seed 4: 8.9, its noise and rise
    # happen to be anti-correlated); the other nine are stationary (a false
    # alarm at p < 0.01/10 each has a chance of 1 %: t tests with Welch
    # degrees of freedom)
    rng = np.random.default_rng(4)
    y = 2.5 + rng.normal(0, 0.1, (10, 20))
    y[3] += 0.05 * np.arange(20)
    d = by_name(dg.diagnose_scene(scene(y, discard=1200)), "mean_rho")
    assert d.drifting == [3]
    diff, z, _, _ = _drift_by_hand(y)
    assert np.allclose(d.drift_z, z, rtol=1e-9, atol=0)
    assert abs(diff[3] - 0.5) < 4 * math.sqrt(2 * 0.01 / 10)  # the construction
    assert any("replica(s) 3 drift" in w and "discard 1200" in w for w in d.warnings)
    assert max(abs(z) for i, z in enumerate(d.drift_z) if i != 3) < 4


def test_a_transient_shared_by_all_replicas_fails_the_pooled_test():
    # every replica relaxes as -0.3 exp(-b/5) over its 20 blocks: late half -
    # early half = 0.3 (1 - e^-2) (1 - e^-2) / (10 (1 - e^-0.2)) = 0.124, an
    # error of sqrt(2 * 0.3^2 / 10) = 0.134 per replica (z = 0.9: none
    # flagged), 0.0134 over 100 replicas (z = 9.2)
    rng = np.random.default_rng(5)
    y = 2.5 + rng.normal(0, 0.3, (100, 20)) - 0.3 * np.exp(-np.arange(20) / 5.0)
    d = by_name(dg.diagnose_scene(scene(y)), "mean_rho")
    # exactly the statistic of the docstring, in NumPy
    diff, _, z, p = _drift_by_hand(y)
    assert d.drift_pooled_z == pytest.approx(z, rel=1e-9)
    assert d.drift_pooled_p == pytest.approx(p, rel=1e-9)
    # and the data are what was built: the mean difference is normal about
    # 0.124 with sd 0.0134 (rounding to 1/K adds 1e-7), so it lies within 4 sd
    # of it (seed 5: 0.112, z = 8.7; z itself scatters by about sqrt(1 + 9.2^2
    # / (2 * 99)) = 1.2 about 9.2, a noncentral t)
    expect = 0.3 * (1 - math.exp(-2)) ** 2 / (10 * (1 - math.exp(-0.2)))
    assert expect == pytest.approx(0.1237, abs=1e-4)
    assert abs(diff.mean() - expect) < 4 * math.sqrt(2 * 0.09 / 10 / 100)
    assert d.drift_pooled_p < 1e-6 and d.drifting == []
    assert any("drift together" in w for w in d.warnings)


def test_a_stationary_ensemble_passes_the_pooled_test():
    rng = np.random.default_rng(6)
    y = 2.5 + rng.normal(0, 0.3, (40, 20))
    d = by_name(dg.diagnose_scene(scene(y)), "mean_rho")
    assert abs(d.drift_pooled_z) < 3 and d.drifting == []


def test_p1_is_diagnosed_like_mean_rho():
    # P(1) per block p = 0.45 + a_j + e: the same components as for y
    rng = np.random.default_rng(7)
    p = 0.45 + rng.normal(0, 0.01, (500, 10)) + rng.normal(0, 0.02, (500, 1))
    d = by_name(dg.diagnose_scene(scene(np.full((500, 10), 2.0), p1=p)), "P1")
    pq = np.round(p * K) / K
    assert d.within == pytest.approx(np.mean(pq.var(axis=1, ddof=1) / 10), rel=1e-9)
    assert d.sigma_b2 == pytest.approx(0.02 ** 2, rel=0.2)


def test_replicas_and_avalanches_needed_by_hand():
    # sigma_b^2 = 0.09, W = 0.0125 at A = 20000, m = 10:
    # e = 0.05: (0.09 + 0.0125) / 0.0025 = 41 replicas, at least 0.09 / 0.0025
    # = 36 however long; 10 replicas cannot (10 * 0.0025 < 0.09)
    assert dg.needed(0.09, 0.0125, 10, 20000, 0.05) == (41, 36, None)
    # e = 0.1: 10.25 -> 11 replicas, 9 at least; with 10 replicas W A / A' =
    # 10 * 0.01 - 0.09 = 0.01, A' = 0.0125 * 20000 / 0.01 = 25000
    assert dg.needed(0.09, 0.0125, 10, 20000, 0.1) == (11, 9, 25000)


def test_one_replica_uses_its_blocks_and_says_so():
    rng = np.random.default_rng(8)
    y = 2.0 + rng.normal(0, 0.2, (1, 16))
    d = by_name(dg.diagnose_scene(scene(y)), "mean_rho")
    yq = np.round(y * K) / K
    assert d.se == pytest.approx(math.sqrt(yq.var(ddof=1) / 16), rel=1e-9)
    assert math.isnan(d.rhat)
    assert any("one replica" in w for w in d.warnings)


def test_unequal_progress_uses_the_blocks_every_replica_has():
    rng = np.random.default_rng(9)
    y = 2.0 + rng.normal(0, 0.2, (4, 10))
    d = by_name(dg.diagnose_scene(scene(y, done=[10, 6, 8, 0])), "mean_rho")
    assert d.replicas == 3 and d.blocks == 6
    yq = np.round(y[:3, :6] * K) / K
    assert d.between == pytest.approx(yq.mean(axis=1).var(ddof=1), rel=1e-9)


JOB = """
[run]
seed = 3
replicas = 4
blocks = 6
[scene]
delta = 0.1
N = 300
Lx = 15.0
discard = 30
measure = 240
[sweep]
R = [0.0, 1.5]
"""


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    return run_job(tmp_path_factory.mktemp("diag"), JOB)[1]


def test_the_error_over_replicas_is_fits_jackknife(run_file):
    # equal blocks in every replica: <rho> is the mean of the replica means,
    # and the jackknife of a mean over m replicas is sqrt(var / m) exactly
    data = load(run_file)
    fits = fit_data(data)["scenes"]
    assert len(dg.diagnose(data)) == 3
    for d in dg.diagnose(data):
        f = fits[d.scene]
        key = {"mean_rho": "mean_rho", "P1": "P1", "sigma": "sigma_lsq"}[d.observable]
        assert d.value == pytest.approx(f[key], rel=1e-12)
        if d.observable != "sigma":  # sigma is not a ratio of sums
            assert d.se == pytest.approx(f[key + "_err"], rel=1e-9)
        assert d.replicas == 4 and d.blocks == 6


def test_diagnose_command_prints_writes_json_and_a_figure(run_file, tmp_path):
    js, fig = tmp_path / "d.json", tmp_path / "d.png"
    p = mpigran("diagnose", run_file, "--target-error", "0.05", "--json", js,
                "--figure", fig, "--replicas", "--scan-discard")
    assert p.returncode == 0, p.stderr
    assert "R_hat" in p.stdout and "s001_R1.5" in p.stdout
    assert "correlation with mean_rho across replicas" in p.stdout
    assert "stationary from discard" in p.stdout
    doc = json.loads(js.read_text())
    reps = doc["replicas"]["s001_R1.5"]
    assert [r["replica"] for r in reps] == [0, 1, 2, 3]
    assert all(0 <= r["never_moved"] <= 1 for r in reps)
    rows = doc["diagnostics"]
    assert {r["observable"] for r in rows} == {"mean_rho", "P1", "sigma"}
    for r, d in zip(rows, dg.diagnose(load(run_file), 0.05), strict=True):
        assert r["scene"] == "s001_R1.5"  # R = 0 has rho = 1: nothing to diagnose
        assert r["rhat"] == pytest.approx(d.rhat) and r["replicas_needed"] == d.replicas_needed
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    p = mpigran("info", run_file)
    assert p.returncode == 0 and "s001_R1.5: R_hat mean_rho " in p.stdout


@pytest.mark.parametrize("args, words", [
    (["MISSING"], "no such file"),
    (["FILE", "--target-error", "0"], "--target-error must be a positive number"),
    (["FILE", "--target-error", "x"], "--target-error must be a positive number"),
    (["FILE", "--json", "EXISTS"], "exists"),
    (["FILE", "--figure", "NOFOLDER"], "does not exist"),
    (["FILE", "--skip", "-1"], "--skip must be a whole number of blocks"),
    (["FILE", "--skip", "6"], "no replica has more than --skip 6 finished blocks"),
    (["FILE", "--json", "NEW", "--figure", "NEW"], "--json and --figure name the same file"),
])
def test_diagnose_refuses_bad_input_in_one_line(run_file, tmp_path, args, words):
    exists = tmp_path / "e.json"
    exists.write_text("keep")
    sub = {"FILE": str(run_file), "MISSING": str(tmp_path / "no.h5"), "EXISTS": str(exists),
           "NOFOLDER": str(tmp_path / "no" / "f.png"), "NEW": str(tmp_path / "new.out")}
    p = mpigran("diagnose", *[sub.get(a, a) for a in args])
    assert p.returncode == 2, (p.stdout, p.stderr)
    msg = p.stderr.strip()
    assert "\n" not in msg and "Traceback" not in msg and words in msg, msg
    assert exists.read_text() == "keep" and not (tmp_path / "no").exists()


def test_running_means_by_hand():
    # blocks of K avalanches with mean outflow 1, 2, 3: running means 1, 1.5, 2
    s = scene(np.array([[1.0, 2.0, 3.0], [2.0, 2.0, 2.0]]), done=[3, 2])
    (j0, a0, m0), (j1, a1, m1) = dg.running_means(s)
    assert (j0, j1) == (0, 1)
    assert list(a0) == [K, 2 * K, 3 * K] and list(m0) == [1.0, 1.5, 2.0]
    assert list(a1) == [K, 2 * K] and list(m1) == [2.0, 2.0]


def test_replica_table_by_hand():
    # Lx = 20, R = 1, r = 1/sqrt 2: the window near the hole is |x - 10| <
    # 1 + 4r = 3.83, y < 8r = 5.66, of area 2 * 3.83 * 5.66 = 43.3.
    r = 1 / math.sqrt(2)
    s = scene(np.array([[2.0, 4.0], [3.0, 3.0]]), R=1.0)
    s.params.update({"r": r, "Lx": 20.0, "eps": 1e-6})
    x = np.array([[10.0, 12.0, 1.0, 19.0], [10.0, 5.0, 15.0, 0.5]])
    y = np.array([[r, r, r, 9.0], [r, r, r, r]])  # on the floor, but one
    s.state = {"have": np.array([True, True]), "x": x, "y": y,
               "moved": np.array([[1, 0, 0, 0], [1, 1, 0, 1]], dtype=np.uint8)}
    # snapshots: two grains in the window at both block ends of replica 0,
    # one grain in replica 1
    s.snapshots = {"x": np.repeat(x[:, None, :], 2, axis=1),
                   "y": np.repeat(y[:, None, :], 2, axis=1)}
    rows = dg.replica_table(s)
    assert rows[0]["mean_rho"] == 3.0 and rows[1]["mean_rho"] == 3.0
    assert rows[0]["never_moved"] == 0.75 and rows[1]["never_moved"] == 0.25
    # in the window: replica 0 grains 0, 1 (moved, not): 0.5; replica 1 grain 0: 0
    assert rows[0]["never_moved_hole"] == 0.5 and rows[1]["never_moved_hole"] == 0.0
    area = 2 * (1 + 4 * r) * 8 * r
    assert rows[0]["packing_hole"] == pytest.approx(2 * math.pi * r * r / area, rel=1e-12)
    assert rows[1]["packing_hole"] == pytest.approx(math.pi * r * r / area, rel=1e-12)
    assert rows[0]["mean_y"] == pytest.approx((3 * r + 9) / 4) and rows[1]["mean_y"] == r
    # floor grains beyond x_h +- 2.414: replica 0 has 12.0 (2.0: within reach)
    # only on one side, so no gap; replica 1 has 5.0 and 15.0 (5 each side)
    assert math.isnan(rows[0]["floor_gap"]) and rows[1]["floor_gap"] == pytest.approx(10 - 2 * r)
    assert rows[1]["floor_gap_first"] == rows[1]["floor_gap"]


def test_floor_gap_by_hand():
    # x_h = 10, R = 1, 2r = 1.414: the trigger reaches |x - 10| <= 2.414.
    # Floor grains at 7.0 (3.0 left), 7.5 (2.5 left), 8.0 (in reach), 13.0
    # (3.0 right), 14.0; one at 12.5 off the floor (y = 2). Innermost beyond
    # reach: 2.5 left, 3.0 right: gap 2.5 + 3.0 - 2r.
    r = 1 / math.sqrt(2)
    x = [7.0, 7.5, 8.0, 13.0, 14.0, 12.5]
    y = [r, r + 1e-7, r, r, r, 2.0]
    assert dg.floor_gap(x, y, 20.0, 1.0, r, 1e-6) == pytest.approx(5.5 - 2 * r, abs=1e-12)
    # minimum images: x = 0.5 lies 9.5 left of x_h, x = 19.8 9.8 right of it
    assert dg.floor_gap([0.5, 19.8], [r, r], 20.0, 1.0, r, 1e-6) == pytest.approx(
        9.5 + 9.8 - 2 * r, abs=1e-12)
    assert math.isnan(dg.floor_gap([13.0], [r], 20.0, 1.0, r, 1e-6))


def test_correlations_against_numpy():
    rows = [{"replica": j, "blocks": 1, "mean_rho": m, "a": a, "flat": 1.0}
            for j, (m, a) in enumerate([(1.0, 2.0), (2.0, 3.5), (3.0, 6.5), (4.0, 8.0)])]
    c = dg.correlations(rows)
    assert c["a"][0] == pytest.approx(np.corrcoef([1, 2, 3, 4], [2, 3.5, 6.5, 8])[0, 1])
    assert math.isnan(c["flat"][0])


def test_skipping_blocks_removes_a_transient_and_the_scan_finds_it():
    # 30 replicas whose first 4 blocks sit 0.5 high, then stationary (block
    # scatter 0.1): with 0 or 1 block skipped the drift is clear; the scan
    # must pass from skip = 4 (discard 100 + 4 K) on, and fail before it
    rng = np.random.default_rng(10)
    y = 2.0 + rng.normal(0, 0.1, (30, 16))
    y[:, :4] += 0.5
    s = scene(y, discard=100)
    rows = dg.discard_scan(s)
    assert [r["skip"] for r in rows] == list(range(13))  # 16 - 12 = 4 blocks left
    assert not rows[0]["passes"] and not rows[1]["passes"]
    assert all(r["passes"] for r in rows[4:])
    assert rows[4]["discard"] == 100 + 4 * K
    d = by_name(dg.diagnose_scene(s, skip=4), "mean_rho")
    assert d.blocks == 12 and d.discard == 100 + 4 * K
    assert d.value == pytest.approx(np.round(y[:, 4:] * K).sum() / (30 * 12 * K), rel=1e-12)


def test_one_block_per_replica_says_why_there_is_no_rhat():
    rng = np.random.default_rng(11)
    d = by_name(dg.diagnose_scene(scene(2.0 + rng.normal(0, 0.2, (5, 1)))), "mean_rho")
    assert math.isnan(d.rhat) and d.replicas == 5
    assert any("one block per replica" in w for w in d.warnings)
    assert any("no drift test" in w for w in d.warnings)
