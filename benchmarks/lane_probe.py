"""What a proposal costs when the moves of several grains are proposed together.

Run on demand (not part of the tests)::

    python benchmarks/lane_probe.py [--rounds 9] [--json FILE]

The active set proposes the moves of 8 grains at once, without branches,
in the processor's vector lanes (``dynamics.run_active``): the grains next
in a step's order are mostly far apart, so their proposals are mostly
independent, and a move checks only that no move before it in the batch
came near. This script measures what such proposals cost, in four ways of
writing them, against one at a time, and the best the batches could do.

On the frozen pile of ``bench_parts.py`` (the Fig. 4 scene, seed 1, stopped
in the middle of a flow) it proposes the moves of ``--calls`` grains drawn
at random from the scheduled ones, ``W`` at a time: one lane a grain, every
lane running every part (the list scan, the pivots, the fall and the roll
with its first contact) with selects in place of branches and a pass over
the list's full length, and the outcome chosen at the end. It checks that
every lane gives exactly what ``moves.propose`` gives (the outcome and the
end point, bit for bit: the same operations in the same order), and times
each on the same grains, in turn, in every round: nanoseconds per grain.
The four: loops over the lanes in Numba (``lanes``) and in C (``lanes`` of
``lane_probe.c``, as gcc vectorises them), C with AVX-512 intrinsics
(``lanes_avx512``), and the kernels' ``lanes.propose_lanes`` in the LLVM
vectors of ``kernels/vec8.py``.

A proposal in lanes is the upper bound of the redesign's gain: the checks
for conflicts, the proposals made again after one, and the rest of the
attempt (the move, the wake-ups, the step's order) come on top. Each round
also runs the full kernel one grain at a time (``Bin(lanes=False)``), whose
attempt less its proposal is that rest, and the full kernel in batches of 8
as ``dynamics.run_active`` makes them: the bound against what was built.
"""

import argparse
import ctypes
import os
import shlex
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_parts import _propose, frozen_pile, medians, write_json
from numba import njit

from mpigran.kernels import vec8 as v8
from mpigran.kernels.lanes import propose_lanes
from mpigran.kernels.moves import propose
from mpigran.kernels.state import BLOCKED, FALL, FLOOR, OUT, ROLL, SUPPORTED

#: grains proposed together (the lanes of an AVX-512 register of float64)
W = 8
#: the same lanes in C (``lane_probe.c``), compiled as scan_in_c.py compiles
SOURCE = Path(__file__).with_name("lane_probe.c")
FLAGS = ["-O3", "-march=native", "-mprefer-vector-width=512", "-ffp-contract=off",
         "-fno-math-errno", "-shared", "-fPIC"]
#: the fields of the C struct ``geo``, in its order
GEO = ("Lx", "two_r", "four_r2", "contact2", "reach2", "eps", "r", "delta", "R", "xh",
       "sin_theta", "cos_theta")


@njit(cache=True, error_model="numpy")
def lanes(g, hole, x, y, nl, nn, order, code, ox, oy):
    """Propose the moves of the grains of ``order``, ``W`` at a time.

    Each lane is one grain; every lane runs the list scan, the pivots, the
    fall and the roll, and keeps its outcome by selects. The outcome and the
    end point of grain ``order[i]`` go to ``code[i], ox[i], oy[i]``. The
    length of ``order`` must be a multiple of ``W``.

    Returns
    -------
    float
        The sum of the end points (so that nothing is optimised away).
    """
    K = nl.shape[1]
    edx = np.empty((K, W))
    edy = np.empty((K, W))
    ed2 = np.empty((K, W))
    eok = np.empty((K, W), dtype=np.bool_)
    em = np.empty((K, W), dtype=np.int64)
    pn = np.empty(W, dtype=np.int64)
    px = np.empty(W)
    py = np.empty(W)
    kn = np.empty(W, dtype=np.int64)
    bL = np.empty(W)
    bR = np.empty(W)
    iL = np.empty(W, dtype=np.int64)
    iR = np.empty(W, dtype=np.int64)
    below = np.empty(W, dtype=np.int64)
    yf = np.empty(W)
    hitf = np.empty(W, dtype=np.int64)
    it = np.empty(W, dtype=np.int64)
    s = np.empty(W)
    tdx = np.empty(W)
    tdy = np.empty(W)
    ux = np.empty(W)
    uy = np.empty(W)
    Dn = np.empty(W)
    Dn2 = np.empty(W)
    umx = np.empty(W)
    umy = np.empty(W)
    toh = np.empty(W, dtype=np.bool_)
    rt2 = np.empty(W)
    blk = np.empty(W, dtype=np.bool_)
    bphi = np.empty(W)
    hit = np.empty(W, dtype=np.int64)
    hvx = np.empty(W)
    hvy = np.empty(W)
    hL2 = np.empty(W)
    hcr = np.empty(W)
    half = 0.5 * g.Lx
    Lx = g.Lx
    two_r = g.two_r
    four_r2 = g.four_r2
    c2 = g.contact2
    reach2 = g.reach2
    lo = two_r - 0.5 * g.eps
    open_hole = (hole != 0) & (g.R > 0.0)
    tot = 0.0
    for base in range(0, order.shape[0], W):
        kmax = 0
        for j in range(W):
            n = order[base + j]
            pn[j] = n
            px[j] = x[n]
            py[j] = y[n]
            kn[j] = nn[n]
            kmax = max(kmax, nn[n])
        # ---- the list scan: every entry, those beyond reach masked -------
        for k in range(kmax):
            for j in range(W):
                ok = k < kn[j]
                m = nl[pn[j], k] if ok else pn[j]
                dx = x[m] - px[j]
                dx = dx - Lx if dx > half else dx
                dx = dx + Lx if dx <= -half else dx
                dy = y[m] - py[j]
                d2 = dx * dx + dy * dy
                edx[k, j] = dx
                edy[k, j] = dy
                ed2[k, j] = d2
                em[k, j] = m
                eok[k, j] = ok & (d2 <= reach2)
        # ---- the pivots --------------------------------------------------
        for j in range(W):
            bL[j] = -np.inf
            bR[j] = np.inf
            iL[j] = -1
            iR[j] = -1
            below[j] = -1
        for k in range(kmax):
            for j in range(W):
                dx = edx[k, j]
                low = eok[k, j] & (ed2[k, j] <= c2) & (edy[k, j] < 0.0)
                isL = low & (dx < 0.0) & (dx > bL[j])
                isR = low & (dx > 0.0) & (dx < bR[j])
                bL[j] = dx if isL else bL[j]
                iL[j] = k if isL else iL[j]
                bR[j] = dx if isR else bR[j]
                iR[j] = k if isR else iR[j]
                below[j] = k if low & (dx == 0.0) else below[j]
        # ---- the fall ----------------------------------------------------
        for j in range(W):
            xm = px[j] - g.xh
            xm = xm - Lx if xm > half else xm
            xm = xm + Lx if xm <= -half else xm
            inside = open_hole & (abs(xm) < g.R)
            yn = py[j] - g.delta
            yf[j] = g.r if (not inside) & (yn <= g.r) else yn
            hitf[j] = -1
        for k in range(kmax):
            for j in range(W):
                dy = edy[k, j]
                dx = edx[k, j]
                yc = py[j] + dy + np.sqrt(four_r2 - dx * dx)
                take = eok[k, j] & (dy < 0.0) & (abs(dx) < two_r) & (yc > yf[j])
                yf[j] = yc if take else yf[j]
                hitf[j] = k if take else hitf[j]
        # ---- the roll: its pivot and arm ---------------------------------
        for j in range(W):
            left = iL[j] >= 0
            t = iL[j] if left else max(iR[j], 0)
            it[j] = t
            sj = -1.0 if left else 1.0
            s[j] = sj
            tx = edx[t, j]
            ty = edy[t, j]
            tdx[j] = tx
            tdy[j] = ty
            d2 = ed2[t, j]
            d = np.sqrt(d2)
            short = d < lo
            kk = lo / d
            uxj = -tx * kk if short else -tx
            uyj = -ty * kk if short else -ty
            d = lo if short else d
            d2 = lo * lo if short else d2
            ux[j] = uxj
            uy[j] = uyj
            Dn[j] = d
            Dn2[j] = d2
            th = uyj <= g.sin_theta * d
            toh[j] = th
            sa = sj * g.sin_theta
            umx[j] = -sj * d if th else uxj * g.cos_theta - uyj * sa
            umy[j] = 0.0 if th else uxj * sa + uyj * g.cos_theta
            rt2[j] = (d + two_r) * (d + two_r)
            blk[j] = False
            bphi[j] = np.inf
            hit[j] = -1
            hvx[j] = 0.0
            hvy[j] = 0.0
            hL2[j] = 0.0
            hcr[j] = 0.0
        # ---- the roll: its first contact ---------------------------------
        for k in range(kmax):
            for j in range(W):
                live = eok[k, j] & (k != it[j])
                mdx = edx[k, j]
                mdy = edy[k, j]
                vx = mdx - tdx[j]
                vy = mdy - tdy[j]
                sj = s[j]
                contact = ed2[k, j] <= c2
                blk[j] = blk[j] | (live & contact & (sj * (mdx * uy[j] - mdy * ux[j]) < 0.0))
                L2 = vx * vx + vy * vy
                cr = ux[j] * vy - uy[j] * vx
                c = 0.5 * (Dn2[j] + L2 - four_r2)
                crm = umx[j] * vy - umy[j] * vx
                beyond = (sj * crm > 0.0) & (umx[j] * vx + umy[j] * vy < c)
                inv = 1.0 / (Dn[j] * np.sqrt(L2))
                kappa = c * inv
                kappa = 1.0 if kappa > 1.0 else kappa
                sin_b = np.sqrt((1.0 - kappa) * (1.0 + kappa))
                phi = abs(cr) * inv * kappa - (ux[j] * vx + uy[j] * vy) * inv * sin_b
                better = (live & (not contact) & (L2 <= rt2[j]) & (sj * cr > 0.0) & (not beyond)
                          & (phi < bphi[j]))
                bphi[j] = phi if better else bphi[j]
                hit[j] = k if better else hit[j]
                hvx[j] = vx if better else hvx[j]
                hvy[j] = vy if better else hvy[j]
                hL2[j] = L2 if better else hL2[j]
                hcr[j] = cr if better else hcr[j]
        # ---- the end point and the outcome of each lane ------------------
        for j in range(W):
            L = np.sqrt(hL2[j])
            a = 0.5 * (Dn2[j] - four_r2 + hL2[j]) / L
            h2 = Dn2[j] - a * a
            h = np.sqrt(h2) if h2 > 0.0 else 0.0
            sg = 1.0 if hcr[j] < 0.0 else -1.0
            fx = (a * hvx[j] - sg * h * hvy[j]) / L
            fy = (a * hvy[j] + sg * h * hvx[j]) / L
            got = hit[j] >= 0
            xr = px[j] + tdx[j] + (fx if got else umx[j])
            yr = py[j] + tdy[j] + (fy if got else umy[j])
            yr = y[em[it[j], j]] if (not got) & toh[j] else yr
            xm = xr - g.xh
            xm = xm - Lx if xm > half else xm
            xm = xm + Lx if xm <= -half else xm
            out_r = (yr <= g.r) & open_hole & (abs(xm) < g.R)
            xm = px[j] - g.xh
            xm = xm - Lx if xm > half else xm
            xm = xm + Lx if xm <= -half else xm
            inside = open_hole & (abs(xm) < g.R)
            out_f = inside & (hitf[j] < 0) & (yf[j] <= g.r)
            floor = (not inside) & (py[j] - g.r <= g.eps)
            nopiv = (iL[j] < 0) & (iR[j] < 0)
            c_roll = BLOCKED if blk[j] else (OUT if out_r else ROLL)
            c_fall = BLOCKED if below[j] >= 0 else (OUT if out_f else FALL)
            cj = c_fall if nopiv else c_roll
            cj = SUPPORTED if (iL[j] >= 0) & (iR[j] >= 0) else cj
            cj = FLOOR if floor else cj
            moving = (cj == ROLL) | (cj == FALL) | (cj == OUT)
            xe = xr if moving & (not nopiv) else px[j]
            ye = yf[j] if nopiv else yr
            ye = ye if moving else py[j]
            i = base + j
            code[i] = cj
            ox[i] = xe
            oy[i] = ye
            tot += xe + ye
    return tot


@njit(cache=True, _nrt=False)
def lanes_vec(g, hole, x, y, nl, nn, order, code, ox, oy, ldx, ldy, ld2, lnb, lok):
    """The proposals of ``lanes.propose_lanes`` (the kernels' lanes in LLVM
    vectors, ``kernels/vec8.py``) for the grains of ``order``, 8 at a time."""
    for base in range(0, order.shape[0], W):
        c, xe, ye, kn = propose_lanes(g, hole, x, y, nl, nn, v8.iload(order, base), ldx, ldy,
                                      ld2, lnb, lok)
        v8.istore(code, base, c)
        v8.vstore(ox, base, xe)
        v8.vstore(oy, base, ye)


@njit(cache=True, _nrt=False)
def reference(g, hole, gid, x, y, nl, nn, nbi, ndx, ndy, nd2, order, code, ox, oy):
    """The proposals of ``moves.propose`` for the grains of ``order``."""
    for i in range(order.shape[0]):
        n = order[i]
        c, xn, yn, cnt, h = propose(g, hole, gid, x, y, nl, nn, nbi, ndx, ndy, nd2, n,
                                    x[n], y[n], False)
        code[i] = c
        ox[i] = xn
        oy[i] = yn


def c_lanes(folder):
    """Compile ``lane_probe.c`` into ``folder``.

    Returns
    -------
    (dict, str)
        Its functions (``lanes``, and ``lanes_avx512`` where the processor
        has AVX-512) by the key of their timing, and the compiler's name; or
        ``(None, reason)`` without a C compiler.
    """
    cc = shlex.split(os.environ.get("CC", "cc"))
    if not cc or shutil.which(cc[0]) is None:
        return None, f"no C compiler '{' '.join(cc)}' (set CC)"
    lib = Path(folder) / "lane_probe.so"
    r = subprocess.run([*cc, *FLAGS, "-o", str(lib), str(SOURCE), "-lm"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"lane_probe: {' '.join(cc)} failed:\n{r.stderr}")
    so = ctypes.CDLL(str(lib))
    funcs = {"c_lanes_ns": so.lanes}
    if hasattr(so, "lanes_avx512"):  # compiled only for a processor with AVX-512
        funcs["c_avx512_ns"] = so.lanes_avx512
    for f in funcs.values():
        f.restype = None
    version = subprocess.run([*cc, "--version"], capture_output=True, text=True).stdout
    return funcs, version.splitlines()[0] if version else " ".join(cc)


def check(name, calls, order, got, ref):
    """Stop unless the proposals ``got`` equal ``ref`` bit for bit."""
    bad = np.flatnonzero((got[0] != ref[0]) | (got[1] != ref[1]) | (got[2] != ref[2]))
    if len(bad):
        i = bad[0]
        raise SystemExit(f"{len(bad)} of {calls} lanes of {name} differ from moves.propose; "
                         f"grain {order[i]}: {got[0][i]} ({got[1][i]!r}, {got[2][i]!r}) "
                         f"against {ref[0][i]} ({ref[1][i]!r}, {ref[2][i]!r})")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=40, help="steps of the avalanche to stop in")
    p.add_argument("--calls", type=int, default=400000, help="grains per timing")
    p.add_argument("--rounds", type=int, default=9, help="rounds (medians kept)")
    p.add_argument("--avalanches", type=int, default=50, help="avalanches per round")
    p.add_argument("--json", help="write the results here")
    args = p.parse_args(argv)

    b, g_full, active, order = frozen_pile(args.steps, args.calls - args.calls % W)
    st, g = b.state_arrays, b.geometry
    calls = len(order)
    hole = 1
    bufs = (st.nbi, st.ndx, st.ndy, st.nd2)
    out = (np.empty(calls, dtype=np.int64), np.empty(calls), np.empty(calls))
    ref = (np.empty(calls, dtype=np.int64), np.empty(calls), np.empty(calls))
    reference(g, hole, st.gid, st.x, st.y, st.nl, st.nn, *bufs, order, *ref)
    codes = np.zeros(6, dtype=np.int64)
    runs = {
        "propose_ns": lambda: _propose(g, hole, st.gid, st.x, st.y, st.nl, st.nn, *bufs,
                                       order, codes),
        "lanes_ns": lambda: lanes(g, hole, st.x, st.y, st.nl, st.nn, order, *out),
    }
    runs["propose_ns"]()  # compile or load before the rounds
    runs["lanes_ns"]()
    check("the Numba kernel", calls, order, out, ref)
    K = st.nl.shape[1]
    vbufs = (np.empty(K * W), np.empty(K * W), np.empty(K * W), np.empty(K * W, dtype=np.int64),
             np.empty(K, dtype=np.int64))
    runs["vec_ns"] = lambda: lanes_vec(g, hole, st.x, st.y, st.nl, st.nn, order, *out, *vbufs)
    for a in out:
        a.fill(0)
    runs["vec_ns"]()
    check("the Numba kernel in vectors", calls, order, out, ref)
    with tempfile.TemporaryDirectory() as tmp:
        funcs, compiler = c_lanes(tmp)
        for key, f in (funcs or {}).items():
            geo = np.array([getattr(g, k) for k in GEO])
            ptr = ctypes.c_void_p
            assert st.nl.dtype == np.int32 and st.nn.dtype == np.int32
            assert st.nl.flags.c_contiguous and order.dtype == np.int64
            c_args = (ptr(geo.ctypes.data), ctypes.c_long(hole), ptr(st.x.ctypes.data),
                      ptr(st.y.ctypes.data), ptr(st.nl.ctypes.data),
                      ctypes.c_long(st.nl.shape[1]), ptr(st.nn.ctypes.data),
                      ptr(order.ctypes.data), ctypes.c_long(calls),
                      *(ptr(a.ctypes.data) for a in out))
            for a in out:
                a.fill(0)
            runs[key] = lambda f=f, c_args=c_args, geo=geo: f(*c_args)
            runs[key]()
            check(key, calls, order, out, ref)
        # the full kernel on a copy whose avalanches go on (as in bench_parts.py):
        # the rest of an attempt is its time less the proposal's
        full = b.clone(seed=2, lanes=False)
        full.geometry = g_full
        full.run(1)  # the cut avalanche goes on to its clog
        batched = full.clone(seed=3, lanes=True)
        times = {k: [] for k in (*runs, "attempt_ns", "attempts_per_move",
                                 "batched_attempt_ns", "batched_attempts_per_move")}
        for _ in range(args.rounds):
            for k, run in runs.items():
                t = time.perf_counter()
                run()
                times[k].append((time.perf_counter() - t) * 1e9 / calls)
            for key, kernel in (("", full), ("batched_", batched)):
                t = time.perf_counter()
                o = kernel.run(args.avalanches)
                dt = (time.perf_counter() - t) * 1e9
                times[f"{key}attempt_ns"].append(dt / o.attempts.sum())
                times[f"{key}attempts_per_move"].append(o.attempts.sum() / o.moves.sum())
    res = {
        "scene": "N = 4000, Lx = 50, Ly = 200, R = 1, delta = 0.1, eps = 1e-6, seed 1",
        "flowing_grains": int(len(active)),
        "grains_timed": calls,
        "lanes": W,
        "c_compiler": compiler,
        "c_flags": " ".join(FLAGS),
        "mean_list_length": float(st.nn[order].mean()),
        "mean_longest_list_of_a_batch": float(st.nn[order].reshape(-1, W).max(axis=1).mean()),
        "rounds": args.rounds,
    }
    medians(times, res)
    print(f"{calls} grains of {len(active)} scheduled; every lane equal to moves.propose; "
          f"lists of {res['mean_list_length']:.2f} entries, the longest of a batch of {W} "
          f"{res['mean_longest_list_of_a_batch']:.2f}")
    labels = {"propose_ns": "one at a time (moves.propose)",
              "lanes_ns": f"in lanes of {W}, Numba",
              "vec_ns": f"in lanes of {W}, Numba, vec8 (the kernels' lanes)",
              "c_lanes_ns": f"in lanes of {W}, C",
              "c_avx512_ns": f"in lanes of {W}, C, AVX-512"}
    for k, label in labels.items():
        if k in res:
            lo, hi = res[k.replace("_ns", "") + "_range"]
            print(f"{label:32s}{res[k]:7.1f} ns a grain (rounds {lo:.1f} to {hi:.1f}), "
                  f"{res['propose_ns'] / res[k]:.2f} times faster than one at a time")
    apm = res["attempts_per_move"]
    res["rest_of_attempt_ns"] = res["attempt_ns"] - res["propose_ns"]
    best = min(res[k] for k in labels if k in res)
    res["bound_move_ns"] = apm * (best + res["rest_of_attempt_ns"])
    res["move_ns"] = apm * res["attempt_ns"]
    res["batched_move_ns"] = res["batched_attempts_per_move"] * res["batched_attempt_ns"]
    print(f"full kernel, one at a time (Bin(lanes=False)): {res['attempt_ns']:.1f} ns an "
          f"attempt, {apm:.3f} attempts a move, {res['move_ns']:.1f} ns a move; the rest of an "
          f"attempt (the attempt less its proposal) {res['rest_of_attempt_ns']:.1f} ns")
    print(f"a move with the fastest proposal above and the same rest, nothing added for "
          f"the batches: {res['bound_move_ns']:.1f} ns")
    print(f"full kernel in batches of {W} (the default): {res['batched_attempt_ns']:.1f} ns an "
          f"attempt, {res['batched_move_ns']:.1f} ns a move")
    if funcs is None:
        print(f"C: not run ({compiler})")
    if args.json:
        write_json(res, args.json)


if __name__ == "__main__":
    main()
