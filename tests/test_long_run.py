"""10^5 avalanches at R = 1 with every final state checked (slow, in CI)."""

import numpy as np
import pytest

from mpigran import Bin


@pytest.mark.slow
def test_1e5_avalanches_end_in_valid_stable_states():
    # MODEL.md: no pair closer than 2r - eps, every grain of a final state
    # stable, N conserved; Bin.check() tests the first two with full scans
    # (the active set is empty after an avalanche, so every grain must fail
    # to move) and the grid against the positions.
    b = Bin(N=150, Lx=12.0, R=1.0, delta=0.1, eps=1e-6, seed=2026).deposit_pile()
    n_av, rho_sum = 0, 0
    for _ in range(100_000):
        out = b.run(1)
        b.check()
        n_av += 1
        rho_sum += int(out.rho[0])
        assert out.rho[0] >= 1 and not out.censored[0]
    s = b.state()
    assert len(s["x"]) == 150 and np.isfinite(s["x"]).all() and np.isfinite(s["y"]).all()
    assert n_av == 100_000
    # every avalanche drains at least the trigger grain: <rho> >= 1
    assert rho_sum >= n_av
