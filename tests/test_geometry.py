"""Hand-computed geometry of single moves.

Units: grid cells; r = 1/sqrt(2), so 2r = sqrt(2) and 4r^2 = 2. Each test
states the expected position and how it follows from MODEL.md ("One move")
or the paper's formulas.
"""

import math

import numpy as np
import pytest
from helpers import min_pair_distance

from mpigran import Bin

r = 1.0 / math.sqrt(2.0)
D = 2.0 * r  # sqrt(2)
Lx = 20.0


def make(points, R=0.0, delta=0.1, eps=1e-9, hole_open=True):
    x = [p[0] for p in points]
    y = [p[1] for p in points]
    return Bin.from_positions(x, y, Lx, Ly=20.0, R=R, delta=delta, eps=eps,
                              hole_open=hole_open)


def on_circle(cx, cy, deg, radius=D):
    a = math.radians(deg)
    return cx + radius * math.cos(a), cy + radius * math.sin(a)


def paper_two_contact(t, m, sign):
    """The paper's formula for the centre touching both t and m (sign -1: the
    upper solution of a roll to the right, +1: of a roll to the left).

    x' = (x_m + x_t)/2 +- (y_m - y_t) sqrt(4r^2/d^2 - 1/4)
    y' = (y_m + y_t)/2 -+ (x_m - x_t) sqrt(4r^2/d^2 - 1/4)
    """
    d2 = (m[0] - t[0]) ** 2 + (m[1] - t[1]) ** 2
    q = math.sqrt(4 * r * r / d2 - 0.25)
    return (0.5 * (m[0] + t[0]) + sign * (m[1] - t[1]) * q,
            0.5 * (m[1] + t[1]) - sign * (m[0] - t[0]) * q)


def test_fall_onto_one_grain():
    # A on the floor at x = 5; B above it, 0.5 to the right. B meets A at
    # y' = y_A + sqrt(4r^2 - 0.5^2) = r + sqrt(1.75) = 2.0299825...
    b = make([(5.0, r), (5.5, 2.5)], delta=0.1)
    out, x, y = b.propose(1)
    assert out == "fall"
    assert x == 5.5
    assert y == pytest.approx(2.4, abs=1e-15)  # 2.5 - delta: A is not reached
    b = make([(5.0, r), (5.5, 2.5)], delta=0.5)  # 2.5 - 2.03 < 0.5: A is reached
    out, x, y = b.propose(1)
    assert out == "fall"
    assert y == pytest.approx(r + math.sqrt(1.75), abs=1e-14)
    assert y == pytest.approx(2.0299825, abs=1e-7)
    # now in contact with A, A is a left support only: B rolls next
    b.move(1)
    assert b.supports(1) == (0, -1)
    assert b.propose(1)[0] == "roll"


def test_fall_ends_on_floor():
    # 0.05 above the floor, delta 0.1: lands at y = r exactly, then rests.
    b = make([(5.0, r + 0.05)], delta=0.1)
    out, x, y = b.propose(0)
    assert (out, x, y) == ("fall", 5.0, r)
    b.move(0)
    assert b.propose(0)[0] == "floor"


def test_outflow_through_hole():
    # Hole at x_h = 10, R = 1. A centre at x = 10.3 is inside; 0.05 above
    # y = r a fall of 0.1 takes it to y <= r: out. 0.5 above it just falls.
    b = make([(10.3, r + 0.05)], R=1.0)
    assert b.propose(0)[0] == "out"
    b = make([(10.3, r + 0.5)], R=1.0)
    assert b.propose(0) == ("fall", 10.3, pytest.approx(r + 0.4, abs=1e-15))
    # outside the hole (|x - x_h| = 1.2 > R) the floor holds it
    b = make([(11.2, r + 0.05)], R=1.0)
    assert b.propose(0) == ("fall", 11.2, r)
    # with the hole closed the floor holds it everywhere
    b = make([(10.3, r + 0.05)], R=1.0, hole_open=False)
    assert b.propose(0) == ("fall", 10.3, r)


def test_outflow_carried_out_counts_and_redeposits():
    # A bin whose only grain sits in the open hole: the move takes it out;
    # the redeposition puts it back (counted again if it falls through).
    b = make([(10.3, r + 0.05), (3.0, r), (3.0 + D, r)], R=1.0)
    b.move(0)
    st = b.state()
    assert st["moved"][0]
    assert not (abs(st["x"][0] - 10.0) < 1.0 and st["y"][0] <= r)
    b.check()


@pytest.mark.parametrize("side", [+1, -1])
def test_roll_ends_touching_second_grain(side):
    # Pivot t on the floor; the rolling grain n starts at 60 deg (120 deg for
    # a roll to the left) on the circle of radius 2r around t; m lies on the
    # floor 2.0 away from t. The paper's formula gives the touching point
    # ((x_t + x_m)/2, r + sqrt(2 - 1)) = (x_t + side, r + 1), at 45 deg from
    # t: a roll of 15 deg = 0.2618 rad, within theta = 0.5 / sqrt(2) = 0.354.
    t = (5.0 if side > 0 else 7.0, r)
    m = (t[0] + 2.0 * side, r)
    n = on_circle(*t, 60.0 if side > 0 else 120.0)
    b = make([t, n, m], delta=0.5)
    assert b.supports(1) == ((0, -1) if side > 0 else (-1, 0))
    out, x, y = b.propose(1)
    assert out == "roll"
    ex, ey = paper_two_contact(t, m, sign=-side)
    assert (ex, ey) == pytest.approx((t[0] + side, r + 1.0), abs=1e-15)
    assert (x, y) == pytest.approx((ex, ey), abs=1e-13)
    b.move(1)
    b.check()
    # it now touches both, one on each side: stable
    assert b.propose(1)[0] == "supported"


def test_roll_touching_second_grain_general_position():
    # m higher than t: the paper's formula with y_m != y_t.
    t = (5.0, r)
    m = (6.9, r + 0.6)
    n = on_circle(*t, 70.0)
    b = make([t, n, m], delta=1.0)
    ex, ey = paper_two_contact(t, m, sign=-1)
    out, x, y = b.propose(1)
    assert out == "roll"
    assert (x, y) == pytest.approx((ex, ey), abs=1e-13)
    assert math.hypot(x - m[0], y - m[1]) == pytest.approx(D, abs=1e-14)
    assert math.hypot(x - t[0], y - t[1]) == pytest.approx(D, abs=1e-14)


def test_roll_stops_at_pivot_height():
    # n at 10 deg right of t, nothing else: theta = 0.5/sqrt(2) = 20.3 deg
    # exceeds the 10 deg to the pivot's height, so n ends beside t:
    # (x_t + 2r, y_t), exactly at the pivot's height.
    t = (5.0, 3.0)
    n = on_circle(*t, 10.0)
    b = make([t, n], delta=0.5)
    out, x, y = b.propose(1)
    assert out == "roll"
    assert y == 3.0
    assert x == pytest.approx(5.0 + D, abs=1e-14)
    b.move(1)
    # beside t, no longer supported: it falls next
    assert b.propose(1)[0] == "fall"


def test_roll_limited_to_theta():
    # delta = 0.1: theta = 0.1 / sqrt(2) = 0.0707107 rad. From 60 deg the
    # grain goes to 60 deg - theta on the same circle.
    t = (5.0, 3.0)
    n = on_circle(*t, 60.0)
    b = make([t, n], delta=0.1)
    out, x, y = b.propose(1)
    theta = 0.1 / D
    assert theta == pytest.approx(0.0707107, abs=1e-7)
    a = math.radians(60.0) - theta
    assert out == "roll"
    assert (x, y) == pytest.approx((5.0 + D * math.cos(a), 3.0 + D * math.sin(a)), abs=1e-14)
    # the arm keeps its length
    assert math.hypot(x - 5.0, y - 3.0) == pytest.approx(D, abs=1e-14)


def test_roll_keeps_arm_within_eps():
    # n is 0.5 eps farther than 2r from t: it rolls on that circle, not on
    # the circle of radius exactly 2r.
    eps = 1e-6
    t = (5.0, 3.0)
    n = on_circle(*t, 60.0, radius=D + 0.5 * eps)
    b = make([t, n], delta=0.1, eps=eps)
    out, x, y = b.propose(1)
    assert out == "roll"
    assert math.hypot(x - 5.0, y - 3.0) == pytest.approx(D + 0.5 * eps, abs=1e-14)


def test_blocked_roll():
    # n rests on t (left support, at 60 deg) and touches b on its right at
    # the same height: rolling right would push into b, so n cannot move.
    t = (5.0, r)
    n = on_circle(*t, 60.0)
    blocker = (n[0] + D, n[1])
    b = make([t, n, blocker], delta=0.1)
    assert b.supports(1) == (0, -1)
    assert b.propose(1) == ("blocked", pytest.approx(n[0]), pytest.approx(n[1]))
    assert not b.move(1)
    # move the blocker slightly away (out of contact): n rolls again
    b2 = make([t, n, (n[0] + D + 1e-3, n[1])], delta=0.1)
    assert b2.propose(1)[0] == "roll"


def test_pivot_choice_two_supports_one_side():
    # Two lower-left contacts of n, at 185 and 255 deg (70 deg apart, so they
    # do not overlap). The pivot is the one closest to vertical: the larger
    # x_m, at 255 deg (x offset 2r cos 255 = -0.366 vs -1.409).
    n = (5.0, 3.0)
    a = on_circle(*n, 185.0)
    c = on_circle(*n, 255.0)
    b = make([a, c, n], delta=0.1)
    assert b.supports(2) == (1, -1)
    out, x, y = b.propose(2)
    assert out == "roll"
    # it rolls clockwise around c by theta
    theta = 0.1 / D
    ang = math.radians(75.0) - theta
    assert (x, y) == pytest.approx((c[0] + D * math.cos(ang), c[1] + D * math.sin(ang)), abs=1e-13)


def test_contacts_and_roll_across_periodic_seam():
    # t at x = 0.2; n up-left of it at 120 deg, i.e. x = 0.2 - 0.707 < 0,
    # stored as Lx - 0.507; m on the floor at x = 0.2 - 2 = -1.8 (Lx - 1.8).
    # n's only support is t, on its right (across the seam): it rolls left
    # to ((x_t + x_m)/2, r + 1) = (-0.8, r + 1) = (Lx - 0.8, r + 1).
    t = (0.2, r)
    n = on_circle(*t, 120.0)
    m = (0.2 - 2.0, r)
    b = make([t, n, m], delta=0.5)
    st = b.state()
    assert st["x"][1] == pytest.approx(Lx + n[0])
    assert b.supports(1) == (-1, 0)
    out, x, y = b.propose(1)
    assert out == "roll"
    assert (x, y) == pytest.approx((Lx - 0.8, r + 1.0), abs=1e-13)
    b.move(1)
    b.check()
    assert b.supports(1) == (2, 0)


def test_fall_across_periodic_seam():
    # grain m on the floor at x = 0.3, the faller at x = Lx - 0.1: their
    # horizontal distance is 0.4 across the seam, so the faller lands at
    # y' = r + sqrt(2 - 0.16).
    b = make([(0.3, r), (Lx - 0.1, 2.5)], delta=1.0)
    out, x, y = b.propose(1)
    assert out == "fall"
    assert x == Lx - 0.1
    assert y == pytest.approx(r + math.sqrt(2.0 - 0.16), abs=1e-14)
    b.move(1)
    assert b.supports(1) == (-1, 0)


def test_no_pair_closer_than_2r_minus_eps_after_moves():
    # Random moves on a small disturbed pile keep every pair >= 2r - eps.
    b = Bin(N=300, Lx=15.0, R=0.0, delta=0.3, eps=1e-9, seed=3).deposit_pile()
    st = b.state()
    keep = np.ones(300, bool)
    keep[::7] = False
    b2 = Bin.from_positions(st["x"][keep], st["y"][keep], 15.0, Ly=b.geometry.Ly, R=0.0,
                            delta=0.3, eps=1e-9)
    rng = np.random.default_rng(0)
    for n in rng.integers(0, keep.sum(), 5000):
        b2.move(int(n))
    s = b2.state()
    assert min_pair_distance(s["x"], s["y"], 15.0) >= D - 1e-9


def test_a_short_roll_about_a_long_arm_wakes_every_grain_it_comes_to_touch():
    # MODEL.md: a move wakes the grains in contact with the grain's new place.
    # A roll of theta = delta / 2r about a pivot at Dn = 2r + eps moves the
    # centre by the chord 2 Dn sin(theta / 2) = delta (1 + eps / 2r) - O(theta^3),
    # longer than delta when theta^2 < 12 eps / r: here by 7.07e-11 (delta =
    # 1e-4, eps = 1e-6). A grain m ahead of the end point, collinear with the
    # chord and 2r + eps - 1e-11 from the end (a contact), is then 6e-11
    # beyond 2r + eps + delta from the start: a search that reaches only
    # 2r + eps + delta from the start would not wake it.
    delta, eps = 1e-4, 1e-6
    Dn = D + eps
    t = (5.0, r)
    n = on_circle(*t, 120.0, radius=Dn)  # left of t: t is its right support
    b = Bin.from_positions([t[0], n[0]], [t[1], n[1]], Lx, Ly=20.0, R=0.0, delta=delta,
                           eps=eps)
    what, xe, ye = b.propose(1)
    assert what == "roll"
    chord = math.hypot(xe - n[0], ye - n[1])
    theta = delta / D
    assert chord == pytest.approx(2 * Dn * math.sin(theta / 2), rel=1e-9)
    assert chord - delta == pytest.approx(delta * eps / D, rel=1e-3)
    ux, uy = (xe - n[0]) / chord, (ye - n[1]) / chord
    gap = D + eps - 1e-11
    m = (xe + gap * ux, ye + gap * uy)
    assert math.hypot(m[0] - n[0], m[1] - n[1]) > D + eps + delta + 5e-11
    b = Bin.from_positions([t[0], n[0], m[0]], [t[1], n[1], m[1]], Lx, Ly=20.0, R=0.0,
                           delta=delta, eps=eps)
    assert b.propose(1) == ("roll", xe, ye)  # m is never touched on the way
    assert b.move(1)
    assert set(b.save()["next"].tolist()) == {0, 1, 2}  # t, n itself, and m
