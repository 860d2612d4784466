"""Neighbour lists: the grains a move of a grain can meet, kept per grain.

A move attempt needs the grains within ``reach`` of the grain (``moves``).
The cell grid finds them by reading the box of cells around it (16.5 cells
for 3.7 grains at the defaults); a list finds them by reading only the
grains that were near at its last rebuild. Grain ``n``'s list ``nl[n]``
holds, in increasing order, the grains within ``list_reach = reach + skin``
of it when it was last rebuilt, and each grain rebuilt since whose new
neighbourhood includes ``n``: the lists are symmetric (``m`` in ``nl[n]``
exactly when ``n`` in ``nl[m]``). The entries beyond the end of a list
(``nl[n, k]`` for ``k >= nn[n]``) hold ``n`` itself, so that the 8 lanes of
``lanes.propose_lanes`` read every entry up to the longest list of their
batch without a select: a lane past its list reads its own grain.

A grain's list is rebuilt once the path it moved since its last rebuild,
summed as ``|dx| + |dy|`` over its moves (never less than the distance
moved), exceeds ``skin / 2``, and whenever it is redeposited. Then every
grain within ``reach`` of ``n`` is in ``nl[n]``: a pair that is not listed
was farther apart than ``list_reach`` at the later of their two last
rebuilds, and since then each of the two moved less than ``skin / 2``. In
the avalanches of this model a move is short (a roll or fall that ends at
the next contact: 0.0033 on average at ``delta = 0.1``), so a rebuild comes
every 40 moves or so (``benchmarks/neighbour_lists.py``).

The order of a list is the order of the grain indices, so the neighbours of
a grain, and with them the order in which a move wakes them, depend on the
positions alone, not on the history of the lists: a restored bin rebuilds
its lists (``build_lists``) and continues exactly.
"""

import math

import numpy as np

from ..config import hot_kernel, kernel
from .grid import scan
from .state import uintp

#: status of a rebuild whose grain or neighbour had a full list
FULL = 3


@hot_kernel
def list_scan(g, nl, nn, x, y, nbi, ndx, ndy, nd2, n, px, py, reach2):
    """Collect the grains of ``n``'s list within ``sqrt(reach2)`` of ``(px, py)``.

    The neighbours go to ``nbi`` with their minimum-image offsets ``ndx,
    ndy`` (neighbour minus point) and squared distances ``nd2``, in the
    order of the list (increasing grain index), as ``grid.scan`` leaves
    them. Returns their number.
    """
    cnt = uintp(0)
    half = 0.5 * g.Lx
    Lx = g.Lx
    # unsigned indices: no negative-index wraparound code
    nu = uintp(n)
    for k in range(uintp(nn[nu])):
        m = uintp(nl[nu, k])
        dx = x[m] - px
        # the minimum image, branch-free: which side wraps is data
        dx = dx - Lx if dx > half else dx
        dx = dx + Lx if dx <= -half else dx
        dy = y[m] - py
        d2 = dx * dx + dy * dy
        nbi[cnt] = m
        ndx[cnt] = dx
        ndy[cnt] = dy
        nd2[cnt] = d2
        cnt += uintp(d2 <= reach2)
    return np.int64(cnt)


@hot_kernel
def list_remove(nl, nn, m, n):
    """Take ``n`` out of ``m``'s list (where it is: the lists are symmetric)."""
    top = nn[m] - 1
    k = top
    # shift the entries above n down by one, from the top
    carry = nl[m, k]
    while carry != n and k > 0:
        k -= 1
        t = nl[m, k]
        nl[m, k] = carry
        carry = t
    nl[m, top] = m  # the entries beyond the list are the grain itself
    nn[m] -= 1


@hot_kernel
def list_insert(g, nl, nn, m, n):
    """Put ``n`` into ``m``'s list in order; False if the list is full."""
    k = nn[m]
    if k >= g.list_cap:
        return False
    while k > 0 and nl[m, k - 1] > n:
        nl[m, k] = nl[m, k - 1]
        k -= 1
    nl[m, k] = n
    nn[m] += 1
    return True


@hot_kernel
def list_drop(nl, nn, n):
    """Take ``n`` out of every list it is in and empty its own."""
    for k in range(nn[n]):
        list_remove(nl, nn, nl[n, k], n)
        nl[n, k] = n
    nn[n] = 0


@hot_kernel
def rebuild(g, gid, x, y, nl, nn, npath, nbi, ndx, ndy, nd2, n):
    """Rebuild grain ``n``'s list from the grid (``n`` filed at its place).

    Returns 0, or ``FULL`` if a list would hold more than ``list_cap``
    grains (only grains closer than ``2r - eps`` crowd one so).
    """
    list_drop(nl, nn, n)
    cnt = scan(g, gid, x, y, nbi, ndx, ndy, nd2, x[n], y[n], g.list_reach)
    if cnt > g.list_cap:
        return FULL
    for i in range(cnt):
        m = nbi[i]
        if not list_insert(g, nl, nn, m, n):
            return FULL
        list_insert(g, nl, nn, n, m)
    npath[n] = 0.0
    return 0


@kernel
def build_lists(st, g):
    """Build every grain's list from the grid (after a pile or a restore)."""
    st.nn[:] = 0
    st.npath[:] = 0.0
    for n in range(g.N):
        st.nl[n, :] = n
    for n in range(g.N):
        cnt = scan(g, st.gid, st.x, st.y, st.nbi, st.ndx, st.ndy, st.nd2, st.x[n], st.y[n],
                   g.list_reach)
        for i in range(cnt):
            m = st.nbi[i]
            if m > n:
                if not (list_insert(g, st.nl, st.nn, n, m)
                        and list_insert(g, st.nl, st.nn, m, n)):
                    raise RuntimeError("list-full", n, g.list_cap, g.list_reach)


@kernel
def check_lists(st, g):
    """Raise unless the lists are in order, symmetric, within their paths,
    filled beyond their ends with the grain itself, and hold every grain
    within ``reach`` (found from the grid)."""
    for n in range(g.N):
        if st.npath[n] > g.half_skin:
            raise RuntimeError("list-stale", n, st.npath[n], g.half_skin)
        for k in range(st.nn[n], st.nl.shape[1]):
            if st.nl[n, k] != n:
                raise RuntimeError("list-pad", n, k, st.nl[n, k])
        for k in range(st.nn[n]):
            m = st.nl[n, k]
            if k > 0 and not m > st.nl[n, k - 1]:
                raise RuntimeError("list-order", n)
            found = False
            for j in range(st.nn[m]):
                found = found or st.nl[m, j] == n
            if not found:
                raise RuntimeError("list-asymmetric", n, m)
        cnt = scan(g, st.gid, st.x, st.y, st.nbi, st.ndx, st.ndy, st.nd2, st.x[n], st.y[n],
                   g.reach)
        for i in range(cnt):
            m = st.nbi[i]
            found = False
            for j in range(st.nn[n]):
                found = found or st.nl[n, j] == m
            if not found:
                raise RuntimeError("list-missing", n, m, math.sqrt(st.nd2[i]))
