"""The active set: which grains a time step visits, and in which order.

A time step of the model visits every grain once in a fresh random order.
Only grains whose surroundings changed can move, so only those are kept.
The order is made exact by random keys: a grain gets a uniform key when it
first becomes relevant to a step, and the step visits in key order. A grain
woken in the middle of a step with a key above the key of the grain being
visited still moves in this step; one with a smaller key (its turn has
passed) waits for the next. This is, in distribution, the same as visiting
all ``N`` grains in a uniformly random order, because the key of a grain
that could not move has not influenced anything yet.

The pending grains of a step wait in key buckets: ``B`` (the power of two
at or above twice the number of grains at the start of the step, so that
most buckets hold one grain or none) equal slices of ``[0, 1)``, each a
linked list. Keys come out in increasing order and a
grain woken during the step gets a key above the current one, so the
bucket being visited only ever moves up: a push and a pop cost O(1) on
average (a binary heap costs a logarithm of unpredictable branches). The
order is exactly the order of the keys, as with a heap. Which buckets hold
a grain is kept as bits beside the heads (row 1 of ``head``: bit ``b % 64``
of entry ``b // 64``), so a pop finds the next bucket that holds one by a
trailing-zero count of a word, not by a walk over empty buckets whose end
the branch predictor cannot foresee.

Whether a woken grain goes into a bucket or onto the next step's list is
data the branch predictor cannot learn, so ``wake`` and ``list_next`` make
every write and choose with selects what it writes: a write that does not
apply goes to a spare grain (column ``N`` of ``si``) and a spare bucket
(the last entry of ``head[0]``), which no step ever visits. The keys come from
``pcg64.next_double``: the bin's own generator, stepped inline.
"""

import numpy as np

from ..config import hot_kernel
from .pcg64 import next_double
from .state import (
    C_BUCKET,
    C_HEAP,
    C_INSTEP,
    C_NBUCKET,
    C_NEXT,
    C_STEP,
    C_WAKE,
    F_KCUR,
    F_KPUSH,
    S_KEYSTEP,
    S_LINK,
    S_NEXTSTEP,
    S_NXT,
    uintp,
)
from .vec8 import lowest_bit

# The schedule lives in arrays of the bin (see state.BinState): the keys
# ``sk``, the integer rows ``si`` (S_*), the bucket heads ``head``, with the
# counters ``ctr`` and the current key ``fl[F_KCUR]``.


@hot_kernel
def bucket_push(si, head, ctr, key, n):
    """Add grain ``n`` with ``key`` (in ``[0, 1)``) to the step's buckets."""
    b = np.int64(key * ctr[C_NBUCKET])
    si[S_LINK, uintp(n)] = head[0, uintp(b)]
    head[0, uintp(b)] = n
    head[1, uintp(b >> 6)] |= np.int64(1) << (b & 63)
    ctr[C_HEAP] += 1


@hot_kernel
def bucket_pop(sk, si, head, ctr):
    """Remove the grain with the smallest key; return ``(key, grain)``."""
    b = ctr[C_BUCKET]
    w = b >> 6
    full = head[1, uintp(w)]
    bits = full & (np.int64(-1) << (b & 63))
    while bits == 0:
        w += 1
        full = head[1, uintp(w)]
        bits = full
    b = (w << 6) + lowest_bit(bits)
    ctr[C_BUCKET] = b
    n = head[0, uintp(b)]
    best = n
    bk = sk[uintp(n)]
    before = -1  # the grain linked to ``best``; -1: the head
    p = n
    m = si[S_LINK, uintp(n)]
    while m >= 0:
        km = sk[uintp(m)]
        if km < bk:
            best = m
            bk = km
            before = p
        p = m
        m = si[S_LINK, uintp(m)]
    if before < 0:
        head[0, uintp(b)] = si[S_LINK, uintp(best)]
    else:
        si[S_LINK, uintp(before)] = si[S_LINK, uintp(best)]
    # the bucket's bit cleared if it is empty now
    head[1, uintp(w)] = full & ~(np.int64(head[0, uintp(b)] < 0) << (b & 63))
    ctr[C_HEAP] -= 1
    return bk, best


@hot_kernel
def list_next(si, ctr, m, want):
    """If ``want``, put grain ``m`` on the list of the next step (once);
    branch-free."""
    s = ctr[C_STEP] + 1
    um = uintp(m)
    was = si[S_NEXTSTEP, um]
    add = want & (was != s)
    si[S_NEXTSTEP, um] = s if add else was
    # written always, counted only if new (the list has a spare last entry)
    si[S_NXT, uintp(ctr[C_NEXT])] = m
    ctr[C_NEXT] += add


@hot_kernel
def add_next(si, ctr, m):
    """Put grain ``m`` on the list of the next step (once)."""
    list_next(si, ctr, m, True)


@hot_kernel
def wake(rng, sk, si, head, ctr, fl, m):
    """Grain ``m``'s surroundings changed: give it its chance to move."""
    if ctr[C_WAKE] == 0:
        return
    if ctr[C_INSTEP] == 0:
        add_next(si, ctr, m)
        return
    step = ctr[C_STEP]
    um = uintp(m)
    fresh = si[S_KEYSTEP, um] != step
    if fresh:
        # its first wake-up in this step: it gets its key
        sk[um] = next_double(rng, fl)
        si[S_KEYSTEP, um] = step
    key = sk[um]
    later = key > fl[F_KCUR]
    # branch-free from here (see the module's docstring): a grain whose key
    # is still to come waits in its bucket (pushed if the key is new), any
    # other goes on the next step's list (once)
    push = fresh & later
    # the smallest key pushed, for a batch of dynamics.run_active
    fl[F_KPUSH] = key if push & (key < fl[F_KPUSH]) else fl[F_KPUSH]
    b = np.int64(key * ctr[C_NBUCKET]) if push else np.int64(head.shape[1] - 1)
    mm = um if push else uintp(si.shape[1] - 1)
    si[S_LINK, mm] = head[0, uintp(b)]
    head[0, uintp(b)] = mm
    head[1, uintp(b >> 6)] |= np.int64(1) << (b & 63)
    ctr[C_HEAP] += push
    list_next(si, ctr, m, not later)


@hot_kernel
def start_step(rng, sk, si, head, ctr, fl):
    """Begin a time step: every grain on the next-step list gets a key."""
    ctr[C_STEP] += 1
    step = ctr[C_STEP]
    ctr[C_HEAP] = 0
    ctr[C_BUCKET] = 0
    nb = 1
    while nb < 2 * ctr[C_NEXT] and nb < head.shape[1] - 1:
        nb *= 2
    ctr[C_NBUCKET] = nb
    for j in range(ctr[C_NEXT]):
        m = si[S_NXT, j]
        u = next_double(rng, fl)
        si[S_KEYSTEP, m] = step
        sk[m] = u
        bucket_push(si, head, ctr, u, m)
    ctr[C_NEXT] = 0
    ctr[C_INSTEP] = 1
    fl[F_KCUR] = 0.0


@hot_kernel
def is_scheduled(sk, si, ctr, fl, m):
    """True if grain ``m`` still gets a chance: later in this step or next."""
    if si[S_NEXTSTEP, m] == ctr[C_STEP] + 1:
        return True
    return ctr[C_INSTEP] != 0 and si[S_KEYSTEP, m] == ctr[C_STEP] and sk[m] > fl[F_KCUR]
