"""The active set: which grains a time step visits, and in which order.

A time step of the model visits every grain once in a fresh random order.
Only grains whose surroundings changed can move, so only those are kept.
The order is made exact by random keys: a grain gets a uniform key when it
first becomes relevant to a step, and the step visits in key order (a binary
min-heap). A grain woken in the middle of a step with a key above the key of
the grain being visited still moves in this step; one with a smaller key (its
turn has passed) waits for the next. This is, in distribution, the same as
visiting all ``N`` grains in a uniformly random order, because the key of a
grain that could not move has not influenced anything yet.
"""

from ..config import kernel
from .state import (
    C_HEAP,
    C_INSTEP,
    C_NEXT,
    C_STEP,
    C_WAKE,
    F_KCUR,
    K_HEAP,
    K_KEY,
    S_HEAPIDX,
    S_KEYSTEP,
    S_NEXTSTEP,
    S_NXT,
    uintp,
)

# The schedule lives in two arrays of the bin (see state.BinState): ``sk``
# (float rows K_*) and ``si`` (integer rows S_*), with the counters ``ctr``
# and the current key ``fl[F_KCUR]``.


@kernel
def heap_push(sk, si, ctr, key, n):
    """Add grain ``n`` with ``key`` to the step's heap."""
    hk = sk[K_HEAP]
    hi = si[S_HEAPIDX]
    # unsigned positions: no negative-index wraparound code in the loops
    i = uintp(ctr[C_HEAP])
    ctr[C_HEAP] += 1
    while i > 0:
        p = (i - uintp(1)) >> uintp(1)
        if hk[p] <= key:
            break
        hk[i] = hk[p]
        hi[i] = hi[p]
        i = p
    hk[i] = key
    hi[i] = n


@kernel
def heap_pop(sk, si, ctr):
    """Remove the grain with the smallest key; return ``(key, grain)``."""
    hk = sk[K_HEAP]
    hi = si[S_HEAPIDX]
    ctr[C_HEAP] -= 1
    size = uintp(ctr[C_HEAP])
    top_key = hk[0]
    top = hi[0]
    key = hk[size]
    n = hi[size]
    i = uintp(0)
    while True:
        c = uintp(2) * i + uintp(1)
        if c >= size:
            break
        c1 = c + uintp(1)
        if c1 < size and hk[c1] < hk[c]:
            c = c1
        if hk[c] >= key:
            break
        hk[i] = hk[c]
        hi[i] = hi[c]
        i = c
    hk[i] = key
    hi[i] = n
    return top_key, top


@kernel
def add_next(si, ctr, m):
    """Put grain ``m`` on the list of the next step (once)."""
    s = ctr[C_STEP] + 1
    if si[S_NEXTSTEP, m] != s:
        si[S_NEXTSTEP, m] = s
        si[S_NXT, ctr[C_NEXT]] = m
        ctr[C_NEXT] += 1


@kernel
def wake(rng, sk, si, ctr, fl, m):
    """Grain ``m``'s surroundings changed: give it its chance to move."""
    if ctr[C_WAKE] == 0:
        return
    if ctr[C_INSTEP] == 0:
        add_next(si, ctr, m)
        return
    step = ctr[C_STEP]
    kcur = fl[F_KCUR]
    if si[S_KEYSTEP, m] == step:
        # its key for this step is drawn: pending in the heap, or visited
        if sk[K_KEY, m] <= kcur:
            add_next(si, ctr, m)
        return
    u = rng.random()
    si[S_KEYSTEP, m] = step
    sk[K_KEY, m] = u
    if u > kcur:
        heap_push(sk, si, ctr, u, m)
    else:
        add_next(si, ctr, m)


@kernel
def start_step(rng, sk, si, ctr, fl):
    """Begin a time step: every grain on the next-step list gets a key."""
    ctr[C_STEP] += 1
    step = ctr[C_STEP]
    ctr[C_HEAP] = 0
    for j in range(ctr[C_NEXT]):
        m = si[S_NXT, j]
        u = rng.random()
        si[S_KEYSTEP, m] = step
        sk[K_KEY, m] = u
        heap_push(sk, si, ctr, u, m)
    ctr[C_NEXT] = 0
    ctr[C_INSTEP] = 1
    fl[F_KCUR] = 0.0


@kernel
def is_scheduled(sk, si, ctr, fl, m):
    """True if grain ``m`` still gets a chance: later in this step or next."""
    if si[S_NEXTSTEP, m] == ctr[C_STEP] + 1:
        return True
    return ctr[C_INSTEP] != 0 and si[S_KEYSTEP, m] == ctr[C_STEP] and sk[K_KEY, m] > fl[F_KCUR]
