"""The command line: ``mpigran VERB ...`` (also ``python -m mpigran``).

Verbs:

``run [JOB.toml] [-o OUT.h5]``
    Run a job (``jobs/default.toml`` without one), on the MPI ranks it was
    started with (``mpiexec -n 2 ...``) or in one process.
``info FILE.h5``
    What a file holds.

Bad input is refused with one line on stderr and exit code 2, before any
work starts and without touching any file.
"""

import argparse
import os
import signal
import sys
from pathlib import Path

import numpy as np

#: The default job: a small real Fig. 4-style sweep.
DEFAULT_JOB = Path(__file__).resolve().parents[1] / "jobs" / "default.toml"

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input: reported in one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(message)


def _run_parser():
    p = _Parser(prog="mpigran run", description="Run a job of clogging bins.")
    p.add_argument("job", nargs="?", help="job file (TOML); default: jobs/default.toml")
    p.add_argument("-o", "--output", help="HDF5 output file; default: JOB.h5 in this folder")
    p.add_argument("--resume", action="store_true",
                   help="continue the interrupted run in the output file")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.add_argument("--debug", action="store_true",
                   help="one process, invariant checks after every move")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--checkpoint-every", type=float, default=5.0, metavar="SECONDS",
                   help="least seconds between checkpoints (default 5)")
    return p


def _launcher_rank():
    """This process's rank as the MPI launcher set it (0 without one)."""
    for var in ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "PMIX_RANK"):
        if os.environ.get(var, "").isdigit():
            return int(os.environ[var])
    return 0


def _fail(msg, rank=None):
    if rank is None:
        rank = _launcher_rank()
    if rank == 0:
        print(f"mpigran: error: {msg}", file=sys.stderr, flush=True)
    return EXIT_USAGE


def _prepare(args):
    """Check the command line and the job; return (job, out, results)."""
    from .h5io import FormatError, Results, read_job_text
    from .job import JobError, parse_job, read_job

    if args.resume and args.overwrite:
        raise UsageError("--resume and --overwrite exclude each other")
    if args.checkpoint_every < 0:
        raise UsageError("--checkpoint-every must be >= 0")
    job_path = Path(args.job) if args.job else DEFAULT_JOB
    out = Path(args.output) if args.output else Path(job_path.stem + ".h5")
    if not out.parent.exists():
        raise UsageError(f"{out}: the folder {out.parent} does not exist")
    if out.is_dir():
        raise UsageError(f"{out}: is a folder")
    try:
        if args.resume:
            if not out.exists():
                raise UsageError(f"{out}: nothing to resume (no such file)")
            text = read_job_text(out)
            job = parse_job(text, source=str(out))
            if args.job:
                given = read_job(job_path)
                if given.text != job.text:
                    raise UsageError(f"{out}: was written for another job than {job_path}")
            results = Results.read(out, job)
            if results.complete():
                raise UsageError(f"{out}: the run is complete; nothing to resume")
        else:
            job = read_job(job_path)
            results = None
            if out.exists() and not args.overwrite:
                raise UsageError(f"{out}: exists (use --overwrite to replace it, or --resume)")
    except (JobError, FormatError) as err:
        raise UsageError(str(err)) from None
    if not os.access(out.parent, os.W_OK):
        raise UsageError(f"{out}: the folder {out.parent} is not writable")
    return job, out, results


def table(results):
    """Per scene: avalanches, mean rho with its standard error, P(1).

    The standard error is that of the mean over replicas (their spread is
    the honest error, see docs/format.md) when there are two or more, else
    over blocks.
    """
    job = results.job
    lines = [f"{'scene':<24} {'avalanches':>10} {'<rho>':>9} {'+-':>7} {'P(1)':>7}"]
    for s in job.scenes:
        i = s.index
        n = int(results.total(i, "avalanches"))
        if "rho" not in s.observe or n == 0:
            lines.append(f"{s.name:<24} {n:>10d} {'-':>9} {'-':>7} {'-':>7}")
            continue
        mean = results.total(i, "rho_sum") / n
        p1 = results.total(i, "rho")[1] / n
        se = _stderr(results, i)
        lines.append(f"{s.name:<24} {n:>10d} {mean:>9.4f} {se:>7.4f} {p1:>7.4f}")
    return "\n".join(lines)


def _stderr(results, i):
    fin = results.finished(i)
    sums = results.blocks[i]["rho_sum"]
    nav = results.blocks[i]["avalanches"]
    per_rep = []
    for j in range(results.job.replicas):
        k = nav[j][fin[j]].sum()
        if k > 0:
            per_rep.append(sums[j][fin[j]].sum() / k)
    if len(per_rep) >= 2:
        return float(np.std(per_rep, ddof=1) / np.sqrt(len(per_rep)))
    means = sums[fin] / np.maximum(nav[fin], 1)
    if len(means) >= 2:
        return float(np.std(means, ddof=1) / np.sqrt(len(means)))
    return float("nan")


def cmd_run(argv):
    """``mpigran run``: returns the exit code."""
    args = _run_parser().parse_args(argv)
    from .ensemble import Stop, run_job, warm_up, world

    comm = world(debug=args.debug)
    rank = comm.rank
    try:
        job, out, results = _prepare(args)
    except UsageError as err:
        return _fail(err, rank)
    stop = Stop()
    stop.install()
    try:
        warm_up(comm)
        results, signame = run_job(job, out, comm, results=results if rank == 0 else None,
                                   debug=args.debug, quiet=args.quiet,
                                   checkpoint_every=args.checkpoint_every, stop=stop)
    except Exception as err:  # a fault on this rank ends every rank
        msg = f"mpigran: error on rank {rank}: {type(err).__name__}: {err}"
        print(msg, file=sys.stderr, flush=True)
        if os.environ.get("MPIGRAN_TRACEBACK"):
            import traceback

            traceback.print_exc()
        if comm.size > 1:
            comm.Abort(1)
        return 1
    if signame:
        if rank == 0:
            print(f"mpigran: interrupted by {signame}: {out} holds {results.blocks_done()} "
                  f"of {results.blocks_total()} blocks; continue with --resume",
                  file=sys.stderr, flush=True)
        return 128 + int(signal.Signals[signame])
    if rank == 0:
        print(table(results))
        print(f"wrote {out}")
    return 0


def cmd_info(argv):
    """``mpigran info FILE``: job, scenes, avalanches, status, seed."""
    p = _Parser(prog="mpigran info", description="What an mpigran file holds.")
    p.add_argument("file")
    args = p.parse_args(argv)
    from .h5io import FormatError, open_file

    path = Path(args.file)
    try:
        with open_file(path) as f:
            a = f.attrs
            print(f"{path}: mpigran {a['mpigran_version']}, status {a['status']}, "
                  f"seed {a['seed']}, {a['ranks']} rank(s), "
                  f"{a['blocks_done']} of {a['blocks_total']} blocks")
            for name, g in f["scenes"].items():
                obs = ",".join(o.decode() for o in g.attrs["observe"])
                print(f"  {name}: N={g.attrs['N']} Lx={g.attrs['Lx']:g} R={g.attrs['R']:g} "
                      f"delta={g.attrs['delta']:g} eps={g.attrs['eps']:g}  "
                      f"{g.attrs['avalanches']} avalanches  observe={obs}")
    except FormatError as err:
        return _fail(err)
    return 0


VERBS = {"run": cmd_run, "info": cmd_info}


def main(argv=None):
    """Entry point of the ``mpigran`` script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else EXIT_USAGE
    verb, rest = argv[0], argv[1:]
    if verb not in VERBS:
        return _fail(f"unknown command '{verb}' (one of: {', '.join(VERBS)})")
    try:
        return VERBS[verb](rest)
    except UsageError as err:
        return _fail(err)
