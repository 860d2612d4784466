"""The neighbour scan and the pivots of the kernels against the same code in C.

Run on demand (not part of the tests; needs a C compiler, ``cc`` or
``$CC``)::

    python benchmarks/scan_in_c.py [--rounds 7] [--json OUT.json]

Takes the frozen pile of ``bench_parts.py`` (the Fig. 4 scene stopped in the
middle of a flow) and its sequence of scheduled grains drawn at random,
writes the cell grid, the positions and the points into a temporary folder, compiles
``scan_in_c.c`` (``-O3 -march=native -ffp-contract=off``: the freedom
Numba's LLVM has, for this machine, without fusing a multiply and an add)
and runs it. Each round times the kernels' ``scan`` and
``scan`` + ``supports`` over the sequence, then the C program does the
same; medians over the rounds. The C code is the kernels' line by line, so
it finds the same neighbours and pivots: the totals are compared, and the
script stops if they differ. What the comparison answers: whether the time
of a move goes to Numba or to the work itself.
"""

import argparse
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_parts import _cell_scan, _cell_scan_supports, frozen_pile, medians, write_json  # noqa: E402

SOURCE = HERE / "scan_in_c.c"
#: Numba's LLVM compiles for this machine and never fuses a multiply and an
#: add (that would change the results); the C compiler is held to the same
FLAGS = ("-O3", "-march=native", "-ffp-contract=off")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=200000, help="scans per timing")
    p.add_argument("--rounds", type=int, default=21, help="rounds (medians kept)")
    p.add_argument("--json", help="write the results here")
    args = p.parse_args(argv)
    cc = shlex.split(os.environ.get("CC", "cc"))
    if not cc or shutil.which(cc[0]) is None:
        raise SystemExit(f"scan_in_c: no C compiler '{' '.join(cc)}' (set CC)")
    b, _, _, order = frozen_pile(40, args.calls)
    st, g = b.state_arrays, b.geometry
    bufs = (st.nbi, st.ndx, st.ndy, st.nd2)
    grid = (g, st.gid, st.x, st.y, st.nl, st.nn)
    with tempfile.TemporaryDirectory(prefix="scan_in_c.") as tmp:
        exe = Path(tmp) / "scan_in_c"
        r = subprocess.run([*cc, *FLAGS, "-o", str(exe), str(SOURCE), "-lm"],
                           capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"scan_in_c: {' '.join(cc)} failed:\n{r.stderr}")
        np.ascontiguousarray(st.x, dtype=np.float64).tofile(Path(tmp) / "x.bin")
        np.ascontiguousarray(st.y, dtype=np.float64).tofile(Path(tmp) / "y.bin")
        np.ascontiguousarray(st.gid, dtype=np.int32).tofile(Path(tmp) / "gid.bin")
        np.stack([st.x[order], st.y[order]], axis=1).tofile(Path(tmp) / "points.bin")
        num = [repr(float(v)) for v in (g.inv_cx, g.inv_cy)]
        geo = [repr(float(v)) for v in (g.Lx, g.reach, g.contact2)]
        cmd = [str(exe), tmp, *map(str, st.gid.shape), *num, str(g.P), str(g.ncx),
               str(g.ncy), *geo, str(args.calls), str(g.N)]
        # the kernels' totals over the same sequence (and their compilation)
        tot = _cell_scan(*grid, *bufs, order)
        check = _cell_scan_supports(*grid, *bufs, order)
        t = {"numba_scan_ns": [], "numba_scan_supports_ns": [], "c_scan_ns": [],
             "c_scan_supports_ns": []}
        for _ in range(args.rounds):
            t0 = time.perf_counter()
            _cell_scan(*grid, *bufs, order)
            t1 = time.perf_counter()
            _cell_scan_supports(*grid, *bufs, order)
            t2 = time.perf_counter()
            t["numba_scan_ns"].append((t1 - t0) * 1e9 / args.calls)
            t["numba_scan_supports_ns"].append((t2 - t1) * 1e9 / args.calls)
            out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.split()
            if int(out[2]) != tot or int(out[3]) != check:
                raise SystemExit(f"scan_in_c: the C code found {out[2]} neighbours and pivot "
                                 f"sum {out[3]}, the kernels {tot} and {check}")
            t["c_scan_ns"].append(float(out[0]))
            t["c_scan_supports_ns"].append(float(out[1]))
    version = subprocess.run([*cc, "--version"], capture_output=True, text=True).stdout
    res = {"compiler": version.splitlines()[0] if version else " ".join(cc),
           "flags": " ".join(FLAGS), "rounds": args.rounds, "calls": args.calls,
           "mean_neighbours": tot / args.calls}
    medians(t, res)
    print(f"{args.calls} scans of the frozen pile, {res['mean_neighbours']:.2f} neighbours each; "
          f"C: {res['compiler']} {res['flags']}; medians of {args.rounds} rounds")
    print("(medians; in brackets the fastest round, the least disturbed by other work)")
    for what, k in (("scan", "scan"), ("scan + pivots", "scan_supports")):
        nb, c = res[f"numba_{k}_ns"], res[f"c_{k}_ns"]
        nb0, c0 = res[f"numba_{k}_range"][0], res[f"c_{k}_range"][0]
        print(f"{what:14s} kernels {nb:6.1f} ({nb0:5.1f}) ns   C {c:6.1f} ({c0:5.1f}) ns   "
              f"C / kernels {c / nb:.2f} ({c0 / nb0:.2f})")
    if args.json:
        write_json(res, args.json)


if __name__ == "__main__":
    main()
