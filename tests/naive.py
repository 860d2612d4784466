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
