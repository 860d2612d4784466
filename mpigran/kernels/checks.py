"""Invariant checks of the debug mode (full scans; never on the fast path)."""

import math

from ..config import kernel
from .grid import cell_x, cell_y, scan
from .lists import check_lists
from .moves import propose
from .schedule import is_scheduled
from .state import C_HOLE, FALL


@kernel
def check_overlaps(st, g):
    """Raise if two grains are closer than ``2r - eps`` or a centre is below
    the floor."""
    for n in range(g.N):
        if st.y[n] < g.r - g.eps:
            raise RuntimeError("below-floor", n, st.y[n])
        cnt = scan(g, st.gid, st.x, st.y, st.nbi, st.ndx, st.ndy, st.nd2, st.x[n], st.y[n],
                   g.two_r - g.eps)
        for i in range(cnt):
            if st.nd2[i] < g.min2:
                raise RuntimeError("overlap", n, st.nbi[i], math.sqrt(st.nd2[i]))
        # a second grain at exactly the same place is skipped by scan
        if st.gid[cell_x(g, st.x[n]), cell_y(g, st.y[n])] != n:
            raise RuntimeError("grid-mismatch", n, cell_x(g, st.x[n]) - g.P,
                               cell_y(g, st.y[n]) - g.P)


@kernel
def check_grid(st, g):
    """Raise unless the grid and the positions agree grain for grain, every
    ghost column repeats its home column and the padding rows are empty."""
    P = g.P
    for n in range(g.N):
        if not (0.0 <= st.x[n] < g.Lx):
            raise RuntimeError("x-not-wrapped", n, st.x[n])
        ix = cell_x(g, st.x[n])
        iy = cell_y(g, st.y[n])
        if iy < P or iy >= g.ncy + P:
            raise RuntimeError("outgrown", n, st.y[n], g.Ly)
        if st.gid[ix, iy] != n:
            raise RuntimeError("grid-mismatch", n, ix - P, iy - P)
    n_cells = 0
    for jx in range(g.ncx + 2 * P):
        home = (jx - P) % g.ncx + P
        for iy in range(g.ncy + 2 * P):
            m = st.gid[jx, iy]
            if jx != home and m != st.gid[home, iy]:
                raise RuntimeError("stale-ghost", m, jx - P, iy - P)
            if m >= 0:
                if jx == home:
                    n_cells += 1
                if m >= g.N or cell_x(g, st.x[m]) != home or cell_y(g, st.y[m]) != iy:
                    raise RuntimeError("stale-cell", m, jx - P, iy - P)
    if n_cells != g.N:
        raise RuntimeError("grid-count", n_cells, g.N)


@kernel
def check_active(st, g):
    """Raise if a grain that can move has no chance left to move.

    Every grain outside the active set (not pending in this step, not on the
    next step's list) must be unable to move: a full scan of ``propose``.
    """
    for n in range(g.N):
        if is_scheduled(st.sk, st.si, st.ctr, st.fl, n):
            continue
        code, xn, yn, cnt, hit = propose(g, st.ctr[C_HOLE], st.gid, st.x, st.y, st.nl,
                                         st.nn, st.nbi, st.ndx, st.ndy, st.nd2, n, st.x[n],
                                         st.y[n], False)
        if code >= FALL:
            raise RuntimeError("missed", n, code)


@kernel
def check_all(st, g, active):
    """All invariants; ``active`` adds the active-set check."""
    check_grid(st, g)
    check_overlaps(st, g)
    check_lists(st, g)
    if active:
        check_active(st, g)
