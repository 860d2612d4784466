"""Kernel speed: avalanches, moves and move attempts per second.

Run on demand (not part of the tests)::

    python benchmarks/bench_kernels.py            # full (about 30 minutes)
    python benchmarks/bench_kernels.py --quick    # fewer avalanches and sizes
    python benchmarks/bench_kernels.py --parts fig4   # only the Fig. 4 scene

Reports, for the Fig. 4 scene (N = 4000, Lx = 50, delta = 0.1) at R = 1.0
and 2.0 after a transient: avalanches/s, moves/s, attempts/s and moves per
avalanche, for the active set and for the full sweep; the same against N at
R = 1.0 with Lx scaled to keep the pile's aspect; and the cold compile time
and the cached start-up time. Rates are medians over chunks of avalanches
run in one process, one core.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from mpigran import Bin


def rates(b, chunks, per_chunk):
    """Median rates over ``chunks`` runs of ``per_chunk`` avalanches."""
    rows = []
    for _ in range(chunks):
        t = time.perf_counter()
        out = b.run(per_chunk)
        dt = time.perf_counter() - t
        rows.append((per_chunk / dt, out.moves.sum() / dt, out.attempts.sum() / dt,
                     out.moves.mean()))
    a = np.array(rows)
    med = np.median(a, axis=0)
    return {"avalanches_per_s": med[0], "moves_per_s": med[1], "attempts_per_s": med[2],
            "moves_per_avalanche": med[3], "chunks": chunks, "per_chunk": per_chunk}


def scene(N, R, sweep, discard, chunks, per_chunk, seed=1):
    Lx = 50.0 * np.sqrt(N / 4000.0)
    Ly = 200.0 * np.sqrt(N / 4000.0)
    b = Bin(N=N, Lx=Lx, Ly=Ly, R=R, delta=0.1, eps=1e-6, seed=seed).deposit_pile()
    b.run(discard)
    if sweep:
        b = b.clone(seed=seed + 1, sweep=True)
    res = rates(b, chunks, per_chunk)
    res.update(N=N, Lx=Lx, R=R, scheme="sweep" if sweep else "active", discard=discard)
    return res


STARTUP = (
    "import time; t = time.perf_counter()\n"
    "from mpigran import Bin\n"
    "b = Bin(N=200, Lx=12.0, R=1.0, seed=1).deposit_pile(); b.run(2)\n"
    "b2 = Bin(N=200, Lx=12.0, R=1.0, seed=1, sweep=True).deposit_pile(); b2.run(1)\n"
    "print(time.perf_counter() - t)\n"
)


def startup_times():
    """Seconds to import, compile (or load) and run a tiny bin: cold and cached."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        out = []
        for _ in range(2):
            res = subprocess.run([sys.executable, "-c", STARTUP], env=env, check=True,
                                 capture_output=True, text=True)
            out.append(float(res.stdout.strip()))
    return {"cold_s": out[0], "cached_s": out[1]}


#: the parts of the benchmark (``--parts``)
PARTS = ("startup", "fig4", "sizes")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer avalanches and sizes")
    p.add_argument("--json", help="also write the results to this JSON file")
    p.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS),
                   help="what to measure (default: all)")
    args = p.parse_args(argv)
    q = args.quick
    results = {"command": "python benchmarks/bench_kernels.py "
                          + " ".join(argv if argv is not None else sys.argv[1:])}
    if "startup" in args.parts:
        results["startup"] = startup_times()
        print(f"start-up: cold {results['startup']['cold_s']:.1f} s, "
              f"cached {results['startup']['cached_s']:.1f} s")
    fig4 = []
    for R in (1.0, 2.0) if "fig4" in args.parts else ():
        for sweep in (False, True):
            res = scene(4000, R, sweep, discard=100 if q else 1000, chunks=5,
                        per_chunk=(10 if sweep else 20) if q else (40 if sweep else 200))
            fig4.append(res)
            print("fig4 R={R:<4} {scheme:<6} av/s {avalanches_per_s:8.2f}  "
                  "moves/s {moves_per_s:.3g}  attempts/s {attempts_per_s:.3g}  "
                  "moves/av {moves_per_avalanche:.4g}".format(**res))
    if fig4:
        results["fig4"] = fig4
    sizes = []
    Ns = (1000, 2000, 4000) if q else (1000, 2000, 4000, 8000, 16000)
    for N in Ns if "sizes" in args.parts else ():
        for sweep in (False, True):
            per = max(2, int((20 if q else 100) * 4000 / N / (3 if sweep else 1)))
            res = scene(N, 1.0, sweep, discard=min(2 * N, 100 if q else 1000), chunks=5,
                        per_chunk=per)
            sizes.append(res)
            print("N={N:<6} Lx={Lx:<6.1f} {scheme:<6} av/s {avalanches_per_s:8.2f}  "
                  "moves/av {moves_per_avalanche:.4g}".format(**res))
    if sizes:
        results["sizes"] = sizes
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
