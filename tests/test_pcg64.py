"""The bin's random numbers drawn inline (``kernels.pcg64``) against numpy's."""

import numpy as np
from numba import njit

from mpigran import Bin
from mpigran.kernels.pcg64 import draws, inline_ok, next_double, uses_inline
from mpigran.kernels.state import F_PCG64


@njit
def mixed(rng, fl, out):
    # every third number through the generator's own interface
    for i in range(out.shape[0]):
        out[i] = rng.random() if i % 3 == 0 else next_double(rng, fl)


def test_inline_draws_are_numpys_draws():
    # the same numbers as Generator.random() on the same PCG64 stream, bit
    # for bit, mixed with it in one kernel, and the stream continues in
    # numpy where the kernel left it (numpy's own draws are the reference)
    fl = np.zeros(2)
    fl[F_PCG64] = 1.0
    for seed in (0, 1, 12345, 2**63 + 11):
        ref = np.random.default_rng(seed).random(30000)
        rng = np.random.default_rng(seed)
        out = np.empty(10000)
        draws(rng, fl, out)
        assert np.array_equal(out, ref[:10000])
        mixed(rng, fl, out)
        assert np.array_equal(out, ref[10000:20000])
        assert np.array_equal(rng.random(10000), ref[20000:])


def test_inline_draws_follow_a_restored_or_advanced_state():
    fl = np.zeros(2)
    fl[F_PCG64] = 1.0
    rng = np.random.default_rng(7)
    rng.random(5)
    saved = rng.bit_generator.state
    ref = rng.random(100)
    rng.bit_generator.state = saved
    out = np.empty(100)
    draws(rng, fl, out)
    assert np.array_equal(out, ref)
    # an advanced generator (jumped far along its stream)
    a = np.random.Generator(np.random.PCG64(3).advance(2**70))
    b = np.random.Generator(np.random.PCG64(3).advance(2**70))
    draws(a, fl, out)
    assert np.array_equal(out, b.random(100))


def test_this_platform_draws_inline():
    # numpy on Linux and macOS keeps PCG64's state as a 128-bit integer: the
    # one-time check against Generator.random() must find the draws equal
    assert inline_ok()
    assert uses_inline(np.random.default_rng(1))
    assert not uses_inline(np.random.Generator(np.random.MT19937(1)))


def test_the_flag_is_set_only_for_pcg64():
    b = Bin(N=100, Lx=10.0, Ly=40.0, R=1.0, delta=0.1, seed=1)
    b.deposit_pile(open_hole=False)
    assert b.state_arrays.fl[F_PCG64] == 1.0
    b.rng = np.random.Generator(np.random.Philox(1))  # a replaced generator
    b.open_hole()
    assert b.state_arrays.fl[F_PCG64] == 0.0


class CalledPCG64(np.random.PCG64):
    """PCG64 under another name: the kernels draw it through its interface."""


def test_inline_and_called_draws_give_the_same_bin():
    # one bin drawing inline, one through the generator's interface, on
    # the same stream: the same avalanches and positions, bit for bit
    runs = []
    for bitgen in (np.random.PCG64(5), CalledPCG64(5)):
        b = Bin(N=300, Lx=15.0, Ly=60.0, R=1.0, delta=0.1, rng=np.random.Generator(bitgen))
        b.deposit_pile()
        out = b.run(30)
        assert b.state_arrays.fl[F_PCG64] == float(type(bitgen) is np.random.PCG64)
        runs.append((out.rho, out.moves, b.state_arrays.x.copy(), b.state_arrays.y.copy()))
    for a, c in zip(*runs, strict=True):
        assert np.array_equal(a, c)
    assert runs[0][1].sum() > 1000  # the avalanches moved grains


def test_another_generator_runs_and_repeats():
    # a bin on Philox: drawn through its interface, reproducible
    res = []
    for _ in range(2):
        b = Bin(N=300, Lx=15.0, Ly=60.0, R=1.0, delta=0.1,
                rng=np.random.Generator(np.random.Philox(9)))
        b.deposit_pile()
        res.append(b.run(20).rho)
    assert np.array_equal(res[0], res[1])
    assert res[0].sum() > 0
