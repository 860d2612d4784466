"""The vectors of 8 lanes (kernels/vec8.py) against their NumPy versions.

Every function, compiled, must give what its NumPy version gives (``PY``),
lane for lane and bit for bit, on values that include the cases the
kernels meet: NaN (a square root of a negative number), infinities,
signed zeros, ties.
"""

import numpy as np
import pytest
from numba import njit
from numba.core import config

from mpigran.kernels import vec8 as v8

pytestmark = pytest.mark.skipif(config.DISABLE_JIT, reason="compares compiled with NumPy")

PY = v8.PY


@njit
def _all_ops(a, b, ia, ib, idx, table, table32, fout, iout, mout):
    """Every function of vec8 on the lanes a, b (float) and ia, ib (int)."""
    x = v8.vload(a, 0)
    y = v8.vload(b, 0)
    i = v8.iload(ia, 0)
    j = v8.iload(ib, 0)
    v8.vstore(fout, 0, x + y)
    v8.vstore(fout, 8, x - y)
    v8.vstore(fout, 16, x * y)
    v8.vstore(fout, 24, x / y)
    v8.vstore(fout, 32, v8.vsqrt(x))
    v8.vstore(fout, 40, v8.vabs(x))
    v8.vstore(fout, 48, v8.splat(2.5) * x)
    v8.vstore(fout, 56, v8.gather(table, v8.iload(idx, 0)))
    m = v8.lt(x, y) | (v8.gt(x, y) & ~v8.eq(x, y))
    v8.vstore(fout, 64, v8.sel(m, x, y))
    v8.vstore(fout, 72, v8.sel(v8.le(x, y), x, y))
    v8.istore(iout, 0, i + j)
    v8.istore(iout, 8, i - j)
    v8.istore(iout, 16, i * j)
    v8.istore(iout, 24, v8.imax(i, j))
    v8.istore(iout, 32, v8.gather32(table32, v8.iload(idx, 0)))
    v8.istore(iout, 40, v8.sel(v8.ilt(i, j) | v8.ieq(i, j), v8.isplat(7), j))
    v8.istore(iout, 48, v8.sel(v8.ige(i, j) & v8.ine(i, j), i, v8.isplat(-3)))
    mout[0] = v8.lt(x, y)
    mout[1] = v8.le(x, y)
    mout[2] = v8.gt(x, y)
    mout[3] = v8.eq(x, y)
    mout[4] = v8.ilt(i, j)
    mout[5] = v8.ige(i, j)
    mout[6] = v8.ieq(i, j)
    mout[7] = v8.ine(i, j)
    mout[8] = v8.ireduce_max(i)
    mout[9] = v8.lane(i, 3)
    return v8.lane(x, 5)


def _reference(a, b, ia, ib, idx, table, table32):
    x, y, i, j = a[:8], b[:8], ia[:8], ib[:8]
    with np.errstate(all="ignore"):
        f = [x + y, x - y, x * y, x / y, PY["vsqrt"](x), PY["vabs"](x), 2.5 * x,
             PY["gather"](table, idx)]
        m = PY["lt"](x, y) | (PY["gt"](x, y) & ~PY["eq"](x, y))
        f += [PY["sel"](m, x, y), PY["sel"](PY["le"](x, y), x, y)]
    ints = [i + j, i - j, i * j, PY["imax"](i, j), PY["gather32"](table32, idx),
            PY["sel"](PY["ilt"](i, j) | PY["ieq"](i, j), PY["isplat"](7), j),
            PY["sel"](PY["ige"](i, j) & PY["ine"](i, j), i, PY["isplat"](-3))]
    masks = [PY[k](x, y) for k in ("lt", "le", "gt", "eq")]
    masks += [PY[k](i, j) for k in ("ilt", "ige", "ieq", "ine")]
    masks += [PY["ireduce_max"](i), PY["lane"](i, 3)]
    return np.concatenate(f), np.concatenate(ints), np.array(masks), PY["lane"](x, 5)


@pytest.mark.parametrize("seed", range(6))
def test_every_function_as_numpy_does(seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=8) * 10.0 ** rng.integers(-3, 4, size=8)
    b = rng.normal(size=8)
    # the special values: NaN, infinities, signed zeros, ties
    special = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1.0, -1.0, 2.0])
    pick = rng.random(8) < 0.4
    a[pick] = rng.choice(special, size=pick.sum())
    b[rng.random(8) < 0.3] = rng.choice(special)
    tie = rng.random(8) < 0.25
    b[tie] = a[tie]
    ia = rng.integers(-5, 6, size=8)
    ib = rng.integers(-5, 6, size=8)
    table = rng.normal(size=50)
    table32 = rng.integers(-2**31, 2**31, size=50, dtype=np.int64).astype(np.int32)
    idx = rng.integers(0, 50, size=8)
    fout = np.empty(80)
    iout = np.empty(56, dtype=np.int64)
    mout = np.empty(10, dtype=np.int64)
    got5 = _all_ops(a, b, ia, ib, idx, table, table32, fout, iout, mout)
    f, ints, masks, x5 = _reference(a, b, ia, ib, idx, table, table32)
    # bit for bit, NaN included
    assert fout.view(np.int64).tolist() == f.view(np.int64).tolist()
    assert iout.tolist() == ints.tolist()
    assert mout.tolist() == masks.tolist()
    assert np.float64(got5).view(np.int64) == np.float64(x5).view(np.int64)


def test_masks_by_hand():
    # lanes 0, 2 and 7 less: bits 1 + 4 + 128
    x = np.array([0.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0, 0.0])
    y = np.full(8, 0.5)
    fout = np.empty(80)
    iout = np.empty(56, dtype=np.int64)
    mout = np.empty(10, dtype=np.int64)
    ints = np.arange(8, dtype=np.int64)
    _all_ops(x, y, ints, ints[::-1].copy(), ints, np.arange(8.0), np.arange(8, dtype=np.int32),
             fout, iout, mout)
    assert mout[0] == 1 + 4 + 128
    assert mout[2] == 255 - 133
    assert mout[4] == 0b00001111  # 0 1 2 3 below 7 6 5 4
    assert mout[8] == 7 and mout[9] == 3
    # sel keeps x where x < y or x > y: every lane here
    assert fout[64:72].tolist() == x.tolist()


@njit
def _lowest_bits(w, out):
    for i in range(w.shape[0]):
        out[i] = v8.lowest_bit(w[i])


@njit
def _gather_list(nl, x, y, row, k, iout, fout):
    m, mx, my = v8.gather_list(nl, x, y, v8.iload(row, 0), k)
    v8.istore(iout, 0, m)
    v8.vstore(fout, 0, mx)
    v8.vstore(fout, 8, my)


@pytest.mark.parametrize("k", [0, 3])
def test_gather_list_as_numpy_does(k):
    # the k-th entries of 8 rows (one row twice) of an int32 table, and the
    # coordinates they index: nl[row, k], x[m], y[m]
    rng = np.random.default_rng(k)
    nl = rng.integers(0, 40, size=(12, 5)).astype(np.int32)
    x, y = rng.normal(size=40), rng.normal(size=40)
    row = np.array([0, 5, 11, 3, 3, 7, 1, 9]) * nl.shape[1]
    iout, fout = np.empty(8, dtype=np.int64), np.empty(16)
    _gather_list(nl, x, y, row, k, iout, fout)
    m = nl[row // nl.shape[1], k].astype(np.int64)
    assert iout.tolist() == m.tolist()
    assert fout.tolist() == x[m].tolist() + y[m].tolist()
    pm, px, py = PY["gather_list"](nl, x, y, row, k)
    assert pm.tolist() == m.tolist() and px.tolist() == x[m].tolist()
    assert py.tolist() == y[m].tolist()


def test_lowest_bit_as_numpy_does():
    # the index of the lowest set bit: of single bits (0 to 63, the sign bit
    # included), of sums of bits, and of random words, against PY
    w = [1 << k for k in range(63)] + [-(2**63), 0b1010_0000, 6, -4, 3 << 40]
    w += np.random.default_rng(1).integers(1, 2**62, size=40).tolist()
    w = np.array(w, dtype=np.int64)
    out = np.empty(len(w), dtype=np.int64)
    _lowest_bits(w, out)
    assert out.tolist() == [PY["lowest_bit"](v) for v in w]
    assert out[:63].tolist() == list(range(63))
    assert out[63:68].tolist() == [63, 5, 1, 2, 40]
