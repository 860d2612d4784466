"""How long a signal can wait on a large bin: the longest kernel calls.

Run on demand (not part of the tests)::

    python benchmarks/longest_calls.py [--N 40000] [--Lx 50] [--R 1] [--avalanches 20]

A run acts on SIGINT and SIGTERM between kernel calls (docs/format.md,
"Running"). A call builds the pile, runs the opening flow, or runs a chunk
of at least one avalanche, and on a large bin each of these can take
seconds: a large pile, or an avalanche that does not clog and runs until
``max_rho`` (``100 N``) or ``max_steps`` cuts it off. This script times them
on one bin (``delta = 0.1``, seed 1): the pile, the opening flow, and each
of ``--avalanches`` avalanches alone, and prints the longest.
"""

import argparse
import time

from mpigran import Bin


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--N", type=int, default=40000)
    p.add_argument("--Lx", type=float, default=50.0)
    p.add_argument("--R", type=float, default=1.0)
    p.add_argument("--avalanches", type=int, default=20)
    args = p.parse_args(argv)
    Bin(N=100, Lx=10.0, R=1.0, delta=0.1, seed=1).deposit_pile().run(2)  # compile
    b = Bin(N=args.N, Lx=args.Lx, R=args.R, delta=0.1, seed=1)
    t = time.perf_counter()
    b.deposit_pile(open_hole=False)
    print(f"N = {args.N}, Lx = {args.Lx:g}, R = {args.R:g}")
    print(f"pile: {time.perf_counter() - t:.2f} s")
    t = time.perf_counter()
    b.open_hole()
    print(f"opening flow: {time.perf_counter() - t:.2f} s")
    longest = (0.0, 0, 0, False)
    for _ in range(args.avalanches):
        t = time.perf_counter()
        out = b.run(1)
        dt = time.perf_counter() - t
        longest = max(longest, (dt, int(out.moves[0]), int(out.rho[0]), bool(out.censored[0])))
    dt, moves, rho, cut = longest
    print(f"longest of {args.avalanches} avalanches: {dt:.2f} s, {moves} moves, rho = {rho}"
          + (" (cut off: max_rho or max_steps)" if cut else ""))


if __name__ == "__main__":
    main()
