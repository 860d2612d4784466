"""Neighbour lists (``kernels/lists.py``): what a move scans instead of the
cells around the grain."""

import numpy as np
import pytest

from mpigran import Bin, InvariantError
from mpigran.kernels import lists, state
from mpigran.kernels.grid import scan

r = 1 / np.sqrt(2)


def neighbour_sets(b, reach):
    """For every grain, the grains within ``reach`` found from the cells and
    from its list."""
    st, g = b.state_arrays, b.geometry
    by_cells, by_list = [], []
    for n in range(g.N):
        c = scan(g, st.gid, st.x, st.y, st.nbi, st.ndx, st.ndy, st.nd2, st.x[n], st.y[n], reach)
        by_cells.append(set(st.nbi[:c].tolist()))
        c = lists.list_scan(g, st.nl, st.nn, st.x, st.y, st.nbi, st.ndx, st.ndy, st.nd2, n,
                            st.x[n], st.y[n], reach * reach)
        by_list.append(set(st.nbi[:c].tolist()))
    return by_cells, by_list


@pytest.fixture(scope="module")
def flowed():
    b = Bin(N=600, Lx=20.0, R=1.0, delta=0.1, seed=4).deposit_pile()
    b.run(200)
    return b


def test_a_list_finds_the_grains_the_cells_find(flowed):
    # after 200 avalanches (about 1e6 moves and 3e4 rebuilds): the same
    # neighbours within reach, and within contact, as the cell scan
    g = flowed.geometry
    for reach in (g.reach, g.contact):
        cells, listed = neighbour_sets(flowed, reach)
        assert cells == listed
    assert sum(map(len, cells)) > 1000  # contacts were there to find
    st = flowed.state_arrays
    lists.check_lists(st, g)  # in order, symmetric, within their paths
    assert np.all(st.npath <= g.half_skin)
    # beyond its end a list holds the grain itself (what propose_lanes reads)
    k = np.arange(st.nl.shape[1])
    beyond = k[None, :] >= st.nn[:, None]
    assert beyond.sum() > 1000
    assert np.array_equal(st.nl[beyond], np.nonzero(beyond)[0])


def test_a_list_not_filled_with_its_grain_is_caught(flowed):
    b = flowed.clone(seed=1)
    st = b.state_arrays
    n = int(np.argmin(st.nn))
    st.nl[n, st.nn[n]] = (n + 1) % st.nl.shape[0]
    with pytest.raises(InvariantError, match="beyond its end"):
        b.check()


def test_a_list_missing_a_neighbour_is_caught(flowed):
    b = flowed.clone(seed=1)
    st = b.state_arrays
    n = int(np.argmax(st.nn))
    m = int(st.nl[n, 0])
    lists.list_remove(st.nl, st.nn, n, m)  # m leaves n's list only
    with pytest.raises(InvariantError, match="neighbour list"):
        b.check()


def test_the_capacity_holds_the_densest_packing():
    # A hexagonal lattice of spacing 2r - eps (the closest the grains may
    # come): the grains within list_reach of a lattice point, counted, never
    # exceed the bound list_capacity, which is about twice as many.
    for delta in (0.00625, 0.1, 1.0, np.pi * r):
        g = state.make_geometry(100, 20.0, 60.0, r, 1.0, delta, 1e-6)
        a = 2 * r - 1e-6
        i, j = np.meshgrid(np.arange(-12, 13), np.arange(-12, 13))
        px = a * (i + 0.5 * j)
        py = a * np.sqrt(3) / 2 * j
        for ox, oy in ((0.0, 0.0), (0.3 * a, 0.2 * a), (0.5 * a, 0.29 * a)):
            d = np.hypot(px - ox, py - oy)
            centre = d.argmin()
            d = np.hypot(px - px.flat[centre], py - py.flat[centre])
            count = np.count_nonzero((d > 0) & (d <= g.list_reach))
            assert count <= g.list_cap, (delta, count, g.list_cap)
        assert g.list_cap < 3 * count


def test_a_narrow_bin_keeps_its_lists_within_half_the_period():
    # the skin shrinks where reach + skin would come near Lx / 2: a pair
    # must have one minimum image within a list's radius
    # (at delta = pi r the reach, 3.64, is the larger one: Lx > 7.28)
    g = state.make_geometry(20, 7.4, 30.0, r, 0.5, np.pi * r, 1e-6)
    assert g.list_reach < 0.5 * g.Lx
    assert g.half_skin == pytest.approx(0.25 * (0.5 * 7.4 - g.reach))
    assert g.half_skin < 0.5 * state.SKIN_R * r
    b = Bin(N=40, Lx=7.4, R=0.5, delta=np.pi * r, seed=2, debug=True).deposit_pile()
    b.run(20)  # every move checks the lists (debug)
