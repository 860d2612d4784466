"""The key buckets of the active set against a sorted NumPy reference."""

import numpy as np
import pytest

from mpigran.kernels import schedule
from mpigran.kernels.state import (
    C_HEAP,
    C_NBUCKET,
    C_NEXT,
    C_STEP,
    F_PCG64,
    S_NXT,
    make_geometry,
    make_state,
)


def fresh(N):
    # Ly = 60 holds 500 grains (the geometry refuses a bin that could not)
    st = make_state(make_geometry(N, 20.0, 60.0, 1 / np.sqrt(2), 1.0, 0.1, 1e-6))
    return st


@pytest.mark.parametrize("inline", [0.0, 1.0])
def test_start_step_and_pop_visit_in_key_order(inline):
    # 500 grains on the next-step list: the step must visit all of them, in
    # the order of the keys it drew (np.argsort of the same draws), whether
    # it draws them inline (PCG64) or through the generator's interface.
    N = 500
    st = fresh(N)
    st.fl[F_PCG64] = inline
    order = np.random.default_rng(3).permutation(N)
    st.si[S_NXT, :N] = order
    st.ctr[C_NEXT] = N
    rng = np.random.default_rng(11)
    keys = np.random.default_rng(11).random(N)  # the draws start_step makes
    schedule.start_step(rng, st.sk, st.si, st.head, st.ctr, st.fl)
    assert st.ctr[C_NBUCKET] == 1024  # the power of two >= 2 * 500
    seen = []
    while st.ctr[C_HEAP] > 0:
        k, n = schedule.bucket_pop(st.sk, st.si, st.head, st.ctr)
        seen.append((k, n))
    assert [n for _, n in seen] == list(order[np.argsort(keys)])
    assert [k for k, _ in seen] == sorted(keys)
    assert (st.head[0] == -1).all()  # every bucket empty again (the spare one too)
    assert (st.head[1] == 0).all()  # and marked empty


def test_pushes_during_the_step_come_out_in_order():
    # Start with 4 grains (8 buckets), then push 300 more, each with a key
    # above the last popped one, as wake does: bucket lists grow long and
    # the order must still be exactly that of the keys.
    N = 400
    st = fresh(N)
    st.si[S_NXT, :4] = [0, 1, 2, 3]
    st.ctr[C_NEXT] = 4
    st.ctr[C_STEP] = 0
    rng = np.random.default_rng(5)
    schedule.start_step(rng, st.sk, st.si, st.head, st.ctr, st.fl)
    ref = {n: st.sk[n] for n in range(4)}
    draw = np.random.default_rng(9)
    popped = []
    nxt = 4
    while st.ctr[C_HEAP] > 0:
        k, n = schedule.bucket_pop(st.sk, st.si, st.head, st.ctr)
        popped.append(k)
        del ref[n]
        for _ in range(3):
            if nxt < N:
                u = k + (1.0 - k) * draw.random()
                st.sk[nxt] = u
                schedule.bucket_push(st.si, st.head, st.ctr, u, nxt)
                ref[nxt] = u
                nxt += 1
        # the smallest pending key is the next one out
        if ref:
            assert min(ref.values()) >= k
    assert nxt == N
    assert len(popped) == N
    assert popped == sorted(popped)


@pytest.mark.parametrize("inline", [0.0, 1.0])
def test_wake_against_the_rule_in_plain_python(inline):
    # Steps of 200 grains in which every visited grain wakes five random
    # grains, as the moves do. The reference is the rule of MODEL.md in
    # plain Python: a grain woken for the first time in a step draws its key
    # (the same draws: a generator of the same seed); if the key is above
    # the current one it is visited later in this step, else it waits for
    # the next step; a grain woken again keeps its key and goes to the next
    # step only if its turn has passed. The kernel must visit the same grains
    # in the same order and list the same grains for the next step.
    N = 200
    st = fresh(N)
    st.fl[F_PCG64] = inline
    st.ctr[schedule.C_WAKE] = 1
    rng = np.random.default_rng(21)
    ref_rng = np.random.default_rng(21)
    pick = np.random.default_rng(4)
    first = np.random.default_rng(8).permutation(N)[:50]
    st.si[S_NXT, :50] = first
    st.ctr[C_NEXT] = 50
    nxt_ref = list(first)
    for step in range(1, 6):
        # the reference step: keys for the listed grains, then visits
        key = {m: ref_rng.random() for m in nxt_ref}
        pending = set(nxt_ref)
        nxt_ref, listed = [], set()
        visits_ref = []
        schedule.start_step(rng, st.sk, st.si, st.head, st.ctr, st.fl)
        visits = []
        while pending:
            n = min(pending, key=key.get)
            pending.discard(n)
            visits_ref.append(n)
            k, m = schedule.bucket_pop(st.sk, st.si, st.head, st.ctr)
            st.fl[0] = k
            visits.append(m)
            for w in pick.integers(0, N, size=5):
                w = int(w)
                if w not in key:
                    key[w] = ref_rng.random()
                    if key[w] > key[n]:
                        pending.add(w)
                    elif w not in listed:
                        listed.add(w)
                        nxt_ref.append(w)
                elif key[w] <= key[n] and w not in listed:
                    listed.add(w)
                    nxt_ref.append(w)
                schedule.wake(rng, st.sk, st.si, st.head, st.ctr, st.fl, w)
        assert st.ctr[C_HEAP] == 0
        assert visits == visits_ref, step
        assert list(st.si[S_NXT, : st.ctr[C_NEXT]]) == nxt_ref, step
        assert len(visits) > 50  # grains woken in the step were visited in it
        st.ctr[schedule.C_INSTEP] = 0
    # the spare bucket and grain took the writes that did not apply; no
    # real bucket is left holding a grain
    assert (st.head[0, :-1] == -1).all()
    # and every real bucket is marked empty (row 1: the spare's bit alone)
    spare = st.head.shape[1] - 1
    marks = st.head[1].copy()
    marks[spare >> 6] &= ~np.int64(1 << (spare & 63))
    assert (marks == 0).all()
