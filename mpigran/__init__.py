"""mpigran: clogging and internal avalanches in a 2D granular bin.

The pseudo-dynamics model of Manna and Herrmann: discs fall and roll in a
periodic bin, drain through a hole, clog with arches and flow again when an
arch is broken. See ``docs/model.md``.
"""

import os

#: Environment variables in which MPI launchers (MPICH, Open MPI, PMIx) give
#: a process its rank.
LAUNCHER_RANK_VARS = ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "PMIX_RANK")
#: ... and the number of ranks it started.
LAUNCHER_SIZE_VARS = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE")

if any(v in os.environ for v in LAUNCHER_RANK_VARS):
    # an MPI rank: the ranks are the parallelism, one per core; a BLAS thread
    # pool per rank would compete with the other ranks for the cores (set
    # before numpy is first imported, else it has no effect)
    for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

from .bin import Bin, InvariantError  # noqa: E402

__version__ = "0.1.0"
__all__ = ["Bin", "InvariantError", "__version__"]
