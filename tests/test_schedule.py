"""The key buckets of the active set against a sorted NumPy reference."""

import numpy as np

from mpigran.kernels import schedule
from mpigran.kernels.state import (
    C_HEAP,
    C_NBUCKET,
    C_NEXT,
    C_STEP,
    S_NXT,
    make_geometry,
    make_state,
)


def fresh(N):
    # Ly = 60 holds 500 grains (the geometry refuses a bin that could not)
    st = make_state(make_geometry(N, 20.0, 60.0, 1 / np.sqrt(2), 1.0, 0.1, 1e-6))
    return st


def test_start_step_and_pop_visit_in_key_order():
    # 500 grains on the next-step list: the step must visit all of them, in
    # the order of the keys it drew (np.argsort of the same draws).
    N = 500
    st = fresh(N)
    order = np.random.default_rng(3).permutation(N)
    st.si[S_NXT, :N] = order
    st.ctr[C_NEXT] = N
    rng = np.random.default_rng(11)
    keys = np.random.default_rng(11).random(N)  # the draws start_step makes
    schedule.start_step(rng, st.sk, st.si, st.head, st.ctr, st.fl)
    assert st.ctr[C_NBUCKET] == 512  # the power of two >= 500
    seen = []
    while st.ctr[C_HEAP] > 0:
        k, n = schedule.bucket_pop(st.sk, st.si, st.head, st.ctr)
        seen.append((k, n))
    assert [n for _, n in seen] == list(order[np.argsort(keys)])
    assert [k for k, _ in seen] == sorted(keys)
    assert (st.head == -1).all()  # every bucket empty again


def test_pushes_during_the_step_come_out_in_order():
    # Start with 4 grains (4 buckets), then push 300 more, each with a key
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
