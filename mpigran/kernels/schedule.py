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
)

# The schedule lives in two arrays of the bin (see state.BinState): ``sk``
# (float rows K_*) and ``si`` (integer rows S_*), with the counters ``ctr``
# and the current key ``fl[F_KCUR]``.


@kernel
def heap_push(sk, si, ctr, key, n):
    """Add grain ``n`` with ``key`` to the step's heap."""
    i = ctr[C_HEAP]
    ctr[C_HEAP] = i + 1
    while i > 0:
        p = (i - 1) >> 1
        if sk[K_HEAP, p] <= key:
            break
        sk[K_HEAP, i] = sk[K_HEAP, p]
        si[S_HEAPIDX, i] = si[S_HEAPIDX, p]
        i = p
    sk[K_HEAP, i] = key
    si[S_HEAPIDX, i] = n


@kernel
def heap_pop(sk, si, ctr):
    """Remove the grain with the smallest key; return ``(key, grain)``."""
    size = ctr[C_HEAP] - 1
    ctr[C_HEAP] = size
    top_key = sk[K_HEAP, 0]
    top = si[S_HEAPIDX, 0]
    key = sk[K_HEAP, size]
    n = si[S_HEAPIDX, size]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= size:
            break
        if c + 1 < size and sk[K_HEAP, c + 1] < sk[K_HEAP, c]:
            c += 1
        if sk[K_HEAP, c] >= key:
            break
        sk[K_HEAP, i] = sk[K_HEAP, c]
        si[S_HEAPIDX, i] = si[S_HEAPIDX, c]
        i = c
    sk[K_HEAP, i] = key
    si[S_HEAPIDX, i] = n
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
