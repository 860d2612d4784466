"""Vectors of 8 lanes for the kernels: the moves of 8 grains proposed at once.

LLVM, as Numba drives it, does not vectorise a loop over the lanes of a
batch of grains (``benchmarks/lane_probe.py``: its loops stay scalar). This
module gives Numba two types that are LLVM vectors, ``F8`` (8 float64) and
``I8`` (8 int64), with their arithmetic, comparisons and selects, so that a
kernel says what each lane does and LLVM chooses the instructions
(AVX-512 registers where the processor has them, pairs of AVX2 registers or
four SSE registers otherwise; the results are the same, since every
operation is one IEEE operation on each lane).

A mask of 8 lanes is an integer, bit ``j`` for lane ``j``: the comparisons
return one and ``sel`` takes one, so that ``&``, ``|`` and ``~`` combine
masks as Numba's integers do. Only the low 8 bits count.

Functions: ``splat``, ``isplat``, ``vload``, ``vstore``, ``iload``,
``istore``, ``gather``, ``gather32``, ``vsqrt``, ``vabs``, ``lt``, ``le``,
``gt``, ``eq``, ``ilt``, ``ige``, ``ieq``, ``ine``, ``sel``, ``imax``,
``ireduce_max``, ``lane``, ``lowest_bit``, ``gather_list``; and ``+``, ``-``,
``*``, ``/`` between two vectors of one kind (no ``/`` of integers).

With ``NUMBA_DISABLE_JIT=1`` every function is its plain NumPy version
(``PY``): an ``F8`` is a float64 array of 8, an ``I8`` an int64 array, a
mask a Python integer. ``PY`` also holds them when the kernels are
compiled, as the reference of ``tests/test_vec8.py``.
"""

import operator

import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils, config
from numba.cpython.unsafe.numbers import trailing_zeros
from numba.extending import intrinsic, models, overload, register_model

#: the lanes of a vector
N = 8
_BITS = np.arange(N)


def _mask(b):
    """A boolean array of 8 as a mask (bit j: lane j)."""
    return int(np.sum(b.astype(np.int64) << _BITS))


def _lanes(m):
    """A mask as a boolean array of 8."""
    return ((int(m) >> _BITS) & 1).astype(bool)


def _py_sel(m, a, b):
    return np.where(_lanes(m), a, b)


def _py_gather_list(nl, x, y, row, k):
    m = np.array(nl.reshape(-1)[row + k], dtype=np.int64)
    return m, np.array(x[m], dtype=np.float64), np.array(y[m], dtype=np.float64)


#: the NumPy version of every function
PY = {
    "splat": lambda x: np.full(N, float(x)),
    "isplat": lambda k: np.full(N, int(k), dtype=np.int64),
    "vload": lambda arr, i: np.array(arr[i:i + N], dtype=np.float64),
    "iload": lambda arr, i: np.array(arr[i:i + N], dtype=np.int64),
    "gather": lambda arr, idx: np.array(arr.reshape(-1)[idx], dtype=np.float64),
    "gather32": lambda arr, idx: np.array(arr.reshape(-1)[idx], dtype=np.int64),
    "vsqrt": np.sqrt,
    "vabs": np.abs,
    "lt": lambda a, b: _mask(a < b),
    "le": lambda a, b: _mask(a <= b),
    "gt": lambda a, b: _mask(a > b),
    "eq": lambda a, b: _mask(a == b),
    "ilt": lambda a, b: _mask(a < b),
    "ige": lambda a, b: _mask(a >= b),
    "ieq": lambda a, b: _mask(a == b),
    "ine": lambda a, b: _mask(a != b),
    "sel": _py_sel,
    "imax": np.maximum,
    "ireduce_max": lambda a: int(np.max(a)),
    "lane": lambda v, j: v[j].item(),
    "lowest_bit": lambda w: (int(w) & -int(w)).bit_length() - 1,
    "gather_list": _py_gather_list,
}


def _py_store(arr, i, v):
    arr[i:i + N] = v


PY["vstore"] = _py_store
PY["istore"] = _py_store


class Vec8(types.Type):
    """The Numba type of a vector of 8 lanes of float64 (``kind`` "f") or
    int64 ("i")."""

    def __init__(self, kind):
        self.kind = kind
        super().__init__(name=f"Vec8{kind}")


F8 = Vec8("f")
I8 = Vec8("i")


def _lltype(kind):
    return ir.VectorType(ir.DoubleType() if kind == "f" else ir.IntType(64), N)


@register_model(Vec8)
class _Vec8Model(models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, _lltype(fe_type.kind))


_MASK = ir.VectorType(ir.IntType(1), N)
_I32 = ir.IntType(32)


def _to_mask(builder, bits):
    """An integer's low 8 bits as an LLVM mask of 8 lanes."""
    return builder.bitcast(builder.trunc(bits, ir.IntType(8)), _MASK)


def _from_mask(builder, m):
    """An LLVM mask of 8 lanes as an int64 (bit j: lane j)."""
    return builder.zext(builder.bitcast(m, ir.IntType(8)), ir.IntType(64))


def _splat(builder, value, kind):
    v = ir.Constant(_lltype(kind), ir.Undefined)
    for j in range(N):
        v = builder.insert_element(v, value, ir.Constant(_I32, j))
    return v


def _splat_of(kind, scalar):
    @intrinsic
    def f(typingctx, x):
        if not isinstance(x, types.Number):
            return None

        def codegen(context, builder, sig, args):
            val = context.cast(builder, args[0], sig.args[0], scalar)
            return _splat(builder, val, kind)
        return Vec8(kind)(x), codegen
    return f


def _array_data(context, builder, aryty, ary):
    return context.make_array(aryty)(context, builder, ary).data


def _index(context, builder, sig, args, k):
    return context.cast(builder, args[k], sig.args[k], types.intp)


def _load_of(kind, dtype):
    @intrinsic
    def f(typingctx, arr, i):
        if not (isinstance(arr, types.Array) and arr.dtype == dtype and arr.ndim == 1
                and isinstance(i, types.Integer)):
            return None

        def codegen(context, builder, sig, args):
            p = builder.gep(_array_data(context, builder, sig.args[0], args[0]),
                            [_index(context, builder, sig, args, 1)])
            return builder.load(builder.bitcast(p, _lltype(kind).as_pointer()), align=8)
        return Vec8(kind)(arr, i), codegen
    return f


def _store_of(kind, dtype):
    @intrinsic
    def f(typingctx, arr, i, v):
        if not (isinstance(arr, types.Array) and arr.dtype == dtype and arr.ndim == 1
                and isinstance(i, types.Integer) and v == Vec8(kind)):
            return None

        def codegen(context, builder, sig, args):
            p = builder.gep(_array_data(context, builder, sig.args[0], args[0]),
                            [_index(context, builder, sig, args, 1)])
            builder.store(args[2], builder.bitcast(p, _lltype(kind).as_pointer()), align=8)
            return context.get_dummy_value()
        return types.none(arr, i, v), codegen
    return f


def _gather_of(kind, dtype):
    # lane by lane: a scalar load each, which LLVM may turn into a gather
    @intrinsic
    def f(typingctx, arr, idx):
        if not (isinstance(arr, types.Array) and arr.dtype == dtype and idx == I8
                and (arr.ndim == 1 or arr.layout == "C")):
            return None

        def codegen(context, builder, sig, args):
            data = _array_data(context, builder, sig.args[0], args[0])
            v = ir.Constant(_lltype(kind), ir.Undefined)
            for j in range(N):
                jj = ir.Constant(_I32, j)
                e = builder.load(builder.gep(data, [builder.extract_element(args[1], jj)]))
                if kind == "i":
                    e = builder.sext(e, ir.IntType(64))
                v = builder.insert_element(v, e, jj)
            return v
        return Vec8(kind)(arr, idx), codegen
    return f


@intrinsic
def _gather_list(typingctx, nl, x, y, row, k):
    if not (isinstance(nl, types.Array) and nl.dtype == types.int32 and nl.layout == "C"
            and isinstance(x, types.Array) and x.dtype == types.float64 and x.ndim == 1
            and isinstance(y, types.Array) and y.dtype == types.float64 and y.ndim == 1
            and row == I8 and isinstance(k, types.Integer)):
        return None

    def codegen(context, builder, sig, args):
        data = _array_data(context, builder, sig.args[0], args[0])
        xd = _array_data(context, builder, sig.args[1], args[1])
        yd = _array_data(context, builder, sig.args[2], args[2])
        kk = _index(context, builder, sig, args, 4)
        m = ir.Constant(_lltype("i"), ir.Undefined)
        vx = ir.Constant(_lltype("f"), ir.Undefined)
        vy = ir.Constant(_lltype("f"), ir.Undefined)
        for j in range(N):
            jj = ir.Constant(_I32, j)
            i = builder.add(builder.extract_element(args[3], jj), kk)
            e = builder.sext(builder.load(builder.gep(data, [i])), ir.IntType(64))
            m = builder.insert_element(m, e, jj)
            vx = builder.insert_element(vx, builder.load(builder.gep(xd, [e])), jj)
            vy = builder.insert_element(vy, builder.load(builder.gep(yd, [e])), jj)
        return context.make_tuple(builder, sig.return_type, (m, vx, vy))
    return types.Tuple((I8, F8, F8))(nl, x, y, row, k), codegen


def _unary_of(name):
    @intrinsic
    def f(typingctx, v):
        if v != F8:
            return None

        def codegen(context, builder, sig, args):
            vty = _lltype("f")
            fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vty, [vty]),
                                                f"{name}.v8f64")
            return builder.call(fn, [args[0]])
        return F8(v), codegen
    return f


def _compare_of(kind, op):
    @intrinsic
    def f(typingctx, a, b):
        if not (a == Vec8(kind) and b == a):
            return None

        def codegen(context, builder, sig, args):
            if kind == "f":  # ordered: false where either lane is NaN, as in C and Python
                m = builder.fcmp_ordered(op, args[0], args[1])
            else:
                m = builder.icmp_signed(op, args[0], args[1])
            return _from_mask(builder, m)
        return types.int64(a, b), codegen
    return f


@intrinsic
def _sel(typingctx, m, a, b):
    if not (isinstance(m, types.Integer) and isinstance(a, Vec8) and b == a):
        return None

    def codegen(context, builder, sig, args):
        bits = context.cast(builder, args[0], sig.args[0], types.int64)
        return builder.select(_to_mask(builder, bits), args[1], args[2])
    return a(m, a, b), codegen


@intrinsic
def _imax(typingctx, a, b):
    if not (a == I8 and b == I8):
        return None

    def codegen(context, builder, sig, args):
        return builder.select(builder.icmp_signed(">", args[0], args[1]), args[0], args[1])
    return I8(a, b), codegen


@intrinsic
def _ireduce_max(typingctx, a):
    if a != I8:
        return None

    def codegen(context, builder, sig, args):
        best = builder.extract_element(args[0], ir.Constant(_I32, 0))
        for j in range(1, N):
            e = builder.extract_element(args[0], ir.Constant(_I32, j))
            best = builder.select(builder.icmp_signed(">", e, best), e, best)
        return best
    return types.int64(a), codegen


@intrinsic
def _lane(typingctx, v, j):
    if not (isinstance(v, Vec8) and isinstance(j, types.Integer)):
        return None

    def codegen(context, builder, sig, args):
        jj = context.cast(builder, args[1], sig.args[1], types.int32)
        return builder.extract_element(args[0], jj)
    return (types.float64 if v.kind == "f" else types.int64)(v, j), codegen


def _binary_of(fop, iop):
    @intrinsic
    def f(typingctx, a, b):
        if not (isinstance(a, Vec8) and b == a) or (a.kind == "i" and iop is None):
            return None

        def codegen(context, builder, sig, args):
            return getattr(builder, fop if a.kind == "f" else iop)(args[0], args[1])
        return a(a, b), codegen
    return f


def _overload_operator(op, impl):
    def typer(a, b):
        if isinstance(a, Vec8) and b == a:
            return lambda a, b: impl(a, b)
        return None
    overload(op)(typer)


for _op, _fop, _iop in ((operator.add, "fadd", "add"), (operator.sub, "fsub", "sub"),
                        (operator.mul, "fmul", "mul"), (operator.truediv, "fdiv", None)):
    _overload_operator(_op, _binary_of(_fop, _iop))

if config.DISABLE_JIT:
    splat = PY["splat"]
    isplat = PY["isplat"]
    vload = PY["vload"]
    iload = PY["iload"]
    vstore = PY["vstore"]
    istore = PY["istore"]
    gather = PY["gather"]
    gather32 = PY["gather32"]
    vsqrt = PY["vsqrt"]
    vabs = PY["vabs"]
    lt = PY["lt"]
    le = PY["le"]
    gt = PY["gt"]
    eq = PY["eq"]
    ilt = PY["ilt"]
    ige = PY["ige"]
    ieq = PY["ieq"]
    ine = PY["ine"]
    sel = PY["sel"]
    imax = PY["imax"]
    ireduce_max = PY["ireduce_max"]
    lane = PY["lane"]
    lowest_bit = PY["lowest_bit"]
    gather_list = PY["gather_list"]
else:
    #: every lane ``x`` (a number)
    splat = _splat_of("f", types.float64)
    #: every lane ``k`` (an integer)
    isplat = _splat_of("i", types.int64)
    #: ``arr[i:i + 8]`` of a float64 array
    vload = _load_of("f", types.float64)
    #: ``arr[i:i + 8]`` of an int64 array
    iload = _load_of("i", types.int64)
    #: ``arr[i:i + 8] = v`` (float64)
    vstore = _store_of("f", types.float64)
    #: ``arr[i:i + 8] = v`` (int64)
    istore = _store_of("i", types.int64)
    #: ``arr[idx]`` lane by lane, of a float64 array (every index valid; an
    #: array of more dimensions must be C-contiguous, and is indexed flat)
    gather = _gather_of("f", types.float64)
    #: the same of an int32 array, widened to int64
    gather32 = _gather_of("i", types.int32)
    #: the square root of each lane
    vsqrt = _unary_of("llvm.sqrt")
    #: the absolute value of each lane
    vabs = _unary_of("llvm.fabs")
    #: masks of the comparisons, lane by lane
    lt = _compare_of("f", "<")
    le = _compare_of("f", "<=")
    gt = _compare_of("f", ">")
    eq = _compare_of("f", "==")
    ilt = _compare_of("i", "<")
    ige = _compare_of("i", ">=")
    ieq = _compare_of("i", "==")
    ine = _compare_of("i", "!=")
    #: lane by lane ``a`` where bit ``j`` of the mask ``m`` is set, else ``b``
    sel = _sel
    #: the larger of two I8, lane by lane
    imax = _imax
    #: the largest lane of an I8 (an int64)
    ireduce_max = _ireduce_max
    #: lane ``j`` of a vector (a float64 or int64)
    lane = _lane
    #: the index of the lowest set bit of an integer (not 0)
    lowest_bit = trailing_zeros
    #: ``(m, x[m], y[m])`` of ``m = nl.flat[row + k]`` lane by lane (``nl`` an
    #: int32 C-contiguous array, its entries valid indices of ``x`` and ``y``):
    #: each lane's index loaded once and used at once
    gather_list = _gather_list
