"""Periodic geometry and the single-occupancy cell grid.

The bin is cut into ``ncx * ncy`` cells small enough that no two grain
centres fit in one (``state.cell_size``). Each cell stores the index of its
grain (``gid``), -1 if it is empty; the centres themselves are read from the
positions ``x, y``. The grid therefore changes only when a grain changes its
cell, which almost no move of the avalanche does (a move is short against a
cell), and it cannot disagree with the positions about where in its cell a
grain lies.

The grid is padded with ``P`` cells on every side. The padding rows stay
empty; the padding columns are *ghosts*: padded column ``j`` repeats the
bin's column ``(j - P) mod ncx``, so the ``P`` columns left of the bin
repeat its last ``P`` columns and the ``P`` on the right its first ``P``
(in a bin narrower than ``2P`` columns a column has a ghost on each side), so
that the box of cells around any point is one contiguous block of
the array, with no periodic wrap inside the scan. Cell indices below are
padded indices: the home cell of ``(x, y)`` is ``(cell_x, cell_y)``, and the
bin's own cells are columns ``P .. P + ncx - 1`` and rows ``P .. P + ncy - 1``.
A ghost stores the home cell's grain; ``column_shift`` gives the x offset
of its column.

The kernels here take plain arrays, not the ``BinState`` tuple, and are
compiled without reference counting (``config.hot_kernel``): they run in the
innermost loop.
"""

import math

import numpy as np

from ..config import hot_kernel, kernel
from .state import uintp


@hot_kernel
def min_image(dx, Lx):
    """Return ``dx`` shifted by a multiple of ``Lx`` into ``(-Lx/2, Lx/2]``."""
    if dx > 0.5 * Lx:
        dx -= Lx
    elif dx <= -0.5 * Lx:
        dx += Lx
    return dx


@hot_kernel
def wrap(x, Lx):
    """Return ``x`` shifted by a multiple of ``Lx`` into ``[0, Lx)``."""
    if x < 0.0:
        x += Lx
    if x >= Lx:
        x -= Lx
    if x < 0.0:  # x was a tiny negative number and x + Lx rounded to Lx
        x = 0.0
    return x


@hot_kernel
def cell_x(g, x):
    """Padded cell column of a wrapped ``x`` (its home column, not a ghost)."""
    ix = int(x * g.inv_cx)
    if ix >= g.ncx:
        ix -= g.ncx
    return ix + g.P


@hot_kernel
def cell_y(g, y):
    """Padded cell row of ``y`` (may be out of the grid: the caller checks)."""
    return int(math.floor(y * g.inv_cy)) + g.P


@hot_kernel
def column_shift(g, jx):
    """The x offset of padded column ``jx`` relative to the home columns:
    ``-Lx`` for the left ghosts, ``+Lx`` for the right ones, 0 else."""
    sh = 0.0
    if jx < g.P:
        sh = -g.Lx
    if jx >= g.ncx + g.P:
        sh = g.Lx
    return sh


@hot_kernel
def file_cell(g, gid, ix, iy, n):
    """Write grain ``n`` (-1: clear) into home column ``ix``, row ``iy``, and
    into the ghosts of that column: one ``ncx`` to the left and one to the
    right, where they exist."""
    gid[ix, iy] = n
    jl = ix - g.ncx
    if jl >= 0:
        gid[jl, iy] = n
    jr = ix + g.ncx
    if jr < g.ncx + 2 * g.P:
        gid[jr, iy] = n


@hot_kernel
def file_at(g, gid, n, ix, iy, yn):
    """File grain ``n`` (at height ``yn``) into padded cell ``(ix, iy)``.

    Returns
    -------
    int
        0 if done; 1 if the cell is outside the bin (below the floor's row,
        or the height at or above ``Ly``: the pile outgrew the bin); 2 if the
        cell already holds a grain (two grains closer than ``2r - eps``).
        Nothing is changed then.
    """
    # the top row reaches up to ncy * cy >= Ly: the height itself is tested
    if (iy < g.P) | (iy >= g.ncy + g.P) | (yn >= g.Ly):
        return 1
    if gid[ix, iy] >= 0:
        return 2
    file_cell(g, gid, ix, iy, n)
    return 0


@hot_kernel
def place(g, gid, x, y, n):
    """Put grain ``n`` at ``(x[n], y[n])`` into the grid (and its ghost).

    Returns what ``file_at`` returns.
    """
    return file_at(g, gid, n, cell_x(g, x[n]), cell_y(g, y[n]), y[n])


@hot_kernel
def refile(g, gid, x, y, n, ixo, iyo):
    """Move grain ``n`` in the grid from padded cell ``(ixo, iyo)``, where it
    was, to the cell of its position ``(x[n], y[n])`` if that is another.

    Returns what ``file_at`` returns (the grain is out of the grid if it is
    not 0).
    """
    ix = cell_x(g, x[n])
    iy = cell_y(g, y[n])
    if (ix == ixo) & (iy == iyo):
        return 0
    file_cell(g, gid, ixo, iyo, -1)
    return file_at(g, gid, n, ix, iy, y[n])


@kernel
def placed(g, gid, x, y, n, status):
    """Raise the error of a ``place`` of grain ``n`` that returned ``status``."""
    if status == 1:
        raise RuntimeError("outgrown", n, y[n], g.Ly)
    if status == 2:
        raise RuntimeError("occupied", n, gid[cell_x(g, x[n]), cell_y(g, y[n])],
                           cell_x(g, x[n]) - g.P, cell_y(g, y[n]) - g.P)


@kernel
def insert(g, gid, x, y, n):
    """``place`` grain ``n``, raising ``RuntimeError`` if that fails."""
    status = place(g, gid, x, y, n)
    if status != 0:
        placed(g, gid, x, y, n, status)


@hot_kernel
def remove(g, gid, x, y, n):
    """Take grain ``n`` (at ``(x[n], y[n])``) out of the grid."""
    file_cell(g, gid, cell_x(g, x[n]), cell_y(g, y[n]), -1)


@hot_kernel
def scan(g, gid, x, y, nbi, ndx, ndy, nd2, px, py, reach):
    """Collect the grains within ``reach`` of the point ``(px, py)``.

    A grain exactly at the point (the grain itself) is skipped. The
    neighbours go to ``nbi`` with their minimum-image offsets ``ndx, ndy``
    (neighbour minus point) and squared distances ``nd2``, column by column
    from the left and upwards in a column. The cells read are the box of
    columns and rows that the disc of radius ``reach`` overlaps: with the
    padded grid, a box never wraps and needs no periodic test.

    Returns
    -------
    int
        The number of neighbours found.
    """
    reach2 = reach * reach
    # a margin of 1e-9 cell absorbs the rounding of the ghosts' offsets
    x0 = uintp(int(math.floor((px - reach) * g.inv_cx - 1e-9)) + g.P)
    x1 = uintp(int(math.floor((px + reach) * g.inv_cx + 1e-9)) + g.P + 1)
    ylo = int(math.floor((py - reach) * g.inv_cy - 1e-9)) + g.P
    yhi = int(math.floor((py + reach) * g.inv_cy + 1e-9)) + g.P + 1
    if ylo < 0:
        ylo = 0
    nrow = g.ncy + 2 * g.P
    if yhi > nrow:
        yhi = nrow
    if ylo > yhi:
        ylo = yhi
    y0 = uintp(ylo)
    y1 = uintp(yhi)
    cnt = uintp(0)
    for ix in range(x0, x1):
        # the periodic shift of a whole column: no minimum image per grain
        sx = column_shift(g, ix) - px
        for iy in range(y0, y1):
            m = gid[ix, iy]
            # an empty cell reads grain 0 and is not kept: no branch on data
            full = m >= 0
            mu = uintp(m) if full else uintp(0)
            dx = x[mu] + sx
            dy = y[mu] - py
            d2 = dx * dx + dy * dy
            # written always, kept only if in reach: branch-free compaction
            nbi[cnt] = m
            ndx[cnt] = dx
            ndy[cnt] = dy
            nd2[cnt] = d2
            cnt += uintp(full & (d2 <= reach2) & (d2 > 0.0))
    return np.int64(cnt)
