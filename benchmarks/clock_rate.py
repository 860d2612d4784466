"""The clock rate a core runs at, measured, for turning nanoseconds into cycles.

Run on demand (not part of the tests; needs a C compiler, ``cc`` or ``$CC``)::

    python benchmarks/clock_rate.py [--repeat 5]

``/proc/cpuinfo`` gives a nominal frequency, but a core may run faster
(turbo) or slower, and in a virtual machine without performance counters
the cycles of a kernel cannot be counted. This script times a chain of
dependent 64-bit integer multiplications (``imul``, a latency of 3 cycles
on every x86-64 core of the last decade; a chain of ``add`` is no clock on
cores that fold dependent adds of constants), 8e9 of them, and prints
``3 * multiplications / seconds`` for each of ``--repeat`` runs and their
median. Run it beside a timed benchmark: on a shared machine the rate
follows the load and the cooling.
"""

import argparse
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

CHAIN_C = r"""
#include <stdio.h>
#include <time.h>
int main(void) {
    struct timespec a, b;
    long x = 3, n = 2000000000L;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (long i = 0; i < n; i++)
        __asm__ volatile("imul %0, %0\n\timul %0, %0\n\timul %0, %0\n\timul %0, %0"
                         : "+r"(x));
    clock_gettime(CLOCK_MONOTONIC, &b);
    double s = (b.tv_sec - a.tv_sec) + 1e-9 * (b.tv_nsec - a.tv_nsec);
    printf("%.4f %ld\n", 3.0 * 4.0 * n / s / 1e9, x & 1);
    return 0;
}
"""


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=5)
    args = p.parse_args(argv)
    cc = shlex.split(os.environ.get("CC", "cc"))
    with tempfile.TemporaryDirectory(prefix="clock_rate.") as tmp:
        src, exe = Path(tmp) / "chain.c", Path(tmp) / "chain"
        src.write_text(CHAIN_C)
        r = subprocess.run([*cc, "-O2", "-o", str(exe), str(src)], capture_output=True,
                           text=True)
        if r.returncode != 0:
            sys.exit(f"clock_rate: the C compiler failed:\n{r.stderr}")
        rates = []
        for _ in range(args.repeat):
            out = subprocess.run([str(exe)], capture_output=True, text=True, check=True)
            rates.append(float(out.stdout.split()[0]))
            print(f"{rates[-1]:.3f} GHz", flush=True)
    print(f"median {statistics.median(rates):.3f} GHz over {len(rates)} runs")


if __name__ == "__main__":
    main()
