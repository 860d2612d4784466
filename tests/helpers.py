"""What several test files need: the repository, ``mpiexec``, the
``mpigran`` command run in this process or as the console script, and the
closest pair of a bin."""

import contextlib
import io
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
#: the console script ``mpigran`` that ``pip install`` put beside this Python
SCRIPT = str(Path(sys.executable).parent / "mpigran")
if not Path(SCRIPT).exists():
    SCRIPT = "mpigran"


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


def mpigran(*args, ranks=None, env=None, cwd=ROOT, timeout=300, script=False):
    """Run the ``mpigran`` command line with ``ARGS``; return a
    ``CompletedProcess`` (exit code, stdout, stderr).

    By default in this process, through the entry point ``cli.main(argv)``
    with stdout and stderr captured and ``cwd`` as the working directory:
    no interpreter start and no kernel load per call. Under ``mpiexec -n
    RANKS``, with extra environment ``env``, or with ``script=True`` it runs
    the real console script (``mpigran`` beside this Python) in a process
    of its own, killed after ``timeout`` seconds.
    """
    argv = [str(a) for a in args]
    if ranks or env or script:
        cmd = [SCRIPT, *argv]
        if ranks:
            cmd = [MPIEXEC, "-n", str(ranks), *cmd]
        return run_group(cmd, timeout, env=env, cwd=cwd)
    return in_process(argv, cwd=cwd)


def in_process(argv, cwd=ROOT):
    """``cli.main(argv)`` in this process, in folder ``cwd``, with stdout and
    stderr captured; returns a ``CompletedProcess``. A ``SystemExit`` (from
    ``--help``) gives its code."""
    from mpigran import cli

    out, err = io.StringIO(), io.StringIO()
    with contextlib.chdir(cwd), contextlib.redirect_stdout(out), \
            contextlib.redirect_stderr(err):
        try:
            code = cli.main(list(argv))
        except SystemExit as stop:
            code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
    return subprocess.CompletedProcess(["mpigran", *argv], code, out.getvalue(),
                                       err.getvalue())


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
