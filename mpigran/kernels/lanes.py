"""The moves of 8 grains proposed at once, one grain a vector lane.

``propose_lanes`` gives, for each of 8 grains, exactly what
``moves.propose`` gives for a move of the avalanche (the outcome and the end
point, bit for bit: the same operations on the same numbers in the same
order), without a branch on the data: every lane scans its whole list, picks
its pivots, and computes both the fall and the roll with its first contact;
selects keep what applies. The grains of a time step, taken 8 at a time in
the step's order, are mostly far apart (``dynamics.run_active`` checks each
proposal before it is used and makes it again, one grain alone, where a move
before it in the batch came near), and the branches that ``propose`` cannot
predict are gone: on the frozen pile of ``benchmarks/lane_probe.py`` a
proposal costs about two fifths of its time alone.

The lanes' neighbours stay in the buffers for the move: entry ``k`` of lane
``j`` (the ``k``-th grain of its list) at ``k * 8 + j`` of ``lnb`` (the
grain), ``ldx``, ``ldy`` (the minimum-image offset, neighbour minus grain)
and ``ld2`` (the squared distance), and bit ``j`` of ``lok[k]`` set if it
lies within reach. Lane ``j``'s entries with that bit set, in the order of
``k``, are the neighbour buffer that ``lists.list_scan`` would have left;
the move finds which of them it wakes from these entries, for the 8 lanes
at once (``dynamics.touched``).
"""

import numpy as np
from numba.core import config

from ..config import hot_kernel
from . import vec8 as v8
from .state import BLOCKED, FALL, FLOOR, LANES, OUT, ROLL, SUPPORTED

#: grains proposed together
W = v8.N
assert W == LANES


@hot_kernel(inline=True)
def vmin_image(dx, Lx, half, mhalf):
    """The minimum image of the x offsets ``dx`` (an ``F8``) in a period
    ``Lx`` (``half``, ``mhalf``: ``Lx / 2`` and ``-Lx / 2``, all ``F8``),
    lane by lane as ``lists.list_scan`` makes it of one."""
    dx = v8.sel(v8.gt(dx, half), dx - Lx, dx)
    return v8.sel(v8.le(dx, mhalf), dx + Lx, dx)


@hot_kernel(inline=True)
def propose_lanes(g, hole, x, y, nl, nn, n, ldx, ldy, ld2, lnb, lok):
    """Propose the moves of the 8 grains ``n`` (an ``I8``); change nothing.

    ``hole`` is 1 if the hole is open. ``ldx, ldy, ld2`` (float64) and
    ``lnb`` (int64), of ``8 * list_cap`` entries, and ``lok`` (int64, of
    ``list_cap``) are left holding each lane's neighbours (the module's
    docstring). A grain may appear in more than one lane.

    Returns
    -------
    (I8, F8, F8, I8)
        Each lane's outcome (``state.FLOOR`` ... ``state.OUT``), its end
        point (as ``propose`` returns it) and the length of its list.
    """
    half = v8.splat(0.5 * g.Lx)
    mhalf = v8.splat(-0.5 * g.Lx)
    Lx = v8.splat(g.Lx)
    two_r = v8.splat(g.two_r)
    four_r2 = v8.splat(g.four_r2)
    c2 = v8.splat(g.contact2)
    reach2 = v8.splat(g.reach2)
    lo_s = g.two_r - 0.5 * g.eps
    lo = v8.splat(lo_s)
    lo2 = v8.splat(lo_s * lo_s)
    rr = v8.splat(g.r)
    zero = v8.splat(0.0)
    one = v8.splat(1.0)
    mone = v8.splat(-1.0)
    p5 = v8.splat(0.5)
    m1 = v8.isplat(-1)
    i0 = v8.isplat(0)
    open_hole = 0xFF if (hole != 0) & (g.R > 0.0) else 0

    px = v8.gather(x, n)
    py = v8.gather(y, n)
    kn = v8.gather32(nn, n)
    kmax = v8.ireduce_max(kn)
    row = n * v8.isplat(nl.shape[1])
    # ---- the list scan: every entry of the longest list, those beyond a
    # lane's list or its reach masked (lists.list_scan, lane by lane)
    for k in range(kmax):
        kk = v8.isplat(k)
        ok = v8.ilt(kk, kn)
        # an entry beyond a lane's list is the lane's own grain (lists.py)
        m, mx, my = v8.gather_list(nl, x, y, row, k)
        dx = mx - px
        dx = vmin_image(dx, Lx, half, mhalf)
        dy = my - py
        d2 = dx * dx + dy * dy
        v8.vstore(ldx, k * W, dx)
        v8.vstore(ldy, k * W, dy)
        v8.vstore(ld2, k * W, d2)
        v8.istore(lnb, k * W, m)
        lok[k] = ok & v8.le(d2, reach2)
    # ---- the pivots (moves.supports)
    bL = v8.splat(-np.inf)
    bR = v8.splat(np.inf)
    iL = m1
    iR = m1
    below = m1
    for k in range(kmax):
        kk = v8.isplat(k)
        dx = v8.vload(ldx, k * W)
        low = lok[k] & v8.le(v8.vload(ld2, k * W), c2) & v8.lt(v8.vload(ldy, k * W), zero)
        isL = low & v8.lt(dx, zero) & v8.gt(dx, bL)
        isR = low & v8.gt(dx, zero) & v8.lt(dx, bR)
        bL = v8.sel(isL, dx, bL)
        iL = v8.sel(isL, kk, iL)
        bR = v8.sel(isR, dx, bR)
        iR = v8.sel(isR, kk, iR)
        below = v8.sel(low & v8.eq(dx, zero), kk, below)
    # ---- the fall
    xm = px - v8.splat(g.xh)
    xm = vmin_image(xm, Lx, half, mhalf)
    inside = open_hole & v8.lt(v8.vabs(xm), v8.splat(g.R))
    yf = py - v8.splat(g.delta)
    yf = v8.sel(~inside & v8.le(yf, rr), rr, yf)
    hitf = m1
    for k in range(kmax):
        dy = v8.vload(ldy, k * W)
        dx = v8.vload(ldx, k * W)
        yc = py + dy + v8.vsqrt(four_r2 - dx * dx)
        take = lok[k] & v8.lt(dy, zero) & v8.lt(v8.vabs(dx), two_r) & v8.gt(yc, yf)
        yf = v8.sel(take, yc, yf)
        hitf = v8.sel(take, v8.isplat(k), hitf)
    # ---- the roll: its pivot and arm (s = -1 over a left support)
    left = v8.ige(iL, i0)
    it = v8.sel(left, iL, v8.imax(iR, i0))
    s = v8.sel(left, mone, one)
    tdx = zero
    tdy = zero
    td2 = zero
    tm = i0
    for k in range(kmax):
        e = v8.ieq(it, v8.isplat(k))
        tdx = v8.sel(e, v8.vload(ldx, k * W), tdx)
        tdy = v8.sel(e, v8.vload(ldy, k * W), tdy)
        td2 = v8.sel(e, v8.vload(ld2, k * W), td2)
        tm = v8.sel(e, v8.iload(lnb, k * W), tm)
    d = v8.vsqrt(td2)
    short = v8.lt(d, lo)  # the arm held at 2r - eps/2 (moves.propose)
    kq = lo / d
    mtx = zero - tdx
    mty = zero - tdy
    ux = v8.sel(short, mtx * kq, mtx)
    uy = v8.sel(short, mty * kq, mty)
    Dn = v8.sel(short, lo, d)
    Dn2 = v8.sel(short, lo2, td2)
    sint = v8.splat(g.sin_theta)
    cost = v8.splat(g.cos_theta)
    to_height = v8.le(uy, sint * Dn)
    sa = s * sint
    umx = v8.sel(to_height, (zero - s) * Dn, ux * cost - uy * sa)
    umy = v8.sel(to_height, zero, ux * sa + uy * cost)
    reach_t2 = (Dn + two_r) * (Dn + two_r)
    blocked = 0
    best_phi = v8.splat(np.inf)
    hvx = zero
    hvy = zero
    hL2 = zero
    hcr = zero
    hit = m1
    # ---- the roll: its first contact along the arc
    for k in range(kmax):
        kk = v8.isplat(k)
        live = lok[k] & v8.ine(it, kk)
        mdx = v8.vload(ldx, k * W)
        mdy = v8.vload(ldy, k * W)
        vx = mdx - tdx
        vy = mdy - tdy
        contact = v8.le(v8.vload(ld2, k * W), c2)
        blocked |= live & contact & v8.lt(s * (mdx * uy - mdy * ux), zero)
        L2 = vx * vx + vy * vy
        cr = ux * vy - uy * vx
        c = p5 * (Dn2 + L2 - four_r2)
        crm = umx * vy - umy * vx
        beyond = v8.gt(s * crm, zero) & v8.lt(umx * vx + umy * vy, c)
        inv = one / (Dn * v8.vsqrt(L2))
        kappa = c * inv
        kappa = v8.sel(v8.gt(kappa, one), one, kappa)
        sin_b = v8.vsqrt((one - kappa) * (one + kappa))
        phi = v8.vabs(cr) * inv * kappa - (ux * vx + uy * vy) * inv * sin_b
        better = (live & ~contact & v8.le(L2, reach_t2) & v8.gt(s * cr, zero) & ~beyond
                  & v8.lt(phi, best_phi))
        best_phi = v8.sel(better, phi, best_phi)
        hit = v8.sel(better, kk, hit)
        hvx = v8.sel(better, vx, hvx)
        hvy = v8.sel(better, vy, hvy)
        hL2 = v8.sel(better, L2, hL2)
        hcr = v8.sel(better, cr, hcr)
    # ---- the end point (the paper's formula) and the outcome of each lane
    L = v8.vsqrt(hL2)
    a = p5 * (Dn2 - four_r2 + hL2) / L
    h2 = Dn2 - a * a
    h = v8.sel(v8.gt(h2, zero), v8.vsqrt(h2), zero)
    sg = v8.sel(v8.lt(hcr, zero), one, mone)
    fx = (a * hvx - sg * h * hvy) / L
    fy = (a * hvy + sg * h * hvx) / L
    got = v8.ige(hit, i0)
    xr = px + tdx + v8.sel(got, fx, umx)
    yr = py + tdy + v8.sel(got, fy, umy)
    yr = v8.sel(~got & to_height, v8.gather(y, tm), yr)
    xm = xr - v8.splat(g.xh)
    xm = vmin_image(xm, Lx, half, mhalf)
    out_roll = v8.le(yr, rr) & open_hole & v8.lt(v8.vabs(xm), v8.splat(g.R))
    out_fall = inside & v8.ilt(hitf, i0) & v8.le(yf, rr)
    floor = ~inside & v8.le(py - rr, v8.splat(g.eps))
    has_L = v8.ige(iL, i0)
    has_R = v8.ige(iR, i0)
    no_pivot = ~has_L & ~has_R
    c_roll = v8.sel(blocked, v8.isplat(BLOCKED),
                    v8.sel(out_roll, v8.isplat(OUT), v8.isplat(ROLL)))
    c_fall = v8.sel(v8.ige(below, i0), v8.isplat(BLOCKED),
                    v8.sel(out_fall, v8.isplat(OUT), v8.isplat(FALL)))
    code = v8.sel(no_pivot, c_fall, c_roll)
    code = v8.sel(has_L & has_R, v8.isplat(SUPPORTED), code)
    code = v8.sel(floor, v8.isplat(FLOOR), code)
    moving = v8.ige(code, v8.isplat(FALL))
    xe = v8.sel(moving & ~no_pivot, xr, px)
    ye = v8.sel(moving, v8.sel(no_pivot, yf, yr), py)
    return code, xe, ye, kn


if config.DISABLE_JIT:
    _propose_lanes = propose_lanes

    def propose_lanes(*args):
        """``propose_lanes`` in NumPy: the lanes of no grain compute NaN and
        infinities that selects discard, as the compiled lanes do."""
        with np.errstate(all="ignore"):
            return _propose_lanes(*args)
