"""How shallow a pile may be before it digs out the floor beside the hole.

A trigger needs a grain beside the hole (MODEL.md, "Breaking the arch"). A
shallow pile loses the grains there faster than deposition brings them back
and ends with no grain to remove (``Bin.run`` raises ``InvariantError``: "no
grain lies beside the hole"), or its surface leads every redeposited grain
into the hole and the flow could never end ("all ... releases of grain ...
ended in the hole"). This script counts, for bins of width ``Lx`` and
several ``N``, the independent bins that end either way within
``--avalanches`` avalanches, the median avalanche at which they did, and the
share of avalanches censored at ``max_rho = 100 N`` before that.

    python benchmarks/shallow_piles.py --json docs/shallow_piles.json
"""

import argparse
import json
import math
import sys

import numpy as np

from mpigran import Bin
from mpigran.bin import InvariantError


def measure(N, Lx, R, delta, bins, avalanches):
    """Per bin: how it ended (``None``, ``"trigger"`` or ``"funnel"``), the
    avalanche at which it did, and its censored avalanches of those run."""
    rows = []
    for seed in range(bins):
        b = Bin(N=N, Lx=Lx, R=R, delta=delta, seed=seed).deposit_pile()
        end, at, cens, ran = None, None, 0, 0
        for k in range(avalanches):
            try:
                cens += int(b.run(1).censored[0])
                ran += 1
            except InvariantError as err:
                if "beside the hole" in str(err):
                    end = "trigger"
                elif "ended in the hole" in str(err):
                    end = "funnel"
                else:
                    raise
                at = k + 1
                break
        rows.append((end, at, cens, ran))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--Lx", type=float, default=20.0)
    ap.add_argument("--R", type=float, nargs="+", default=[0.0, 1.0])
    ap.add_argument("--N", type=int, nargs="+", default=[20, 45, 60, 80, 100, 150, 300])
    ap.add_argument("--delta", type=float, default=0.1)
    ap.add_argument("--bins", type=int, default=20)
    ap.add_argument("--avalanches", type=int, default=500)
    ap.add_argument("--json", help="write the rows here")
    a = ap.parse_args(argv)
    r = 1.0 / math.sqrt(2.0)
    rows = []
    print(f"Lx = {a.Lx:g}, delta = {a.delta:g}, {a.bins} bins of {a.avalanches} avalanches")
    print(f"{'R':>5} {'N':>6} {'layers':>7} {'no trigger':>10} {'funnel':>7} "
          f"{'median end':>10} {'censored':>9}")
    for R in a.R:
        for N in a.N:
            per_bin = measure(N, a.Lx, R, a.delta, a.bins, a.avalanches)
            layers = N * 2 * r / a.Lx  # floor layers of touching grains
            trig = sum(e == "trigger" for e, *_ in per_bin)
            fun = sum(e == "funnel" for e, *_ in per_bin)
            ats = [at for _, at, _, _ in per_bin if at is not None]
            med = float(np.median(ats)) if ats else None
            cens = sum(c for *_, c, _ in per_bin) / max(1, sum(n for *_, n in per_bin))
            rows.append({"R": R, "N": N, "Lx": a.Lx, "layers": layers, "bins": a.bins,
                         "avalanches": a.avalanches, "no_trigger": trig, "funnel": fun,
                         "median_end": med, "censored_share": cens})
            print(f"{R:>5g} {N:>6d} {layers:>7.2f} {trig:>7d}/{a.bins:<2d} {fun:>4d}/{a.bins:<2d} "
                  f"{'-' if med is None else f'{med:g}':>10} {cens:>9.3f}", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"command": "python benchmarks/shallow_piles.py " + " ".join(
                           sys.argv[1:] if argv is None else argv),
                       "delta": a.delta,
                       "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
