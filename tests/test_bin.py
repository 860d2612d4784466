"""The bin as a whole: piles, avalanches, reproducibility, observables."""

import math
import os
import subprocess
import sys

import naive
import numpy as np
import pytest
from helpers import min_pair_distance

from mpigran import Bin, InvariantError
from mpigran.kernels import state
from mpigran.kernels.observe import DS_EDGES

r = 1.0 / math.sqrt(2.0)


@pytest.fixture(scope="module")
def pile4000():
    return Bin(N=4000, Lx=50.0, Ly=200.0, R=1.0, delta=0.1, eps=1e-6, seed=11).deposit_pile()


def test_bdrm_pile_is_stable_and_overlap_free(pile4000):
    b = pile4000
    x, y = b.initial
    # no pair closer than 2r - eps (NumPy, all pairs)
    assert min_pair_distance(x, y, 50.0) >= 2 * r - 1e-6
    # every grain stable, grid consistent (full scans of the kernels)
    b.check()
    # the initial pile (before the hole opened) was stable too
    ini = Bin.from_positions(x, y, 50.0, Ly=200.0, R=1.0, hole_open=False, delta=0.1)
    ini.check()
    assert all(ini.propose(n)[0] in ("floor", "supported", "blocked") for n in range(0, 4000, 7))
    # the pile's height: N grains of area pi r^2 at a packing near 0.8
    assert 120 < y.max() < 170


def test_avalanches_keep_pile_valid(pile4000):
    b = pile4000.clone(seed=5)
    out = b.run(100)
    assert out.rho.min() >= 1
    assert not out.censored.any()
    b.check()
    s = b.state()
    assert min_pair_distance(s["x"], s["y"], 50.0) >= 2 * r - 1e-6
    assert len(s["x"]) == 4000


@pytest.mark.slow
def test_ten_thousand_avalanches_keep_pile_valid(pile4000):
    # MODEL.md: after any number of moves every pair is >= 2r - eps apart
    b = pile4000.clone(seed=6)
    for _ in range(10):
        b.run(1000)
        b.check()
    s = b.state()
    assert min_pair_distance(s["x"], s["y"], 50.0) >= 2 * r - 1e-6


def test_same_seed_same_rho_and_resume():
    a = Bin(delta=0.1, N=400, Lx=16.0, R=1.0, seed=7).deposit_pile()
    b = Bin(delta=0.1, N=400, Lx=16.0, R=1.0, seed=7).deposit_pile()
    ra = a.run(60).rho
    rb = b.run(60).rho
    assert np.array_equal(ra, rb)
    saved = a.save()
    cont = a.run(60)
    c = Bin(delta=0.1, N=400, Lx=16.0, R=1.0, seed=999)
    c.restore(saved)
    cont2 = c.run(60)
    assert np.array_equal(cont.rho, cont2.rho)
    assert np.array_equal(cont.moves, cont2.moves)
    assert np.array_equal(a.state()["x"], c.state()["x"])
    assert np.array_equal(a.state()["moved"], c.state()["moved"])
    # a different seed gives a different sequence
    d = Bin(delta=0.1, N=400, Lx=16.0, R=1.0, seed=8).deposit_pile()
    assert not np.array_equal(d.run(60).rho, ra)


def test_no_hole_rho_is_one():
    # R = 0 (the paper's Fig. 3 scene): the trigger grain is all that leaves
    b = Bin(delta=0.1, N=300, Lx=20.0, R=0.0, seed=2).deposit_pile()
    out = b.run(50)
    assert np.all(out.rho == 1)
    assert out.moves.sum() > 0
    b.check()


def test_debug_mode_runs_and_catches_corruption():
    b = Bin(delta=0.1, N=150, Lx=12.0, R=1.0, seed=4, debug=True).deposit_pile()
    b.run(5)
    b.check()
    # overlap: put grain 1 half a diameter from grain 0
    c = b.clone(seed=1)
    cs = c.state_arrays
    cs.x[1] = cs.x[0]
    cs.y[1] = cs.y[0] + r
    with pytest.raises(InvariantError, match="grid|overlap|cell"):
        c.check()
    # grid and positions disagree
    c = b.clone(seed=1)
    ix, iy = np.argwhere(c.state_arrays.gid >= 0)[0]
    c.state_arrays.gid[ix, iy] = -1
    with pytest.raises(InvariantError, match="grid"):
        c.check()
    # a periodic copy (ghost column) that disagrees with its home cell
    c = b.clone(seed=1)
    g = c.geometry
    home = np.argwhere(c.state_arrays.gid[g.P:2 * g.P] >= 0)[0] + (g.P, 0)
    c.state_arrays.gid[home[0] + g.ncx, home[1]] = -1
    with pytest.raises(InvariantError, match="periodic copy"):
        c.check()
    # a grain moved into another cell behind the grid's back
    c = b.clone(seed=1)
    cs = c.state_arrays
    n = int(np.argmax(cs.y))
    cs.y[n] += 1.5 * g.cy
    with pytest.raises(InvariantError, match="grid"):
        c.check()
    # a grain that can move but is not in the active set: move a support
    # away behind the schedule's back (to the top of the grid, far from all)
    from mpigran.bin import insert_one
    from mpigran.kernels.grid import remove

    for n in range(150):
        c = b.clone(seed=1)
        cs = c.state_arrays
        left, right = c.supports(n)
        if left < 0 or right < 0:
            continue
        remove(c.geometry, cs.gid, cs.x, cs.y, left)
        cs.x[left] = 0.0
        cs.y[left] = c.geometry.Ly - 1.0
        insert_one(c, left)
        if c.propose(n)[0] in ("fall", "roll", "out"):
            break
    else:
        pytest.fail("no grain could be made mobile")
    with pytest.raises(InvariantError, match="not in the active set"):
        c.check()


def test_restore_keeps_debug_mode():
    # restore copied a fresh state over the counters before it read the
    # setting back: a resumed --debug run ran without its checks
    b = Bin(N=40, Lx=8.0, R=1.0, delta=0.1, seed=0, debug=True).deposit_pile()
    b.restore(b.save())
    assert b.debug
    plain = Bin(N=40, Lx=8.0, R=1.0, delta=0.1, seed=0).deposit_pile()
    plain.restore(b.save())
    assert not plain.debug  # a setting of the bin, not of the saved state


@pytest.mark.slow
def test_debug_mode_without_jit():
    code = (
        "from mpigran import Bin\n"
        "b = Bin(delta=0.1, N=40, Lx=8.0, R=1.0, seed=3, debug=True).deposit_pile()\n"
        "out = b.run(3)\n"
        "b.check()\n"
        "print('ok', int(out.rho.sum()))\n"
    )
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("ok")


def test_phi_histogram_hand_configurations():
    # two grains touching side by side: contact vectors at 0 and 180 degrees
    b = Bin.from_positions([5.0, 5.0 + 2 * r], [r, r], 20.0, Ly=10.0, R=0.0, delta=0.1)
    h = b.phi_histogram()
    assert h.sum() == 2 and h[0] == 1 and h[180] == 1
    # a third grain on top of both (hexagonal): 60 and 120 from below,
    # 240 and 300 from above
    top = (5.0 + r, r + 2 * r * math.sin(math.radians(60)))
    b = Bin.from_positions([5.0, 5.0 + 2 * r, top[0]], [r, r, top[1]], 20.0, Ly=10.0, R=0.0,
                           delta=0.1)
    h = b.phi_histogram()
    assert h.sum() == 6
    # rounding may put a vector a hair below its angle: allow the bin below
    for a in (0, 60, 120, 180, 240, 300):
        assert h[a] + h[a - 1] == 1


def test_phi_histogram_of_pile_counts_contacts(pile4000):
    b = pile4000
    s = b.state()
    dx = s["x"][:, None] - s["x"][None, :]
    dx -= 50.0 * np.round(dx / 50.0)
    dy = s["y"][:, None] - s["y"][None, :]
    d = np.hypot(dx, dy)
    np.fill_diagonal(d, np.inf)
    contact = d <= 2 * r + 1e-6
    h = b.phi_histogram()
    assert h.sum() == contact.sum()  # both vectors of every contact
    # each contact's vector from its grain of lower index (dx is x_i - x_j,
    # so -dx points from i to j), and its opposite 180 degrees on
    once = contact & (np.arange(len(d))[:, None] < np.arange(len(d))[None, :])
    ang = np.degrees(np.arctan2(-dy[once], -dx[once])) % 360.0
    j = np.floor(ang).astype(int) % 360
    ref = np.bincount(j, minlength=360) + np.bincount((j + 180) % 360, minlength=360)
    # rounding moves a vector lying on a bin edge (floor contacts at exactly
    # 0 and 180 degrees) into the neighbouring bin at most: the cumulative
    # counts agree to a few vectors out of ~2e4
    assert np.abs(np.cumsum(h) - np.cumsum(ref)).max() <= 10
    # the two vectors of one contact are opposite: P(phi) = P(phi + 180)
    # exactly, bin for bin (the vector from each side used to be computed
    # on its own, and across the seam the two roundings can differ)
    assert np.array_equal(h[:180], h[180:])


def test_displacement_histograms_match_positions():
    b = Bin(delta=0.1, N=500, Lx=20.0, R=0.0, seed=9).deposit_pile()
    b.run(20)
    total = np.zeros((3, len(DS_EDGES) - 1), np.int64)
    zeros = np.zeros(3, np.int64)
    for _ in range(15):
        before = b.state()
        out = b.run(1, observe=("rho", "ds"))
        after = b.state()
        left = b.left_last()
        stay = np.ones(500, bool)
        stay[left] = False
        ddx = after["x"] - before["x"]
        ddx = np.abs(ddx - 20.0 * np.round(ddx / 20.0))[stay]
        ddy = np.abs(after["y"] - before["y"])[stay]
        ds = np.hypot(ddx, ddy)
        for q, v in enumerate((ds, ddx, ddy)):
            ref = np.histogram(v[v > 0], bins=DS_EDGES)[0]
            assert np.array_equal(out.ds_counts[q], ref)
            assert out.ds_zeros[q] == np.count_nonzero(v == 0)
            assert out.ds_under[q] == np.count_nonzero((v > 0) & (v < DS_EDGES[0]))
        total += out.ds_counts
        zeros += out.ds_zeros
    assert total[0].sum() > 0


@pytest.mark.slow
def test_dx_is_the_unwrapped_displacement_also_beyond_half_the_bin():
    # In a narrow bin with long moves a grain can travel more than Lx/2 in
    # one avalanche; a minimum image of its net displacement would read
    # Lx - |dx|. Reference: the same avalanches run one time step per call
    # (a censored avalanche goes on with the same flow), the displacement
    # summed step by step, each step's a minimum image (a step moves a grain
    # at most delta = 1 < Lx/2 = 4).
    # (such a grain is rare: of seeds 1 to 40 only 35 makes one in 300
    # avalanches)
    Lx = 8.0
    b = Bin(N=200, Lx=Lx, R=2.5, delta=1.0, seed=35).deposit_pile()
    b.run(50)
    ref = b.clone(rng=np.random.Generator(np.random.PCG64()))
    ref.rng.bit_generator.state = b.rng.bit_generator.state
    ref.geometry = ref.geometry._replace(max_steps=1)
    total = np.zeros((3, len(DS_EDGES) - 1), np.int64)
    expect = np.zeros_like(total)
    beyond = 0
    for _ in range(300):
        total += b.run(1, observe=("rho", "ds")).ds_counts
        dx = np.zeros(200)
        dy = np.zeros(200)
        stay = np.ones(200, bool)
        while True:
            before = ref.state()
            censored = ref.run(1).censored[0]
            after = ref.state()
            stay[ref.left_last()] = False
            d = after["x"] - before["x"]
            dx += d - Lx * np.round(d / Lx)
            dy += after["y"] - before["y"]
            if not censored:
                break
        assert np.array_equal(after["x"], b.state()["x"])  # the same trajectory
        ax, ay = np.abs(dx[stay]), np.abs(dy[stay])
        beyond += np.count_nonzero(ax > Lx / 2)
        for q, v in enumerate((np.hypot(ax, ay), ax, ay)):
            expect[q] += np.histogram(v[v > 0], bins=DS_EDGES)[0]
    assert beyond >= 1  # the case this test is about happened
    # the sums of many steps round otherwise than one difference of the end
    # points: a value may fall into the next bin (at most a few of ~1e4)
    for q in range(3):
        assert total[q].sum() == expect[q].sum()
        assert np.abs(np.cumsum(total[q] - expect[q])).max() <= 3
    far = DS_EDGES[:-1] >= Lx / 2
    assert total[1][far].sum() == expect[1][far].sum() >= 1


def test_opening_flow_drains_and_clogs():
    # MODEL.md "Opening the hole": the grains on the floor inside the hole
    # lose their footing, flow out (counted, redeposited) and the pile flows
    # until an arch over the hole stops it. Seed 2: its opening flow goes on
    # beyond the grains on the floor in the hole (seed 1 only drops the one
    # floor grain); what is asserted holds for any seed.
    Lx, R, eps = 20.0, 1.5, 1e-6
    b = Bin(delta=0.1, N=600, Lx=Lx, R=R, eps=eps, seed=2).deposit_pile(open_hole=False)
    s0 = b.state()
    over0 = np.abs(naive.min_image(s0["x"] - 0.5 * Lx, Lx)) < R
    on_floor0 = np.flatnonzero(over0 & (s0["y"] - r <= eps))
    assert len(on_floor0) >= 1  # the pile, built on the closed hole, rests on it
    assert not s0["moved"].any()
    assert b.open_hole() is False  # clogged, not cut off
    s = b.state()
    x, y = s["x"], s["y"]
    # drained through the hole: every grain on the floor inside it left (and
    # was redeposited elsewhere); rho counts the grains that left, each once
    # (the pile covers the hole, so no redeposited grain falls through again)
    left = b.left_last()
    st = b.state_arrays
    assert set(on_floor0) <= set(left.tolist())
    assert st.ctr[state.C_RHO] == len(left) > len(on_floor0)
    assert st.ctr[state.C_DEPOSIT_RHO] == 0
    assert np.all((x[left] != s0["x"][left]) | (y[left] != s0["y"][left]))
    assert s["moved"][left].all()
    # N conserved, no overlap (NumPy, all pairs), grid right, nothing scheduled
    assert len(x) == 600 and min_pair_distance(x, y, Lx) >= 2 * r - eps
    b.check()
    assert b.save()["next"].size == 0
    # clogged: no grain can move, by the NumPy reference (tests/naive.py)
    kinds = [naive.propose(x, y, n, r, eps, Lx, R, 0.1)[0] for n in range(600)]
    assert set(kinds) <= {"floor", "supported", "blocked"}
    # an arch spans the hole: no grain is left on the floor inside it, and
    # the lowest grain over it rests above the floor on grains below it
    over = np.flatnonzero(np.abs(naive.min_image(x - 0.5 * Lx, Lx)) < R)
    assert len(over) > 0
    low = over[np.argmin(y[over])]
    assert y[low] > r + eps
    dx = naive.min_image(x - x[low], Lx)
    touching = (np.hypot(dx, y - y[low]) <= 2 * r + eps) & (y < y[low])
    assert touching.any()


def test_two_grains_in_one_cell_is_an_error():
    # cells are (2r - eps)/sqrt(2) wide: two centres 0.3 apart share one
    with pytest.raises(InvariantError, match="closer than 2r - eps"):
        Bin.from_positions([5.0, 5.0 + 0.3], [3.0, 3.0], 20.0, Ly=10.0, R=0.0, delta=0.1)


def test_pile_outgrowing_ly_is_an_error():
    # The check before the start allows N up to the hexagonal packing below
    # Ly: Lx (Ly + r) / (2 sqrt(3) (r - eps/2)^2) = 73.4 for Lx = 10, Ly = 12.
    # 70 grains fill that strip to a packing of 0.87; a BDRM pile is looser,
    # about 0.75, so it outgrows Ly.
    with pytest.raises(ValueError, match="cannot fit below Ly"):
        Bin(delta=0.1, N=74, Lx=10.0, Ly=12.0, R=0.0, seed=1)
    with pytest.raises(InvariantError, match="outgrew Ly"):
        Bin(delta=0.1, N=70, Lx=10.0, Ly=12.0, R=0.0, seed=1).deposit_pile()


def test_a_grain_above_ly_is_an_error_even_inside_the_grid():
    # MODEL.md: a pile that would outgrow Ly is a clear error. The grid's top
    # row ends at ncy * cy = 11 * 0.99999929 = 10.99999 for Ly = 10, above Ly;
    # a centre at Ly + 1e-3 is inside the grid and must still be refused.
    b = Bin.from_positions([5.0], [10.0 - 1e-3], 10.0, Ly=10.0, R=0.0, delta=0.1)
    assert b.geometry.ncy * b.geometry.cy > 10.0 + 0.9
    assert b.state()["y"][0] == 10.0 - 1e-3
    for y in (10.0, 10.0 + 1e-3, 10.9):
        with pytest.raises(InvariantError, match="outgrew Ly = 10"):
            Bin.from_positions([5.0], [y], 10.0, Ly=10.0, R=0.0, delta=0.1)


def test_narrowest_bins_keep_their_periodic_copies():
    """In a bin narrower than two paddings a column has a ghost on each side.

    Lx = 7.0 is just above the smallest valid period, 2 * (2r + eps + (2r + eps)
    * sqrt(2) + eps) = 6.83 for r = 1/sqrt(2): 7 columns, padding P = 5.
    """
    b = Bin(delta=0.1, N=120, Lx=7.0, R=1.0, seed=6, debug=True).deposit_pile()
    g = b.geometry
    assert g.ncx < 2 * g.P <= 2 * g.ncx
    out = b.run(30)
    assert out.rho.min() >= 1
    b.check()


@pytest.mark.parametrize("sweep", [False, True])
def test_restore_in_the_middle_of_a_censored_flow_continues_exactly(sweep):
    # max_rho = 2 at R = 2 cuts most avalanches off mid-flow: the saved state
    # then holds a non-empty next-step list, which restore must bring back.
    kw = dict(N=200, Lx=12.0, R=2.0, max_rho=2, sweep=sweep)
    b = Bin(delta=0.1, **kw, seed=8).deposit_pile()
    for _ in range(50):
        out = b.run(1)
        if out.censored[0]:
            break
    else:
        pytest.fail("no avalanche was censored")
    saved = b.save()
    assert len(saved["next"]) > 0
    c = Bin(delta=0.1, **kw, seed=99)
    c.restore(saved)
    c.check()
    a1, a2 = b.run(20), c.run(20)
    assert (a1.rho == a2.rho).all() and (a1.moves == a2.moves).all()
    assert (b.state()["x"] == c.state()["x"]).all()


def test_a_censored_full_sweep_hands_on_every_grain_that_can_move():
    # MODEL.md: an avalanche ends only when a step moves nothing; a flow cut
    # off by max_steps goes on in the next call with no new trigger. The
    # sweep keeps no active set, so when it is cut off it lists every grain
    # for the next step (a superset of those that can move): all N = 120
    # here, each time, and the next call must not delete a trigger grain.
    b = Bin(N=120, Lx=12.0, R=1.2, seed=3, sweep=True, max_steps=2).deposit_pile()
    for _ in range(4):
        out = b.run(1)
        assert out.censored[0]
        movable = {n for n in range(b.N) if b.propose(n)[0] in ("fall", "roll", "out")}
        listed = set(b.save()["next"].tolist())
        assert movable and movable <= listed
        assert len(listed) == b.N
    # the same flow handed on to the active set is carried on, not dropped
    c = b.clone(seed=5, sweep=False)
    c.run(1)
    movable = {n for n in range(c.N) if c.propose(n)[0] in ("fall", "roll", "out")}
    assert movable <= set(c.save()["next"].tolist())


def test_halt_stops_a_run_at_a_step_and_the_bin_goes_on_only_from_a_saved_state():
    from mpigran.bin import HALT

    a = Bin(N=300, Lx=15.0, R=1.0, delta=0.1, seed=21).deposit_pile()
    b = a.clone(seed=5)
    saved, reference = b.save(), a.clone(seed=5).run(6).rho
    try:
        HALT[0] = 1  # as a signal's thread sets it while a kernel runs
        out = b.run(6)
        assert out.halted and b.halted and len(out.rho) == 0
        with pytest.raises(RuntimeError, match="halted"):
            b.run(1)
        fresh = Bin(N=300, Lx=15.0, R=1.0, delta=0.1, seed=21)
        fresh.deposit_pile()
        assert fresh.halted and not fresh.has_pile  # no deposition after the halt
    finally:
        HALT[0] = 0
    b.restore(saved)
    b.set_rng_state(a.clone(seed=5).rng_state())
    assert not b.halted
    assert np.array_equal(b.run(6).rho, reference)
