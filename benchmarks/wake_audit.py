"""How many move attempts a finer wake-up rule could save.

Run on demand (not part of the tests; pure Python, seconds to a minute)::

    python benchmarks/wake_audit.py [--N 300 --Lx 15 --avalanches 6]

A move wakes every grain in contact with the mover's old or new place
(MODEL.md, "Time and the avalanche"). Some of those grains cannot have
changed their outcome: a grain resting on the floor; a grain with a support
on each side, if the mover was not one of its lower contacts; a blocked grain
(one support, its roll running into a contact), if the mover was neither its
pivot nor its blocker and does not touch it after the move. This script runs
the kernels uncompiled (``NUMBA_DISABLE_JIT=1``), records for every attempt
its outcome and for every stable grain whether each wake-up since its last
attempt was of that kind, and counts the attempts of grains that were woken
only by such moves: the attempts that rule would remove. Each of them is
checked to end as its grain's previous attempt did (the rule would be exact).
"""

import argparse
import collections
import os

os.environ["NUMBA_DISABLE_JIT"] = "1"

import numpy as np  # noqa: E402

from mpigran import Bin  # noqa: E402
from mpigran.bin import OUTCOMES  # noqa: E402
from mpigran.kernels import dynamics, moves, state  # noqa: E402

STABLE = (state.FLOOR, state.SUPPORTED, state.BLOCKED)


class Audit:
    """Wraps the kernels' ``propose``, ``apply_move``, ``wake`` and ``take_out``."""

    def __init__(self, g):
        self.g = g
        self.codes = collections.Counter()
        self.avoidable = collections.Counter()
        self.last = {}  # grain -> (outcome, the grains it rests on) of its last attempt
        self.only_harmless = {}  # grain -> every wake since its last attempt was harmless
        self.mover = -1
        self.move = None  # the neighbour buffer and displacement of the current move
        self.propose = dynamics.propose
        self.apply_move = dynamics.apply_move
        self.wake = dynamics.wake
        self.take_out = dynamics.take_out

    def install(self):
        dynamics.propose = self._propose
        dynamics.apply_move = self._apply_move
        dynamics.wake = self._wake
        dynamics.take_out = self._take_out

    def _rests_on(self, nbi, ndx, ndy, nd2, cnt, code):
        """The pivot and the blocker of a blocked grain (empty for the others)."""
        if code != state.BLOCKED:
            return ()
        iL, iR, below = moves.supports(self.g, ndx, ndy, nd2, cnt)
        if iL < 0 and iR < 0:
            return (nbi[below],)
        it, s = (iL, -1.0) if iL >= 0 else (iR, 1.0)
        ux, uy = -ndx[it], -ndy[it]
        for i in range(cnt):
            if i != it and nd2[i] <= self.g.contact2 and s * (ndx[i] * uy - ndy[i] * ux) < 0:
                return (nbi[it], nbi[i])
        raise AssertionError("a blocked grain without a blocker")

    def _propose(self, g, hole, gid, x, y, nl, nn, nbi, ndx, ndy, nd2, n, px, py,
                 unlimited):
        out = self.propose(g, hole, gid, x, y, nl, nn, nbi, ndx, ndy, nd2, n, px, py,
                           unlimited)
        if unlimited:
            return out
        code = out[0]
        self.codes[code] += 1
        if n in self.last and self.only_harmless.get(n, False):
            if code != self.last[n][0]:
                raise AssertionError(f"grain {n} changed its outcome after harmless wake-ups")
            self.avoidable[code] += 1
        if code in STABLE:
            self.last[n] = (code, self._rests_on(nbi, ndx, ndy, nd2, out[3], code))
            self.only_harmless[n] = True
        else:
            self.last.pop(n, None)
            self.only_harmless.pop(n, None)
        self.mover = n
        return out

    def _apply_move(self, g, rng, gid, x, y, moved, sk, si, head, tf, ti, ctr, fl,
                    nl, nn, npath, nbi, ndx, ndy, nd2, n, xn, yn, cnt):
        self.move = (nbi[:cnt].copy(), ndx[:cnt].copy(), ndy[:cnt].copy(), nd2[:cnt].copy(),
                     xn - x[n], yn - y[n])
        return self.apply_move(g, rng, gid, x, y, moved, sk, si, head, tf, ti, ctr, fl,
                               nl, nn, npath, nbi, ndx, ndy, nd2, n, xn, yn, cnt)

    def _harmless(self, m):
        """True if the current move cannot change grain ``m``'s outcome."""
        if m not in self.last or self.move is None:
            return False
        nbi, ndx, ndy, nd2, ddx, ddy = self.move
        hits = np.flatnonzero(nbi == m)
        if len(hits) == 0:
            return False
        i = hits[0]
        c2 = self.g.contact2
        before = nd2[i] <= c2  # m touched the mover's old place
        ex, ey = ndx[i] - ddx, ndy[i] - ddy
        after = ex * ex + ey * ey <= c2  # m touches its new place
        code, rests_on = self.last[m]
        if code == state.FLOOR:
            return True
        if code == state.SUPPORTED:
            return not (before and ndy[i] > 0.0)  # the mover was not below m
        return self.mover not in rests_on and not after

    def _wake(self, rng, sk, si, head, ctr, fl, m):
        if not self._harmless(m):
            self.only_harmless[m] = False
        return self.wake(rng, sk, si, head, ctr, fl, m)

    def _take_out(self, st, g, rng, n):
        self.move = None  # its wake-ups are all counted as needed
        self.last.pop(n, None)
        self.only_harmless.pop(n, None)
        return self.take_out(st, g, rng, n)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--N", type=int, default=300)
    p.add_argument("--Lx", type=float, default=15.0)
    p.add_argument("--R", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--transient", type=int, default=3)
    p.add_argument("--avalanches", type=int, default=6)
    args = p.parse_args(argv)
    # one grain at a time: the path whose propose and apply_move the audit
    # wraps (the batches make the same trajectory, tests/test_batch.py)
    b = Bin(N=args.N, Lx=args.Lx, R=args.R, delta=0.1, eps=1e-6, seed=args.seed,
            lanes=False)
    audit = Audit(b.geometry)
    audit.install()
    b.deposit_pile()
    b.run(args.transient)
    audit.codes.clear()
    audit.avoidable.clear()
    out = b.run(args.avalanches)
    att = int(out.attempts.sum())
    print(f"N = {args.N}, Lx = {args.Lx:g}, R = {args.R:g}, seed {args.seed}: "
          f"{args.avalanches} avalanches after {args.transient}, {int(out.moves.sum())} moves, "
          f"{att} attempts")
    print("outcomes of the attempts: "
          + ", ".join(f"{OUTCOMES[k]} {v}" for k, v in sorted(audit.codes.items())))
    n_av = sum(audit.avoidable.values())
    print("attempts the finer rule would remove: "
          + ", ".join(f"{OUTCOMES[k]} {v}" for k, v in sorted(audit.avoidable.items()))
          + f"; {n_av} in all, {100 * n_av / att:.1f} % of the attempts")


if __name__ == "__main__":
    main()
