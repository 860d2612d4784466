"""Moves applied to the bin: deposition, the trigger, and the avalanche loop.

Everything here changes the bin in place and costs what the avalanche costs:
a move touches only the cells around the grain, and a time step visits only
the grains that can move (``schedule``). ``run_sweep`` visits every grain in
every step, as the paper does; it is kept as the reference for tests and
benchmarks.

The functions of the innermost loop take the bin's arrays one by one; the
outer ones take the ``BinState`` tuple ``st`` and unpack it once.
"""

import math

import numpy as np

from ..config import hot_kernel, kernel
from . import vec8 as v8
from .borrow import borrow
from .checks import check_all
from .grid import cell_x, cell_y, insert, min_image, placed, refile, remove, wrap
from .lanes import propose_lanes, vmin_image
from .lists import FULL, build_lists, list_drop, list_scan, rebuild
from .moves import drop, in_hole, propose
from .schedule import add_next, bucket_pop, bucket_push, start_step, wake
from .state import (
    C_ATTEMPTS,
    C_AV,
    C_BUCKET,
    C_DEBUG,
    C_DEPOSIT_RHO,
    C_HEAP,
    C_HOLE,
    C_INSTEP,
    C_MARK,
    C_MOVES,
    C_NBUCKET,
    C_NEXT,
    C_NOUT,
    C_RHO,
    C_STEP,
    C_STEPS,
    C_TOUCHED,
    C_TRACK,
    C_WAKE,
    F_CUT,
    F_KCUR,
    F_KPUSH,
    F_REDO,
    FALL,
    LANES,
    OUT,
    ROLL,
    T_FIRST,
    T_OUT,
    T_TOUCHED,
    T_WIND,
    uintp,
)

#: What ``run_active`` and ``run_sweep`` return: the flow clogged; it was
#: cut off by ``max_rho`` or ``max_steps`` (censored); it was halted through
#: the ``halt`` array at a step's start (the bin then holds an avalanche in
#: progress that no call continues: a signal ends the run).
CLOGGED = 0
CENSORED = 1
HALTED = 2

#: The schemes of a time step (the ``scheme`` of ``open_hole`` and
#: ``avalanche``): the active set with the moves of 8 grains proposed at once
#: (``run_active``); every grain in every step (``run_sweep``, the paper's);
#: the active set with each move proposed alone (``run_single``). The first
#: and the last make the same trajectory bit for bit.
ACTIVE = 0
SWEEP = 1
SINGLE = 2

#: deposition gives up after this many moves of one grain (never reached by
#: a valid bin: every move lowers the grain)
MAX_DEPOSIT_MOVES = 100000
#: releases of one grain that may all end in the hole before deposition gives
#: up: a surface that funnels every release into the hole (a shallow pile
#: whose floor beside the hole is covered by slopes down to it) would loop
#: for ever
MAX_DEPOSIT_DROPS = 1000000


@kernel
def deposit(st, g, rng, n):
    """Deposit grain ``n`` (not in the grid) by ballistic deposition (BDRM).

    The grain is released above everything at a uniformly random ``x``,
    falls to its first contact and rolls down the surface (moves with
    unlimited ``delta``, everything else frozen) until it is stable. A grain
    that reaches the floor inside an open hole leaves the bin: it is counted
    in the avalanche's outflow and released again.
    """
    hole = st.ctr[C_HOLE]
    gid = st.gid
    drops = 0
    while True:
        drops += 1
        if drops > MAX_DEPOSIT_DROPS:
            raise RuntimeError("deposit-funnel", n, MAX_DEPOSIT_DROPS)
        px = rng.random() * g.Lx
        py, hit = drop(g, hole, gid, st.x, st.y, n, px, math.inf)
        code = OUT if hit == -2 else FALL
        moves = 0
        while code == FALL or code == ROLL:
            code, xn, yn, cnt, hit = propose(g, hole, gid, st.x, st.y, st.nl, st.nn, st.nbi,
                                             st.ndx, st.ndy, st.nd2, n, px, py, True)
            if code == FALL or code == ROLL:
                px = wrap(xn, g.Lx)
                py = yn
                moves += 1
                if moves > MAX_DEPOSIT_MOVES:
                    raise RuntimeError("deposit-stuck", n, px, py)
        if code == OUT:
            if hole == 0:
                raise RuntimeError("deposit-out-closed", n, px, py)
            st.ctr[C_RHO] += 1
            st.ctr[C_DEPOSIT_RHO] += 1
            continue
        st.x[n] = px
        st.y[n] = py
        insert(g, gid, st.x, st.y, n)
        return


@hot_kernel
def wake_contacts(st, g, rng, n):
    """Wake every grain in contact with the place where grain ``n`` is now
    (found in its list, as a move finds them)."""
    cnt = list_scan(g, st.nl, st.nn, st.x, st.y, st.nbi, st.ndx, st.ndy, st.nd2, n, st.x[n],
                    st.y[n], g.contact2)
    for i in range(cnt):
        wake(rng, st.sk, st.si, st.head, st.ctr, st.fl, st.nbi[i])


@kernel
def relist(st, g, n):
    """Rebuild grain ``n``'s neighbour list, raising if a list is full."""
    status = rebuild(g, st.gid, st.x, st.y, st.nl, st.nn, st.npath, st.nbi, st.ndx,
                     st.ndy, st.nd2, n)
    if status != 0:
        listed(g, n, status)


@kernel
def listed(g, n, status):
    """Raise the error of a ``rebuild`` of grain ``n`` that returned ``status``."""
    raise RuntimeError("list-full", n, g.list_cap, g.list_reach)


@kernel
def take_out(st, g, rng, n):
    """Grain ``n`` leaves the bin: count it, wake the grains it touched,
    redeposit it (the avalanche frozen meanwhile) and wake its new contacts.
    """
    wake_contacts(st, g, rng, n)
    list_drop(st.nl, st.nn, n)
    remove(g, st.gid, st.x, st.y, n)
    av = st.ctr[C_AV]
    if st.ti[T_OUT, n] != av:
        st.ti[T_OUT, n] = av
        st.ctr[C_NOUT] += 1
    st.ctr[C_RHO] += 1
    if st.ctr[C_MARK] != 0:
        st.moved[n] = 1
    deposit(st, g, rng, n)
    relist(st, g, n)
    wake_contacts(st, g, rng, n)


@hot_kernel
def record_first_move(tf, ti, ctr, x, y, n):
    """Keep grain ``n``'s position at its first move of this avalanche."""
    av = ctr[C_AV]
    if ti[T_FIRST, n] != av:
        ti[T_FIRST, n] = av
        tf[0, n] = x[n]
        tf[1, n] = y[n]
        ti[T_WIND, n] = 0
        ti[T_TOUCHED, ctr[C_TOUCHED]] = n
        ctr[C_TOUCHED] += 1


@hot_kernel(inline=True)
def relocate(g, gid, x, y, moved, tf, ti, ctr, n, xn, yn):
    """Put grain ``n`` at ``(xn, yn)``: its position, its first-move record,
    its cell (the grid changes only if the grain changes its cell,
    ``grid.refile``). The first part of ``apply_move``.

    Returns
    -------
    (int, float, float)
        The status of ``grid.refile`` (0: done) and the displacement.
    """
    if ctr[C_TRACK] != 0:
        record_first_move(tf, ti, ctr, x, y, n)
    u = uintp(n)
    if ctr[C_MARK] != 0:
        moved[u] = 1
    xo = x[u]
    ddx = xn - xo
    ddy = yn - y[u]
    ixo = cell_x(g, xo)
    iyo = cell_y(g, y[u])
    xw = wrap(xn, g.Lx)
    x[u] = xw
    y[u] = yn
    if ctr[C_TRACK] != 0:
        # a crossing of the seam: wrap shifted the new x by a whole Lx
        s = xn - xw
        ti[T_WIND, n] += np.int64(s > 0.5 * g.Lx) - np.int64(s < -0.5 * g.Lx)
    return refile(g, gid, x, y, n, ixo, iyo), ddx, ddy


@hot_kernel(inline=True)
def settle(g, gid, x, y, si, ctr, nl, nn, npath, nbi, ndx, ndy, nd2, n, ddx, ddy):
    """The last part of ``apply_move``, after the wake-ups: the mover on the
    next step's list, its path, its list rebuilt once the path exceeds half
    the skin (``lists``). Returns 0 or ``lists.FULL``."""
    add_next(si, ctr, n)
    u = uintp(n)
    path = npath[u] + abs(ddx) + abs(ddy)
    npath[u] = path
    if path > g.half_skin:
        return rebuild(g, gid, x, y, nl, nn, npath, nbi, ndx, ndy, nd2, n)
    return 0


@hot_kernel(inline=True)
def apply_move(g, rng, gid, x, y, moved, sk, si, head, tf, ti, ctr, fl,
               nl, nn, npath, nbi, ndx, ndy, nd2, n, xn, yn, cnt):
    """Carry out the fall or roll of grain ``n`` to ``(xn, yn)``.

    Wakes every grain within contact distance of the old or the new
    position; all of them are among the ``cnt`` neighbours the proposal
    left in the buffer, since a move is at most ``delta`` long
    (``relocate``, the wake-ups, ``settle``).

    Returns
    -------
    int
        The status of ``grid.refile`` at the new position, or
        ``lists.FULL`` (0: done).
    """
    status, ddx, ddy = relocate(g, gid, x, y, moved, tf, ti, ctr, n, xn, yn)
    if status != 0:
        return status
    c2 = g.contact2
    for i in range(cnt):
        ex = ndx[i] - ddx
        ey = ndy[i] - ddy
        if (nd2[i] <= c2) | (ex * ex + ey * ey <= c2):
            wake(rng, sk, si, head, ctr, fl, nbi[i])
    return settle(g, gid, x, y, si, ctr, nl, nn, npath, nbi, ndx, ndy, nd2, n, ddx, ddy)


@hot_kernel(inline=True)
def touched(ldx, ldy, ld2, lok, kmax, bx, by, xe, ye, c2):
    """Which list entries each lane's move would wake: lane ``j`` of the
    result has bit ``k`` set if its ``k``-th neighbour (``lanes`` layout)
    lies within reach and within contact distance ``sqrt(c2)`` of the
    lane's place ``(bx, by)`` or of its end point ``(xe, ye)``: the test of
    ``apply_move``, the same operations on the same numbers. ``kmax``, the
    longest list of the batch, is at most ``g.list_cap``, which is below 64
    in every geometry ``state.make_geometry`` accepts (at most 45, at
    ``delta = pi r`` and ``eps`` just below ``r / 10``)."""
    ddx = xe - bx
    ddy = ye - by
    bits = v8.isplat(0)
    for k in range(kmax):
        ex = v8.vload(ldx, k * LANES) - ddx
        ey = v8.vload(ldy, k * LANES) - ddy
        w = lok[k] & (v8.le(v8.vload(ld2, k * LANES), c2) | v8.le(ex * ex + ey * ey, c2))
        bits = v8.sel(w, bits + v8.isplat(1 << k), bits)
    return bits


@kernel
def visit(st, g, rng, n):
    """Give grain ``n`` its chance to move; return True if it moved."""
    code, xn, yn, cnt, hit = propose(g, st.ctr[C_HOLE], st.gid, st.x, st.y, st.nl,
                                     st.nn, st.nbi, st.ndx, st.ndy, st.nd2, n, st.x[n],
                                     st.y[n], False)
    if code < FALL:
        return False
    if code == OUT:
        if st.ctr[C_TRACK] != 0:
            record_first_move(st.tf, st.ti, st.ctr, st.x, st.y, n)
        take_out(st, g, rng, n)
    else:
        status = apply_move(g, rng, st.gid, st.x, st.y, st.moved, st.sk, st.si,
                            st.head, st.tf, st.ti, st.ctr, st.fl, st.nl, st.nn, st.npath,
                            st.nbi, st.ndx, st.ndy, st.nd2, n, xn, yn, cnt)
        if status == FULL:
            listed(g, n, status)
        if status != 0:
            placed(g, st.gid, st.x, st.y, n, status)
    return True


@hot_kernel
def propose_alone(g, hole, gid, x, y, nl, nn, nbi, ndx, ndy, nd2, n):
    """``propose`` of a move of the avalanche, called (not inlined: the batch
    needs it for about one grain in a hundred)."""
    code, xn, yn, cnt, hit = propose(g, hole, gid, x, y, nl, nn, nbi, ndx, ndy, nd2, n, x[n],
                                     y[n], False)
    return code, xn, yn, cnt


@hot_kernel(inline=True)
def put_back(si, head, ctr, fl, bg, bk, j, nb):
    """Return the grains ``j`` to ``nb - 1`` of the batch to the step's key
    buckets (their keys kept), and the walk over the buckets to the bucket
    of the key just visited (every key still to come lies above it)."""
    for i in range(j, nb):
        bucket_push(si, head, ctr, bk[i], bg[i])
    ctr[C_BUCKET] = uintp(fl[F_KCUR] * ctr[C_NBUCKET])
    fl[F_CUT] += 1.0 if j < nb else 0.0


@hot_kernel(inline=True)
def near(bx, by, px, py, Lx, half, mhalf, reach2):
    """The lanes of the batch within reach of the point ``(px, py)``: the
    mask of those whose grain, at ``(bx, by)`` (``F8``), lies within
    ``sqrt(reach2)`` of it (minimum image, as ``lanes.propose_lanes``
    finds a lane's neighbours)."""
    dx = vmin_image(bx - v8.splat(px), Lx, half, mhalf)
    dy = by - v8.splat(py)
    return v8.le(dx * dx + dy * dy, reach2)


@kernel
def run_active(st, g, rng, halt):
    """Run time steps over the active set until one moves nothing.

    A step's grains are visited in the order of their keys, 8 at a time: the
    moves of the next 8 are proposed at once (``lanes.propose_lanes``), then
    carried out one by one in key order. A proposal is used only if no move
    before it in the batch had the grain within reach of its old or its new
    place (``near``, the distances of the batch's 8 grains in one vector);
    otherwise it is made again, the grain alone (``propose``). Which of a
    lane's neighbours its move would wake is found for all 8 lanes at once
    (``touched``), as bits that the move then walks through. A grain woken
    in the batch with a key below that of a grain still to come in it sends
    the rest of the batch back to the buckets, and so does a grain that
    leaves the bin (its redeposition changes the pile anywhere). The
    trajectory is that of ``run_single`` bit for bit.

    ``halt`` (uint8, one entry) is read at the start of every step: if it is
    not 0 the call returns at once (a signal, set by another thread while
    the kernel runs).

    Returns
    -------
    int
        ``CLOGGED``; ``CENSORED`` if the avalanche was cut off (``max_rho``
        or ``max_steps``) while grains could still move, its active set kept
        so that the next call continues the same flow; ``HALTED``.
    """
    debug = st.ctr[C_DEBUG] != 0
    # borrowed views: no reference counting in the loop (see borrow.py)
    rb = borrow(rng)
    ctr = borrow(st.ctr)
    sk = borrow(st.sk)
    si = borrow(st.si)
    head = borrow(st.head)
    fl = borrow(st.fl)
    gid = borrow(st.gid)
    x = borrow(st.x)
    y = borrow(st.y)
    moved = borrow(st.moved)
    tf = borrow(st.tf)
    ti = borrow(st.ti)
    nbi = borrow(st.nbi)
    ndx = borrow(st.ndx)
    ndy = borrow(st.ndy)
    nd2 = borrow(st.nd2)
    nl = borrow(st.nl)
    nn = borrow(st.nn)
    npath = borrow(st.npath)
    ldx = borrow(st.ldx)
    ldy = borrow(st.ldy)
    ld2 = borrow(st.ld2)
    lnb = borrow(st.lnb)
    lok = borrow(st.lok)
    bg = borrow(st.bg)
    bk = borrow(st.bk)
    Lx = v8.splat(g.Lx)
    half = v8.splat(0.5 * g.Lx)
    mhalf = v8.splat(-0.5 * g.Lx)
    # a margin on reach: a lane marked for nothing only costs a proposal
    reach2 = v8.splat(g.reach2 * (1.0 + 1e-9))
    c2 = v8.splat(g.contact2)
    while ctr[C_NEXT] > 0:
        if ctr[C_RHO] >= g.max_rho or ctr[C_STEPS] >= g.max_steps:
            return CENSORED
        if halt[0] != 0:
            return HALTED
        start_step(rb, sk, si, head, ctr, fl)
        moves_before = ctr[C_MOVES]
        hole = ctr[C_HOLE]
        while ctr[C_HEAP] > 0:
            # the batch: the next grains of the step in key order
            nb = min(LANES, ctr[C_HEAP])
            for j in range(nb):
                kj, n = bucket_pop(sk, si, head, ctr)
                bg[j] = n
                bk[j] = kj
            for j in range(nb, LANES):
                bg[j] = bg[0]  # a spare lane, not used
            batch = v8.iload(bg, 0)
            bx = v8.gather(x, batch)
            by = v8.gather(y, batch)
            code, xe, ye, kn = propose_lanes(g, hole, x, y, nl, nn, batch, ldx, ldy, ld2, lnb,
                                             lok)
            # the entries each lane's move would wake, as bits
            wbits = touched(ldx, ldy, ld2, lok, v8.ireduce_max(kn), bx, by, xe, ye, c2)
            fl[F_KPUSH] = math.inf
            dirty = 0
            j = 0
            while j < nb:
                n = bg[j]
                if fl[F_KPUSH] < bk[j]:
                    put_back(si, head, ctr, fl, bg, bk, j, nb)
                    break
                fl[F_KCUR] = bk[j]
                ctr[C_ATTEMPTS] += 1
                redo = (dirty >> j) & 1
                if redo:
                    fl[F_REDO] += 1.0
                    c, xn, yn, cnt = propose_alone(g, hole, gid, x, y, nl, nn, nbi, ndx, ndy,
                                                   nd2, n)
                else:
                    c = v8.lane(code, j)
                    xn = v8.lane(xe, j)
                    yn = v8.lane(ye, j)
                    cnt = 0
                j += 1
                if c < FALL:
                    continue
                if c == OUT:
                    if ctr[C_TRACK] != 0:
                        record_first_move(tf, ti, ctr, x, y, n)
                    take_out(st, g, rng, n)
                    put_back(si, head, ctr, fl, bg, bk, j, nb)
                    ctr[C_MOVES] += 1
                    if debug:
                        check_all(st, g, True)
                    break
                # the proposals this move may change: of the grains within
                # reach of its old place and of its new one
                dirty |= near(bx, by, x[uintp(n)], y[uintp(n)], Lx, half, mhalf, reach2)
                if redo:
                    status = apply_move(g, rb, gid, x, y, moved, sk, si, head, tf, ti, ctr,
                                        fl, nl, nn, npath, nbi, ndx, ndy, nd2, n, xn, yn, cnt)
                else:
                    status, ddx, ddy = relocate(g, gid, x, y, moved, tf, ti, ctr, n, xn, yn)
                    if status == 0:
                        # the grains this move touches, in the order of the list
                        w = v8.lane(wbits, j - 1)
                        while w != 0:
                            k = v8.lowest_bit(w)
                            wake(rb, sk, si, head, ctr, fl, lnb[uintp(k * LANES + j - 1)])
                            w &= w - 1
                        status = settle(g, gid, x, y, si, ctr, nl, nn, npath, nbi, ndx, ndy,
                                        nd2, n, ddx, ddy)
                if status == FULL:
                    listed(g, n, status)
                if status != 0:
                    placed(g, gid, x, y, n, status)
                dirty |= near(bx, by, x[uintp(n)], y[uintp(n)], Lx, half, mhalf, reach2)
                ctr[C_MOVES] += 1
                if debug:
                    check_all(st, g, True)
        ctr[C_INSTEP] = 0
        if ctr[C_MOVES] > moves_before:
            ctr[C_STEPS] += 1
    return CLOGGED


@kernel
def run_single(st, g, rng, halt):
    """``run_active`` with the move of each grain proposed alone (``propose``).

    The same dynamics as ``run_active``, bit for bit; kept as its reference
    for tests and benchmarks.

    ``halt`` (uint8, one entry) is read at the start of every step: if it is
    not 0 the call returns at once (a signal, set by another thread while
    the kernel runs).

    Returns
    -------
    int
        ``CLOGGED``; ``CENSORED`` if the avalanche was cut off (``max_rho``
        or ``max_steps``) while grains could still move, its active set kept
        so that the next call continues the same flow; ``HALTED``.
    """
    debug = st.ctr[C_DEBUG] != 0
    # borrowed views: no reference counting in the loop (see borrow.py)
    rb = borrow(rng)
    ctr = borrow(st.ctr)
    sk = borrow(st.sk)
    si = borrow(st.si)
    head = borrow(st.head)
    fl = borrow(st.fl)
    gid = borrow(st.gid)
    x = borrow(st.x)
    y = borrow(st.y)
    moved = borrow(st.moved)
    tf = borrow(st.tf)
    ti = borrow(st.ti)
    nbi = borrow(st.nbi)
    ndx = borrow(st.ndx)
    ndy = borrow(st.ndy)
    nd2 = borrow(st.nd2)
    nl = borrow(st.nl)
    nn = borrow(st.nn)
    npath = borrow(st.npath)
    while ctr[C_NEXT] > 0:
        if ctr[C_RHO] >= g.max_rho or ctr[C_STEPS] >= g.max_steps:
            return CENSORED
        if halt[0] != 0:
            return HALTED
        start_step(rb, sk, si, head, ctr, fl)
        moves_before = ctr[C_MOVES]
        hole = ctr[C_HOLE]
        while ctr[C_HEAP] > 0:
            kcur, n = bucket_pop(sk, si, head, ctr)
            fl[F_KCUR] = kcur
            ctr[C_ATTEMPTS] += 1
            code, xn, yn, cnt, hit = propose(g, hole, gid, x, y, nl, nn, nbi, ndx, ndy,
                                             nd2, n, x[n], y[n], False)
            if code < FALL:
                continue
            if code == OUT:
                if ctr[C_TRACK] != 0:
                    record_first_move(tf, ti, ctr, x, y, n)
                take_out(st, g, rng, n)
            else:
                status = apply_move(g, rb, gid, x, y, moved, sk, si, head, tf, ti, ctr,
                                    fl, nl, nn, npath, nbi, ndx, ndy, nd2, n, xn, yn, cnt)
                if status == FULL:
                    listed(g, n, status)
                if status != 0:
                    placed(g, gid, x, y, n, status)
            ctr[C_MOVES] += 1
            if debug:
                check_all(st, g, True)
        ctr[C_INSTEP] = 0
        if ctr[C_MOVES] > moves_before:
            ctr[C_STEPS] += 1
    return CLOGGED


@hot_kernel
def clear_next(ctr):
    """Empty the next-step list, marks included.

    A grain listed for the next step carries the mark ``C_STEP + 1``
    (``schedule.list_next``), and a marked grain is not listed again. The
    full sweep keeps no list but moves still list their grain, so it moves
    the step id on: every mark of this step goes stale, and a grain that
    has moved can be listed afresh when the sweep hands its flow on.
    """
    ctr[C_NEXT] = 0
    ctr[C_STEP] += 1


@kernel
def run_sweep(st, g, rng, halt):
    """Run full sweeps: every step visits all ``N`` grains in a random order.

    The paper's scheme, kept as the reference for ``run_active``; returns
    what ``run_active`` returns.
    """
    debug = st.ctr[C_DEBUG] != 0
    N = g.N
    perm = st.perm
    clear_next(st.ctr)  # the active set plays no part here
    wake_was = st.ctr[C_WAKE]
    st.ctr[C_WAKE] = 0
    code = CLOGGED
    while True:
        if st.ctr[C_RHO] >= g.max_rho or st.ctr[C_STEPS] >= g.max_steps:
            code = CENSORED
            break
        if halt[0] != 0:
            code = HALTED
            break
        # a fresh uniform order from the identity, so that the order is no
        # state of the bin (a restored bin continues exactly)
        for i in range(N):
            perm[i] = i
        for i in range(N - 1, 0, -1):
            j = rng.integers(0, i + 1)
            t = perm[i]
            perm[i] = perm[j]
            perm[j] = t
        n_moved = 0
        for i in range(N):
            st.ctr[C_ATTEMPTS] += 1
            if visit(st, g, rng, perm[i]):
                n_moved += 1
                if debug:
                    check_all(st, g, False)
        st.ctr[C_MOVES] += n_moved
        clear_next(st.ctr)
        if n_moved == 0:
            break
        st.ctr[C_STEPS] += 1
    st.ctr[C_WAKE] = wake_was
    if code == CENSORED:
        # hand the flow on to whichever scheme runs next: everything may move
        for n in range(N):
            add_next(st.si, st.ctr, n)
    return code


@kernel
def schedule_movable(st, g):
    """Put every grain that can move on the next step's list (for a
    configuration given by hand: ``Bin.from_positions``)."""
    for n in range(g.N):
        code, xn, yn, cnt, hit = propose(g, st.ctr[C_HOLE], st.gid, st.x, st.y,
                                         st.nl, st.nn, st.nbi, st.ndx, st.ndy, st.nd2, n,
                                         st.x[n], st.y[n], False)
        if code >= FALL:
            add_next(st.si, st.ctr, n)


@kernel
def find_trigger(st, g, side):
    """The lowest grain whose centre lies between ``R`` and ``R + 2r`` from
    the hole's centre on one side (``side`` -1: left, +1: right).

    Ties in height go to the grain nearest the hole. Returns -1 if there is
    none.
    """
    lo = g.R
    hi = g.R + g.two_r
    if side < 0:
        xa = g.xh - hi
    else:
        xa = g.xh + lo
    ncx = g.ncx
    ix0 = int(math.floor(xa * g.inv_cx)) - 1
    nc = int(math.ceil(g.two_r * g.inv_cx)) + 3
    best = -1
    by = math.inf
    bd = math.inf
    for iy in range(g.P, g.ncy + g.P):
        for j in range(nc):
            ix = (ix0 + j) % ncx + g.P
            m = st.gid[ix, iy]
            if m < 0:
                continue
            d = min_image(st.x[m] - g.xh, g.Lx) * side
            if d < lo or d > hi:
                continue
            ym = st.y[m]
            if ym < by or (ym == by and d < bd):
                by = ym
                bd = d
                best = m
        if best >= 0:
            break  # every grain of a higher row lies higher
    return best


@kernel
def trigger(st, g, rng):
    """Break the arch: delete one of the two lowest grains beside the hole.

    One side is chosen with probability 1/2 (the other if it has no grain);
    the grain is counted in the outflow and redeposited.

    Returns
    -------
    int
        The grain deleted.
    """
    left = find_trigger(st, g, -1)
    right = find_trigger(st, g, 1)
    u = rng.random()
    if left < 0 and right < 0:
        raise RuntimeError("no-trigger", g.R)
    if right < 0 or (left >= 0 and u < 0.5):
        n = left
    else:
        n = right
    take_out(st, g, rng, n)
    return n


@kernel
def begin_avalanche(st):
    """Reset the per-avalanche counters."""
    st.ctr[C_AV] += 1
    st.ctr[C_TOUCHED] = 0
    st.ctr[C_RHO] = 0
    st.ctr[C_MOVES] = 0
    st.ctr[C_ATTEMPTS] = 0
    st.ctr[C_STEPS] = 0
    st.ctr[C_NOUT] = 0
    st.ctr[C_DEPOSIT_RHO] = 0


@kernel
def build_pile(st, g, rng, halt):
    """Fill the empty bin with ``N`` depositions, the hole closed.

    Returns False if ``halt`` was set before the pile was complete (it is
    read before every deposition).
    """
    st.ctr[C_HOLE] = 0
    st.ctr[C_WAKE] = 0
    st.ctr[C_MARK] = 0
    for n in range(g.N):
        if halt[0] != 0:
            return False
        deposit(st, g, rng, n)
    build_lists(st, g)
    if st.ctr[C_DEBUG] != 0:
        check_all(st, g, False)
    return True


@kernel
def open_hole(st, g, rng, scheme, halt):
    """Open the hole and let the pile flow to its first clog (not measured).

    Only grains on the floor inside the hole lose their footing when it
    opens, so they alone start the flow. Returns what ``run_active``
    returns.
    """
    st.ctr[C_HOLE] = 1 if g.R > 0.0 else 0
    st.ctr[C_WAKE] = 1
    st.ctr[C_MARK] = 1
    begin_avalanche(st)
    for n in range(g.N):
        if in_hole(g, st.ctr[C_HOLE], st.x[n]):
            add_next(st.si, st.ctr, n)
    if scheme == SWEEP:
        return run_sweep(st, g, rng, halt)
    if scheme == SINGLE:
        return run_single(st, g, rng, halt)
    return run_active(st, g, rng, halt)


@kernel
def avalanche(st, g, rng, scheme, halt):
    """One avalanche: break the arch, run to the next clog.

    If the previous avalanche was censored the flow simply goes on, with no
    new trigger. Returns what ``run_active`` returns.
    """
    begin_avalanche(st)
    if st.ctr[C_NEXT] == 0:
        trigger(st, g, rng)
    if scheme == SWEEP:
        return run_sweep(st, g, rng, halt)
    if scheme == SINGLE:
        return run_single(st, g, rng, halt)
    return run_active(st, g, rng, halt)
