"""The active set in batches of 8 (``dynamics.run_active``) is the active set
one grain at a time (``run_single``), bit for bit.

A batch proposes the moves of the next 8 grains of a step at once and uses a
proposal only if no move before it in the batch came near; it is cut short
when a grain woken in it must come before the rest, or when a grain leaves
the bin. None of that may change the trajectory: the same seed must give the
same positions, the same sequence of rho, moves, attempts and steps, the
same displacement histograms and the same generator state, on scenes of
several ``delta``, ``eps`` and hole sizes, across the seam, with censored
avalanches continued, with the debug checks after every move, and after a
restore. The rare paths (a proposal made again, a batch cut short) must be
taken (``state.F_REDO``, ``F_CUT``), counted by a test of its own.
"""

import numpy as np
import pytest

from mpigran import Bin
from mpigran.kernels import dynamics, state

#: (N, Lx, R, delta, eps, seed, avalanches)
SCENES = [
    (600, 20.0, 1.0, 0.1, 1e-6, 1, 60),
    (600, 20.0, 1.5, 0.4, 1e-6, 2, 60),
    (600, 20.0, 1.0, 0.1, 1e-9, 3, 60),
    (400, 16.0, 2.0, 1.0, 1e-6, 4, 40),
    (1500, 30.0, 1.0, 0.05, 1e-6, 5, 20),
]


def outcome(b, n, observe=("rho", "ds")):
    """Run ``n`` avalanches of ``b``; everything that must agree."""
    o = b.run(n, observe=observe)
    s = b.state()
    return {"x": s["x"].copy(), "y": s["y"].copy(), "rho": o.rho, "moves": o.moves,
            "attempts": o.attempts, "steps": o.steps, "censored": o.censored,
            "ds": None if o.ds_counts is None else o.ds_counts.copy(),
            "rng": str(b.rng_state())}


def assert_same(a, b):
    for k in a:
        if isinstance(a[k], np.ndarray):
            assert a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes(), k
        else:
            assert a[k] == b[k], k


def pair(**kw):
    """The same bin twice: batches of 8, and one grain at a time."""
    a = Bin(lanes=True, **kw).deposit_pile()
    b = Bin(lanes=False, **kw).deposit_pile()
    assert a.scheme == dynamics.ACTIVE and b.scheme == dynamics.SINGLE
    return a, b


@pytest.mark.parametrize("scene", SCENES, ids=[f"N{s[0]}-R{s[2]}-d{s[3]}" for s in SCENES])
def test_batches_are_single_moves(scene):
    N, Lx, R, delta, eps, seed, n = scene
    a, b = pair(N=N, Lx=Lx, R=R, delta=delta, eps=eps, seed=seed)
    got, want = outcome(a, n), outcome(b, n)
    assert_same(got, want)
    assert got["moves"].sum() > 1000 * n  # avalanches that moved the pile
    # the one-at-a-time bin never takes the batch's rare paths
    assert b.state_arrays.fl[state.F_REDO] == 0 and b.state_arrays.fl[state.F_CUT] == 0


def test_across_the_seam():
    # the pile shifted so that the crater over the hole straddles x = 0
    src = Bin(N=600, Lx=20.0, R=1.0, delta=0.1, seed=6).deposit_pile()
    src.run(10)
    s = src.state()
    x = np.mod(s["x"] + 10.0 + 0.37, 20.0)
    x[x >= 20.0] = 0.0
    kw = dict(Ly=src.geometry.Ly, R=1.0, delta=0.1, hole_open=True, seed=7)
    a = Bin.from_positions(x, s["y"], 20.0, lanes=True, **kw)
    b = Bin.from_positions(x, s["y"], 20.0, lanes=False, **kw)
    assert_same(outcome(a, 30), outcome(b, 30))


def test_censored_avalanches_continue_alike():
    # cut off after 7 steps: each call continues the flow the last one left
    kw = dict(N=600, Lx=20.0, R=1.0, delta=0.1, seed=8, max_steps=7)
    a, b = pair(**kw)
    got, want = outcome(a, 40), outcome(b, 40)
    assert got["censored"].sum() >= 10
    assert_same(got, want)


def test_debug_checks_hold_in_batches():
    # after every move: no overlap, grid and lists right, no movable grain
    # missed (a grain of the batch not yet visited counts as scheduled)
    a, b = pair(N=150, Lx=10.0, R=1.0, delta=0.1, seed=9, debug=True)
    assert_same(outcome(a, 5), outcome(b, 5))


def test_restored_bins_continue_alike():
    a, b = pair(N=600, Lx=20.0, R=1.0, delta=0.1, seed=10)
    a.run(5)
    saved = a.save()
    c = Bin(N=600, Lx=20.0, R=1.0, delta=0.1, seed=99, lanes=False)
    c.restore(saved)
    assert_same(outcome(a, 20), outcome(c, 20))


@pytest.mark.parametrize("scene", [(200, 12.0, 1.0, 0.1, 1), (400, 16.0, 2.0, 1.0, 4)],
                         ids=["N200-R1.0-d0.1", "N400-R2.0-d1.0"])
def test_the_rare_paths_are_taken_and_change_nothing(scene):
    # A proposal made again alone (a move before it in the batch came near:
    # F_REDO) and a batch cut short (a woken grain's key below the rest of
    # the batch, or a grain left the bin: F_CUT) are what could make the
    # batches differ from single moves. Counted here over the pile's opening
    # flow and 10 avalanches of a small scene, which take them thousands and
    # hundreds of times (about 1 visit in 10 has its proposal made again, 4
    # to 6 batches in 100 are cut short); fewer than 10 would mean a path
    # all but dead (and a test of bit-for-bit equality would then prove
    # nothing about it). The same run must still be that of single moves.
    N, Lx, R, delta, seed = scene
    a, b = pair(N=N, Lx=Lx, R=R, delta=delta, seed=seed)
    assert_same(outcome(a, 10), outcome(b, 10))
    assert a.state_arrays.fl[state.F_REDO] >= 10
    assert a.state_arrays.fl[state.F_CUT] >= 10
    assert b.state_arrays.fl[state.F_REDO] == 0 and b.state_arrays.fl[state.F_CUT] == 0


@pytest.mark.parametrize("r", [0.5, 2.0])
def test_every_list_fits_the_bits_of_a_lane(r):
    # dynamics.touched keeps a lane's list entries as the bits of an int64:
    # the longest list any accepted geometry allows must fit in 63. The
    # largest is at the largest delta (pi r) and eps (just below r / 10):
    # reach 5.24 r, list radius 5.54 r, discs of radius 0.95 r, so
    # ((5.54 + 0.95) / 0.95)^2 - 1 = 45 neighbours (state.list_capacity)
    g = state.make_geometry(N=10, Lx=80.0 * r, Ly=80.0 * r, r=r, R=1.0, delta=np.pi * r,
                            eps=0.1 * r * (1 - 1e-9))
    assert g.list_cap == 45
    assert g.list_cap <= 63
    # and at the defaults' scale, far fewer
    assert state.make_geometry(N=10, Lx=80.0 * r, Ly=80.0 * r, r=r, R=1.0, delta=0.2 * r,
                               eps=1e-6 * r).list_cap < 45
