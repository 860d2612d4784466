"""The bin's random numbers drawn inline, for numpy's PCG64 generator.

The avalanche loop draws a uniform key for every grain it schedules. Through
``Generator.random()`` that is a call through a function pointer into
numpy, and around a call the compiled loop must save and restore the values
it keeps in registers. For numpy's ``PCG64`` bit generator the step is a
few integer operations: ``next_double`` here does them in place, on the
generator's own state in memory, so that it draws exactly the numbers
``rng.random()`` draws and the two can be mixed on one stream.

PCG64 (XSL-RR 128/64, numpy's default): the 128-bit state advances as
``s = s * MULT + inc`` (mod 2^128), the output is the 64-bit xor of the
new state's halves rotated right by its top six bits, and a double is the
top 53 bits of the output times 2^-53. The state is read where numpy's C
code keeps it (a 128-bit integer on platforms whose compilers have one);
``inline_ok`` checks once, against ``rng.random()``, that this platform's
numpy keeps it there, and the bins use the inline draws only if so.
"""

import functools

import numpy as np
from llvmlite import ir
from numba import config, njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from ..config import hot_kernel
from .state import F_PCG64

#: the 128-bit multiplier of PCG64 (PCG_DEFAULT_MULTIPLIER_128)
MULT = 0x2360ED051FC65DA44385DF649FCCF645

if config.DISABLE_JIT:

    def pcg64_next_double(rng):
        """The next ``rng.random()`` of a PCG64 generator."""
        return rng.random()

else:
    from numba.np.random.generator_core import _bit_gen_type

    @intrinsic
    def pcg64_next_double(typingctx, rng):
        """The next ``rng.random()`` of a PCG64 generator (only PCG64)."""
        if not isinstance(rng, types.NumPyRandomGeneratorType):
            return None

        def codegen(context, builder, sig, args):
            i64 = ir.IntType(64)
            i128 = ir.IntType(128)
            gen = cgutils.create_struct_proxy(sig.args[0])(context, builder, value=args[0])
            bg = cgutils.create_struct_proxy(_bit_gen_type)(context, builder,
                                                            value=gen.bit_generator)
            # numpy's pcg64_state starts with a pointer to {state, inc}
            state = builder.inttoptr(bg.state_address, i128.as_pointer().as_pointer())
            ps = builder.load(state)
            s = builder.load(ps)
            s.align = 16
            inc = builder.load(builder.gep(ps, [ir.Constant(ir.IntType(32), 1)]))
            inc.align = 16
            s = builder.add(builder.mul(s, ir.Constant(i128, MULT)), inc)
            builder.store(s, ps).align = 16
            x = builder.xor(builder.trunc(builder.lshr(s, ir.Constant(i128, 64)), i64),
                            builder.trunc(s, i64))
            rot = builder.trunc(builder.lshr(s, ir.Constant(i128, 122)), i64)
            fshr = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(i64, [i64, i64, i64]), "llvm.fshr.i64")
            out = builder.call(fshr, [x, x, rot])
            d = builder.uitofp(builder.lshr(out, ir.Constant(i64, 11)), ir.DoubleType())
            return builder.fmul(d, ir.Constant(ir.DoubleType(), 1.0 / 9007199254740992.0))

        return types.float64(rng), codegen


@hot_kernel(inline=True)
def next_double(rng, fl):
    """``rng.random()``, drawn inline when ``fl[F_PCG64]`` says the bin's
    generator is PCG64."""
    if fl[F_PCG64] != 0.0:
        return pcg64_next_double(rng)
    return rng.random()


@njit(cache=True)
def draws(rng, fl, out):
    """Fill ``out`` with ``next_double(rng, fl)``."""
    for i in range(out.shape[0]):
        out[i] = next_double(rng, fl)


@functools.cache
def inline_ok():
    """True if the inline draws are ``rng.random()``'s on this platform.

    Draws 64 numbers of a fresh PCG64 both ways; the bins draw inline only
    if they agree (numpy built without 128-bit integers keeps the state in
    another layout).
    """
    fl = np.zeros(2)
    fl[F_PCG64] = 1.0
    out = np.empty(64)
    draws(np.random.Generator(np.random.PCG64(20251215)), fl, out)
    ref = np.random.Generator(np.random.PCG64(20251215)).random(64)
    return bool(np.array_equal(out, ref))


def uses_inline(rng):
    """True if the kernels may draw the keys of ``rng`` inline: its bit
    generator is numpy's PCG64 itself (not a subclass) and ``inline_ok``."""
    return type(rng.bit_generator) is np.random.PCG64 and inline_ok()
