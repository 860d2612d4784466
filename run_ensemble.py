#!/usr/bin/env python
"""Run a job of clogging bins: ``mpiexec -n 2 python run_ensemble.py [JOB.toml] [-o OUT.h5]``.

The same as ``mpigran run``; see ``python run_ensemble.py --help``.
"""

import sys

from mpigran.cli import main

if __name__ == "__main__":
    sys.exit(main(["run", *sys.argv[1:]]))
