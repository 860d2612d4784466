"""A long run at R = 1 (slow tier): every final state checked, the outflow
bookkeeping of every avalanche checked against the grains' own records, and
the statistics of the long run compared with fresh short runs of the same
pile."""

import signal
from contextlib import contextmanager

import numpy as np
import pytest
from helpers import min_pair_distance

from mpigran import Bin
from mpigran.bin import HALT
from mpigran.kernels import state

SCENE = dict(N=150, Lx=12.0, R=1.0, delta=0.1, eps=1e-6)
#: the longest avalanche of this scene in 8e4 (the streams of seeds 2026
#: and 1 to 6) took 502 steps; an avalanche that never clogs is censored here, and fails the
#: test, instead of running the default 10^6 steps
MAX_STEPS = 20_000
LONG = 30_000  # avalanches of the long run, one call each
#: short runs of the same pile, their length, and the block of the errors
CLONES, SHORT, BLOCK = 4, 3000, 100


@contextmanager
def own_sigint_handler():
    """Give SIGINT a handler of the test's own while the block runs.

    ``Bin.run`` then leaves out its Ctrl-C watcher (a pipe and a thread per
    call, about 5 ms: more than the avalanche), as it does under an
    ensemble's handler. Ctrl-C still halts the kernel (``HALT``) and ends
    the test with ``KeyboardInterrupt``.
    """
    hit = []

    def on_sigint(signum, frame):
        hit.append(signum)
        HALT[0] = 1

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield hit
    finally:
        signal.signal(signal.SIGINT, previous)
        if hit:
            HALT[0] = 0
            raise KeyboardInterrupt("the long run was interrupted")


def block_means(a, block):
    """The mean of ``a`` and its standard error from means of blocks of
    ``block`` entries (the avalanches of one bin are correlated)."""
    m = a.reshape(-1, block).mean(axis=1)
    return a.mean(), m.std(ddof=1) / np.sqrt(len(m))


@pytest.mark.slow
def test_a_long_run_stays_valid_and_keeps_the_statistics_of_short_runs():
    b = Bin(**SCENE, seed=2026, max_steps=MAX_STEPS).deposit_pile()
    g = b.geometry
    # independent estimate: the same pile (a replica's level of <rho> is set
    # by its pile's floor next to the hole, docs/results.md "Replicas settle
    # apart", so other piles would differ by far more than the errors),
    # continued with other streams, each for a short run
    clones = [b.clone(seed=s) for s in range(1, CLONES + 1)]
    rho = np.zeros(LONG, np.int64)
    moves = np.zeros(LONG, np.int64)
    before = b.state()
    with own_sigint_handler():
        for a in range(LONG):
            out = b.run(1)
            # MODEL.md: no pair closer than 2r - eps, every grain of a final
            # state stable (the active set is empty after an avalanche, so a
            # full scan finds every grain unable to move), the grid holding
            # the N grains where their positions say
            b.check()
            assert not out.censored[0] and not out.halted, a
            assert b.save()["next"].size == 0  # a clogged flow hands nothing on
            r, m = int(out.rho[0]), int(out.moves[0])
            assert 0 <= out.steps[0] <= m <= out.attempts[0], a
            assert (out.steps[0] == 0) == (m == 0), a
            # the outflow against the grains' own records: the grains that
            # left (stamped one by one, T_OUT) are those the counter of
            # distinct leavers counted, the trigger is one of them, and each
            # was redeposited elsewhere (the chance of landing on its old
            # centre is 0) and flagged as moved
            left = b.left_last()
            st = b.state_arrays
            after = b.state()
            assert len(left) == st.ctr[state.C_NOUT] >= 1, a
            assert after["moved"][left].all()
            assert np.all((after["x"][left] != before["x"][left])
                          | (after["y"][left] != before["y"][left])), a
            # rho counts every outflow. The pile (about 25 high) covers the
            # hole, so no redeposited grain reaches the floor inside it, and a
            # grain redeposited on the surface never came back down to the
            # hole within its avalanche (rho <= 22 here): rho is the number of
            # grains that left, once each. A double count breaks this.
            assert st.ctr[state.C_DEPOSIT_RHO] == 0, a
            assert r == len(left), a
            rho[a], moves[a] = r, m
            before = after
    s = b.state()
    x, y = s["x"], s["y"]
    # N conserved: the N grains are all inside the bin, none below the
    # floor's level or overlapping (NumPy, all pairs)
    assert len(x) == g.N and np.all((x >= 0) & (x < g.Lx)) and np.all(y >= g.r - g.eps)
    assert np.all(y < g.Ly)
    assert min_pair_distance(x, y, g.Lx) >= 2 * g.r - g.eps
    # the hole drains: <rho> at R = 1 (R/r = 1.41) lies between 2.07 and 2.83
    # over replicas of the N = 600, Lx = 20 bin (docs/results.md); this
    # smaller bin is near 2.27. Never draining would give 1, a hole that
    # never clogs the censoring above.
    assert 1.5 < rho.mean() < 4.0
    assert 0.2 < np.mean(rho == 1) < 0.7
    # the long run's later half has the statistics of the short runs of the
    # same pile with other streams: a defect that grows over a run (a
    # counter, the lists, the grid, the buckets) shows as a difference. The
    # errors are from block means: blocks of 100 avalanches, far longer than
    # the correlation (the error of block means is the same from blocks of
    # 10 to 2500 in a run of 3e4). 4 combined standard errors (about 0.07 on
    # <rho>, 3 %) are exceeded by chance about once in 10^4; here the
    # differences are below 1 error, while the long run of another pile
    # (seed 77, <rho> = 2.58) lies 15 errors from these short runs.
    short = [c.run(SHORT) for c in clones]
    for name, late, fresh in (
        ("<rho>", rho[LONG // 2:], [o.rho for o in short]),
        ("P(1)", (rho[LONG // 2:] == 1).astype(float), [(o.rho == 1) * 1.0 for o in short]),
        ("<moves>", moves[LONG // 2:], [o.moves for o in short]),
    ):
        m1, e1 = block_means(late, BLOCK)
        m2, e2 = block_means(np.concatenate(fresh), BLOCK)
        assert abs(m1 - m2) < 4.0 * np.hypot(e1, e2), (name, m1, e1, m2, e2)
    for o in short:
        assert not o.censored.any() and o.rho.min() >= 1
