"""What neighbour (Verlet) lists would save over the cell scan.

Run on demand (not part of the tests; a few minutes)::

    python benchmarks/neighbour_lists.py [--avalanches 3] [--json FILE]

Every attempt of the kernels scans the box of cells around the grain
(``grid.scan``: 16.5 cells for 3.7 grains within reach at the defaults). The
textbook alternative keeps for every grain a list of the grains within
``reach + skin`` and scans that list; a grain's list is rebuilt (a cell scan
of radius ``reach + skin``, the grain taken out of its old neighbours' lists
and put into its new ones') once the path it moved since its last rebuild
exceeds ``skin / 2``. Then no grain within reach of another can be missing
from its list: a pair left out was farther apart than ``reach + skin`` at the
later of the two rebuilds, and since then each moved less than ``skin / 2``.

This script measures what that cost depends on, on the Fig. 4 scene after a
transient: it runs full sweeps from Python, one compiled ``dynamics.visit``
per grain (the same dynamics in distribution as the active set), keeps the
lists of several skins exactly as above (Python sets) and counts, per move,
the list entries read by the attempts, the rebuilds and their boxes of
cells. A grain that leaves through the hole and is redeposited is rebuilt.
Every 10th move it also checks, for every skin, that the list holds every
grain within ``reach`` (found by brute force).

It then turns the counts into instructions a move with the measured costs
of the cell scan (``docs/count_move.json``: 488.8 instructions a scan of
16.5 cells, so about 19 a cell and 175 of set-up) and a cost model
deliberately in the lists' favour: a list entry costs what a cell costs (no
extra indirect load, no periodic image), list edits cost nothing, and the
attempts per move stay 1.364 (``docs/count_move.json``).
"""

import argparse
import time

import numpy as np
from bench_parts import write_json

from mpigran import Bin
from mpigran.kernels import dynamics, state

SKINS = (0.1, 0.2, 0.4, 0.7, 1.0, 1.5)
#: measured by benchmarks/count_move.py (docs/count_move.json)
SCAN_INSTR = 488.8
ATTEMPTS_PER_MOVE = 1.364
INSTR_PER_MOVE = 1609.8
#: the cell loop of grid.scan: 19 instructions a cell (docs/performance.md)
PER_CELL = 19.0


def box_cells(reach, g):
    """Mean number of cells in the box a scan of ``reach`` reads (a point
    uniform in its cell): ``(2 reach / cx + 1) (2 reach / cy + 1)``."""
    return (2.0 * reach / g.cx + 1.0) * (2.0 * reach / g.cy + 1.0)


class Lists:
    """Symmetric neighbour lists of one skin, rebuilt on a path criterion."""

    def __init__(self, skin, reach, x, y, Lx):
        self.skin = skin
        self.rl = reach + skin
        self.Lx = Lx
        self.path = np.zeros(len(x))
        self.nb = [set() for _ in range(len(x))]
        for n in range(len(x)):
            self.nb[n] = self.within(n, x, y, self.rl)
        self.rebuilds = 0
        self.rebuild_entries = 0
        self.attempt_entries = 0

    def within(self, n, x, y, radius):
        dx = x - x[n]
        dx -= self.Lx * np.round(dx / self.Lx)
        d2 = dx * dx + (y - y[n]) ** 2
        found = np.flatnonzero(d2 <= radius * radius)
        return set(int(j) for j in found if j != n)

    def rebuild(self, n, x, y):
        for j in self.nb[n]:
            self.nb[j].discard(n)
        self.nb[n] = self.within(n, x, y, self.rl)
        for j in self.nb[n]:
            self.nb[j].add(n)
        self.path[n] = 0.0
        self.rebuilds += 1
        self.rebuild_entries += len(self.nb[n])

    def moved(self, n, d, teleported, x, y):
        self.path[n] += d
        if teleported or self.path[n] > 0.5 * self.skin:
            self.rebuild(n, x, y)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--avalanches", type=int, default=3)
    ap.add_argument("--transient", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", help="write the results to this file")
    a = ap.parse_args()

    t0 = time.time()
    b = Bin(N=4000, Lx=50.0, Ly=200.0, R=1.0, delta=0.1, eps=1e-6, seed=a.seed)
    b.deposit_pile()
    b.run(a.transient)
    st, g = b.state_arrays, b.geometry
    x, y = st.x, st.y
    lists = [Lists(s, g.reach, x, y, g.Lx) for s in SKINS]
    order = np.random.default_rng(a.seed + 1000)
    moves = attempts = checks = 0
    path = 0.0
    scanned_within = 0
    for _ in range(a.avalanches):
        dynamics.begin_avalanche(st)
        if st.ctr[state.C_NEXT] == 0:
            n = dynamics.trigger(st, g, b.rng)
            for L in lists:
                L.rebuild(n, x, y)
        wake_was = st.ctr[state.C_WAKE]
        st.ctr[state.C_WAKE] = 0  # a sweep keeps no active set (run_sweep)
        dynamics.clear_next(st.ctr)
        while True:
            n_moved = 0
            for n in order.permutation(g.N):
                attempts += 1
                for L in lists:
                    L.attempt_entries += len(L.nb[n])
                x0, y0, rho0 = x[n], y[n], st.ctr[state.C_RHO]
                if not dynamics.visit(st, g, b.rng, n):
                    continue
                n_moved += 1
                moves += 1
                out = st.ctr[state.C_RHO] != rho0
                dx = x[n] - x0
                dx -= g.Lx * np.round(dx / g.Lx)
                d = float(np.hypot(dx, y[n] - y0))
                if not out:
                    path += d
                for L in lists:
                    L.moved(n, d, out, x, y)
                if moves % 10 == 0:
                    checks += 1
                    near = lists[0].within(n, x, y, g.reach)
                    scanned_within += len(near)
                    for L in lists:
                        if not near <= L.nb[n]:
                            raise SystemExit(f"skin {L.skin}: grain {n} misses "
                                             f"{sorted(near - L.nb[n])}")
            dynamics.clear_next(st.ctr)
            if n_moved == 0:
                break
        st.ctr[state.C_WAKE] = wake_was

    cells_now = box_cells(g.reach, g)
    setup = SCAN_INSTR - PER_CELL * cells_now
    rows = []
    for L in lists:
        per_attempt = L.attempt_entries / attempts
        rebuilds = L.rebuilds / moves
        cells = box_cells(L.rl, g)
        scan_lists = ATTEMPTS_PER_MOVE * PER_CELL * per_attempt \
            + rebuilds * (setup + PER_CELL * cells)
        scan_cells = ATTEMPTS_PER_MOVE * SCAN_INSTR
        rows.append({
            "skin": L.skin, "list_radius": L.rl,
            "entries_per_attempt": per_attempt,
            "entries_per_rebuild": L.rebuild_entries / max(L.rebuilds, 1),
            "rebuilds_per_move": rebuilds, "cells_per_rebuild": cells,
            "scan_instr_per_move_lists": scan_lists,
            "scan_instr_per_move_cells": scan_cells,
            "instr_per_move_estimate": INSTR_PER_MOVE - scan_cells + scan_lists,
        })
    res = {"scene": "N=4000 Lx=50 Ly=200 R=1 delta=0.1 eps=1e-6", "seed": a.seed,
           "transient": a.transient, "avalanches": a.avalanches, "moves": moves,
           "attempts_sweep": attempts, "path_per_move": path / moves,
           "within_reach_per_move": scanned_within / max(checks, 1),
           "checks": checks, "cells_per_scan": cells_now, "scan_setup_instr": setup,
           "seconds": time.time() - t0, "skins": rows}
    print(f"{moves} moves, mean path {res['path_per_move']:.4f} a move (delta "
          f"{g.delta}), {res['within_reach_per_move']:.2f} grains within reach "
          f"{g.reach:.4f}; {checks} checks of the lists passed")
    print("skin  radius  entries/attempt  rebuilds/move  cells/rebuild  "
          "scan instr/move (cells -> lists)  instr/move")
    for r in rows:
        print(f"{r['skin']:4.1f}  {r['list_radius']:6.3f}  {r['entries_per_attempt']:15.2f}  "
              f"{r['rebuilds_per_move']:13.3f}  {r['cells_per_rebuild']:13.1f}  "
              f"{r['scan_instr_per_move_cells']:8.0f} -> {r['scan_instr_per_move_lists']:6.0f}"
              f"{'':18}  {r['instr_per_move_estimate']:.0f}")
    print(f"({res['seconds']:.0f} s)")
    if a.json:
        write_json(res, a.json)


if __name__ == "__main__":
    main()
