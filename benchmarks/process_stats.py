"""Statistics of the process over many replicas: compare two versions of
the kernels that should make the same process by different trajectories.

Run on demand (a few minutes)::

    python benchmarks/process_stats.py [--seeds 24 --discard 500 --measure 2000]
    # another version, from a worktree of it:
    git worktree add /tmp/old REV
    PYTHONPATH=/tmp/old NUMBA_CACHE_DIR=/tmp/old_cache python benchmarks/process_stats.py

For each seed, a bin of N = 600, Lx = 20, R = 1, delta = 0.1 builds its pile,
discards ``--discard`` avalanches and measures ``--measure``; the script
prints the mean over the seeds, and its standard error, of <rho>, P(1), the
moves per avalanche and the attempts per move.
"""

import argparse
import json

import numpy as np

from mpigran import Bin


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=24)
    ap.add_argument("--discard", type=int, default=500)
    ap.add_argument("--measure", type=int, default=2000)
    a = ap.parse_args()
    res = []
    for seed in range(1, a.seeds + 1):
        b = Bin(N=600, Lx=20.0, R=1.0, delta=0.1, seed=seed).deposit_pile()
        b.run(a.discard)
        o = b.run(a.measure)
        res.append([o.rho.mean(), (o.rho == 1).mean(), o.moves.mean(),
                    o.attempts.sum() / o.moves.sum()])
    r = np.array(res)
    names = ("mean_rho", "P1", "moves_per_avalanche", "attempts_per_move")
    se = r.std(0, ddof=1) / np.sqrt(len(r))
    print(json.dumps({k: [round(float(m), 4), round(float(e), 4)]
                      for k, m, e in zip(names, r.mean(0), se, strict=True)}))


if __name__ == "__main__":
    main()
