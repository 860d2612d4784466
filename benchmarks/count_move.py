"""Instructions, memory accesses and branches per move, counted by Valgrind.

Run on demand (not part of the tests; needs ``valgrind`` with its header
``valgrind/callgrind.h`` and a C compiler, ``cc`` or ``$CC``)::

    python benchmarks/count_move.py [--avalanches 4] [--calls 20000] [--json OUT.json]

Times on this shared machine scatter by 10 % and more between runs; counts
do not. This script runs the kernels under Valgrind's ``callgrind`` (its
cache and branch-predictor models switched on) and counts only the work
between two client requests around the measured calls (a small C library
built here, called through ``ctypes``). It counts:

- the full kernel: ``--avalanches`` avalanches of the Fig. 4 scene (N =
  4000, Lx = 50, Ly = 200, R = 1, delta = 0.1, eps = 1e-6, seed 1) after a
  transient of 200, per move and per attempt;
- the parts of an attempt on the frozen pile of ``bench_parts.py`` (the
  same scene stopped in the middle of a flow), ``--calls`` calls each on
  scheduled grains drawn at random: the neighbour scan, the scan and the
  pivots, the whole proposal.

The transient, the frozen pile and the kernels' compilation are done in
this process first; the counted process loads them. The counts are
deterministic for one version of the kernels on one machine (they depend
on the code LLVM makes for its processor): a change of the kernels shows
in them exactly, without the noise of a timing. Valgrind's models are not
this processor: its branch predictor is a simple one and misses more than
a modern core's, and its caches are those it reads from the processor with
a plain LRU policy, so its misses are indications, its instructions exact.
"""

import argparse
import json
import os
import pickle
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_parts import write_json  # noqa: E402

#: The client requests: counting starts with ``cg_start`` and every
#: ``cg_stop`` writes one numbered dump of what was counted since. Outside
#: them Valgrind runs uninstrumented (the start-up would take many minutes
#: instrumented), so its cache model starts each measurement from whatever
#: it saw last: over 1e8 instructions of a measurement that is negligible.
TOGGLE_C = """
#include <valgrind/callgrind.h>
void cg_start(void) {
    CALLGRIND_START_INSTRUMENTATION; CALLGRIND_ZERO_STATS; CALLGRIND_TOGGLE_COLLECT;
}
void cg_stop(void) {
    CALLGRIND_TOGGLE_COLLECT; CALLGRIND_DUMP_STATS; CALLGRIND_STOP_INSTRUMENTATION;
}
"""

#: Callgrind's event names and what this script calls them.
EVENTS = {"Ir": "instructions", "Dr": "loads", "Dw": "stores", "D1mr": "L1_load_misses",
          "D1mw": "L1_store_misses", "Bc": "cond_branches", "Bcm": "cond_mispredicts",
          "Bi": "indirect_branches", "Bim": "indirect_mispredicts"}

SCENE = dict(N=4000, Lx=50.0, Ly=200.0, R=1.0, delta=0.1, eps=1e-6, seed=1)


def prepare(folder, steps, calls):
    """Make in ``folder``: the bin after the transient, the frozen pile and
    its grains (``bench_parts.frozen_pile``), and compile what is counted."""
    from bench_parts import _propose, _scan, _scan_supports, frozen_pile

    from mpigran import Bin
    from mpigran.kernels import state

    b = Bin(**SCENE).deposit_pile()
    b.run(200)
    fb, g_full, _, order = frozen_pile(steps, calls)
    with open(Path(folder) / "state.pkl", "wb") as f:
        pickle.dump({"bin": b.save(), "frozen": fb.save(), "steps": steps,
                     "order": order}, f)
    # compile (or load) the timing loops of bench_parts and the kernels here
    st, g = fb.state_arrays, fb.geometry
    bufs = (st.nbi, st.ndx, st.ndy, st.nd2)
    grid = (g, st.gid, st.x, st.y, st.nl, st.nn)
    _scan(*grid, *bufs, order[:10])
    _scan_supports(*grid, *bufs, order[:10])
    _propose(*grid[:1], st.ctr[state.C_HOLE], *grid[1:], *bufs, order[:10],
             np.zeros(8, dtype=np.int64))
    b.clone(seed=0).run(1)


def child(folder, avalanches):
    """The counted process: each measured call between ``cg_start`` and
    ``cg_stop``; prints one JSON line of what it measured."""
    import ctypes

    from bench_parts import _propose, _scan, _scan_supports

    from mpigran import Bin
    from mpigran.kernels import state

    lib = ctypes.CDLL(str(Path(folder) / "toggle.so"))
    with open(Path(folder) / "state.pkl", "rb") as f:
        saved = pickle.load(f)
    info = {}
    b = Bin(**SCENE)
    b.restore(saved["bin"])
    b.run(0)
    lib.cg_start()
    out = b.run(avalanches)
    lib.cg_stop()
    info["kernel"] = {"moves": int(out.moves.sum()), "attempts": int(out.attempts.sum())}
    fb = Bin(**SCENE)
    fb.geometry = fb.geometry._replace(max_steps=saved["steps"])
    fb.restore(saved["frozen"])
    st, g = fb.state_arrays, fb.geometry
    bufs = (st.nbi, st.ndx, st.ndy, st.nd2)
    grid = (g, st.gid, st.x, st.y, st.nl, st.nn)
    order = saved["order"]
    hole = st.ctr[state.C_HOLE]
    codes = np.zeros(8, dtype=np.int64)
    for name, call in (
            ("scan", lambda o: _scan(*grid, *bufs, o)),
            ("scan_supports", lambda o: _scan_supports(*grid, *bufs, o)),
            ("propose", lambda o: _propose(*grid[:1], hole, *grid[1:], *bufs, o, codes))):
        call(order[:10])
        lib.cg_start()
        call(order)
        lib.cg_stop()
        info[name] = {"calls": int(len(order))}
    print("COUNTED " + json.dumps(info))


def read_dumps(folder, pid_prefix):
    """The event totals of each numbered dump, in order."""
    dumps = sorted(Path(folder).glob(f"{pid_prefix}.*.*"),
                   key=lambda p: int(p.name.rsplit(".", 1)[1]))
    res = []
    for d in dumps:
        names = totals = None
        for line in d.read_text().splitlines():
            if line.startswith("events:"):
                names = line.split()[1:]
            elif line.startswith("summary:"):
                totals = [int(v) for v in line.split()[1:]]
        res.append(dict(zip(names, totals, strict=True)))
    return res


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--avalanches", type=int, default=4, help="avalanches counted")
    p.add_argument("--calls", type=int, default=20000, help="calls of each part counted")
    p.add_argument("--steps", type=int, default=40, help="steps of the frozen avalanche")
    p.add_argument("--json", help="write the results here")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        child(args.child, args.avalanches)
        return
    cc = shlex.split(os.environ.get("CC", "cc"))
    if shutil.which("valgrind") is None:
        raise SystemExit("count_move: no valgrind on the PATH")
    if not cc or shutil.which(cc[0]) is None:
        raise SystemExit(f"count_move: no C compiler '{' '.join(cc)}' (set CC)")
    with tempfile.TemporaryDirectory(prefix="count_move.") as tmp:
        src = Path(tmp) / "toggle.c"
        src.write_text(TOGGLE_C)
        r = subprocess.run([*cc, "-O2", "-shared", "-fPIC", "-o", str(Path(tmp) / "toggle.so"),
                            str(src)], capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"count_move: building the client requests failed "
                             f"(is valgrind/callgrind.h installed?):\n{r.stderr}")
        prepare(tmp, args.steps, args.calls)
        cmd = ["valgrind", "--tool=callgrind", "--instr-atstart=no", "--collect-atstart=no",
               "--cache-sim=yes", "--branch-sim=yes", f"--callgrind-out-file={tmp}/cg.%p",
               sys.executable,
               str(Path(__file__).resolve()), "--child", tmp, "--avalanches",
               str(args.avalanches)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        line = [ln for ln in r.stdout.splitlines() if ln.startswith("COUNTED ")]
        if r.returncode != 0 or not line:
            raise SystemExit(f"count_move: the counted run failed:\n{r.stdout}\n{r.stderr}")
        info = json.loads(line[0][len("COUNTED "):])
        dumps = read_dumps(tmp, "cg")
    names = ("kernel", "scan", "scan_supports", "propose")
    if len(dumps) != len(names):
        raise SystemExit(f"count_move: {len(dumps)} dumps, expected {len(names)}")
    res = {"command": "python benchmarks/count_move.py " + " ".join(argv or sys.argv[1:]),
           "scene": SCENE}
    k = info["kernel"]
    for name, d in zip(names, dumps, strict=True):
        per = k["moves"] if name == "kernel" else info[name]["calls"]
        row = {EVENTS[e]: d[e] / per for e in EVENTS}
        if name == "kernel":
            res["per_move"] = row
            res["per_attempt"] = {EVENTS[e]: d[e] / k["attempts"] for e in EVENTS}
            res["moves"] = k["moves"]
            res["attempts"] = k["attempts"]
        else:
            res[name] = row
    res["rest_per_attempt"] = {v: res["per_attempt"][v] - res["propose"][v]
                               for v in EVENTS.values()}
    print(f"{k['moves']} moves, {k['attempts']} attempts "
          f"({k['attempts'] / k['moves']:.4f} per move); per call:")
    cols = ("instructions", "loads", "stores", "L1_load_misses", "cond_branches",
            "cond_mispredicts", "indirect_mispredicts")
    print(f"{'':>20}" + "".join(f"{c:>21}" for c in cols))
    for name in ("per_move", "per_attempt", "scan", "scan_supports", "propose",
                 "rest_per_attempt"):
        print(f"{name:>20}" + "".join(f"{res[name][c]:>21.1f}" for c in cols))
    if args.json:
        write_json(res, args.json)


if __name__ == "__main__":
    main()
