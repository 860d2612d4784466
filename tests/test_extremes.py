"""Scenes at the edges of the valid ranges (docs/limits.md).

Each test either runs the scene and checks MODEL.md's invariants after every
avalanche, or checks a clear refusal. ``Bin.check()`` is the invariant check:
no pair closer than ``2r - eps`` and no centre below the floor (a scan of
every grain), the grid against the positions, and, after an avalanche has
ended, a full scan that finds no grain able to move (every grain of the
final state stable). N is conserved when the bin still holds N finite
centres inside ``[0, Lx)``.
"""

import math

import h5py
import numpy as np
import pytest
from helpers import min_pair_distance, mpigran

from mpigran import Bin
from mpigran.bin import InvariantError
from mpigran.kernels.state import make_geometry

r = 1.0 / math.sqrt(2.0)  # the default grain radius
D = 2.0 * r


def assert_valid(b):
    """MODEL.md's invariants of a bin at rest, N conserved."""
    b.check()
    s = b.state()
    assert len(s["x"]) == b.N
    assert np.isfinite(s["x"]).all() and np.isfinite(s["y"]).all()
    assert ((0.0 <= s["x"]) & (s["x"] < b.geometry.Lx)).all()


def run_checked(b, n):
    """``n`` avalanches, each final state checked; returns rho and censored."""
    rho, cens = [], []
    for _ in range(n):
        out = b.run(1)
        assert_valid(b)
        rho.append(int(out.rho[0]))
        cens.append(bool(out.censored[0]))
    return np.array(rho), np.array(cens)


def smallest_Lx(r=r, delta=0.1, eps=1e-6):
    """The bound of ``make_geometry``: twice the reach of a move or of a
    deposition roll (a quarter circle, chord (2r + eps) sqrt 2)."""
    reach = 2 * r + eps + delta
    dep = 2 * r + eps + (2 * r + eps) * math.sqrt(2.0) + eps
    return 2.0 * max(reach, dep)


# --------------------------------------------------------------- the hole
@pytest.mark.parametrize("R", [0.0, 0.9 * r, r, 1.1 * r])
def test_holes_from_none_to_just_wider_than_a_grain(R):
    # MODEL.md: with R = 0 nothing flows out and rho = 1 always; a hole of any
    # width lets out a grain whose centre is inside it, so rho >= 1.
    b = Bin(N=300, Lx=20.0, R=R, delta=0.1, seed=11).deposit_pile()
    assert_valid(b)
    rho, cens = run_checked(b, 150)
    assert not cens.any()
    if R == 0.0:
        assert (rho == 1).all()
    else:
        assert (rho >= 1).all() and rho.max() > 1


@pytest.mark.parametrize("R, x, out", [
    (0.9 * r, 10.0 + 0.8 * r, True),   # centre inside a hole narrower than a grain
    (0.9 * r, 10.0 + 0.95 * r, False),  # just outside: the floor holds it
    (1e-9, 10.0, True),                 # a hole of 2e-9: the centre still drops
    (1e-9, 10.0 + 2e-9, False),
])
def test_a_hole_narrower_than_a_grain_passes_a_centred_grain(R, x, out):
    # MODEL.md: a centre with |x - x_h| < R that comes down to y <= r flows
    # out; the hole's edges are not contact points. x_h = Lx/2 = 10.
    b = Bin.from_positions([x], [2.0], 20.0, Ly=10.0, R=R, delta=math.pi * r, eps=1e-9)
    what, xn, yn = b.propose(0)
    if out:
        assert what == "out"
    else:
        assert what == "fall" and xn == x and yn == r  # the floor at y' = r


def test_a_hole_that_never_clogs_is_cut_off_and_counted_as_censored():
    # R + 2r just below Lx/2: the floor is two strips of width 2r + 1e-9 and
    # no arch spans the hole, so every avalanche runs to max_rho.
    Lx = 20.0
    R = Lx / 2 - D - 1e-9
    b = Bin(N=300, Lx=Lx, R=R, delta=0.1, max_rho=40, seed=3).deposit_pile()
    rho, cens = run_checked(b, 30)
    assert cens.all()
    assert (rho >= 40).all()  # cut off once rho reaches max_rho
    assert rho.max() < 40 + 300  # within the step that reached it


def test_a_censored_scene_is_counted_in_the_file_and_flagged_by_fit(tmp_path):
    job = tmp_path / "wide.toml"
    job.write_text("[run]\nseed = 4\nreplicas = 1\nblocks = 2\n"
                   f"[scene]\nN = 200\nLx = 12.0\nR = {6.0 - D - 1e-6!r}\ndelta = 0.1\n"
                   "max_rho = 25\ndiscard = 0\nmeasure = 6\n")
    out = tmp_path / "wide.h5"
    p = mpigran("run", job, "-o", out, "--quiet")
    assert p.returncode == 0, p.stderr
    with h5py.File(out, "r") as f:
        sc = f["scenes"][next(iter(f["scenes"]))]
        assert int(sc["blocks/censored"][...].sum()) == 6
        assert int(sc["blocks/avalanches"][...].sum()) == 6
    p = mpigran("fit", out)
    assert p.returncode == 0, p.stderr
    assert "6 of 6 avalanches censored" in p.stdout
    assert "lower bound" in p.stdout


# ------------------------------------------------------------ delta, eps
@pytest.mark.parametrize("delta, N, Lx, n", [
    (1e-4, 60, 10.0, 15),      # a thousand times finer than the suite's 0.1
    (math.pi * r, 300, 20.0, 100),  # the largest: a roll of a quarter turn
])
def test_delta_at_both_ends(delta, N, Lx, n):
    b = Bin(N=N, Lx=Lx, R=1.0, delta=delta, seed=5).deposit_pile()
    assert_valid(b)
    rho, cens = run_checked(b, n)
    assert not cens.any() and (rho >= 1).all()


def test_delta_above_a_quarter_turn_is_refused():
    with pytest.raises(ValueError, match=r"above pi r .* at most a quarter turn"):
        Bin(N=10, Lx=20.0, delta=math.pi * r * 1.001)


@pytest.mark.parametrize("eps", [1e-12, 1e-9, 1e-6, 1e-3, 1e-2])
def test_eps_over_ten_decades(eps):
    b = Bin(N=300, Lx=20.0, R=1.0, delta=0.1, eps=eps, seed=7).deposit_pile()
    assert_valid(b)
    rho, cens = run_checked(b, 100)
    assert not cens.any() and (rho >= 1).all()
    # the closest pair: at least 2r - eps (check() scans every pair too)
    s = b.state()
    assert min_pair_distance(s["x"], s["y"], 20.0) >= D - eps


def test_a_grain_creeping_along_its_pivot_keeps_its_distance_at_the_smallest_eps():
    # At eps = 1e-12 and delta = 1e-4 a grain rolled 1242 times in a row
    # about one pivot, each roll ended by touching a grain that crept ahead
    # of it. Each end point's rounding carried over to the next arm, in one
    # direction: after avalanche 9 the pair was 2r - 1.59e-12 apart. The arm
    # is now held at 2r - eps/2 or more.
    b = Bin(N=150, Lx=12.0, R=1.0, delta=1e-4, eps=1e-12, seed=1014).deposit_pile()
    for _ in range(10):
        b.run(1)
        s = b.state()
        assert min_pair_distance(s["x"], s["y"], 12.0) >= D - 1e-12
    b.check()


@pytest.mark.parametrize("eps, words", [(0.0, "eps must be positive"),
                                        (0.1 * r, "eps must be below r/10"),
                                        (1e-14, "within the rounding of coordinates")])
def test_eps_zero_and_too_large_are_refused(eps, words):
    with pytest.raises(ValueError, match=words):
        Bin(N=10, Lx=20.0, eps=eps)
    # the smallest eps: 16 units in the last place of the largest coordinate
    Bin(N=10, Lx=20.0, Ly=32.0, eps=16 * np.spacing(32.0))
    with pytest.raises(ValueError, match="rounding"):
        Bin(N=10, Lx=20.0, Ly=32.0, eps=15 * np.spacing(32.0))


# ------------------------------------------------------------ r and Lx
@pytest.mark.parametrize("radius", [r, 1.0, 2.5])
def test_larger_grains_in_a_bin_scaled_with_them(radius):
    # every length scaled by radius / r: the same scene in other units
    s = radius / r
    b = Bin(N=300, Lx=20.0 * s, r=radius, R=1.0 * s, delta=0.1 * s, eps=1e-6 * s,
            seed=9).deposit_pile()
    assert_valid(b)
    rho, cens = run_checked(b, 100)
    assert not cens.any() and (rho >= 1).all()


def test_a_grain_too_small_for_the_grid_is_refused():
    # cells of (2r - eps)/sqrt 2: r = 1e-4 in a bin of 50 by 200 would need
    # about 2e12 cells
    with pytest.raises(ValueError, match="make r larger or the bin smaller"):
        Bin(N=10, Lx=50.0, Ly=200.0, r=1e-4, eps=1e-6, delta=1e-4)


def test_the_smallest_valid_Lx_runs_and_one_below_is_refused():
    L = smallest_Lx()
    assert L == pytest.approx(6.8284, abs=1e-4)  # 2 (2r + eps)(1 + sqrt 2) + 4 eps
    with pytest.raises(ValueError, match="meets its own periodic image"):
        make_geometry(60, L, 40.0, r, 1.0, 0.1, 1e-6)
    b = Bin(N=60, Lx=float(np.nextafter(L, np.inf)), R=1.0, delta=0.1, seed=12)
    b.deposit_pile()
    assert_valid(b)
    rho, cens = run_checked(b, 100)
    assert not cens.any() and (rho >= 1).all()


# --------------------------------------------------------------- few grains
def test_one_and_two_grains_end_on_the_floor():
    # no grain can rest on one other (one support: it rolls off), so a pile
    # of one or two ends with every centre on the floor, y = r within eps
    for N in (1, 2):
        for seed in range(10):
            b = Bin(N=N, Lx=10.0, R=1.0, delta=0.1, seed=seed).deposit_pile()
            assert_valid(b)
            y = b.state()["y"]
            assert np.abs(y - r).max() <= 1e-6, (N, seed, y)


def test_one_grain_beside_the_hole_is_the_trigger_and_comes_back():
    # the grain lies on the floor between R and R + 2r from x_h = 5: the
    # trigger deletes it, it is redeposited, and lands on the floor again
    b = Bin.from_positions([5.0 + 1.0 + r], [r], 10.0, R=1.0, delta=0.1)
    rho, cens = run_checked(b, 1)
    assert rho[0] >= 1 and not cens[0]
    s = b.state()
    assert s["y"][0] == pytest.approx(r, abs=1e-6)
    assert abs(s["x"][0] - 5.0) >= 1.0  # outside the hole


def test_no_grain_beside_the_hole_is_a_clear_error():
    # a lone grain far from the hole: no arch to break (MODEL.md, the trigger)
    b = Bin.from_positions([1.0], [r], 10.0, R=1.0, delta=0.1)
    with pytest.raises(InvariantError, match="no grain lies beside the hole"):
        b.run(1)


def test_a_surface_that_leads_every_grain_into_the_hole_is_a_clear_error():
    # 80 grains in Lx = 20 at R = 1 (5.7 floor layers): this bin (seed 13,
    # the first of seeds 1 to 60 that does it) reaches, at avalanche 29, a
    # pile whose every release rolls into the hole; redeposition would loop
    # for ever. It stops after 10^6 releases of one grain.
    b = Bin(N=80, Lx=20.0, R=1.0, delta=0.1, seed=13).deposit_pile()
    with pytest.raises(InvariantError, match=r"all 1000000 releases of grain \d+ ended in the "
                       r"hole: .* the flow never ends"):
        for _ in range(100):
            b.run(1)


def test_a_bin_too_shallow_for_its_hole_fails_naming_scene_replica_and_avalanche(tmp_path):
    # 20 grains in Lx = 20 (1.4 floor layers) dig out the floor around the
    # hole within a few avalanches (docs/limits.md); the run stops in one line
    job = tmp_path / "thin.toml"
    job.write_text("[run]\nseed = 1\nreplicas = 1\nblocks = 1\n"
                   "[scene]\nN = 20\nLx = 20.0\nR = 1.0\ndelta = 0.1\n"
                   "discard = 0\nmeasure = 1000\n")
    p = mpigran("run", job, "-o", tmp_path / "thin.h5", "--quiet")
    assert p.returncode == 1
    msg = p.stderr.strip()
    assert "\n" not in msg and "Traceback" not in msg
    assert "scene s000, replica 0, " in msg and "no grain lies beside the hole" in msg


# ------------------------------------------------------------------ Ly
def test_a_pile_denser_than_hexagonal_is_refused_before_it_starts():
    # 400 grains of area pi r^2 in Lx = 10 below Ly = 12 (the grid's top
    # 12.96): packing above pi/sqrt(12) = 0.907, impossible
    with pytest.raises(ValueError, match="cannot fit below Ly = 12 in Lx = 10"):
        Bin(N=400, Lx=10.0, Ly=12.0, delta=0.1)


def test_a_job_whose_pile_cannot_fit_is_refused_and_writes_nothing(tmp_path):
    job = tmp_path / "tall.toml"
    job.write_text("[run]\nseed = 1\n[scene]\nN = 400\nLx = 10.0\nLy = 12.0\n")
    out = tmp_path / "tall.h5"
    p = mpigran("run", job, "-o", out)
    assert p.returncode == 2
    assert "N = 400 grains cannot fit below Ly = 12" in p.stderr
    assert "\n" not in p.stderr.strip() and not out.exists()


# ------------------------------------------------------- seam, degenerate roll
def test_a_pile_moved_onto_the_seam_is_the_same_pile():
    # R = 0 (no hole): the dynamics is invariant under a shift in x. Shift a
    # pile so that one floor grain sits at x = 0.0 exactly and another just
    # below Lx: every grain must find the same move as before the shift.
    Lx = 15.0
    b = Bin(N=200, Lx=Lx, R=0.0, delta=0.1, seed=13).deposit_pile()
    s = b.state()
    floor = np.flatnonzero(s["y"] < r + 1e-6)
    shift = Lx - s["x"][floor[0]]
    x = np.mod(s["x"] + shift, Lx)
    x[floor[0]] = 0.0
    c = Bin.from_positions(x, s["y"], Lx, R=0.0, delta=0.1)
    assert_valid(c)
    assert (c.state()["x"] == 0.0).sum() == 1
    near = np.flatnonzero((x < D) | (x > Lx - D))
    assert len(near) >= 2  # grains on both sides of the seam
    for n in range(200):
        a, xa, ya = b.propose(n)
        w, xw, yw = c.propose(n)
        assert a == w and yw == pytest.approx(ya, abs=1e-12)
    # and both run avalanches that keep every invariant
    run_checked(c, 50)


@pytest.mark.parametrize("s", [1e-3, 1e-9, 1e-15, 0.0, -1e-15, -1e-9])
def test_roll_towards_a_grain_at_distance_4r(s):
    # Pivot t and grain m on the floor, D_mt = 4r (1 - s). The paper's point
    # touching both, ((x_t + x_m)/2, r + sqrt(4r^2 - D_mt^2/4)), exists only
    # for D_mt <= 4r, and its square root goes to zero at 4r: the roll from
    # 80 deg (delta = pi r: up to a quarter turn) ends there, or for
    # D_mt > 4r at the pivot's height (x_t + 2r, r). Distances stay within eps.
    eps = 1e-9
    t = (5.0, r)
    d_mt = 4 * r * (1 - s)
    m = (t[0] + d_mt, r)
    a = math.radians(80.0)
    n = (t[0] + D * math.cos(a), r + D * math.sin(a))
    b = Bin.from_positions([t[0], n[0], m[0]], [t[1], n[1], m[1]], 20.0, Ly=20.0, R=0.0,
                           delta=math.pi * r, eps=eps)
    what, x, y = b.propose(1)
    assert what == "roll"
    if d_mt <= 4 * r:
        ex, ey = t[0] + d_mt / 2, r + math.sqrt(max(0.0, 4 * r * r - d_mt * d_mt / 4))
    else:
        ex, ey = t[0] + D, r
    assert x == pytest.approx(ex, abs=1e-12)
    # near 4r the height is the square root of a rounding-size number
    assert y == pytest.approx(ey, abs=1e-7)
    assert math.isfinite(x) and math.isfinite(y)
    assert abs(math.hypot(x - t[0], y - t[1]) - D) <= eps
    d_m = math.hypot(x - m[0], y - m[1])
    assert d_m >= D - eps
    if d_mt <= 4 * r:
        assert abs(d_m - D) <= eps  # it touches m
    else:
        assert d_m == pytest.approx(d_mt - D, abs=1e-14)  # beside t, short of m
    b.move(1)
    b.check()
