"""Two versions of the kernels against each other: ``bench_move.py`` in turn.

Run on demand (not part of the tests)::

    python benchmarks/ab_move.py A B [--runs 4] [--chunks 5]

``A`` and ``B`` are git revisions of this repository (each is checked out
into a temporary worktree, removed at the end) or folders that hold a
checkout (a folder with ``mpigran/`` in it, e.g. ``.`` for the working
tree). Both are measured by this checkout's ``bench_move.py``, which imports
the version under test through ``PYTHONPATH``. Each version first runs once
unmeasured (a fresh worktree compiles its kernels), then the two run in
turn, ``A`` first, ``--runs`` times. On a shared machine one version's runs
scatter by 5 % or more, so a change smaller than that needs several runs in
turn, and the medians decide.

Prints each run's best chunk (nanoseconds per move), then each version's
minimum and median, their ratios (``A / B``: above 1, ``B`` is faster) and
whether the two trajectories' hashes agree (a pure speed-up keeps the hash).
"""

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BENCH = HERE / "bench_move.py"


def checkout(rev, tmp):
    """A folder holding version ``rev``: the folder itself, or a new worktree."""
    p = Path(rev)
    if (p / "mpigran").is_dir():
        return p.resolve(), False
    where = Path(tmp) / re.sub(r"[^A-Za-z0-9_.-]", "_", rev)
    r = subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach",
                        str(where), rev], capture_output=True, text=True)
    if r.returncode != 0:
        why = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else "git failed"
        raise SystemExit(f"ab_move: {rev}: neither a folder with mpigran/ nor a git "
                         f"revision ({why})")
    return where, True


def bench(folder, chunks):
    """Run ``bench_move.py`` on the version in ``folder``: (best ns/move, hash)."""
    env = dict(os.environ, PYTHONPATH=str(folder))
    r = subprocess.run([sys.executable, str(BENCH), "--chunks", str(chunks)], env=env,
                       cwd=tempfile.gettempdir(), capture_output=True, text=True)
    best = re.search(r"best (\d+)", r.stdout)
    h = re.search(r"positions hash (\w+)", r.stdout)
    if r.returncode != 0 or not best or not h:
        raise SystemExit(f"ab_move: bench_move.py failed on {folder}:\n{r.stderr[-2000:]}")
    return float(best.group(1)), h.group(1)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("A", help="git revision or folder of the first version")
    p.add_argument("B", help="git revision or folder of the second version")
    p.add_argument("--runs", type=int, default=4, help="runs of each version, in turn")
    p.add_argument("--chunks", type=int, default=5, help="chunks of 100 avalanches per run")
    args = p.parse_args(argv)
    if args.runs < 1 or args.chunks < 1:
        p.error("--runs and --chunks must be at least 1")
    made = []
    with tempfile.TemporaryDirectory(prefix="ab_move.") as tmp:
        try:
            folders = []
            for rev in (args.A, args.B):
                f, new = checkout(rev, tmp)
                folders.append(f)
                if new:
                    made.append(f)
            hashes = [bench(f, 1)[1] for f in folders]  # compile; not measured
            res = {0: [], 1: []}
            for i in range(args.runs):
                for k, f in enumerate(folders):
                    res[k].append(bench(f, args.chunks)[0])
                print(f"run {i + 1}: A {res[0][-1]:.0f}  B {res[1][-1]:.0f} ns/move", flush=True)
        finally:
            for f in made:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(f)],
                               capture_output=True)
    a, b = res[0], res[1]
    print(f"A {args.A}: min {min(a):.0f}, median {statistics.median(a):.0f} ns/move")
    print(f"B {args.B}: min {min(b):.0f}, median {statistics.median(b):.0f} ns/move")
    print(f"A/B: minima {min(a) / min(b):.3f}, medians "
          f"{statistics.median(a) / statistics.median(b):.3f}; trajectories "
          + ("the same (hash " + hashes[0] + ")" if hashes[0] == hashes[1]
             else f"differ (hash {hashes[0]} against {hashes[1]})"))


if __name__ == "__main__":
    main()
