"""Batches of 8 proposals against one at a time, in turn in one process.

Run on demand (not part of the tests)::

    python benchmarks/lanes_ab.py [--rounds 9] [--avalanches 40] [--json FILE]

Builds the Fig. 4 scene (N = 4000, Lx = 50, Ly = 200, R = 1, delta = 0.1,
eps = 1e-6, seed 1) and runs 200 avalanches. Every round then copies that
bin twice with one new seed, runs ``--avalanches`` avalanches on the copy
whose active set proposes 8 moves at once (``Bin(lanes=True)``, the
default) and on the one that proposes each alone (``lanes=False``), in
turn, and checks that the two end in the same positions (the same
trajectory, bit for bit). Both schemes run in one process on the same
avalanches, so that a slow spell of this shared machine falls on both
alike; prints nanoseconds per move of each round, the medians and minima,
and their ratios (one at a time over batches: above 1, the batches are
faster).
"""

import argparse
import time

import numpy as np
from bench_parts import write_json

from mpigran import Bin
from mpigran.kernels import state

SCENE = dict(N=4000, Lx=50.0, Ly=200.0, R=1.0, delta=0.1, eps=1e-6, seed=1)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=9, help="rounds of both schemes in turn")
    p.add_argument("--avalanches", type=int, default=40, help="avalanches per scheme a round")
    p.add_argument("--json", help="write the results here")
    args = p.parse_args(argv)

    b0 = Bin(**SCENE).deposit_pile()
    b0.run(200)
    for lanes in (True, False):  # compile or load both
        b0.clone(seed=2, lanes=lanes).run(1)
    ns = {True: [], False: []}
    apm = []
    redo = cut = batches_att = 0.0
    for k in range(args.rounds):
        ends = {}
        for lanes in (True, False):
            b = b0.clone(seed=100 + k, lanes=lanes)
            fl0 = b.state_arrays.fl.copy()
            t = time.perf_counter()
            o = b.run(args.avalanches)
            dt = time.perf_counter() - t
            ns[lanes].append(dt * 1e9 / o.moves.sum())
            s = b.state()
            ends[lanes] = s["x"].tobytes() + s["y"].tobytes()
            if lanes:
                apm.append(o.attempts.sum() / o.moves.sum())
                redo += b.state_arrays.fl[state.F_REDO] - fl0[state.F_REDO]
                cut += b.state_arrays.fl[state.F_CUT] - fl0[state.F_CUT]
                batches_att += o.attempts.sum()
        if ends[True] != ends[False]:
            raise SystemExit(f"round {k}: the two schemes ended in different positions")
        print(f"round {k}: batches {ns[True][-1]:.1f}, one at a time {ns[False][-1]:.1f} ns a "
              "move")
    res = {
        "scene": "N = 4000, Lx = 50, Ly = 200, R = 1, delta = 0.1, eps = 1e-6, seed 1, "
                 "after 200 avalanches",
        "rounds": args.rounds,
        "avalanches_per_round": args.avalanches,
        "batches_ns": ns[True],
        "single_ns": ns[False],
        "batches_median_ns": float(np.median(ns[True])),
        "single_median_ns": float(np.median(ns[False])),
        "batches_min_ns": float(min(ns[True])),
        "single_min_ns": float(min(ns[False])),
        "attempts_per_move": float(np.median(apm)),
        "redone_per_attempt": redo / batches_att,
        "cut_batches_per_attempt": cut / batches_att,
    }
    res["ratio_medians"] = res["single_median_ns"] / res["batches_median_ns"]
    res["ratio_minima"] = res["single_min_ns"] / res["batches_min_ns"]
    print(f"batches: median {res['batches_median_ns']:.1f}, min {res['batches_min_ns']:.1f} ns "
          f"a move; one at a time: median {res['single_median_ns']:.1f}, min "
          f"{res['single_min_ns']:.1f}")
    print(f"one at a time / batches: medians {res['ratio_medians']:.3f}, minima "
          f"{res['ratio_minima']:.3f}; the same positions in every round")
    print(f"{res['attempts_per_move']:.3f} attempts a move; proposals made again alone "
          f"{100 * res['redone_per_attempt']:.2f} % of the attempts, batches cut short "
          f"{100 * res['cut_batches_per_attempt']:.3f} % of them")
    if args.json:
        write_json(res, args.json)


if __name__ == "__main__":
    main()
