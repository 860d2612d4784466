"""Two bins advanced in turn, one attempt each: do independent moves overlap?

Run on demand (not part of the tests)::

    python benchmarks/pair_probe.py [--avalanches 50] [--rounds 3]

A move of the avalanche loop waits on loads and on branches it cannot
predict (docs/performance.md, "Where the cycles go"), and the next attempt
of the same bin depends on what the last one wrote (its wake-ups fill the
key buckets the next pop reads). Two replicas share nothing: if one kernel
alternates between the attempts of two bins, the processor may overlap the
end of one bin's attempt with the start of the other's. This script
measures whether it does.

Builds two Fig. 4 bins (N = 4000, Lx = 50, R = 1, delta = 0.1, seeds 1 and
2), runs 200 avalanches of each, copies them, and then in each round runs
``--avalanches`` avalanches of both: once paired (one kernel call, the two
bins' attempts in turn; a bin whose avalanche clogged starts its next one
at once, so that the two flow together until the last) and once alone
(``Bin.run`` on each copy in turn). It prints the nanoseconds per move of
both ways, the share of the attempts made while both bins flowed, and
checks that the paired bins end exactly where the single ones do (the same
positions, bit for bit: the pairing changes the order of work, not the
dynamics).
"""

import argparse
import copy
import statistics
import time

import numpy as np

from mpigran import Bin
from mpigran.config import kernel
from mpigran.kernels.borrow import borrow
from mpigran.kernels.dynamics import (
    apply_move,
    begin_avalanche,
    listed,
    record_first_move,
    take_out,
    trigger,
)
from mpigran.kernels.grid import placed
from mpigran.kernels.lists import FULL
from mpigran.kernels.moves import propose
from mpigran.kernels.schedule import bucket_pop, start_step
from mpigran.kernels.state import (
    C_ATTEMPTS,
    C_HEAP,
    C_HOLE,
    C_INSTEP,
    C_MOVES,
    C_NEXT,
    C_STEPS,
    C_TRACK,
    F_KCUR,
    FALL,
    OUT,
)


@kernel
def run_pair(sa, ga, ra, sb, gb, rb, n_avalanches):
    """``n_avalanches`` avalanches of each of two bins, one attempt of each
    in turn; returns the moves made by both, their attempts, and the turns
    taken while both bins flowed (two attempts each).

    The attempt of ``dynamics.run_active`` is written out here once for each
    bin, on views borrowed once before the loop, on purpose: the same
    attempt as an inlined function of the borrowed arrays ran 2.5 times
    slower even for one bin (reference counting at each inlined call), which
    would measure that and not the pairing.
    """
    # borrowed views, as in dynamics.run_active: no reference counting in the loop
    rba = borrow(ra)
    ctra = borrow(sa.ctr)
    ska = borrow(sa.sk)
    sia = borrow(sa.si)
    heada = borrow(sa.head)
    fla = borrow(sa.fl)
    gida = borrow(sa.gid)
    xa = borrow(sa.x)
    ya = borrow(sa.y)
    moveda = borrow(sa.moved)
    tfa = borrow(sa.tf)
    tia = borrow(sa.ti)
    nbia = borrow(sa.nbi)
    ndxa = borrow(sa.ndx)
    ndya = borrow(sa.ndy)
    nd2a = borrow(sa.nd2)
    nla = borrow(sa.nl)
    nna = borrow(sa.nn)
    npatha = borrow(sa.npath)
    rbb = borrow(rb)
    ctrb = borrow(sb.ctr)
    skb = borrow(sb.sk)
    sib = borrow(sb.si)
    headb = borrow(sb.head)
    flb = borrow(sb.fl)
    gidb = borrow(sb.gid)
    xb = borrow(sb.x)
    yb = borrow(sb.y)
    movedb = borrow(sb.moved)
    tfb = borrow(sb.tf)
    tib = borrow(sb.ti)
    nbib = borrow(sb.nbi)
    ndxb = borrow(sb.ndx)
    ndyb = borrow(sb.ndy)
    nd2b = borrow(sb.nd2)
    nlb = borrow(sb.nl)
    nnb = borrow(sb.nn)
    npathb = borrow(sb.npath)
    moves = 0
    attempts = 0
    both = 0
    donea = 0
    doneb = 0
    fa = False
    fb = False
    ma = 0
    mb = 0
    if n_avalanches > 0:
        begin_avalanche(sa)
        trigger(sa, ga, ra)
        begin_avalanche(sb)
        trigger(sb, gb, rb)
        fa = True
        fb = True
    # a bin whose avalanche clogged starts its next one at once, so that the
    # two flow together until the last avalanches
    while fa or fb:
        both += fa and fb
        wa = fa
        wb = fb
        if fa:
            if ctra[C_INSTEP] == 0 or ctra[C_HEAP] == 0:
                if ctra[C_INSTEP] != 0:
                    ctra[C_INSTEP] = 0
                    if ctra[C_MOVES] > ma:
                        ctra[C_STEPS] += 1
                if ctra[C_NEXT] == 0:
                    fa = False
                else:
                    start_step(rba, ska, sia, heada, ctra, fla)
                    ma = ctra[C_MOVES]
        if fa:
            ka, na = bucket_pop(ska, sia, heada, ctra)
            fla[F_KCUR] = ka
            ctra[C_ATTEMPTS] += 1
            code, xn, yn, cnt, hit = propose(ga, ctra[C_HOLE], gida, xa, ya, nla,
                                             nna, nbia, ndxa, ndya, nd2a, na,
                                             xa[na], ya[na], False)
            if code >= FALL:
                if code == OUT:
                    if ctra[C_TRACK] != 0:
                        record_first_move(tfa, tia, ctra, xa, ya, na)
                    take_out(sa, ga, ra, na)
                else:
                    status = apply_move(ga, rba, gida, xa, ya, moveda, ska,
                                        sia, heada, tfa, tia, ctra, fla, nla,
                                        nna, npatha, nbia, ndxa, ndya, nd2a,
                                        na, xn, yn, cnt)
                    if status == FULL:
                        listed(ga, na, status)
                    if status != 0:
                        placed(ga, gida, xa, ya, na, status)
                ctra[C_MOVES] += 1
        if fb:
            if ctrb[C_INSTEP] == 0 or ctrb[C_HEAP] == 0:
                if ctrb[C_INSTEP] != 0:
                    ctrb[C_INSTEP] = 0
                    if ctrb[C_MOVES] > mb:
                        ctrb[C_STEPS] += 1
                if ctrb[C_NEXT] == 0:
                    fb = False
                else:
                    start_step(rbb, skb, sib, headb, ctrb, flb)
                    mb = ctrb[C_MOVES]
        if fb:
            kb, nb = bucket_pop(skb, sib, headb, ctrb)
            flb[F_KCUR] = kb
            ctrb[C_ATTEMPTS] += 1
            code, xn, yn, cnt, hit = propose(gb, ctrb[C_HOLE], gidb, xb, yb, nlb,
                                             nnb, nbib, ndxb, ndyb, nd2b, nb,
                                             xb[nb], yb[nb], False)
            if code >= FALL:
                if code == OUT:
                    if ctrb[C_TRACK] != 0:
                        record_first_move(tfb, tib, ctrb, xb, yb, nb)
                    take_out(sb, gb, rb, nb)
                else:
                    status = apply_move(gb, rbb, gidb, xb, yb, movedb, skb,
                                        sib, headb, tfb, tib, ctrb, flb, nlb,
                                        nnb, npathb, nbib, ndxb, ndyb, nd2b,
                                        nb, xn, yn, cnt)
                    if status == FULL:
                        listed(gb, nb, status)
                    if status != 0:
                        placed(gb, gidb, xb, yb, nb, status)
                ctrb[C_MOVES] += 1
        if wa and not fa:
            moves += ctra[C_MOVES]
            attempts += ctra[C_ATTEMPTS]
            donea += 1
            if donea < n_avalanches:
                begin_avalanche(sa)
                trigger(sa, ga, ra)
                fa = True
                ma = 0
        if wb and not fb:
            moves += ctrb[C_MOVES]
            attempts += ctrb[C_ATTEMPTS]
            doneb += 1
            if doneb < n_avalanches:
                begin_avalanche(sb)
                trigger(sb, gb, rb)
                fb = True
                mb = 0
    return moves, attempts, both


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--avalanches", type=int, default=50)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args(argv)
    scene = dict(N=4000, Lx=50.0, Ly=200.0, R=1.0, delta=0.1, eps=1e-6)
    pair = [Bin(**scene, seed=s).deposit_pile() for s in (1, 2)]
    for b in pair:
        b.run(200)
    alone = [copy.deepcopy(b) for b in pair]
    # compile both ways on throw-away copies
    warm = [copy.deepcopy(b) for b in pair]
    run_pair(warm[0].state_arrays, warm[0].geometry, warm[0].rng, warm[1].state_arrays,
             warm[1].geometry, warm[1].rng, 1)
    ns_pair, ns_alone, paired = [], [], []
    for _ in range(args.rounds):
        a, b = pair
        t = time.perf_counter()
        mv, att, both = run_pair(a.state_arrays, a.geometry, a.rng, b.state_arrays,
                                 b.geometry, b.rng, args.avalanches)
        ns_pair.append((time.perf_counter() - t) * 1e9 / mv)
        paired.append(2 * both / att)
        t = time.perf_counter()
        mv = sum(int(c.run(args.avalanches).moves.sum()) for c in alone)
        ns_alone.append((time.perf_counter() - t) * 1e9 / mv)
        print(f"paired {ns_pair[-1]:.1f}  alone {ns_alone[-1]:.1f} ns/move  (attempts made "
              f"while both bins flowed: {paired[-1]:.3f})")
    same = all(np.array_equal(p_.state_arrays.x, a_.state_arrays.x)
               and np.array_equal(p_.state_arrays.y, a_.state_arrays.y)
               for p_, a_ in zip(pair, alone, strict=True))
    print(f"medians: paired {statistics.median(ns_pair):.1f}, alone "
          f"{statistics.median(ns_alone):.1f} ns/move; ratio alone/paired "
          f"{statistics.median(ns_alone) / statistics.median(ns_pair):.3f}; "
          f"same positions: {same}")


if __name__ == "__main__":
    main()
