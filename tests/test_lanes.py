"""The moves of 8 grains at once (kernels/lanes.py) against ``moves.propose``.

``propose_lanes`` must give every grain exactly what ``propose`` gives it,
bit for bit: the outcome, the end point, and the neighbours within reach
that the lanes leave for the move (``lane_buffer``), in the same order. Compared on every grain
of piles after avalanches, with grains deleted so that many can fall and
roll, the pile shifted over the seam x = 0, on scenes of two ``delta`` and
two ``eps`` (the configurations of ``test_naive.py``), each in batches of 8
grains drawn at random (a grain may fill more than one lane).
"""

from collections import Counter

import numpy as np
import pytest
from numba import njit
from numba.core import config

from mpigran import Bin
from mpigran.kernels import lanes, state
from mpigran.kernels import vec8 as v8
from mpigran.kernels.moves import propose

LX = 20.0
#: (seed, delta, eps, avalanches before the snapshot)
SCENES = [(1, 0.1, 1e-6, 20), (2, 0.4, 1e-6, 15), (3, 0.1, 1e-9, 25), (4, 0.4, 1e-9, 10),
          (5, 1.0, 1e-6, 10)]


@njit
def lane_buffer(ldx, ldy, ld2, lnb, lok, j, kn, nbi, ndx, ndy, nd2):
    """Copy lane ``j``'s entries within reach (of its ``kn`` list entries) into
    a neighbour buffer, in the order of its list; return their number."""
    cnt = 0
    for k in range(kn):
        if (lok[k] >> j) & 1:
            e = k * 8 + j
            nbi[cnt] = lnb[e]
            ndx[cnt] = ldx[e]
            ndy[cnt] = ldy[e]
            nd2[cnt] = ld2[e]
            cnt += 1
    return cnt


@njit
def _compare(g, hole, gid, x, y, nl, nn, bufs, order, lb, lok, got, want, same_buffer):
    """Lanes and ``propose`` on the grains of ``order``, 8 at a time.

    ``got[i]`` and ``want[i]`` receive (outcome, x, y) of grain ``order[i]``
    from the lanes and from ``propose``; ``same_buffer[i]`` is 1 if the lane's
    neighbours copied by ``lane_buffer`` equal the buffer ``propose`` left.
    """
    nbi, ndx, ndy, nd2, nbi2, ndx2, ndy2, nd22 = bufs
    ldx, ldy, ld2, lnb = lb
    for base in range(0, order.shape[0], 8):
        code, xe, ye, kn = lanes.propose_lanes(g, hole, x, y, nl, nn, v8.iload(order, base),
                                               ldx, ldy, ld2, lnb, lok)
        for j in range(8):
            n = order[base + j]
            got[base + j, 0] = v8.lane(code, j)
            got[base + j, 1] = v8.lane(xe, j)
            got[base + j, 2] = v8.lane(ye, j)
            c, xn, yn, cnt, hit = propose(g, hole, gid, x, y, nl, nn, nbi, ndx, ndy, nd2, n,
                                          x[n], y[n], False)
            want[base + j, 0] = c
            want[base + j, 1] = xn
            want[base + j, 2] = yn
            cnt2 = lane_buffer(ldx, ldy, ld2, lnb, lok, j, v8.lane(kn, j), nbi2, ndx2,
                               ndy2, nd22)
            same = cnt2 == cnt if c > 0 else True
            if c > 0:  # a scan was made (FLOOR returns before it)
                for i in range(cnt):
                    same = same and (nbi[i] == nbi2[i] and ndx[i] == ndx2[i]
                                     and ndy[i] == ndy2[i] and nd2[i] == nd22[i])
            same_buffer[base + j] = same


def bits(a):
    """The bit patterns of a float array, NaN and signed zero told apart."""
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def compare(b, rng):
    """Compare lanes and ``propose`` on every grain of bin ``b`` (in random
    batches, some grains twice); the outcomes seen and the differences."""
    st, g = b.state_arrays, b.geometry
    order = np.concatenate([rng.permutation(g.N), rng.integers(g.N, size=8 * 10)])
    order = order[: len(order) - len(order) % 8].astype(np.int64)
    M = len(st.nbi)
    bufs = (st.nbi, st.ndx, st.ndy, st.nd2, np.zeros(M, np.int32), np.zeros(M), np.zeros(M),
            np.zeros(M))
    K = 8 * g.list_cap
    lb = (np.zeros(K), np.zeros(K), np.zeros(K), np.zeros(K, np.int64))
    got = np.zeros((len(order), 3))
    want = np.zeros((len(order), 3))
    same = np.zeros(len(order), dtype=np.bool_)
    _compare(g, st.ctr[state.C_HOLE], st.gid, st.x, st.y, st.nl, st.nn, bufs, order, lb,
             np.zeros(g.list_cap, np.int64), got, want, same)
    bad = np.flatnonzero((bits(got) != bits(want)).any(axis=1) | ~same)
    diff = [f"{len(bad)} of {len(order)} lanes differ; first: grain {order[bad[0]]}: "
            f"{got[bad[0]]} against {want[bad[0]]}, same neighbours {same[bad[0]]}"] if len(
        bad) else []
    return Counter(state_name(c) for c in want[:, 0]), diff


def state_name(code):
    return ("floor", "supported", "blocked", "fall", "roll", "out")[int(code)]


@pytest.fixture(scope="module")
def outcomes():
    """The outcomes met and the differences found, over all scenes."""
    seen = Counter()
    diffs = []

    def add(res):
        seen.update(res[0])
        diffs.extend(res[1])
    for seed, delta, eps, aval in SCENES:
        b = Bin(N=600, Lx=LX, R=1.0, delta=delta, eps=eps, seed=seed).deposit_pile()
        b.run(aval)
        rng = np.random.default_rng(100 + seed)
        s = b.state()
        x0, y0, Ly = s["x"], s["y"], b.geometry.Ly
        add(compare(b, rng))
        for shift, k in ((0.0, 30), (0.5 * LX + rng.uniform(-2.0, 2.0), 10)):
            keep = np.ones(len(x0), dtype=bool)
            keep[rng.choice(len(x0), k, replace=False)] = False
            x = np.mod(x0[keep] + shift, LX)
            x[x >= LX] = 0.0
            c = Bin.from_positions(x, y0[keep], LX, Ly=Ly, R=1.0, delta=delta, eps=eps,
                                   hole_open=True, seed=seed)
            add(compare(c, rng))
            c.run(2)  # and after the flow the deletions set going
            add(compare(c, rng))
    return seen, diffs


@pytest.mark.skipif(config.DISABLE_JIT, reason="compiled lanes against compiled propose")
def test_lanes_equal_propose(outcomes):
    seen, diffs = outcomes
    assert diffs == []
    # every outcome met, so that every branch of propose has its lanes checked
    for kind in ("floor", "supported", "blocked", "fall", "roll", "out"):
        assert seen[kind] >= 5, seen
