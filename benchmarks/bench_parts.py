"""Where the time of a move goes: the parts of a move attempt, timed alone.

Run on demand (not part of the tests)::

    python benchmarks/bench_parts.py [--json docs/bench_parts.json]

Builds the Fig. 4 scene (N = 4000, Lx = 50, Ly = 200, R = 1, delta = 0.1,
eps = 1e-6, seed 1), runs 200 avalanches, then stops the first of the
following avalanches that lasts longer than ``--steps`` time steps in the
middle of its flow. The grains scheduled for the next step at that moment
are the attempts of a flowing pile. On that frozen configuration it times, in nanoseconds per call
(``--calls`` calls, each on one of those grains drawn at random, nothing in
the bin changed):

- ``scan``: the neighbour scan, of the grain's neighbour list, keeping the
  grains within reach ``2r + eps + delta`` (and ``scan_one_grain``: the
  scan of one grain over and over, its list and neighbours in the L1 cache;
  ``cell_scan``: the same neighbours found from the cells within reach, as
  the grid finds them);
- ``scan_supports``: the scan and the choice of the pivots;
- ``propose``: the whole proposal of the move (scan, pivots, fall or roll
  with the search for the first contact), as the avalanche loop calls it;
  and the same on the grains of one outcome alone (``propose_roll`` ...),
  whose mean weighted by the mix (``propose_weighted``) against
  ``propose`` shows what the unpredictable mix of outcomes costs.

and it times the full kernel on a copy of the bin whose avalanches go on:
nanoseconds per move and per attempt over ``--avalanches`` avalanches. One
round times each of these once; the results are medians over ``--rounds``
rounds. The difference between an attempt and its proposal is the rest of
the loop: the grid update, the wake-ups and the time step's order.
"""

import argparse
import json
import time

import numpy as np
from numba import njit

from mpigran import Bin
from mpigran.bin import OUTCOMES
from mpigran.kernels import state
from mpigran.kernels.grid import scan
from mpigran.kernels.lists import list_scan
from mpigran.kernels.moves import propose, supports


@njit(cache=True, _nrt=False)
def _scan(g, gid, x, y, nl, nn, nbi, ndx, ndy, nd2, order):
    """Scan the lists of every grain of ``order``; the neighbours' total count."""
    tot = 0
    for n in order:
        tot += list_scan(g, nl, nn, x, y, nbi, ndx, ndy, nd2, n, x[n], y[n], g.reach2)
    return tot


@njit(cache=True, _nrt=False)
def _cell_scan(g, gid, x, y, nl, nn, nbi, ndx, ndy, nd2, order):
    """Scan the cells around every grain of ``order``; the neighbours' total."""
    tot = 0
    for n in order:
        tot += scan(g, gid, x, y, nbi, ndx, ndy, nd2, x[n], y[n], g.reach)
    return tot


@njit(cache=True, _nrt=False)
def _scan_supports(g, gid, x, y, nl, nn, nbi, ndx, ndy, nd2, order):
    """Scan and choose the pivots of every grain of ``order``."""
    tot = 0
    for n in order:
        cnt = list_scan(g, nl, nn, x, y, nbi, ndx, ndy, nd2, n, x[n], y[n], g.reach2)
        iL, iR, below = supports(g, ndx, ndy, nd2, cnt)
        tot += iL + iR + below
    return tot


@njit(cache=True, _nrt=False)
def _cell_scan_supports(g, gid, x, y, nl, nn, nbi, ndx, ndy, nd2, order):
    """Scan the cells around every grain of ``order`` and choose its pivots."""
    tot = 0
    for n in order:
        cnt = scan(g, gid, x, y, nbi, ndx, ndy, nd2, x[n], y[n], g.reach)
        iL, iR, below = supports(g, ndx, ndy, nd2, cnt)
        tot += iL + iR + below
    return tot


@njit(cache=True, _nrt=False)
def _propose(g, hole, gid, x, y, nl, nn, nbi, ndx, ndy, nd2, order, codes):
    """Propose the move of every grain of ``order`` (the bin unchanged); the
    outcomes are counted into ``codes``."""
    tot = 0.0
    for n in order:
        code, xn, yn, cnt, hit = propose(g, hole, gid, x, y, nl, nn, nbi, ndx, ndy, nd2,
                                         n, x[n], y[n], False)
        tot += xn + yn
        codes[code] += 1
    return tot


@njit(cache=True, _nrt=False)
def _outcomes(g, hole, gid, x, y, nl, nn, nbi, ndx, ndy, nd2, grains, out):
    """The outcome of the proposal of every grain of ``grains`` into ``out``."""
    for i in range(grains.shape[0]):
        n = grains[i]
        code, xn, yn, cnt, hit = propose(g, hole, gid, x, y, nl, nn, nbi, ndx, ndy, nd2,
                                         n, x[n], y[n], False)
        out[i] = code


def frozen_pile(steps, calls):
    """The Fig. 4 scene (seed 1) after 200 avalanches, stopped in the middle
    of the flow of the first avalanche that lasts longer than ``steps``.

    Returns
    -------
    (Bin, Geometry, ndarray, ndarray)
        The bin (its geometry cut at ``steps``), its full geometry, the
        grains scheduled for the next step, and ``calls`` of them drawn at
        random (so that the branch predictor cannot learn a repeated order).
    """
    b = Bin(N=4000, Lx=50.0, Ly=200.0, R=1.0, delta=0.1, eps=1e-6, seed=1).deposit_pile()
    b.run(200)
    g_full = b.geometry
    b.geometry = g_full._replace(max_steps=steps)
    for _ in range(100):  # the first avalanche longer than steps is stopped in its flow
        if b.run(1).censored[0]:
            break
    else:
        raise SystemExit(f"100 avalanches ended within {steps} steps: use fewer --steps")
    st = b.state_arrays
    active = st.si[state.S_NXT, : st.ctr[state.C_NEXT]].astype(np.int64)
    order = np.random.default_rng(0).choice(active, size=calls).astype(np.int64)
    return b, g_full, active, order


def medians(times, res):
    """Into ``res``: for every list of rounds ``times[k]``, its median as
    ``k`` and its range as ``k`` without ``_ns`` plus ``_range``."""
    for k, v in times.items():
        res[k] = float(np.median(v))
        res[k.replace("_ns", "") + "_range"] = [float(min(v)), float(max(v))]


def write_json(res, path):
    """Write the results ``res`` to ``path`` as indented JSON."""
    with open(path, "w") as f:
        json.dump(res, f, indent=1)
        f.write("\n")


def once(func, args, calls):
    """Nanoseconds per call of one run of ``func(*args)`` (``calls`` calls)."""
    t = time.perf_counter()
    func(*args)
    return (time.perf_counter() - t) * 1e9 / calls


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=40, help="steps of the avalanche to stop in")
    p.add_argument("--calls", type=int, default=400000, help="calls per timing")
    p.add_argument("--rounds", type=int, default=7, help="rounds of timings (medians kept)")
    p.add_argument("--avalanches", type=int, default=50, help="avalanches per round")
    p.add_argument("--json", help="write the results here")
    args = p.parse_args(argv)

    b, g_full, active, order = frozen_pile(args.steps, args.calls)
    st, g = b.state_arrays, b.geometry
    calls = len(order)
    bufs = (st.nbi, st.ndx, st.ndy, st.nd2)
    grid = (g, st.gid, st.x, st.y, st.nl, st.nn)
    one = np.full(calls, active[0])  # the same grain: its cells stay in the L1 cache
    codes = np.zeros(6, dtype=np.int64)
    parts = {
        "scan_ns": (_scan, (*grid, *bufs, order)),
        "scan_one_grain_ns": (_scan, (*grid, *bufs, one)),
        "cell_scan_ns": (_cell_scan, (*grid, *bufs, order)),
        "scan_supports_ns": (_scan_supports, (*grid, *bufs, order)),
        "propose_ns": (_propose, (*grid[:1], 1, *grid[1:], *bufs, order, codes)),
    }
    # the proposals of the grains of one outcome alone: what the mix of
    # outcomes (an unpredictable branch) adds to the proposal
    outcome = np.zeros(len(active), dtype=np.int64)
    _outcomes(*grid[:1], 1, *grid[1:], *bufs, active, outcome)
    n_of = dict(zip(OUTCOMES, np.bincount(outcome, minlength=len(OUTCOMES)).tolist(),
                    strict=True))
    rng = np.random.default_rng(1)
    for code, name in enumerate(OUTCOMES):
        sub = active[outcome == code]
        if len(sub) >= 10:
            parts[f"propose_{name}_ns"] = (_propose, (*grid[:1], 1, *grid[1:], *bufs,
                                                      rng.choice(sub, size=calls), codes))
    for func, fargs in parts.values():
        func(*fargs)  # compile
    res = {
        "scene": "N = 4000, Lx = 50, Ly = 200, R = 1, delta = 0.1, eps = 1e-6, seed 1",
        "flowing_grains": int(len(active)),
        "mean_neighbours": _scan(*grid, *bufs, active) / len(active),
        "outcomes": n_of,
        "rounds": args.rounds,
    }

    # the full kernel runs on a copy: the frozen configuration stays as it is
    full = b.clone(seed=2)
    full.geometry = g_full
    full.run(1)  # the cut avalanche goes on to its clog
    times = {k: [] for k in (*parts, "move_ns", "attempt_ns", "attempts_per_move")}
    # one round times every part once and then a chunk of avalanches, so that
    # the machine's slow spells fall on all of them alike
    for _ in range(args.rounds):
        for k, (func, fargs) in parts.items():
            times[k].append(once(func, fargs, calls))
        t = time.perf_counter()
        o = full.run(args.avalanches)
        dt = time.perf_counter() - t
        times["move_ns"].append(dt * 1e9 / o.moves.sum())
        times["attempt_ns"].append(dt * 1e9 / o.attempts.sum())
        times["attempts_per_move"].append(o.attempts.sum() / o.moves.sum())
    medians(times, res)
    alone = [k for k in OUTCOMES if f"propose_{k}_ns" in res]
    res["propose_weighted_ns"] = (sum(n_of[k] * res[f"propose_{k}_ns"] for k in alone)
                                  / sum(n_of[k] for k in alone))
    res["rest_of_attempt_ns"] = res["attempt_ns"] - res["propose_ns"]
    res["propose_per_move_ns"] = res["propose_ns"] * res["attempts_per_move"]

    print(f"flowing pile: {res['flowing_grains']} grains scheduled, "
          f"{res['mean_neighbours']:.2f} neighbours within reach on average")
    print("their proposals: " + ", ".join(f"{k} {v}" for k, v in res["outcomes"].items()))
    def line(label, k):
        lo, hi = res[k.replace("_ns", "") + "_range"]
        print(f"{label:16s}{res[k]:6.1f} ns  (rounds: {lo:.1f} to {hi:.1f})")

    line("scan", "scan_ns")
    line("scan, one grain", "scan_one_grain_ns")
    line("scan of cells", "cell_scan_ns")
    line("scan + supports", "scan_supports_ns")
    line("propose", "propose_ns")
    for k in alone:
        line(f"  {k} alone", f"propose_{k}_ns")
    print(f"  the outcomes alone, weighted by the mix: {res['propose_weighted_ns']:.1f} ns")
    line("attempt", "attempt_ns")
    print(f"full kernel     {res['attempt_ns']:6.1f} ns per attempt, {res['move_ns']:.1f} ns per "
          f"move ({res['attempts_per_move']:.3f} attempts per move)")
    print(f"rest of an attempt (grid, wake-ups, order): {res['rest_of_attempt_ns']:.1f} ns; "
          f"the proposals alone cost {res['propose_per_move_ns']:.1f} ns per move")
    if args.json:
        write_json(res, args.json)


if __name__ == "__main__":
    main()
