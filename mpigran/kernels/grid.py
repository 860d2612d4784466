"""Periodic geometry and the single-occupancy cell grid.

The bin is cut into ``ncx * ncy`` cells small enough that no two grain
centres fit in one (``state.cell_size``). A grain's neighbours within a
distance ``k * min(cx, cy)`` lie in the ``(2k+1)^2`` cells around its own.
Each cell stores its grain's index (``gid``) and centre (``gxy``); an empty
cell stores ``EMPTY``, far out of reach, so that a scan reads the cells in
order and tests no emptiness (no unpredictable branch in the hot loop).

The kernels here take plain arrays, not the ``BinState`` tuple: they run in
the innermost loop, where passing the tuple would cost more than the work.
"""

import math

import numpy as np

from ..config import kernel
from .state import EMPTY, uintp


@kernel
def min_image(dx, Lx):
    """Return ``dx`` shifted by a multiple of ``Lx`` into ``(-Lx/2, Lx/2]``."""
    if dx > 0.5 * Lx:
        dx -= Lx
    elif dx <= -0.5 * Lx:
        dx += Lx
    return dx


@kernel
def wrap(x, Lx):
    """Return ``x`` shifted by a multiple of ``Lx`` into ``[0, Lx)``."""
    if x < 0.0:
        x += Lx
    if x >= Lx:
        x -= Lx
    if x < 0.0:  # x was a tiny negative number and x + Lx rounded to Lx
        x = 0.0
    return x


@kernel
def cell_x(g, x):
    """Cell column of a wrapped ``x``."""
    ix = int(x * g.inv_cx)
    if ix >= g.ncx:
        ix -= g.ncx
    return ix


@kernel
def cell_y(g, y):
    """Cell row of ``y`` (may be out of range: the caller checks)."""
    return int(math.floor(y * g.inv_cy))


@kernel
def insert(g, gid, gxy, x, y, n):
    """Put grain ``n`` at ``(x[n], y[n])`` into the grid.

    Raises
    ------
    RuntimeError
        If the grain is outside the grid (the pile outgrew ``Ly``) or its
        cell already holds a grain (two grains closer than ``2r - eps``).
    """
    ix = cell_x(g, x[n])
    iy = cell_y(g, y[n])
    if iy < 0 or iy >= g.ncy:
        raise RuntimeError("outgrown", n, y[n], g.Ly)
    m = gid[ix, iy]
    if m >= 0:
        raise RuntimeError("occupied", n, m, ix, iy)
    gid[ix, iy] = n
    gxy[ix, iy, 0] = x[n]
    gxy[ix, iy, 1] = y[n]


@kernel
def remove(g, gid, gxy, x, y, n):
    """Take grain ``n`` (at ``(x[n], y[n])``) out of the grid."""
    ix = cell_x(g, x[n])
    iy = cell_y(g, y[n])
    gid[ix, iy] = -1
    gxy[ix, iy, 0] = EMPTY
    gxy[ix, iy, 1] = EMPTY


@kernel
def scan(g, gid, gxy, nbi, ndx, ndy, nd2, px, py, k, reach2):
    """Collect the grains within ``sqrt(reach2)`` of the point ``(px, py)``.

    A grain exactly at the point (the grain itself) is skipped. The
    neighbours go to ``nbi`` with their minimum-image offsets ``ndx, ndy``
    (neighbour minus point) and squared distances ``nd2``; ``k`` cells on
    each side are searched, so ``k * min(cx, cy)`` must be at least
    ``sqrt(reach2)``.

    Returns
    -------
    int
        The number of neighbours found.
    """
    ncx = g.ncx
    ncy = g.ncy
    Lx = g.Lx
    cx = g.cx
    inv_cy = g.inv_cy
    ix0 = cell_x(g, px)
    cnt = uintp(0)
    for di in range(-k, k + 1):
        # horizontal gap between the point and this column of cells; only
        # the rows within reach across that gap are read
        if di < 0:
            gap = px - (ix0 + di + 1) * cx
        elif di > 0:
            gap = (ix0 + di) * cx - px
        else:
            gap = 0.0
        if gap > 0.0 and gap * gap > reach2:
            continue
        h = math.sqrt(reach2 - gap * gap) if gap > 0.0 else math.sqrt(reach2)
        ylo = int(math.floor((py - h) * inv_cy))
        if ylo < 0:
            ylo = 0
        yhi = int(math.floor((py + h) * inv_cy)) + 1
        if yhi > ncy:
            yhi = ncy
        ix = ix0 + di
        # the periodic shift of a whole column: no minimum image per grain
        sx = -px
        if ix < 0:
            ix += ncx
            sx -= Lx
        elif ix >= ncx:
            ix -= ncx
            sx += Lx
        # unsigned indices: no negative-index wraparound code in the loop
        ux = uintp(ix)
        for iy in range(uintp(ylo), uintp(yhi)):
            dx = gxy[ux, iy, 0] + sx
            dy = gxy[ux, iy, 1] - py
            d2 = dx * dx + dy * dy
            # written always, kept only if in reach: branch-free compaction
            nbi[cnt] = gid[ux, iy]
            ndx[cnt] = dx
            ndy[cnt] = dy
            nd2[cnt] = d2
            cnt += uintp((d2 <= reach2) & (d2 > 0.0))
    return np.int64(cnt)
