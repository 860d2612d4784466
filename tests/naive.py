"""A brute-force NumPy reference of one move of one grain.

Written from ``MODEL.md`` ("Contacts and supports", "One move"), independently
of the kernels: no cell grid, every other grain is looked at (O(N) per call),
and the first collision of a roll is found numerically (dense sampling of the
arc, then bisection) instead of with the closed-form circle intersection.
"""

import numpy as np

#: Samples of a roll's arc before bisection.
ARC_SAMPLES = 2000
#: Bisection steps on the sample interval holding the first touch.
BISECTIONS = 60


def min_image(d, Lx):
    """Minimum image of horizontal differences.

    Parameters
    ----------
    d : float or ndarray
        Differences ``x_a - x_b``.
    Lx : float
        Period.

    Returns
    -------
    float or ndarray
        ``d`` shifted by a multiple of ``Lx`` into ``(-Lx/2, Lx/2]``.
    """
    return d - Lx * np.ceil(d / Lx - 0.5)


def _relative(x, y, n, Lx):
    """Minimum-image offsets ``(dx, dy)`` and distances of every grain from ``n``.

    Grain ``n`` itself gets an infinite distance.
    """
    dx = min_image(x - x[n], Lx)
    dy = y - y[n]
    dist = np.hypot(dx, dy)
    dist[n] = np.inf
    return dx, dy, dist


def supports(x, y, n, r, eps, Lx):
    """The left and right pivots of grain ``n``.

    Parameters
    ----------
    x, y : ndarray
        Centres of all grains.
    n : int
        The grain.
    r, eps, Lx : float
        Grain radius, contact tolerance, period in ``x``.

    Returns
    -------
    (int, int)
        Grain indices of the left and right pivots, -1 where none. Of several
        supports on one side the pivot is the one closest to vertical.
    """
    dx, dy, dist = _relative(x, y, n, Lx)
    lower = (np.abs(dist - 2.0 * r) <= eps) & (dy < 0.0)
    left = np.flatnonzero(lower & (dx < 0.0))
    right = np.flatnonzero(lower & (dx > 0.0))
    iL = int(left[np.argmax(dx[left])]) if left.size else -1
    iR = int(right[np.argmin(dx[right])]) if right.size else -1
    return iL, iR


def in_hole(xc, Lx, R, hole_open=True):
    """True if a centre at ``xc`` lies within the open hole."""
    return bool(hole_open and R > 0 and abs(min_image(xc - 0.5 * Lx, Lx)) < R)


def _fall(x, y, n, r, Lx, delta, hole):
    """Outcome and centre of a vertical fall by at most ``delta``."""
    dx, dy, _ = _relative(x, y, n, Lx)
    below = (np.abs(dx) < 2.0 * r) & (dy < 0.0)
    below[n] = False
    yn = y[n] - delta
    hit = False
    if below.any():
        ytouch = y[below] + np.sqrt(4.0 * r * r - dx[below] ** 2)
        ytouch = ytouch[ytouch <= y[n]]
        if ytouch.size and ytouch.max() >= yn:
            yn, hit = float(ytouch.max()), True
    if not hit:
        if hole:
            if yn <= r:
                return "out", x[n], yn
        elif yn <= r:
            yn = r
    return "fall", x[n], yn


def _rotate(ax, ay, phi, sense):
    """The arm ``(ax, ay)`` turned by ``sense * phi`` (sense -1: clockwise)."""
    c, s = np.cos(phi), sense * np.sin(phi)
    return ax * c - ay * s, ax * s + ay * c


def _roll(x, y, n, t, sense, r, eps, Lx, delta):
    """Outcome and centre of a roll of ``n`` over the pivot ``t``.

    ``sense`` is -1 for a clockwise roll (left pivot), +1 counter-clockwise.
    The arc never goes below the pivot's height ``y_t >= r``, so the floor is
    never touched on the way.
    """
    ax = min_image(x[n] - x[t], Lx)
    ay = y[n] - y[t]
    alpha = np.arctan2(ay, ax)
    to_level = alpha if sense < 0 else np.pi - alpha
    theta = min(delta / (2.0 * r), 0.5 * np.pi)
    phi_max = min(theta, to_level)

    dx, dy, dist = _relative(x, y, n, Lx)
    others = np.ones(len(x), dtype=bool)
    others[[n, t]] = False
    # Blocked: a grain in contact that the initial velocity points into.
    vx, vy = -sense * ay, sense * ax  # d(position)/d(phi) at phi = 0
    contact = others & (dist <= 2.0 * r + eps)
    rate = -(dx * vx + dy * vy)  # sign of d|n - m|/dphi
    if np.any(contact & (rate < 0.0)):
        return "blocked", x[n], y[n]

    # First touch of a grain not in contact, along the arc.
    far = others & ~contact & (dist < 2.0 * np.hypot(ax, ay) + 2.0 * r + 1.0)
    mx = min_image(x[far] - x[t], Lx)  # relative to the pivot
    my = y[far] - y[t]

    def gap(phi):
        px, py = _rotate(ax, ay, np.asarray(phi)[..., None], sense)
        return np.min(np.hypot(px - mx, py - my), axis=-1) - 2.0 * r

    phi_end = phi_max
    if mx.size:
        phis = np.linspace(0.0, phi_max, ARC_SAMPLES + 1)
        g = gap(phis)
        touched = np.flatnonzero(g <= 0.0)
        if touched.size:
            k = touched[0]
            lo, hi = phis[k - 1], phis[k]
            for _ in range(BISECTIONS):
                mid = 0.5 * (lo + hi)
                if gap(mid) <= 0.0:
                    hi = mid
                else:
                    lo = mid
            phi_end = lo
    if phi_end == to_level:
        px, py = sense * -np.hypot(ax, ay), 0.0  # beside the pivot, at its height
    else:
        px, py = _rotate(ax, ay, phi_end, sense)
    return "roll", x[t] + px, y[t] + py


def propose(x, y, n, r, eps, Lx, R, delta, hole_open=True):
    """What grain ``n`` does in one move, and where it ends.

    Parameters
    ----------
    x, y : ndarray
        Centres of all grains.
    n : int
        The grain.
    r, eps, Lx : float
        Grain radius, contact tolerance, period in ``x``.
    R : float
        Half-width of the hole at ``x = Lx/2`` (0: no hole).
    delta : float
        Largest fall; a roll turns at most ``min(delta / 2r, pi/2)``.
    hole_open : bool
        Whether the hole is open.

    Returns
    -------
    (str, float, float)
        The outcome ("floor", "supported", "blocked", "fall", "roll" or
        "out") and the new centre, ``x`` wrapped into ``[0, Lx)``.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    hole = in_hole(x[n], Lx, R, hole_open)
    if not hole and y[n] - r <= eps:
        out = ("floor", x[n], y[n])
    else:
        iL, iR = supports(x, y, n, r, eps, Lx)
        if iL >= 0 and iR >= 0:
            out = ("supported", x[n], y[n])
        elif iL < 0 and iR < 0:
            dx, dy, dist = _relative(x, y, n, Lx)
            straight = (np.abs(dist - 2.0 * r) <= eps) & (dy < 0.0) & (dx == 0.0)
            if straight.any():
                out = ("blocked", x[n], y[n])
            else:
                out = _fall(x, y, n, r, Lx, delta, hole)
        else:
            t, sense = (iL, -1) if iL >= 0 else (iR, 1)
            out = _roll(x, y, n, t, sense, r, eps, Lx, delta)
            if out[0] == "roll" and in_hole(out[1], Lx, R, hole_open) and out[2] <= r:
                out = ("out", out[1], out[2])
    kind, xn, yn = out
    xn = float(np.mod(xn, Lx))
    if xn >= Lx:
        xn = 0.0
    return kind, xn, float(yn)


# ------------------------------------------------------------------ full sweep
# A whole avalanche by the paper's scheme, for comparison with the kernels'
# active set in distribution (tests/test_active_vs_sweep.py): every grain is
# visited in every time step, in a fresh random order, and nothing is kept
# from one visit to the next (no active set, no neighbour lists, no grid).


def _wrap(xc, Lx):
    """``xc`` wrapped into ``[0, Lx)``."""
    xc = float(np.mod(xc, Lx))
    return 0.0 if xc >= Lx else xc


def quick_propose(x, y, n, r, eps, Lx, R, delta, hole_open=True):
    """What grain ``n`` does in one move: ``propose`` with a closed-form roll.

    The same rules as ``propose`` (``MODEL.md``, "Contacts and supports",
    "One move"), written again for speed: one pass over all grains for the
    offsets, the few contacts handled as scalars, and the first touch of a
    roll found in closed form instead of by sampling the arc. Rolling by
    ``phi`` about the pivot ``t`` at the arm ``a = D_nt``, the centre is
    ``2r`` from a grain ``m`` at ``D = D_mt`` when the angle between the arm
    and ``t -> m`` is ``psi = acos((a^2 + D^2 - 4r^2) / (2 a D))``; if that
    angle, measured in the sense of the roll, is ``Delta`` now, the roll
    touches ``m`` at ``phi = Delta - psi`` (only if ``Delta > psi`` and
    ``D <= a + 2r``). The smallest such ``phi`` below the largest turn ends
    the roll. ``propose`` is the check of this function (the fast test
    compares the two on the configurations of its run).

    Parameters
    ----------
    x, y : ndarray
        Centres of all grains.
    n : int
        The grain.
    r, eps, Lx : float
        Grain radius, contact tolerance, period in ``x``.
    R : float
        Half-width of the hole at ``x = Lx/2`` (0: no hole).
    delta : float
        Largest fall; a roll turns at most ``min(delta / 2r, pi/2)``;
        ``numpy.inf`` for a move of deposition (a fall to the first contact,
        a roll to the first contact or to the pivot's height).
    hole_open : bool
        Whether the hole is open.

    Returns
    -------
    (str, float, float)
        As ``propose``: the outcome ("floor", "supported", "blocked",
        "fall", "roll" or "out") and the new centre, ``x`` in ``[0, Lx)``.
    """
    import math  # scalar geometry, far cheaper than NumPy's on single numbers

    xn, yn = float(x[n]), float(y[n])
    half = 0.5 * Lx
    hole = hole_open and R > 0 and abs((xn - 0.5 * Lx + half) % Lx - half) < R
    if not hole and yn - r <= eps:
        return "floor", xn, yn
    # the minimum image rounded as in propose (d - Lx k, the same k but at
    # d = +-Lx/2 exactly), so that ties are decided alike
    dx = x - xn
    dx -= Lx * np.rint(dx / Lx)
    dy = y - yn
    d2 = dx * dx + dy * dy
    d2[n] = np.inf
    reach = 2.0 * r + eps
    near = (d2 <= reach * reach).nonzero()[0].tolist()
    iL = iR = -1
    bL, bR = -np.inf, np.inf
    straight = False
    for m in near:
        ddx = float(dx[m])
        if dy[m] < 0.0:
            if bL < ddx < 0.0:
                iL, bL = m, ddx
            elif 0.0 < ddx < bR:
                iR, bR = m, ddx
            elif ddx == 0.0:
                straight = True
    if iL >= 0 and iR >= 0:
        return "supported", xn, yn
    if iL < 0 and iR < 0:
        if straight:
            return "blocked", xn, yn
        # fall: the highest touch below, else the floor or the hole
        below = (np.abs(dx) < 2.0 * r) & (dy < 0.0)
        below[n] = False
        ytop = -np.inf
        if below.any():
            yt = y[below] + np.sqrt(4.0 * r * r - dx[below] ** 2)
            yt = yt[yt <= yn]
            if yt.size:
                ytop = float(yt.max())
        yend = yn - delta
        if ytop > -np.inf and ytop >= yend:
            return "fall", xn, ytop
        if yend <= r:
            if hole:
                return "out", xn, yend
            yend = r
        return "fall", xn, yend
    # roll over the pivot t: clockwise (sense -1) over a left one
    t, sense = (iL, -1.0) if iL >= 0 else (iR, 1.0)
    ax, ay = -float(dx[t]), -float(dy[t])
    a = math.hypot(ax, ay)
    alpha = math.atan2(ay, ax)
    to_level = alpha if sense < 0 else math.pi - alpha
    phi_max = min(delta / (2.0 * r), 0.5 * math.pi, to_level)
    vx, vy = -sense * ay, sense * ax  # the direction of motion at the start
    for m in near:
        if m != t and dx[m] * vx + dy[m] * vy > 0.0:
            return "blocked", xn, yn
    mx = dx - dx[t]  # the others relative to the pivot
    my = dy - dy[t]
    D = np.hypot(mx, my)
    cand = d2 > reach * reach
    cand[t] = False
    cand &= D <= a + 2.0 * r
    phi = phi_max
    if cand.any():
        Dc = D[cand]
        psi = np.arccos(np.clip((a * a + Dc * Dc - 4.0 * r * r) / (2.0 * a * Dc), -1.0, 1.0))
        turn = sense * (np.arctan2(my[cand], mx[cand]) - alpha)
        turn = turn - 2.0 * np.pi * np.ceil(turn / (2.0 * np.pi) - 0.5)  # into (-pi, pi]
        hit = turn - psi
        hit = hit[(hit >= 0.0) & (hit < phi)]
        if hit.size:
            phi = float(hit.min())
    if phi == to_level:
        xe, ye = float(x[t]) - sense * a, float(y[t])  # beside the pivot, at its height
    else:
        ang = alpha + sense * phi
        xe, ye = float(x[t]) + a * math.cos(ang), float(y[t]) + a * math.sin(ang)
    if ye <= r and in_hole(xe, Lx, R, hole_open):
        return "out", _wrap(xe, Lx), ye
    return "roll", _wrap(xe, Lx), ye


def redeposit(x, y, n, rng, r, eps, Lx, R, hole_open=True, max_drops=10**6):
    """Put grain ``n`` back on top by ballistic deposition (``MODEL.md``, "Deposition").

    The grain is released at a uniformly random ``x`` above everything,
    falls to its first contact (or to the floor) and then makes moves of
    unlimited ``delta`` (``quick_propose`` with ``delta = inf``), everything
    else frozen, until it is stable. A grain that ends in the open hole has
    flowed out: it is released again.

    Parameters
    ----------
    x, y : ndarray
        Centres of all grains, changed in place (``x[n], y[n]``).
    n : int
        The grain.
    rng : numpy.random.Generator
        The release points.
    r, eps, Lx, R : float
        Grain radius, contact tolerance, period, half-width of the hole.
    hole_open : bool
        Whether the hole is open.
    max_drops : int
        Releases of one grain before giving up (a surface that leads every
        grain into the hole).

    Returns
    -------
    int
        The releases that ended in the hole (outflows to add to ``rho``).
    """
    y[n] = -np.inf
    top = float(y.max()) + 4.0 * r
    for outs in range(max_drops):
        x[n] = rng.random() * Lx
        y[n] = top
        kind = "fall"
        while kind in ("fall", "roll"):
            kind, xe, ye = quick_propose(x, y, n, r, eps, Lx, R, np.inf, hole_open)
            if kind in ("fall", "roll"):
                x[n], y[n] = xe, ye
        if kind != "out":
            return outs
    raise RuntimeError(f"all {max_drops} releases of grain {n} ended in the hole")


def strip_trigger(x, y, r, Lx, R, u):
    """The grain that breaks the arch by the ``strip`` rule (docs/model.md).

    On each side of the hole the candidate is the lowest grain whose centre
    lies horizontally within ``[R, R + 2r]`` (inclusive, minimum image) of
    ``x_h = Lx/2``, equal heights going to the grain nearest the hole. The
    left one is taken if ``u < 0.5`` or if the right side has none.

    Parameters
    ----------
    x, y : ndarray
        Centres of all grains.
    r, Lx, R : float
        Grain radius, period, half-width of the hole.
    u : float
        A uniform draw in ``[0, 1)``.

    Returns
    -------
    int
        The grain to delete.
    """
    d = min_image(x - 0.5 * Lx, Lx)
    best = []
    for side in (-1.0, 1.0):
        idx = np.flatnonzero((side * d >= R) & (side * d <= R + 2.0 * r))
        if idx.size:
            idx = idx[np.lexsort((np.abs(d[idx]), y[idx]))]
        best.append(int(idx[0]) if idx.size else -1)
    left, right = best
    if left < 0 and right < 0:
        raise RuntimeError("no grain lies beside the hole")
    return left if right < 0 or (left >= 0 and u < 0.5) else right


def sweep_avalanche(x, y, rng, r, eps, Lx, R, delta, max_steps=100000, visit=None):
    """One avalanche by the paper's full sweep, from a clogged configuration.

    The arch is broken (``strip_trigger``; the grain counts in ``rho`` and is
    redeposited), then time steps run until one moves nothing. A step visits
    every grain once, in a fresh uniformly random order
    (``rng.permutation``), and applies each move at once, so that later
    visits of the step see it; a grain that flows out is counted and
    redeposited at once, with the avalanche frozen (``redeposit``).

    Parameters
    ----------
    x, y : ndarray
        Centres of all grains, changed in place.
    rng : numpy.random.Generator
        The trigger's side, the orders of the steps and the releases.
    r, eps, Lx, R, delta : float
        Grain radius, contact tolerance, period, half-width of the (open)
        hole, largest move.
    max_steps : int
        Steps with a move after which the avalanche is an error.
    visit : callable, optional
        Called as ``visit(x, y, n, outcome)`` at every visit, before the
        move is applied (``outcome`` is what ``quick_propose`` returned).

    Returns
    -------
    (int, int, int)
        ``rho`` (outflows, the trigger grain included), moves (falls, rolls
        and outflows) and steps with at least one move, counted as the
        kernels count them.
    """
    N = len(x)
    n = strip_trigger(x, y, r, Lx, R, rng.random())
    rho = 1 + redeposit(x, y, n, rng, r, eps, Lx, R)
    moves = steps = 0
    while True:
        moved = 0
        for n in rng.permutation(N).tolist():
            out = quick_propose(x, y, n, r, eps, Lx, R, delta)
            if visit is not None:
                visit(x, y, n, out)
            kind = out[0]
            if kind == "out":
                rho += 1 + redeposit(x, y, n, rng, r, eps, Lx, R)
            elif kind in ("fall", "roll"):
                x[n], y[n] = out[1], out[2]
            else:
                continue
            moved += 1
        if moved == 0:
            return rho, moves, steps
        moves += moved
        steps += 1
        if steps >= max_steps:
            raise RuntimeError(f"the avalanche ran {steps} steps without clogging")
