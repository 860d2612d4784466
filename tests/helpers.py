"""What several test files need: the repository, ``mpiexec``, the
``mpigran`` command run as a subprocess, and the closest pair of a bin."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: the launcher of the PyPI ``mpich`` wheel, beside this Python, else on PATH
MPIEXEC = str(Path(sys.executable).parent / "mpiexec")
if not Path(MPIEXEC).exists():
    MPIEXEC = "mpiexec"


def min_pair_distance(x, y, Lx):
    """The smallest centre distance over all pairs (brute force, minimum
    image in ``x`` with period ``Lx``)."""
    dx = x[:, None] - x[None, :]
    dx -= Lx * np.round(dx / Lx)
    d = np.hypot(dx, y[:, None] - y[None, :])
    np.fill_diagonal(d, np.inf)
    return d.min()


def run_group(cmd, timeout, env=None, **kw):
    """``subprocess.run(cmd)`` in a process group of its own, with extra
    environment ``env``. On a timeout the whole group is killed, the ranks
    that ``mpiexec`` started included (killing ``mpiexec`` alone leaves
    them running), and ``TimeoutExpired`` raised."""
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=dict(os.environ, **(env or {})), start_new_session=True, **kw)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        kill_group(p)
        raise
    return subprocess.CompletedProcess(cmd, p.returncode, out, err)


def signal_and_wait(p, signum, timeout=120):
    """Send ``signum`` to ``p`` (started with a session of its own) and wait
    for it to end; return its stderr. A process that does not end within
    ``timeout`` has its whole group killed and ``TimeoutExpired`` raised."""
    p.send_signal(signum)
    try:
        _, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        kill_group(p)
        raise
    return err


def kill_group(p):
    """SIGKILL the process group of ``p`` (started with a session of its own)."""
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    p.communicate()


def mpigran(*args, ranks=None, env=None, cwd=ROOT, timeout=300):
    """Run ``python -m mpigran ARGS`` (under ``mpiexec -n RANKS`` if given)
    with extra environment ``env``; return the ``CompletedProcess``."""
    cmd = [sys.executable, "-m", "mpigran", *map(str, args)]
    if ranks:
        cmd = [MPIEXEC, "-n", str(ranks), *cmd]
    return run_group(cmd, timeout, env=env, cwd=cwd)


def run_job(folder, text, stem="run", ranks=None, timeout=600):
    """Write the job ``text`` to ``folder/STEM.toml`` and run it with
    ``mpigran run`` into ``folder/STEM.h5`` (asserting success); return both
    paths."""
    job = Path(folder) / f"{stem}.toml"
    job.write_text(text)
    out = Path(folder) / f"{stem}.h5"
    r = mpigran("run", job, "-o", out, "--quiet", ranks=ranks, timeout=timeout)
    assert r.returncode == 0, r.stderr
    return job, out
