"""Ensemble throughput: one rank against two on the same job.

Run on demand (not part of the tests)::

    python benchmarks/bench_ensemble.py [JOB.toml] [--repeat 3] [--json FILE]

Runs the job (default: ``jobs/default.toml``) with ``mpiexec -n 1`` and
``-n 2`` (the kernels cached beforehand), ``--repeat`` times each,
alternating, and reports the median wall time of each and the speed-up,
and the same for the running alone (what ``mpigran run`` reports: piles,
discards and blocks, without the start-up and the final fit table).
The files of both are compared: the totals must be identical.
"""

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def once(job, ranks, out):
    mpiexec = str(Path(sys.executable).parent / "mpiexec")
    cmd = [mpiexec, "-n", str(ranks), sys.executable, str(ROOT / "run_ensemble.py"),
           str(job), "-o", str(out), "--overwrite", "--quiet"]
    t = time.perf_counter()
    r = subprocess.run(cmd, check=True, capture_output=True, text=True, env=os.environ)
    wall = time.perf_counter() - t
    m = re.search(r"running took ([0-9.]+) s", r.stdout)
    return wall, float(m.group(1))


def totals(path):
    with h5py.File(path, "r") as f:
        return {name: g["rho"][()] for name, g in f["scenes"].items()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("job", nargs="?", default=str(ROOT / "jobs" / "default.toml"))
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--json")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        a, b = Path(d) / "one.h5", Path(d) / "two.h5"
        once(args.job, 2, b)  # compile or load the kernels first
        t1, t2, r1, r2 = [], [], [], []
        for _ in range(args.repeat):
            w, r = once(args.job, 1, a)
            t1.append(w)
            r1.append(r)
            w, r = once(args.job, 2, b)
            t2.append(w)
            r2.append(r)
        ta, tb = totals(a), totals(b)
        same = all(np.array_equal(ta[k], tb[k]) for k in ta)
    job = Path(args.job).resolve()
    shown = str(job.relative_to(ROOT)) if job.is_relative_to(ROOT) else str(job)
    res = {"job": shown, "one_rank_s": float(np.median(t1)),
           "two_ranks_s": float(np.median(t2)), "runs": args.repeat,
           "speedup": float(np.median(t1) / np.median(t2)), "identical": bool(same),
           "one_rank_all_s": t1, "two_ranks_all_s": t2,
           "one_rank_running_s": float(np.median(r1)), "two_ranks_running_s": float(np.median(r2)),
           "running_speedup": float(np.median(r1) / np.median(r2)),
           "one_rank_running_all_s": r1, "two_ranks_running_all_s": r2}
    print(f"1 rank {res['one_rank_s']:.1f} s, 2 ranks {res['two_ranks_s']:.1f} s "
          f"(medians of {args.repeat}): speed-up {res['speedup']:.2f}, "
          f"identical totals: {same}")
    print(f"running alone (no start-up, no final fit): 1 rank {res['one_rank_running_s']:.1f} s, "
          f"2 ranks {res['two_ranks_running_s']:.1f} s: speed-up {res['running_speedup']:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
