"""Options shared by every Numba kernel of mpigran.

One place decides how the kernels are compiled, so that a user can switch
them (e.g. ``NUMBA_DISABLE_JIT=1`` for coverage and debugging) without
touching any decorator.

The on-disk cache. Numba re-validates a cached kernel against the time stamp
of its own source file only, not of the kernels it calls in other files, so
after an edit of ``moves.py`` a cached ``dynamics.run_active`` would still
run the old move. The kernels are therefore cached in a folder named after a
hash of all kernel sources: any edit compiles afresh, and the folders of
earlier sources are deleted. A user's own ``NUMBA_CACHE_DIR`` is respected
as it is (and never pruned).
"""

import hashlib
import os
import shutil
from pathlib import Path

from numba import config as numba_config
from numba import njit

_KERNELS = Path(__file__).parent / "kernels"


def source_hash(folder=_KERNELS):
    """Hash of the kernel sources in ``folder`` (and of this file)."""
    h = hashlib.sha256()
    for p in sorted(Path(folder).glob("*.py")) + [Path(__file__)]:
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _cache_dir():
    base = Path(__file__).parent / "__pycache__"
    if not os.access(Path(__file__).parent, os.W_OK):
        base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "mpigran"
    return base / f"numba-{source_hash()}"


def prune_caches(current):
    """Delete the caches of other kernel sources next to ``current``.

    Every edit of a kernel makes a new cache folder; the old ones can never
    be used again (their sources are gone), so they are removed.
    """
    current = Path(current)
    if not current.parent.is_dir():
        return
    for old in current.parent.glob("numba-*"):
        if old.name != current.name and old.is_dir():
            shutil.rmtree(old, ignore_errors=True)


if not os.environ.get("NUMBA_CACHE_DIR"):
    _dir = _cache_dir()
    prune_caches(_dir)
    numba_config.CACHE_DIR = str(_dir)

#: Options handed to every ``@njit``. ``fastmath`` stays off: the geometry is
#: exact only with IEEE arithmetic (no reassociation, correct ``sqrt``), and
#: ``error_model="numpy"`` drops the Python division checks from hot loops.
JIT_OPTIONS = {"cache": True, "fastmath": False, "error_model": "numpy", "nogil": True}


def kernel(func):
    """Compile ``func`` with the project's kernel options."""
    return njit(**JIT_OPTIONS)(func)


def hot_kernel(func=None, *, inline=False):
    """Compile a kernel of the innermost loop: no reference counting.

    A compiled function increments and decrements the reference count of
    every array argument on entry and exit, two calls per array per call,
    which in the avalanche loop cost more than the geometry. Functions
    compiled without Numba's runtime (``_nrt=False``) do none of it. They
    must not allocate and raise only constant exceptions (an exception with
    values allocates): they report errors by return code instead.

    ``@hot_kernel(inline=True)`` also inlines the function into its callers
    (Numba IR inlining): the per-move kernels take a dozen arrays and the
    scene's constants, and a call costs more than passing them in registers.
    """
    if func is None:
        return lambda f: hot_kernel(f, inline=inline)
    if inline:
        return njit(**JIT_OPTIONS, _nrt=False, inline="always")(func)
    return njit(**JIT_OPTIONS, _nrt=False)(func)
