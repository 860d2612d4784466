"""Options shared by every Numba kernel of mpigran.

One place decides how the kernels are compiled, so that a user can switch
them (e.g. ``NUMBA_DISABLE_JIT=1`` for coverage and debugging) without
touching any decorator.
"""

from numba import njit

#: Options handed to every ``@njit``. ``fastmath`` stays off: the geometry is
#: exact only with IEEE arithmetic (no reassociation, correct ``sqrt``), and
#: ``error_model="numpy"`` drops the Python division checks from hot loops.
JIT_OPTIONS = {"cache": True, "fastmath": False, "error_model": "numpy", "nogil": True}


def kernel(func):
    """Compile ``func`` with the project's kernel options."""
    return njit(**JIT_OPTIONS)(func)


