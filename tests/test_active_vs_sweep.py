"""The active set is the same dynamics as the paper's full sweep.

MODEL.md ("Time and the avalanche"): visiting only the grains that can move,
in key order, must give, in distribution, what visiting all N grains in a
fresh random order gives. Deferring grains woken in the middle of a step to
the next step would cut the moves per avalanche by about a third; this test
resolves differences of a few per cent.

Design: replicas of one scene (N = 600, Lx = 20, R = 1, delta = 0.1) reach a
steady state; from each steady state the two schemes run the same number of
avalanches with their own streams. Replicas differ far more than the
avalanches of one replica (issue on replica scatter), so the comparison is
paired by replica: d_i = mean_active_i - mean_sweep_i, and the mean of d must
lie within 3 standard errors of zero.
"""

import numpy as np
import pytest

from mpigran import Bin

REPLICAS = 8
DISCARD = 200
MEASURE = 200


@pytest.fixture(scope="module")
def paired():
    rows = []
    for i in range(REPLICAS):
        b = Bin(N=600, Lx=20.0, R=1.0, delta=0.1, eps=1e-6, seed=100 + i).deposit_pile()
        b.run(DISCARD)
        act = b.clone(seed=200 + i, sweep=False).run(MEASURE)
        swp = b.clone(seed=300 + i, sweep=True).run(MEASURE)
        rows.append((act.moves.mean(), swp.moves.mean(), act.rho.mean(), swp.rho.mean(),
                     act.attempts.mean(), swp.attempts.mean()))
    return np.array(rows)


@pytest.mark.parametrize("col,name", [(0, "moves per avalanche"), (2, "rho")])
def test_same_mean(paired, col, name):
    d = paired[:, col] - paired[:, col + 1]
    se = d.std(ddof=1) / np.sqrt(len(d))
    mean = paired[:, col + 1].mean()
    print(f"\n{name}: active {paired[:, col].mean():.4g}, sweep {mean:.4g}, "
          f"difference {d.mean():.4g} +- {se:.3g}")
    assert abs(d.mean()) <= 3 * se
    # the test resolves the effect of deferring woken grains (about a third)
    if col == 0:
        assert 3 * se < 0.15 * mean


def test_active_set_visits_fewer_grains(paired):
    # the sweep visits all N grains in every step; the active set only those
    # that may move
    assert paired[:, 4].mean() < 0.5 * paired[:, 5].mean()
