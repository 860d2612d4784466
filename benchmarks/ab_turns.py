"""Two versions of the kernels against each other, in turn in one process.

Run on demand (not part of the tests)::

    python benchmarks/ab_turns.py A B [--rounds 9] [--avalanches 40] [--sweep] [--json FILE]

``A`` and ``B`` are git revisions or folders holding a checkout, as for
``ab_move.py``. Each version's ``mpigran/`` is copied into a temporary
folder under its own name (``mpigran_a``, ``mpigran_b``: the package
imports itself only relatively) and imported, so both live in this process
with their own compiled kernels (compiled here into the copies' caches: a
minute or two each). Each version builds the Fig. 4 scene (N = 4000, Lx =
50, Ly = 200, R = 1, delta = 0.1, eps = 1e-6, seed 1) and runs 200
avalanches; every round then runs ``--avalanches`` avalanches of a copy of
each bin with one new seed (on the full sweep with ``--sweep``), A then B,
and checks that the two end in the same positions (a pure speed-up keeps
the trajectory). A slow spell of this shared machine falls on both
versions alike, which separate processes (``ab_move.py``) do not give:
there one version's runs scatter by 10 % and more.

Prints nanoseconds per move of each round, the medians and minima, and
their ratios (``A / B``: above 1, ``B`` is faster), and the median and
quartiles of each round's own ratio (a slow spell that hits one round
alone moves those least; short rounds, many of them, give it fewer
chances to fall on one version only).
"""

import argparse
import importlib
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from ab_move import ROOT, checkout
from bench_parts import write_json

SCENE = dict(N=4000, Lx=50.0, Ly=200.0, R=1.0, delta=0.1, eps=1e-6, seed=1)


def load(folder, name, tmp):
    """Import the ``mpigran`` of ``folder`` as the package ``name``."""
    pkgs = Path(tmp) / "pkgs"
    pkgs.mkdir(exist_ok=True)
    shutil.copytree(Path(folder) / "mpigran", pkgs / name,
                    ignore=shutil.ignore_patterns("__pycache__"))
    if str(pkgs) not in sys.path:
        sys.path.insert(0, str(pkgs))
    return importlib.import_module(name)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("A", help="git revision or folder of the first version")
    p.add_argument("B", help="git revision or folder of the second version")
    p.add_argument("--rounds", type=int, default=9, help="rounds of both versions in turn")
    p.add_argument("--avalanches", type=int, default=40,
                   help="avalanches per version a round")
    p.add_argument("--sweep", action="store_true",
                   help="time the full sweep (Bin(sweep=True)) instead of the active set")
    p.add_argument("--json", help="write the results here")
    args = p.parse_args(argv)
    if args.rounds < 1 or args.avalanches < 1:
        p.error("--rounds and --avalanches must be at least 1")
    made = []
    ns = {0: [], 1: []}
    with tempfile.TemporaryDirectory(prefix="ab_turns.") as tmp:
        try:
            bins = []
            for k, rev in enumerate((args.A, args.B)):
                f, new = checkout(rev, tmp)
                if new:
                    made.append(f)
                pkg = load(f, f"mpigran_{'ab'[k]}", tmp)
                b0 = pkg.Bin(**SCENE).deposit_pile()
                b0.run(200)
                b0.clone(seed=2, sweep=args.sweep).run(1)
                bins.append(b0)
            for r in range(args.rounds):
                ends = []
                for k, b0 in enumerate(bins):
                    b = b0.clone(seed=100 + r, sweep=args.sweep)
                    t = time.perf_counter()
                    o = b.run(args.avalanches)
                    ns[k].append((time.perf_counter() - t) * 1e9 / o.moves.sum())
                    s = b.state()
                    ends.append(s["x"].tobytes() + s["y"].tobytes())
                same = ends[0] == ends[1]
                print(f"round {r}: A {ns[0][-1]:.1f}, B {ns[1][-1]:.1f} ns a move"
                      + ("" if same else " (the positions differ)"), flush=True)
                if not same:
                    raise SystemExit("ab_turns: the two versions ended in different positions")
        finally:
            for f in made:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(f)],
                               capture_output=True)
    res = {"command": "python benchmarks/ab_turns.py " + " ".join(
               sys.argv[1:] if argv is None else argv),
           "A": args.A, "B": args.B, "scene": SCENE,
           "scheme": "full sweep" if args.sweep else "active set", "rounds": args.rounds,
           "avalanches_per_round": args.avalanches, "A_ns": ns[0], "B_ns": ns[1],
           "A_median_ns": float(np.median(ns[0])), "B_median_ns": float(np.median(ns[1])),
           "A_min_ns": float(min(ns[0])), "B_min_ns": float(min(ns[1]))}
    res["ratio_medians"] = res["A_median_ns"] / res["B_median_ns"]
    res["ratio_minima"] = res["A_min_ns"] / res["B_min_ns"]
    paired = np.array(ns[0]) / np.array(ns[1])
    res["ratio_rounds_median"] = float(np.median(paired))
    res["ratio_rounds_quartiles"] = [float(q) for q in np.percentile(paired, [25, 75])]
    print(f"A {args.A}: median {res['A_median_ns']:.1f}, min {res['A_min_ns']:.1f} ns a move")
    print(f"B {args.B}: median {res['B_median_ns']:.1f}, min {res['B_min_ns']:.1f} ns a move")
    print(f"A/B: medians {res['ratio_medians']:.3f}, minima {res['ratio_minima']:.3f}; "
          f"of the rounds' own ratios: median {res['ratio_rounds_median']:.3f}, quartiles "
          f"{res['ratio_rounds_quartiles'][0]:.3f} to {res['ratio_rounds_quartiles'][1]:.3f}; "
          "the same positions in every round")
    if args.json:
        write_json(res, args.json)


if __name__ == "__main__":
    main()
