"""The kernels' single-grain move against the brute-force reference ``naive.py``.

Every grain of many random, valid configurations (no pair closer than
``2r - eps``) is compared: outcome (exact), new centre (1e-9) and pivots
(exact indices). The configurations:

(a) BDRM piles after some avalanches, with a few grains deleted so that their
    neighbours can fall and roll;
(b) the same in the middle of motion: moves on grains that can move, with a
    full comparison every few moves and a check of every single move;
(c) piles shifted so that the crater above the hole straddles the seam x = 0
    (and another part of the pile now lies over the hole, so grains flow out).

One kind of difference is set apart and counted, not failed: rounding ties
(``rounding_tie``), where a decision hangs on the last bit. A contact that
blocks a roll although it lies farther than ``D_nt + 2r`` from the pivot
(``far_contact_block``) once went unseen by the kernel; the regression test
``test_contact_beyond_reach_blocks`` keeps that case.
"""

from collections import Counter
from functools import cache

import naive
import numpy as np
import pytest

from mpigran import Bin

LX = 20.0
R_HOLE = 1.0
N = 600
TOL = 1e-9
#: A few ulps of a coordinate of order Lx.
TIE = 1e-14
#: (seed, delta, eps, avalanches before the snapshot)
SCENES = [
    (1, 0.1, 1e-6, 20),
    (2, 0.4, 1e-6, 15),
    (3, 0.1, 1e-9, 25),
    (4, 0.4, 1e-9, 10),
    (5, 0.4, 1e-6, 30),
    (6, 0.1, 1e-9, 5),
    (7, 0.1, 1e-6, 40),
    (8, 0.4, 1e-9, 20),
    (9, 0.4, 1e-6, 5),
    (10, 0.1, 1e-9, 15),
]
MOTION_MOVES = 240
MOTION_EVERY = 60


@cache
def pile(seed, delta, eps, avalanches):
    """Positions and grid height of a BDRM pile after some avalanches."""
    b = Bin(N=N, Lx=LX, R=R_HOLE, delta=delta, eps=eps, seed=seed).deposit_pile()
    b.run(avalanches)
    st = b.state()
    return st["x"], st["y"], b.geometry.Ly


def rebuild(x, y, Ly, delta, eps, seed=0):
    """A bin holding exactly these grains (hole open), with a seeded stream
    (a grain that flows out in ``move`` is redeposited at a random ``x``)."""
    return Bin.from_positions(x, y, LX, Ly=Ly, R=R_HOLE, delta=delta, eps=eps,
                              hole_open=True, seed=seed)


def min_gap(x, y, r):
    """Smallest pair distance minus ``2r`` (brute force)."""
    dx = naive.min_image(x[:, None] - x[None, :], LX)
    d = np.hypot(dx, y[:, None] - y[None, :])
    np.fill_diagonal(d, np.inf)
    return d.min() - 2.0 * r


def far_contact_block(x, y, n, r, eps, delta):
    """True if the reference blocks ``n`` only by contacts far from the pivot.

    A contact at a distance in ``(2r, 2r + eps]``, nearly in line with pivot
    and grain, can lie farther than ``D_nt + 2r`` from the pivot and still be
    one the roll moves into: MODEL.md blocks such a roll.
    """
    iL, iR = naive.supports(x, y, n, r, eps, LX)
    if (iL >= 0) == (iR >= 0):
        return False
    t, s = (iL, -1.0) if iL >= 0 else (iR, 1.0)
    ux, uy = naive.min_image(x[n] - x[t], LX), y[n] - y[t]
    mdx, mdy = naive.min_image(x - x[n], LX), y - y[n]
    contact = np.hypot(mdx, mdy) <= 2.0 * r + eps
    contact[[n, t]] = False
    blocking = contact & (s * (mdx * uy - mdy * ux) < 0.0)
    far = np.hypot(naive.min_image(x - x[t], LX), y - y[t]) > np.hypot(ux, uy) + 2.0 * r
    return bool(blocking.any() and np.all(far[blocking]))


def rounding_tie(x, y, n, r, eps, delta, got, sup_got):
    """True if moving grain ``n`` by a few ulps gives the reference the kernel's answer.

    A decision such as ``|dx| < 2r`` for a grain exactly beside ``n`` (left
    there by a roll to the pivot's height) hangs on the last bit of ``dx``,
    which the kernel and the reference round differently. Such a tie is not a
    disagreement about the model. Positions are then compared to 1e-6 only:
    ``sqrt(4r^2 - dx^2)`` magnifies the last bit.
    """
    for ddx in (-TIE, 0.0, TIE):
        for ddy in (-TIE, 0.0, TIE):
            x2, y2 = x.copy(), y.copy()
            x2[n] = np.mod(x2[n] + ddx, LX)
            y2[n] += ddy
            ref = naive.propose(x2, y2, n, r, eps, LX, R_HOLE, delta)
            if (ref[0] == got[0] and naive.supports(x2, y2, n, r, eps, LX) == sup_got
                    and abs(naive.min_image(got[1] - ref[1], LX)) <= 1e-6
                    and abs(got[2] - ref[2]) <= 1e-6):
                return True
    return False


class Tally:
    """Counts of comparisons and outcomes, and the disagreements found."""

    def __init__(self):
        self.outcomes = Counter()
        self.compared = 0
        self.mismatches = []
        self.ties = []

    def one(self, b, x, y, n, r, eps, delta, where):
        """Compare grain ``n`` of bin ``b`` (positions ``x, y``); return the answer."""
        got = b.propose(n)
        ref = naive.propose(x, y, n, r, eps, LX, R_HOLE, delta)
        sup_got = b.supports(n)
        sup_ref = naive.supports(x, y, n, r, eps, LX)
        self.compared += 1
        self.outcomes[ref[0]] += 1
        same = (got[0] == ref[0]
                and abs(naive.min_image(got[1] - ref[1], LX)) <= TOL
                and abs(got[2] - ref[2]) <= TOL
                and sup_got == sup_ref)
        if not same:
            case = dict(where=where, n=n, kernel=got, reference=ref, kernel_supports=sup_got,
                        reference_supports=sup_ref, eps=eps, delta=delta)
            if rounding_tie(x, y, n, r, eps, delta, got, sup_got):
                self.ties.append(case)
            else:
                case.update(x=x.copy(), y=y.copy())
                self.mismatches.append(case)
        return got

    def all(self, b, eps, delta, where):
        """Compare every grain of bin ``b``."""
        st = b.state()
        x, y = st["x"], st["y"]
        r = b.geometry.r
        assert min_gap(x, y, r) >= -eps
        return [self.one(b, x, y, n, r, eps, delta, where)[0] for n in range(len(x))]


def delete_some(x, y, rng, k):
    """The configuration without ``k`` random grains."""
    keep = np.ones(len(x), dtype=bool)
    keep[rng.choice(len(x), k, replace=False)] = False
    return x[keep], y[keep]


def in_motion(tally, b, rng, eps, delta, where):
    """Move grains that can move; check each move and, now and then, all grains."""
    r = b.geometry.r
    for i in range(MOTION_MOVES):
        n = None
        for m in rng.integers(b.N, size=40):
            if b.propose(int(m))[0] in ("fall", "roll", "out"):
                n = int(m)
                break
        if n is None:
            n = int(rng.integers(b.N))
        st = b.state()
        kind, xn, yn = tally.one(b, st["x"], st["y"], n, r, eps, delta, f"{where} move {i}")
        b.move(n)
        if kind in ("fall", "roll"):
            after = b.state()
            assert abs(naive.min_image(after["x"][n] - xn, LX)) <= TOL
            assert abs(after["y"][n] - yn) <= TOL
        if i % MOTION_EVERY == MOTION_EVERY - 1:
            tally.all(b, eps, delta, f"{where} after {i + 1} moves")


#: the scenes of each tier, and the comparisons it must make: the fast tier
#: three scenes (both deltas, both eps), the slow tier all eight
TIERS = {"fast": (SCENES[:3], 15000), "all": (SCENES, 40000)}


@pytest.fixture(scope="module", params=["fast", pytest.param("all", marks=pytest.mark.slow)])
def tally(request):
    t = Tally()
    scenes, t.least = TIERS[request.param]
    for seed, delta, eps, aval in scenes:
        x0, y0, Ly = pile(seed, delta, eps, aval)
        rng = np.random.default_rng(1000 + seed)
        # (a) a pile with holes in it
        x, y = delete_some(x0, y0, rng, 30)
        t.all(rebuild(x, y, Ly, delta, eps), eps, delta, f"pile {seed}")
        # (b) in the middle of motion
        x, y = delete_some(x0, y0, rng, 20)
        in_motion(t, rebuild(x, y, Ly, delta, eps, seed), rng, eps, delta, f"motion {seed}")
        # (c) the crater over the seam x = 0
        x, y = delete_some(x0, y0, rng, 10)
        x = np.mod(x + 0.5 * LX + rng.uniform(-2.0, 2.0), LX)
        x[x >= LX] = 0.0
        b = rebuild(x, y, Ly, delta, eps, seed)
        t.all(b, eps, delta, f"seam {seed}")
        in_motion(t, b, rng, eps, delta, f"seam motion {seed}")
    print(f"\nnaive reference: {t.compared} grain comparisons, outcomes {dict(t.outcomes)}, "
          f"rounding ties {len(t.ties)}")
    return t


def test_kernel_matches_reference(tally):
    assert not tally.mismatches, tally.mismatches[:3]


def test_enough_comparisons(tally):
    assert tally.compared >= tally.least


def test_rounding_ties_rare(tally):
    assert len(tally.ties) <= 1e-3 * tally.compared


@pytest.mark.parametrize("kind", ["fall", "roll", "blocked", "supported", "floor", "out"])
def test_outcome_covered(tally, kind):
    assert tally.outcomes[kind] >= (5 if kind == "out" else 50), dict(tally.outcomes)


def test_reference_by_hand():
    """The reference itself, on scenes whose answer is known in closed form."""
    r = 1.0 / np.sqrt(2.0)
    d = 2.0 * r
    eps = 1e-9
    # a grain on the floor, and one above it, off-centre, falling onto it
    x = np.array([5.0, 5.5])
    y = np.array([r, 3.0])
    assert naive.propose(x, y, 0, r, eps, LX, R_HOLE, 0.1) == ("floor", 5.0, r)
    kind, xn, yn = naive.propose(x, y, 1, r, eps, LX, R_HOLE, 10.0)
    assert kind == "fall" and xn == 5.5 and np.isclose(yn, r + np.sqrt(d * d - 0.25))
    # resting on it: rolls to the right, all the way to the pivot's height
    y[1] = r + np.sqrt(d * d - 0.25)
    assert naive.supports(x, y, 1, r, eps, LX) == (0, -1)
    kind, xn, yn = naive.propose(x, y, 1, r, eps, LX, R_HOLE, 10.0)
    assert kind == "roll" and np.isclose(xn, 5.0 + d) and np.isclose(yn, r)
    # a small roll turns by delta / 2r exactly
    kind, xn, yn = naive.propose(x, y, 1, r, eps, LX, R_HOLE, 0.1)
    a0 = np.arctan2(y[1] - r, 0.5) - 0.1 / d
    assert kind == "roll" and np.isclose(xn, 5.0 + d * np.cos(a0))
    assert np.isclose(yn, r + d * np.sin(a0))
    # across the seam: the pivot at x = 0.2, the grain at x = Lx - 0.3
    x = np.array([0.2, LX - 0.3])
    assert naive.supports(x, y, 1, r, eps, LX) == (-1, 0)
    kind, xn, yn = naive.propose(x, y, 1, r, eps, LX, R_HOLE, 10.0)
    assert kind == "roll" and np.isclose(xn, 0.2 - d + LX) and np.isclose(yn, r)
    # in the hole: nothing below, falls out
    x = np.array([0.5 * LX])
    y = np.array([r + 0.05])
    assert naive.propose(x, y, 0, r, eps, LX, R_HOLE, 0.1)[0] == "out"
    # supported on both sides
    x = np.array([5.0, 5.0 + d, 5.0 + r])
    y = np.array([r, r, r + d * np.sqrt(0.75)])
    assert naive.supports(x, y, 2, r, eps, LX) == (0, 1)
    assert naive.propose(x, y, 2, r, eps, LX, R_HOLE, 0.1)[0] == "supported"


def contact_beyond_reach(r, eps):
    """Pivot ``t`` on the floor, ``n`` on it at 120 degrees, and a contact ``m``.

    ``m`` touches ``n`` at ``2r + eps/10``, nearly in line with ``t`` and ``n``,
    turned by 1e-6 rad towards the roll: the roll of ``n`` (counter-clockwise,
    to the left, over its right support ``t``) moves into ``m`` at first.
    """
    d = 2.0 * r
    a, beta, g = np.radians(120.0), 1e-6, 0.1 * eps
    t = np.array([5.0, r])
    n = t + d * np.array([np.cos(a), np.sin(a)])
    m = n + (d + g) * np.array([np.cos(a + beta), np.sin(a + beta)])
    return np.array([t[0], n[0], m[0]]), np.array([t[1], n[1], m[1]])


def test_contact_beyond_reach_reference():
    r, eps = 1.0 / np.sqrt(2.0), 1e-6
    x, y = contact_beyond_reach(r, eps)
    assert naive.supports(x, y, 1, r, eps, LX) == (-1, 0)
    assert naive.propose(x, y, 1, r, eps, LX, R_HOLE, 0.1) == ("blocked", x[1], y[1])
    assert far_contact_block(x, y, 1, r, eps, 0.1)


def test_contact_beyond_reach_blocks():
    r, eps = 1.0 / np.sqrt(2.0), 1e-6
    x, y = contact_beyond_reach(r, eps)
    b = Bin.from_positions(x, y, LX, Ly=20.0, R=R_HOLE, delta=0.1, eps=eps)
    assert b.supports(1) == (-1, 0)
    assert b.propose(1)[0] == "blocked"


def test_rounding_tie_is_recognised():
    """A grain beside another at |dx| = 2r to the last bit: kernel and reference
    round ``dx`` apart, so one lets it fall past and the other stops it (seen in a
    seam scene after 240 moves, eps = 1e-9, delta = 0.4)."""
    r, eps, delta = 1.0 / np.sqrt(2.0), 1e-9, 0.4
    x = np.array([19.20821746024788, 0.6224310226209744])
    y = np.array([39.864348714299, 39.827803385556834])
    b = Bin.from_positions(x, y, LX, Ly=60.0, R=R_HOLE, delta=delta, eps=eps)
    got = b.propose(0)
    ref = naive.propose(x, y, 0, r, eps, LX, R_HOLE, delta)
    assert ref == ("fall", x[0], y[0] - delta)
    assert rounding_tie(x, y, 0, r, eps, delta, got, b.supports(0))
