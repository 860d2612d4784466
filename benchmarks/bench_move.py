"""Nanoseconds per move on the Fig. 4 scene, and a fingerprint of the trajectory.

Run on demand (not part of the tests)::

    python benchmarks/bench_move.py [--chunks 3]

Builds the Fig. 4 scene (N = 4000, Lx = 50, Ly = 200, R = 1, delta = 0.1,
eps = 1e-6, seed 1), runs 200 avalanches, then ``--chunks`` chunks of 100
and prints the nanoseconds per move of each chunk (and the best), with the
moves per avalanche and a hash of the final positions. A change of the
kernels that must not change the dynamics (a pure speed-up) must leave the
hash as it is.
"""

import argparse
import hashlib
import time

import numpy as np

from mpigran import Bin


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--chunks", type=int, default=3)
    args = p.parse_args(argv)
    b = Bin(N=4000, Lx=50.0, Ly=200.0, R=1.0, delta=0.1, eps=1e-6, seed=1).deposit_pile()
    b.run(200)
    ns, mv, att, rho = [], [], [], []
    for _ in range(args.chunks):
        t = time.perf_counter()
        out = b.run(100)
        dt = time.perf_counter() - t
        ns.append(dt * 1e9 / out.moves.sum())
        mv.append(out.moves)
        att.append(out.attempts)
        rho.append(out.rho)
    mv, att, rho = np.concatenate(mv), np.concatenate(att), np.concatenate(rho)
    s = b.state()
    h = hashlib.sha1(s["x"].tobytes() + s["y"].tobytes()).hexdigest()[:12]
    print(f"moves/avalanche {mv.mean():.2f}  attempts/move {att.sum() / mv.sum():.4f}  "
          f"<rho> {rho.mean():.3f}  positions hash {h}")
    print(f"ns/move per chunk: {' '.join(f'{x:.0f}' for x in ns)}; best {min(ns):.0f} "
          f"({1e9 / min(ns):.3g} moves/s)")


if __name__ == "__main__":
    main()
