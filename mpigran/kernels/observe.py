"""Observables as integer counts in fixed bins, so that histograms from any
bin, block, rank or job add up exactly."""

import math

import numpy as np

from ..config import kernel
from .grid import scan
from .state import C_AV, C_NOUT, C_TOUCHED, T_OUT, T_TOUCHED, T_WIND

#: Edges of the displacement histograms (Δs, |Δx|, |Δy|), in grid units:
#: 10 log-spaced bins per decade from 1e-16 to 1e4. Values outside are
#: counted apart (``under``, ``over``), exact zeros apart too (``zeros``).
DS_EDGES = 10.0 ** (np.arange(-160, 41) / 10.0)

#: Edges of the contact-angle histogram P(phi): 1-degree bins on [0, 360).
PHI_EDGES = np.arange(0.0, 361.0)


@kernel
def _bin_index(edges, v):
    """Index ``j`` with ``edges[j] <= v < edges[j + 1]``; -1 below, len-1 above."""
    nb = edges.shape[0] - 1
    if v < edges[0]:
        return -1
    if v >= edges[nb]:
        return nb
    lo = 0
    hi = nb
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if edges[mid] <= v:
            lo = mid
        else:
            hi = mid
    return lo


@kernel
def _add(counts, under, over, q, edges, v):
    j = _bin_index(edges, v)
    if j < 0:
        under[q] += 1
    elif j >= counts.shape[1]:
        over[q] += 1
    else:
        counts[q, j] += 1


@kernel
def add_displacements(st, g, edges, counts, zeros, under, over):
    """Add the displacements of the last avalanche to the histograms.

    For every grain that stayed in the bin (it did not leave through the
    hole, nor was it the trigger), row 0 of ``counts`` gets its ``Δs``, row
    1 ``|Δx|`` and row 2 ``|Δy|``; exact zeros go to ``zeros``. Only the
    grains that moved are visited: the rest are zeros by count.

    Returns
    -------
    int
        The number of grains that stayed.
    """
    av = st.ctr[C_AV]
    nonzero = np.zeros(3, dtype=np.int64)
    for j in range(st.ctr[C_TOUCHED]):
        n = st.ti[T_TOUCHED, j]
        if st.ti[T_OUT, n] == av:
            continue
        # the unwrapped displacement: exact also beyond Lx / 2
        ddx = abs((st.x[n] - st.tf[0, n]) + st.ti[T_WIND, n] * g.Lx)
        ddy = abs(st.y[n] - st.tf[1, n])
        ds = math.sqrt(ddx * ddx + ddy * ddy)
        if ds > 0.0:
            _add(counts, under, over, 0, edges, ds)
            nonzero[0] += 1
        if ddx > 0.0:
            _add(counts, under, over, 1, edges, ddx)
            nonzero[1] += 1
        if ddy > 0.0:
            _add(counts, under, over, 2, edges, ddy)
            nonzero[2] += 1
    stayed = g.N - st.ctr[C_NOUT]
    for q in range(3):
        zeros[q] += stayed - nonzero[q]
    return stayed


@kernel
def add_phi(st, g, counts):
    """Add the contact angles of the present configuration to ``counts``.

    For every grain-grain contact (``|D - 2r| <= eps``) both contact vectors
    are counted: the angle of each, from its grain's centre towards the
    other, to the ``+x`` axis, in 1-degree bins of ``[0, 360)``. The vector
    of a contact is computed once, from the grain of lower index, and its
    opposite counted in the bin 180 degrees on: the two are opposite
    exactly, so the histogram is symmetric bin for bin (computed from each
    side apart, the two vectors of a contact across the periodic seam can
    round differently and, on a bin edge, fall into bins not 180 apart).

    Returns
    -------
    int
        The number of contact vectors added (twice the number of contacts).
    """
    total = 0
    to_deg = 180.0 / math.pi
    for n in range(g.N):
        cnt = scan(g, st.gid, st.x, st.y, st.nbi, st.ndx, st.ndy, st.nd2, st.x[n], st.y[n],
                   g.contact)
        for i in range(cnt):
            if st.nbi[i] < n:
                continue  # counted from the other grain
            a = math.atan2(st.ndy[i], st.ndx[i]) * to_deg
            if a < 0.0:
                a += 360.0
            j = int(a)
            if j >= 360:
                j = 0
            counts[j] += 1
            counts[(j + 180) % 360] += 1
            total += 2
    return total
