"""Neighbour lists (``kernels/lists.py``): what a move scans instead of the
cells around the grain."""

import naive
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


def pair_distances(x, y, Lx):
    """All centre distances (minimum image in ``x``), infinite on the diagonal."""
    dx = naive.min_image(x[:, None] - x[None, :], Lx)
    d = np.hypot(dx, y[:, None] - y[None, :])
    np.fill_diagonal(d, np.inf)
    return d


def brute_neighbours(x, y, Lx, radius):
    """For every grain, the set of grains within ``radius`` of it."""
    return [set(np.flatnonzero(row <= radius).tolist()) for row in pair_distances(x, y, Lx)]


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
    out = b.run(20)  # every move checks the lists (debug)
    gb = b.geometry
    assert out.moves.sum() > 0 and out.rho.min() >= 1
    # the lists against a brute-force search (NumPy, all pairs, minimum
    # image): each holds every grain within reach, and none farther than
    # list_reach + 2 half_skin (listed within list_reach at the later of the
    # two rebuilds, each grain has moved at most half the skin since)
    st = b.state_arrays
    x, y = st.x.copy(), st.y.copy()
    near = brute_neighbours(x, y, gb.Lx, gb.reach)
    far = brute_neighbours(x, y, gb.Lx, gb.list_reach + 2 * gb.half_skin)
    listed = [st.nl[n, : st.nn[n]].tolist() for n in range(b.N)]
    for n, lst in enumerate(listed):
        assert lst == sorted(set(lst)) and n not in lst
        assert near[n] <= set(lst) <= far[n], n
        assert all(n in listed[m] for m in lst)  # symmetric
    assert sum(map(len, near)) > 100  # neighbours were there to find
    # rebuilt from the positions (a restore), a list is exactly the grains
    # within list_reach: no pair lies so near that radius that rounding decides
    c = Bin(N=40, Lx=7.4, R=0.5, delta=np.pi * r, seed=3)
    c.restore(b.save())
    d = pair_distances(x, y, gb.Lx)
    assert np.abs(d - gb.list_reach).min() > 1e-9
    exact = brute_neighbours(x, y, gb.Lx, gb.list_reach)
    cs = c.state_arrays
    assert [set(cs.nl[n, : cs.nn[n]].tolist()) for n in range(c.N)] == exact
    # the checks ran during the run: a list broken between two runs (a
    # floor grain beyond R + 2r from the hole, which never moves again,
    # loses a neighbour from its list while the neighbour keeps it in its
    # own) stops the next debug run at its first move; the same run without
    # the checks does not notice, and a check afterwards does
    floor = np.flatnonzero(y - r <= 1e-6)
    n = int(floor[np.argmax(np.abs(x[floor] - 0.5 * gb.Lx))])
    assert abs(x[n] - 0.5 * gb.Lx) > gb.R + 2 * r  # no trigger candidate
    for debug in (True, False):
        e = b.clone(seed=5)
        e.state_arrays.ctr[state.C_DEBUG] = 1 if debug else 0
        lists.list_remove(e.state_arrays.nl, e.state_arrays.nn, n, int(e.state_arrays.nl[n, 0]))
        if debug:
            with pytest.raises(InvariantError, match="neighbour list"):
                e.run(5)
        else:
            assert e.run(5).moves.sum() > 0
            with pytest.raises(InvariantError, match="neighbour list"):
                e.check()
