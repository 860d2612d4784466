"""Does the order of the grains in memory matter? One pile, three numberings.

Run on demand (not part of the tests)::

    python benchmarks/grain_order.py [--chunks 5]

Each attempt of the avalanche loop visits a grain drawn at random and reads
its list and its neighbours' coordinates by index, so a numbering in which
neighbours have nearby indices (their entries in one cache line) could make
those reads cheaper. This script deposits the Fig. 4 pile (N = 4000, Lx =
50, Ly = 200, R = 1, delta = 0.1, eps = 1e-6, seed 1) with the hole closed
and builds three bins from the same positions (``Bin.from_positions``, the
same generator seed 3) under three numberings: the order of deposition (as
``deposit_pile`` numbers them: by height, roughly), by rows of height 1 and
by ``x`` within a row (neighbours in a row are neighbours in memory), and a
random permutation. Each opens its hole and runs 200 avalanches of
transient; then the three run ``--chunks`` chunks of 100 avalanches in turn.
The trajectories differ (the numbering sets the order of the neighbour
lists); the process is the same. Prints the nanoseconds per move of every
chunk and the median of each numbering.
"""

import argparse
import statistics
import time

import numpy as np

from mpigran import Bin

SCENE = dict(Lx=50.0, Ly=200.0, R=1.0, delta=0.1, eps=1e-6)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--chunks", type=int, default=5)
    args = p.parse_args(argv)
    pile = Bin(N=4000, seed=1, **SCENE).deposit_pile(open_hole=False)
    x, y = pile.state_arrays.x.copy(), pile.state_arrays.y.copy()
    orders = {
        "deposition": np.arange(len(x)),
        "rows": np.lexsort((x, np.floor(y))),
        "random": np.random.default_rng(5).permutation(len(x)),
    }
    bins = {}
    for name, order in orders.items():
        b = Bin.from_positions(x[order], y[order], hole_open=False, seed=3, **SCENE)
        b.open_hole()
        b.run(200)
        bins[name] = b
    ns = {name: [] for name in orders}
    for _ in range(args.chunks):
        for name, b in bins.items():
            t = time.perf_counter()
            out = b.run(100)
            ns[name].append((time.perf_counter() - t) * 1e9 / out.moves.sum())
    for name, v in ns.items():
        print(f"{name:>10}: ns/move per chunk {' '.join(f'{t:.0f}' for t in v)}; "
              f"median {statistics.median(v):.0f}")


if __name__ == "__main__":
    main()
