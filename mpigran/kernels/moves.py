"""One move of one grain: supports, fall and roll from exact contact geometry.

``propose`` decides what grain ``n`` does in one move and where it ends,
without changing the bin. Every end point is computed from the geometry of
the grains it touches (the paper's two-contact formula, the fall formula,
the pivot height), never by small steps, so no error accumulates: a grain
stops exactly at distance ``2r`` from the grain it hits and at its current
distance from its pivot.
"""

import math

from ..config import hot_kernel
from .grid import cell_x, cell_y, column_shift, min_image, scan
from .lists import list_scan
from .state import BLOCKED, FALL, FLOOR, OUT, ROLL, SUPPORTED


@hot_kernel
def in_hole(g, hole, x):
    """True if the hole is open (``hole != 0``) and ``x`` lies within it."""
    return hole != 0 and g.R > 0.0 and abs(min_image(x - g.xh, g.Lx)) < g.R


@hot_kernel
def supports(g, ndx, ndy, nd2, cnt):
    """Pick the pivots among the first ``cnt`` neighbours in the buffer.

    A lower contact ``m`` (``|D - 2r| <= eps``, ``y_m < y_n``) is a left
    support if ``x_m < x_n`` and a right support if ``x_m > x_n``. Of several
    on one side the pivot is the one whose contact is closest to vertical:
    the largest ``x_m`` on the left, the smallest on the right.

    Returns
    -------
    (int, int, int)
        Buffer positions of the left pivot, the right pivot, and a lower
        contact straight below (``x_m == x_n``); -1 where there is none.
    """
    iL = -1
    iR = -1
    below = -1
    bL = -math.inf
    bR = math.inf
    c2 = g.contact2
    # branch-free: which neighbours are lower contacts, and on which side,
    # is data the branch predictor cannot learn
    for i in range(cnt):
        dx = ndx[i]
        low = (nd2[i] <= c2) & (ndy[i] < 0.0)
        isL = low & (dx < 0.0) & (dx > bL)
        isR = low & (dx > 0.0) & (dx < bR)
        bL = dx if isL else bL
        iL = i if isL else iL
        bR = dx if isR else bR
        iR = i if isR else iR
        below = i if low & (dx == 0.0) else below
    return iL, iR, below


@hot_kernel
def drop(g, hole, gid, x, y, n, px, ytop):
    """Where a grain falling freely from ``(px, ytop)`` first lands.

    Scans the column of cells under the grain from ``ytop`` down, keeping the
    highest contact ``y' = y_m + sqrt(4r^2 - (x_n - x_m)^2)`` of the grains
    ``m`` with ``|x_n - x_m| < 2r`` and ``y_m < ytop``; the floor outside an
    open hole lands the grain at ``y' = r``.

    Returns
    -------
    (float, int)
        The landing height and the grain hit (-1: the floor), or
        ``(-inf, -2)`` if the grain falls through the hole.
    """
    two_r = g.two_r
    if in_hole(g, hole, px):
        best = -math.inf
        hit = -2
    else:
        best = g.r
        hit = -1
    P = g.P
    ix0 = cell_x(g, px)
    kx = int(math.ceil(two_r * g.inv_cx))
    top = g.ncy - 1
    if ytop < g.Ly:
        top = cell_y(g, ytop) - P
        if top > g.ncy - 1:
            top = g.ncy - 1
    for ix in range(ix0 - kx, ix0 + kx + 1):
        sx = column_shift(g, ix) - px
        for iy in range(top, -1, -1):
            # a grain in row iy lands the faller below (iy + 1) * cy + 2r
            if (iy + 1) * g.cy + two_r <= best:
                break
            m = gid[ix, iy + P]
            if m < 0 or m == n:
                continue
            ym = y[m]
            if ym >= ytop:
                continue
            dx = x[m] + sx
            if abs(dx) < two_r:
                yc = ym + math.sqrt(g.four_r2 - dx * dx)
                if yc > best:
                    best = yc
                    hit = m
    return best, hit


@hot_kernel(inline=True)
def propose(g, hole, gid, x, y, nl, nn, nbi, ndx, ndy, nd2, n, px, py, unlimited):
    """Decide the next move of grain ``n`` at ``(px, py)``; change nothing.

    With ``unlimited`` false this is one move of the avalanche: a fall of at
    most ``delta`` or a roll of at most ``theta = delta / 2r``. With it true
    it is a move of deposition: a fall to the first contact and a roll to
    the first contact or the pivot's height.

    A move of the avalanche (``px, py`` the grain's own place) finds its
    neighbours in the grain's list (``lists``); a move of deposition (the
    grain in no list and not in the grid) in the grid.

    ``hole`` is 1 if the hole is open. The neighbour buffer ``nbi, ndx, ndy,
    nd2`` is left holding every grain within reach of ``(px, py)`` (the
    first ``cnt`` entries); the caller wakes from it.

    Returns
    -------
    (int, float, float, int, int)
        The outcome (``state.FLOOR`` ... ``state.OUT``), the new centre
        (unwrapped: ``px`` plus the displacement), ``cnt``, and the grain
        hit (-1: none or the floor).
    """
    inside = in_hole(g, hole, px)
    if not inside and py - g.r <= g.eps:
        return FLOOR, px, py, 0, -1
    if unlimited:
        cnt = scan(g, gid, x, y, nbi, ndx, ndy, nd2, px, py, g.dep_reach)
    else:
        cnt = list_scan(g, nl, nn, x, y, nbi, ndx, ndy, nd2, n, px, py, g.reach2)
    iL, iR, below = supports(g, ndx, ndy, nd2, cnt)
    if iL >= 0 and iR >= 0:
        return SUPPORTED, px, py, cnt, -1
    two_r = g.two_r
    four_r2 = g.four_r2

    if iL < 0 and iR < 0:
        # ---- fall ---------------------------------------------------------
        if below >= 0:
            return BLOCKED, px, py, cnt, -1  # balanced on a grain straight below
        if unlimited:
            yn, hit = drop(g, hole, gid, x, y, n, px, py)
            if hit == -2:
                return OUT, px, py, cnt, -1
            return FALL, px, yn, cnt, hit
        yn = py - g.delta
        if not inside and yn <= g.r:
            yn = g.r
        hit = -1
        for i in range(cnt):
            dy = ndy[i]
            if dy >= 0.0:
                continue
            dx = ndx[i]
            if abs(dx) >= two_r:
                continue
            # not a contact (it would be a support), so it lies below y_n
            yc = py + dy + math.sqrt(four_r2 - dx * dx)
            if yc > yn:
                yn = yc
                hit = nbi[i]
        if inside and hit < 0 and yn <= g.r:
            return OUT, px, yn, cnt, -1
        return FALL, px, yn, cnt, hit

    # ---- roll over the pivot t --------------------------------------------
    # s = -1: clockwise, rolling to the right over a left support;
    # s = +1: counter-clockwise, rolling to the left over a right support.
    if iL >= 0:
        it = iL
        s = -1.0
    else:
        it = iR
        s = 1.0
    tdx = ndx[it]
    tdy = ndy[it]
    ux = -tdx  # u = n - t, the arm of the roll; uy > 0
    uy = -tdy
    Dn2 = nd2[it]
    Dn = math.sqrt(Dn2)
    # The arm is the distance found, not 2r (see MODEL.md), so the rounding
    # of each end point carries over to the next roll about the same pivot.
    # A grain that creeps along a pivot, a touch ending each of its moves,
    # can repeat one rounding pattern thousands of times, and the arm then
    # drifts (1e-12 in 1242 moves at delta = 1e-4). It is held at 2r - eps/2
    # or more; the branch is never taken but by such a drift.
    lo = two_r - 0.5 * g.eps
    if Dn < lo:
        k = lo / Dn
        ux *= k
        uy *= k
        Dn = lo
        Dn2 = lo * lo
    # The roll ends at the pivot's height (u = (-s Dn, 0)) unless the largest
    # angle theta comes first. sin of the angle to the pivot's height: uy / Dn.
    to_height = unlimited or uy <= g.sin_theta * Dn
    # both ends computed, one kept (branch-free): at the pivot's height, or
    # u rotated by the signed angle s * theta
    sa = s * g.sin_theta
    umx = -s * Dn if to_height else ux * g.cos_theta - uy * sa
    umy = 0.0 if to_height else ux * sa + uy * g.cos_theta
    reach_t2 = (Dn + two_r) * (Dn + two_r)
    best_phi = math.inf
    hit = -1
    hvx = 0.0
    hvy = 0.0
    hL2 = 0.0
    hcr = 0.0
    for i in range(cnt):
        if i == it:
            continue
        mdx = ndx[i]
        mdy = ndy[i]
        vx = mdx - tdx  # v = m - t
        vy = mdy - tdy
        if nd2[i] <= g.contact2:
            # a contact: blocked if the roll's velocity s*perp(u) points into
            # it (tested first: a contact nearly in line with t and n can lie
            # farther than Dn + 2r from t and still be approached)
            if s * (mdx * uy - mdy * ux) < 0.0:
                return BLOCKED, px, py, cnt, -1
            continue  # moving away; distance grows along the whole arc
        L2 = vx * vx + vy * vy
        if L2 > reach_t2:
            continue  # farther than Dn + 2r from the pivot: never touched
        cr = ux * vy - uy * vx  # cross(u, v): which way round v lies
        if s * cr <= 0.0:
            continue  # behind the roll
        c = 0.5 * (Dn2 + L2 - four_r2)  # u(phi) . v when |u(phi) - v| = 2r
        crm = umx * vy - umy * vx
        if s * crm > 0.0 and umx * vx + umy * vy < c:
            continue  # the closest approach lies beyond the arc and is > 2r
        # touched within the arc, after the angle phi = a - b with
        # a = angle(u, v) and b = acos(kappa). phi lies in [0, theta] and
        # theta <= pi/2, where sin is increasing: the first touch is the
        # smallest sin(phi) = sin(a) cos(b) - cos(a) sin(b), which needs no
        # inverse trigonometry.
        inv = 1.0 / (Dn * math.sqrt(L2))
        kappa = c * inv
        if kappa > 1.0:
            kappa = 1.0
        sin_b = math.sqrt((1.0 - kappa) * (1.0 + kappa))
        phi = abs(cr) * inv * kappa - (ux * vx + uy * vy) * inv * sin_b
        if phi < best_phi:
            best_phi = phi
            hit = i
            hvx = vx
            hvy = vy
            hL2 = L2
            hcr = cr
    if hit >= 0:
        # The point at distance Dn from t and 2r from m, on n's side of the
        # line t-m: the paper's formula, with the arm Dn in place of 2r.
        L = math.sqrt(hL2)
        a = 0.5 * (Dn2 - four_r2 + hL2) / L
        h2 = Dn2 - a * a
        h = math.sqrt(h2) if h2 > 0.0 else 0.0
        sg = 1.0 if hcr < 0.0 else -1.0
        fx = (a * hvx - sg * h * hvy) / L
        fy = (a * hvy + sg * h * hvx) / L
        xn = px + tdx + fx
        yn = py + tdy + fy
        m = nbi[hit]
    elif to_height:
        # beside the pivot, exactly at its height
        xn = px + tdx + umx
        yn = y[nbi[it]]
        m = -1
    else:
        xn = px + tdx + umx
        yn = py + tdy + umy
        m = -1
    if yn <= g.r and in_hole(g, hole, xn):
        return OUT, xn, yn, cnt, -1
    return ROLL, xn, yn, cnt, m
