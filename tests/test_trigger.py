"""The trigger that breaks the arch (docs/model.md, "Breaking the arch").

The rule (the "strip" rule): on each side of the hole the candidate is the
lowest grain whose centre lies horizontally within ``[R, R + 2r]``
(inclusive, minimum image) of ``x_h = Lx/2``; equal heights go to the grain
nearest the hole. One uniform draw picks a side with probability 1/2; a
side without a candidate leaves the other; neither is the error "no grain
lies beside the hole". The chosen grain is counted in ``rho``, its contacts
are woken and it is redeposited.

The kernels are looked at in two ways: ``dynamics.find_trigger(st, g,
side)``, the candidate of one side, and ``dynamics.trigger(st, g, rng)``,
the whole trigger, which returns the grain it deleted (both called with the
bin's state and geometry, as ``Bin._call`` does). An avalanche of ``Bin.run``
is checked through a twin: a clone whose generator is in the same state
runs the trigger alone, and the grain it deletes must be the one of the
avalanche's grains that left (``Bin.left_last``) among the candidates.

``reference_candidates`` is a plain-NumPy search written from the rule: every
grain is looked at, no cell grid. It is compared with the kernel on the
hand-built scenes, on random clouds of grains and on BDRM piles.

The geometry refuses ``R + 2r >= Lx/2``, so with ``x_h = Lx/2`` a strip never
crosses the periodic seam; the kernel's scan of the cell columns does cross
it, in a bin where a strip ends less than a column from the seam (the
``LX_S``, ``R_S`` scenes).
"""

import math

import numpy as np
import pytest

from mpigran import Bin
from mpigran.bin import InvariantError
from mpigran.kernels import dynamics
from mpigran.kernels.state import C_NEXT, C_RHO, S_NXT

r = 1.0 / math.sqrt(2.0)  # the default grain radius
D = 2.0 * r
#: a fast largest move for the scenes that run (the trigger does not use it)
DELTA = 0.1


# ----------------------------------------------------------------- reference
def min_image(d, Lx):
    """Minimum image of horizontal differences.

    Parameters
    ----------
    d : ndarray
        Differences ``x_a - x_b`` in ``(-Lx, Lx)``.
    Lx : float
        Period.

    Returns
    -------
    ndarray
        ``d`` shifted by a multiple of ``Lx`` into ``(-Lx/2, Lx/2]``.
    """
    d = np.asarray(d, dtype=float)
    return np.where(d > 0.5 * Lx, d - Lx, np.where(d <= -0.5 * Lx, d + Lx, d))


def reference_candidates(x, y, Lx, R, r):
    """The trigger's candidates of the two sides, by the strip rule.

    Parameters
    ----------
    x, y : array_like
        Centres of all grains, ``x`` in ``[0, Lx)``.
    Lx, R, r : float
        Period, half-width of the hole (centred at ``Lx/2``), grain radius.

    Returns
    -------
    (int, int)
        The left and the right candidate, -1 for a side without one: on
        each side the lowest grain whose centre is between ``R`` and
        ``R + 2r`` (inclusive, minimum image) from ``Lx/2``, of equal
        heights the one nearest the hole.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    d = min_image(x - 0.5 * Lx, Lx)
    out = []
    for side in (-1.0, 1.0):
        ds = side * d
        idx = np.flatnonzero((ds >= R) & (ds <= R + 2.0 * r))
        if len(idx) == 0:
            out.append(-1)
            continue
        best = np.lexsort((ds[idx], y[idx]))[0]  # by height, then by distance
        out.append(int(idx[best]))
    return tuple(out)


# ------------------------------------------------------------------- helpers
def kernel_candidates(b):
    """The candidates ``dynamics.find_trigger`` finds in bin ``b``.

    Parameters
    ----------
    b : Bin

    Returns
    -------
    (int, int)
        Left and right candidate (-1: none).
    """
    st, g = b.state_arrays, b.geometry
    return int(dynamics.find_trigger(st, g, -1)), int(dynamics.find_trigger(st, g, 1))


def candidates_of(b):
    """The reference candidates of bin ``b``'s present configuration.

    Parameters
    ----------
    b : Bin

    Returns
    -------
    (int, int)
        Left and right candidate (-1: none).
    """
    s, g = b.state(), b.geometry
    return reference_candidates(s["x"], s["y"], g.Lx, g.R, g.r)


def fire(b):
    """Run the trigger kernel alone on bin ``b`` (no flow after it).

    Parameters
    ----------
    b : Bin

    Returns
    -------
    int
        The grain it deleted (and redeposited).
    """
    return int(b._call(dynamics.trigger, b.rng))


def twin(b):
    """A clone of ``b`` whose generator is in the state of ``b``'s.

    Parameters
    ----------
    b : Bin

    Returns
    -------
    Bin
        Same configuration, same random numbers to come.
    """
    rng = np.random.Generator(type(b.rng.bit_generator)())
    rng.bit_generator.state = b.rng.bit_generator.state
    return b.clone(rng=rng)


def next_list(b):
    """The grains on the next step's list (the woken ones) of bin ``b``.

    Parameters
    ----------
    b : Bin

    Returns
    -------
    set of int
    """
    st = b.state_arrays
    return {int(m) for m in st.si[S_NXT, : st.ctr[C_NEXT]]}


def exact_x(xh, side, d):
    """The centre at exactly ``d`` from ``xh`` on ``side``, checked.

    Parameters
    ----------
    xh : float
        The hole's centre.
    side : int
        -1 (left) or +1 (right).
    d : float
        The distance wanted.

    Returns
    -------
    float
        ``x`` with ``side * (x - xh) == d`` in floating point (the test of
        the kernel and of the reference).
    """
    x = xh + side * d
    assert side * (x - xh) == d, (xh, side, d)
    return x


# ---------------------------------------------------------- the arch scene
#: Lx = 12 puts the hole at x_h = 6; R = 1: the strips are 1 <= |x - 6| <= 2.414
LX_ARCH = 12.0
R_ARCH = 1.0
XH = 0.5 * LX_ARCH
#: the two floor grains under the arch stand this far from x_h
A = 1.2


def arch_scene():
    """A clogged configuration whose candidates are known by construction.

    On each side of the hole a floor row of three touching grains, the
    innermost at ``|x - x_h| = A = 1.2`` (inside the strip ``[1, 2.414]``),
    the next at ``A + 2r = 2.61`` (outside it); a second layer of two grains
    in the dips of each row (the inner one at ``A + r = 1.91``, inside the
    strip but ``r sqrt(3)`` higher); and one grain at ``x_h`` resting on the
    two inner floor grains, ``sqrt(4r^2 - A^2)`` above them: the arch. Every
    grain is stable (on the floor outside the hole, or supported on both
    sides). The grains are numbered in a shuffled order.

    Returns
    -------
    dict
        ``x``, ``y``; ``left``, ``right``: the inner floor grains, the only
        candidates (the lowest in each strip; nothing else in the strip lies
        on the floor); ``arch``: the grain over the hole; ``floor``: the
        other floor grains (outside the hole, on the floor: never able to
        move); ``left_layer``, ``right_layer``: the second-layer grain
        touching the inner floor grain of that side.
    """
    names, xs, ys = [], [], []

    def put(name, x, y):
        names.append(name)
        xs.append(x)
        ys.append(y)

    for side, tag in ((-1, "L"), (1, "R")):
        for k in range(3):
            put(f"{tag}floor{k}", XH + side * (A + k * D), r)
        for k in range(2):
            put(f"{tag}layer{k}", XH + side * (A + (k + 0.5) * D), r + r * math.sqrt(3.0))
    put("arch", XH, r + math.sqrt(D * D - A * A))
    perm = np.random.default_rng(7).permutation(len(names))
    x = np.array(xs)[perm]
    y = np.array(ys)[perm]
    where = {names[p]: i for i, p in enumerate(perm)}
    return {
        "x": x,
        "y": y,
        "left": where["Lfloor0"],
        "right": where["Rfloor0"],
        "arch": where["arch"],
        "floor": {where[f"{t}floor{k}"] for t in "LR" for k in (1, 2)},
        "left_layer": where["Llayer0"],
        "right_layer": where["Rlayer0"],
    }


def arch_bin(seed=0):
    """The arch scene as a bin, hole open.

    Parameters
    ----------
    seed : int

    Returns
    -------
    (Bin, dict)
        The bin and ``arch_scene()``.
    """
    sc = arch_scene()
    b = Bin.from_positions(sc["x"], sc["y"], LX_ARCH, Ly=20.0, R=R_ARCH, delta=DELTA,
                           seed=seed)
    return b, sc


def test_arch_scene_is_clogged_and_its_candidates_are_the_inner_floor_grains():
    # by construction the lowest grain in each strip is the inner floor
    # grain (the second-layer grain shares the strip, r sqrt(3) higher; the
    # next floor grain lies at 2.61 > 2.414, outside it)
    b, sc = arch_bin()
    b.check()
    # stable: nothing is scheduled, so the first avalanche starts with the
    # trigger (a scene that could move would first settle, untriggered)
    assert b.state_arrays.ctr[C_NEXT] == 0
    want = (sc["left"], sc["right"])
    assert candidates_of(b) == want
    assert kernel_candidates(b) == want


def test_the_trigger_deletes_one_of_the_two_and_wakes_its_contacts():
    # the trigger kernel alone: the grain it returns is one of the two
    # inner floor grains; it is counted, redeposited elsewhere, and the
    # grains that touched it (the arch, the second-layer grain and the next
    # floor grain of its side) are on the next step's list
    b, sc = arch_bin()
    x0, y0 = sc["x"], sc["y"]
    seen = set()
    for seed in range(12):
        t = b.clone(seed=seed)
        n = fire(t)
        assert n in (sc["left"], sc["right"]), (seed, n)
        seen.add(n)
        st = t.state_arrays
        assert st.ctr[C_RHO] >= 1
        s = t.state()
        assert s["moved"][n]
        assert (s["x"][n], s["y"][n]) != (x0[n], y0[n])
        others = np.arange(len(x0)) != n
        assert np.array_equal(s["x"][others], x0[others])  # nothing else moved
        assert np.array_equal(s["y"][others], y0[others])
        layer = sc["left_layer"] if n == sc["left"] else sc["right_layer"]
        touching = {
            m for m in range(len(x0))
            if m != n and math.hypot(x0[m] - x0[n], y0[m] - y0[n]) <= D + 1e-6
        }
        assert {sc["arch"], layer} <= touching  # the construction
        assert touching <= next_list(t), (seed, n, touching, next_list(t))
        t.check()
    assert seen == {sc["left"], sc["right"]}  # both in 12 draws: fails w.p. 2^-11


def test_an_avalanche_deletes_the_grain_the_trigger_chooses():
    # Bin.run(1) on the clogged scene: of the two candidates exactly one
    # leaves (the other rests on the floor outside the hole and can never
    # move), no other floor grain leaves, and it is the grain the trigger
    # kernel deletes on a twin with the same random numbers
    b, sc = arch_bin()
    pair = {sc["left"], sc["right"]}
    seen = set()
    for seed in range(16):
        c = b.clone(seed=seed)
        n = fire(twin(c))
        out = c.run(1)
        left = {int(m) for m in c.left_last()}
        assert left & pair == {n}, (seed, n, left)
        assert not left & sc["floor"]
        assert out.rho[0] >= len(left) >= 1 and not out.censored[0]
        c.check()
        seen.add(n)
    assert seen == pair  # both sides in 16 avalanches: fails w.p. 2^-15


def test_the_side_is_chosen_with_probability_one_half():
    # 2000 independent draws on the arch scene (one clone per seed, the
    # trigger kernel alone). Under p = 1/2 the left count k is Binomial(2000,
    # 1/2), sd 22.4; the test accepts |k - 1000| <= 4 sd = 89.4, i.e. 911 <=
    # k <= 1089. False-failure probability: 6.2e-5 (exact binomial tails;
    # the normal bound gives 6.3e-5). A left side chosen with probability
    # 0.45 fails it with probability 0.68 (u < 0.45 in the kernel gave
    # k = 895), with 0.4 all but always.
    b, sc = arch_bin()
    n_draws = 2000
    got = np.array([fire(b.clone(seed=seed)) for seed in range(n_draws)])
    assert set(np.unique(got)) <= {sc["left"], sc["right"]}
    k = int(np.count_nonzero(got == sc["left"]))
    assert abs(k - n_draws / 2) <= 4.0 * math.sqrt(n_draws / 4.0), k


# ------------------------------------------------- the strip: ties and bounds
#: Lx = 10 (x_h = 5) and R = 1: both ends of both strips are exact in
#: floating point (x_h +- R and x_h +- (R + 2r)), checked by ``exact_x``
LX_B = 10.0
R_B = 1.0
XH_B = 0.5 * LX_B
HI_B = R_B + D  # as the kernel and the reference add them


def scene(x, y, Lx=LX_B, R=R_B, **kw):
    """A bin holding grains at ``(x, y)``, hole open (for the kernels' search).

    Parameters
    ----------
    x, y : sequence of float
    Lx, R : float
    **kw
        More arguments of ``Bin.from_positions``.

    Returns
    -------
    Bin
    """
    kw.setdefault("Ly", 20.0)
    kw.setdefault("delta", DELTA)
    return Bin.from_positions(x, y, Lx, R=R, **kw)


@pytest.mark.parametrize("side", [-1, 1])
@pytest.mark.parametrize("near_first", [True, False])
def test_equal_heights_go_to_the_grain_nearest_the_hole(side, near_first):
    # two grains at one height in one strip, at its two ends (R and R + 2r,
    # exactly one diameter apart): the nearer one (at R) is the candidate,
    # whichever index it has; the other side stays empty
    near = exact_x(XH_B, side, R_B)
    far = exact_x(XH_B, side, HI_B)
    y = 3.0
    xs = [near, far] if near_first else [far, near]
    b = scene(xs, [y, y])
    i_near = 0 if near_first else 1
    want = (i_near, -1) if side < 0 else (-1, i_near)
    assert candidates_of(b) == want
    assert kernel_candidates(b) == want


@pytest.mark.parametrize("side", [-1, 1])
def test_a_lower_grain_beats_a_nearer_one(side):
    # the far grain one unit in the last place lower than the near one: it
    # is the lowest, so it is the candidate (height first, distance second)
    near = exact_x(XH_B, side, R_B)
    far = exact_x(XH_B, side, HI_B)
    b = scene([near, far], [3.0, np.nextafter(3.0, 0.0)])
    want = (1, -1) if side < 0 else (-1, 1)
    assert candidates_of(b) == want
    assert kernel_candidates(b) == want


@pytest.mark.parametrize("side", [-1, 1])
def test_the_tie_break_holds_in_the_whole_trigger(side):
    # equal heights on the floor (both stable: a centre at exactly R is
    # outside the hole, |x - x_h| < R being strict), the other side empty:
    # the trigger takes the nearer grain every time
    near = exact_x(XH_B, side, R_B)
    far = exact_x(XH_B, side, HI_B)
    b = scene([far, near], [r, r])
    assert b.state_arrays.ctr[C_NEXT] == 0
    for seed in range(20):
        assert fire(b.clone(seed=seed)) == 1


def beyond(x, away_from):
    """The next float from ``x`` away from ``away_from``.

    Parameters
    ----------
    x, away_from : float

    Returns
    -------
    float
    """
    return float(np.nextafter(x, np.inf if x > away_from else -np.inf))


def toward(x, to):
    """The next float from ``x`` toward ``to``.

    Parameters
    ----------
    x, to : float

    Returns
    -------
    float
    """
    return float(np.nextafter(x, to))


@pytest.mark.parametrize("side", [-1, 1])
@pytest.mark.parametrize("bound", ["inner", "outer"])
@pytest.mark.parametrize("gap", [0.0, 1e-9])
def test_the_strip_is_inclusive_and_nothing_beyond_counts(side, bound, gap):
    # a grain at exactly the bound (R or R + 2r; gap = 0) or just inside it
    # (gap = 1e-9) is a candidate; a grain one unit in the last place outside
    # (gap = 0) or 1e-9 outside, lower (so that it would win if it counted),
    # is not. Alone, the outside grain leaves the side without a candidate.
    edge = R_B if bound == "inner" else HI_B
    inward = 1.0 if bound == "inner" else -1.0  # into the strip
    x_edge = exact_x(XH_B, side, edge)
    if gap == 0.0:
        x_in = x_edge
        # outside: toward x_h at the inner bound, away from it at the outer
        x_out = toward(x_edge, XH_B) if bound == "inner" else beyond(x_edge, XH_B)
    else:
        x_in = XH_B + side * (edge + inward * gap)
        x_out = XH_B + side * (edge - inward * gap)
    d_in = side * (x_in - XH_B)
    d_out = side * (x_out - XH_B)
    assert R_B <= d_in <= HI_B and not R_B <= d_out <= HI_B  # the construction
    # the outside grain low, the inside one a diameter and more above it
    b = scene([x_out, x_in], [r, r + D + 0.5])
    want = (1, -1) if side < 0 else (-1, 1)
    assert candidates_of(b) == want
    assert kernel_candidates(b) == want
    alone = scene([x_out], [r])
    assert candidates_of(alone) == (-1, -1)
    assert kernel_candidates(alone) == (-1, -1)


# ---------------------------------------------------------------- the seam
#: Lx = 8 (x_h = 4), R = 2.5: the strips reach to within 0.086 of the seam
#: x = 0 (the geometry refuses R + 2r >= Lx/2, so they never cross it), and
#: the kernel's scan of the cell columns does cross it: the left strip's
#: first column is column -1, the right strip's last ones are columns 8 and
#: 9, read modulo ncx = 8. The grains in the columns across the seam lie
#: beyond both strips, on the other side by the minimum image.
LX_S = 8.0
R_S = 2.5
XH_S = 0.5 * LX_S
HI_S = R_S + D


@pytest.mark.parametrize(
    "x, want",
    [
        (XH_S - HI_S + 1e-9, (0, -1)),  # 0.0858: left, just inside its outer bound
        (XH_S - HI_S - 1e-9, (-1, -1)),  # just beyond it
        (XH_S - R_S, (0, -1)),  # 1.5: the left inner bound
        (XH_S + R_S, (-1, 0)),  # 6.5: the right inner bound
        (XH_S + HI_S - 1e-9, (-1, 0)),  # 7.914: right, just inside
        (XH_S + HI_S + 1e-9, (-1, -1)),  # just beyond
        (0.0, (-1, -1)),  # x - x_h = -4, read as +4: beyond both
        (7.99, (-1, -1)),
        (0.05, (-1, -1)),
    ],
)
def test_the_strips_next_to_the_periodic_seam(x, want):
    b = scene([x], [r], Lx=LX_S, R=R_S)
    assert candidates_of(b) == want
    assert kernel_candidates(b) == want


def test_the_lowest_of_the_strip_next_to_the_seam():
    # grain 2 (x = 7.95, d = 3.95 > R + 2r = 3.91: in no strip) is the lowest
    # of all and lies in a column the left strip's scan reads across the
    # seam; grains 0 (x = 0.1) and 1 (x = 1.0) are in the left strip, grain
    # 3 (x = 7.0) in the right one. The lower of 0 and 1 is the left
    # candidate, in two scenes with their heights swapped; 3 the right one.
    x = [0.1, 1.0, 7.95, 7.0]
    b = scene(x, [r + 1.5, 4.0, r, 3.5], Lx=LX_S, R=R_S)
    assert candidates_of(b) == (0, 3)
    assert kernel_candidates(b) == (0, 3)
    b = scene(x, [4.0, 2.0, r, 3.5], Lx=LX_S, R=R_S)
    assert candidates_of(b) == (1, 3)
    assert kernel_candidates(b) == (1, 3)


def test_a_hole_whose_strips_would_reach_the_seam_is_refused():
    # R + 2r >= Lx/2 would leave no floor beside the hole (and make a grain
    # a candidate of both sides across the seam): the geometry refuses it
    with pytest.raises(ValueError, match="leaves no floor beside the hole"):
        scene([1.0], [r], Lx=LX_S, R=XH_S - D)


# ------------------------------------------------- one side, or none at all
def floor_scene(left_d, right_d):
    """Floor grains at the given distances from the hole, on each side.

    Parameters
    ----------
    left_d, right_d : sequence of float
        Distances ``|x - x_h|`` (all at least ``R_B``: on the floor outside
        the hole, stable) of the floor grains of each side.

    Returns
    -------
    Bin
        Grains numbered left first, then right, in the order given.
    """
    x = [XH_B - d for d in left_d] + [XH_B + d for d in right_d]
    return scene(x, [r] * len(x))


@pytest.mark.parametrize("empty", ["left", "right"])
def test_a_side_without_a_candidate_leaves_the_other_every_time(empty):
    # one side's floor starts beyond the strip (2.414 + 0.3 from x_h), the
    # other has a grain at 1.5 in it: 30 avalanches, each from the same
    # state with its own seed, all delete that grain; so does the trigger
    # alone in 100 draws
    outer = [HI_B + 0.3, HI_B + 0.3 + D]
    inner = [1.5, 1.5 + D]
    b = floor_scene(outer, inner) if empty == "left" else floor_scene(inner, outer)
    want = 2 if empty == "left" else 0
    assert b.state_arrays.ctr[C_NEXT] == 0
    cand = (-1, want) if empty == "left" else (want, -1)
    assert candidates_of(b) == cand
    assert kernel_candidates(b) == cand
    for seed in range(100):
        assert fire(b.clone(seed=seed)) == want
    for seed in range(30):
        c = b.clone(seed=seed)
        out = c.run(1)
        assert want in c.left_last() and out.rho[0] >= 1
        c.check()


def test_no_grain_beside_the_hole_is_the_error():
    # floor grains on both sides, all beyond the strips (by 0.01 and by
    # 1e-9): no candidate on either side; the avalanche and the trigger
    # alone raise
    b = floor_scene([HI_B + 0.01, HI_B + 0.01 + D], [HI_B + 1e-9, HI_B + 1e-9 + D])
    assert candidates_of(b) == (-1, -1)
    assert kernel_candidates(b) == (-1, -1)
    with pytest.raises(InvariantError, match="no grain lies beside the hole"):
        b.clone(seed=1).run(1)
    with pytest.raises(InvariantError, match="no grain lies beside the hole"):
        fire(b.clone(seed=2))
    # grains in the hole's column, at several heights, are never candidates
    xs = [XH_B, XH_B - 0.9, XH_B + 0.9, XH_B - 0.5, XH_B + 0.99]
    ys = [r, 3.0, 3.0, 6.0, 9.0]
    c = scene(xs, ys)
    assert candidates_of(c) == (-1, -1)
    assert kernel_candidates(c) == (-1, -1)


# ------------------------------------------------- random scenes and piles
def random_cloud(rng, n, Lx, y_top):
    """Non-overlapping centres at random (rejection sampling).

    Parameters
    ----------
    rng : numpy.random.Generator
    n : int
        Grains wanted (fewer if the space is full).
    Lx, y_top : float
        The box ``[0, Lx) x [r, y_top)``.

    Returns
    -------
    (ndarray, ndarray)
        ``x``, ``y``; every pair at least ``2r + 1e-6`` apart (minimum
        image).
    """
    xs, ys = [], []
    half, far = 0.5 * Lx, (D + 1e-6) ** 2
    for _ in range(50 * n):
        if len(xs) == n:
            break
        px = float(rng.uniform(0.0, Lx))
        py = float(rng.uniform(r, y_top))
        ok = True
        for qx, qy in zip(xs, ys, strict=True):
            dx = abs(qx - px)
            dx = Lx - dx if dx > half else dx
            if dx * dx + (qy - py) ** 2 < far:
                ok = False
                break
        if ok:
            xs.append(px)
            ys.append(py)
    return np.array(xs), np.array(ys)


@pytest.mark.parametrize("Lx, R", [(10.0, 1.0), (LX_S, R_S), (12.0, 0.4)])
def test_random_clouds_agree_with_the_reference(Lx, R):
    # 40 random scenes of 2 Lx grains each (the seam geometry among them):
    # the kernel's candidates are the reference's
    rng = np.random.default_rng(11)
    both = 0
    for _ in range(40):
        x, y = random_cloud(rng, int(2 * Lx), Lx, 12.0)
        b = scene(x, y, Lx=Lx, R=R)
        want = reference_candidates(x, y, Lx, R, r)
        assert kernel_candidates(b) == want
        both += want[0] >= 0 and want[1] >= 0
    assert both >= 10  # the scenes are not empty beside the hole


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_real_piles_agree_with_the_reference(seed):
    # a BDRM pile (N = 300, Lx = 16, R = 1.5), then 15 avalanches: before
    # each, the kernel's candidates are the reference's, the trigger (on a
    # twin with the same random numbers) deletes one of them, and that grain
    # leaves in the avalanche. Then the candidates are stripped off eight
    # times (each time both are deleted and the bin rebuilt from the rest),
    # so that the search climbs the pile's flanks, and compared again.
    b = Bin(N=300, Lx=16.0, R=1.5, delta=DELTA, seed=seed).deposit_pile()
    g = b.geometry
    for _ in range(15):
        cand = candidates_of(b)
        assert kernel_candidates(b) == cand
        if b.state_arrays.ctr[C_NEXT] != 0:  # censored: no trigger comes
            b.run(1)
            continue
        n = fire(twin(b))
        assert n in cand and n >= 0, (n, cand)
        b.run(1)
        assert n in b.left_last()
    s = b.state()
    x, y = s["x"], s["y"]
    for _ in range(8):
        c = Bin.from_positions(x, y, g.Lx, Ly=g.Ly, R=g.R, delta=DELTA)
        cand = reference_candidates(x, y, g.Lx, g.R, g.r)
        assert kernel_candidates(c) == cand
        keep = np.ones(len(x), dtype=bool)
        keep[[m for m in cand if m >= 0]] = False
        x, y = x[keep], y[keep]
