"""A bin's arrays on one huge page: do the avalanche's loads wait on the TLB?

Run on demand (not part of the tests)::

    python benchmarks/huge_pages.py [--chunks 6] [--avalanches 50]

The arrays an attempt reads (positions, lists, schedule, grid) take about
0.77 MB on the Fig. 4 scene: some 190 pages of 4 kB, read in no order, each
a translation the processor must find. This script builds the Fig. 4 scene
(seed 1, 200 avalanches), copies the bin, and moves the copy's arrays into
one 2 MB-aligned block that numpy asks the kernel to back with huge pages
(numpy advises huge pages for allocations of 4 MB or more; the block is
made that large). The two bins then run the same avalanches, chunk by
chunk in alternating order, and it prints the nanoseconds per move of
each, the process's ``AnonHugePages`` (from ``/proc/self/smaps_rollup``)
and whether the two end in the same positions (they must: only where the
arrays lie differs).
"""

import argparse
import copy
import statistics
import time

import numpy as np

from mpigran import Bin

HUGE = 2 << 20


def on_huge_page(st):
    """A copy of the ``BinState`` ``st`` whose arrays lie in one block
    aligned to 2 MB (64-byte aligned each). The arrays are views of the
    block, which they keep alive."""
    sizes = [-(-a.nbytes // 64) * 64 for a in st]
    buf = np.zeros(max(sum(sizes), 4 << 20) + 2 * HUGE, np.uint8)
    off = (-buf.ctypes.data) % HUGE
    out = {}
    for name, a, size in zip(st._fields, st, sizes, strict=True):
        v = buf[off:off + a.nbytes].view(a.dtype).reshape(a.shape)
        v[...] = a
        out[name] = v
        off += size
    return st._replace(**out)


def anon_huge():
    """The process's ``AnonHugePages`` line, or a note if the kernel has none."""
    try:
        with open("/proc/self/smaps_rollup") as f:
            for line in f:
                if line.startswith("AnonHugePages"):
                    return " ".join(line.split())
    except OSError:
        pass
    return "AnonHugePages: not reported"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--chunks", type=int, default=6)
    p.add_argument("--avalanches", type=int, default=50)
    args = p.parse_args(argv)
    plain = Bin(N=4000, Lx=50.0, Ly=200.0, R=1.0, delta=0.1, eps=1e-6, seed=1).deposit_pile()
    plain.run(200)
    huge = copy.deepcopy(plain)
    before = anon_huge()
    huge.state_arrays = on_huge_page(huge.state_arrays)
    print(f"state arrays {sum(a.nbytes for a in plain.state_arrays) / 1e6:.2f} MB; "
          f"before the block {before}, after {anon_huge()}")
    ns = {"plain": [], "huge": []}
    for k in range(args.chunks):
        order = (("plain", plain), ("huge", huge))
        for name, b in order if k % 2 == 0 else order[::-1]:
            t = time.perf_counter()
            out = b.run(args.avalanches)
            ns[name].append((time.perf_counter() - t) * 1e9 / out.moves.sum())
    for name, v in ns.items():
        print(f"{name:5s} ns/move per chunk: {' '.join(f'{x:.0f}' for x in v)}; "
              f"median {statistics.median(v):.1f}")
    same = (np.array_equal(plain.state_arrays.x, huge.state_arrays.x)
            and np.array_equal(plain.state_arrays.y, huge.state_arrays.y))
    ratio = statistics.median(ns["plain"]) / statistics.median(ns["huge"])
    print(f"median ratio plain/huge {ratio:.3f}; same positions: {same}; {anon_huge()}")


if __name__ == "__main__":
    main()
