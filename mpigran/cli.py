"""The command line: ``mpigran VERB ...`` (also ``python -m mpigran``).

Verbs:

``run [JOB.toml] [-o OUT.h5]``
    Run a job (``jobs/default.toml`` without one), on the MPI ranks it was
    started with (``mpiexec -n 2 ...``) or in one process.
``info FILE.h5``
    What a file holds.
``fit FILE.h5 [--json]``
    The paper's laws fitted with error bars; also written into the file.
``diagnose FILE.h5 [--target-error E] [--skip K] [--scan-discard] [--replicas] ...``
    Steady state and replica scatter per scene: within- and
    between-replica variance, R_hat, drift, and the replicas a standard
    error needs.
``merge A.h5 B.h5 ... -o M.h5``
    One file of runs of the same job with different seeds.
``plot FILE.h5 -o DIR``
    The paper's figures as PNG.
``bench accuracy [-o OUT.h5] [--scale paper|small] [--delta LIST] [--eps LIST]``
    Throughput and observables against ``delta`` and ``eps``, on the MPI
    ranks it was started with; ``--report FILE`` redoes the report only.

Bad input is refused with one line on stderr and exit code 2, before any
work starts and without touching any file.
"""

import argparse
import math
import os
import signal
import sys
import time
from pathlib import Path

from . import LAUNCHER_RANK_VARS, LAUNCHER_SIZE_VARS

#: The default job: a small real Fig. 4-style sweep.
DEFAULT_JOB = Path(__file__).resolve().parents[1] / "jobs" / "default.toml"

EXIT_USAGE = 2
#: exit code of an analysis verb whose output could not be written
EXIT_IO = 1
#: exit code when the reader of the output closed the pipe (128 + SIGPIPE)
EXIT_PIPE = 128 + signal.SIGPIPE
#: seconds between a rank's error message and its MPI_Abort, for the
#: launcher to forward the message before it ends the job
ABORT_GRACE = 0.5


class Terminated(BaseException):
    """SIGTERM while a command that only reads and writes files works: raised
    so that the writers remove their temporary files as they unwind."""


def _raise_terminated(signum, frame):
    raise Terminated(signum)


class terminate_unwinds:
    """Within the block, SIGTERM raises ``Terminated`` instead of ending the
    process at once (the default), so that a temporary file being written
    is removed, not left behind; the previous handler is given back after.
    Only in the main thread, and never around MPI work (a rank that unwinds
    alone could leave the others waiting)."""

    def __enter__(self):
        self.previous = None
        try:
            self.previous = signal.signal(signal.SIGTERM, _raise_terminated)
        except ValueError:  # not the main thread: leave the default
            pass
        return self

    def __exit__(self, *exc):
        if self.previous is not None:
            signal.signal(signal.SIGTERM, self.previous)
        return False


class UsageError(Exception):
    """Bad input: reported in one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(message)


def _run_parser():
    from .job import TARGETS

    p = _Parser(prog="mpigran run", description="Run a job of clogging bins.")
    p.add_argument("job", nargs="?", help="job file (TOML); default: jobs/default.toml")
    p.add_argument("-o", "--output", help="HDF5 output file; default: JOB.h5 in this folder")
    p.add_argument("--resume", action="store_true",
                   help="continue the interrupted run in the output file")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.add_argument("--debug", action="store_true",
                   help="one process, invariant checks after every move")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--seed", type=int, metavar="SEED",
                   help="master seed instead of the job's (e.g. one per task of a job array; "
                        "merge the files with mpigran merge)")
    p.add_argument("--checkpoint-every", type=float, default=5.0, metavar="SECONDS",
                   help="least seconds between checkpoints (default 5)")
    p.add_argument("--target-error", type=float, metavar="X",
                   help="stop measuring a scene once the jackknife standard error of its "
                        "main number is below X with 84%% confidence (at least 8 replicas; "
                        "the job's measure is then a maximum)")
    p.add_argument("--target", choices=list(TARGETS), default=None,
                   help="the main number of --target-error (default mean_rho)")
    return p


def _launcher_value(names, default):
    """The first of the environment variables ``names`` that the MPI
    launcher set to a number, else ``default``."""
    for var in names:
        if os.environ.get(var, "").isdigit():
            return int(os.environ[var])
    return default


def _launcher_rank():
    """This process's rank as the MPI launcher set it (0 without one)."""
    return _launcher_value(LAUNCHER_RANK_VARS, 0)


def _launcher_size():
    """The number of ranks the MPI launcher started (1 without one)."""
    return _launcher_value(LAUNCHER_SIZE_VARS, 1)


def _to_stderr(msg):
    """Print ``msg`` on stderr; nothing if stderr is gone (a closed pipe)."""
    try:
        print(msg, file=sys.stderr, flush=True)
    except OSError:
        pass


def _drop_stdout():
    """Point stdout at the null device, so that the interpreter's last flush
    of what could not be written raises nothing at exit."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def _one_line(msg):
    """``msg`` with every run of white space (newlines too) as one space."""
    return " ".join(str(msg).split())


def os_error_text(err):
    """One line for an ``OSError``: its message and the file it names."""
    what = err.strerror or str(err)
    return f"{what}: {err.filename}" if err.filename else what


def _fail(msg, rank=None):
    if rank is None:
        rank = _launcher_rank()
    if rank == 0:
        # if stderr is gone, the exit code says it
        _to_stderr(f"mpigran: error: {_one_line(msg)}")
    return EXIT_USAGE


def _prepare(args, job_text=None):
    """Check the command line and the job; return (job, out, results).

    ``job_text`` is a job made by the program (``bench``) instead of a file.
    """
    from .h5io import FormatError, Results, read_job_text
    from .job import JobError, parse_job, read_job

    if args.resume and args.overwrite:
        raise UsageError("--resume and --overwrite exclude each other")
    if not (math.isfinite(args.checkpoint_every) and args.checkpoint_every >= 0):
        raise UsageError(f"--checkpoint-every {args.checkpoint_every}: must be a number of "
                         "seconds >= 0")
    if args.seed is not None:
        if args.resume:
            raise UsageError("--seed and --resume exclude each other (a resumed run keeps "
                             "its seed)")
        if not 0 <= args.seed < 2**63:
            raise UsageError(f"--seed {args.seed}: must be an integer in [0, 2^63)")
    job_path = Path(args.job) if args.job else DEFAULT_JOB
    out = Path(args.output) if args.output else Path(job_path.stem + ".h5")
    if not out.parent.exists():
        raise UsageError(f"{out}: the folder {out.parent} does not exist")
    if out.is_dir():
        raise UsageError(f"{out}: is a folder")
    if job_text is None and job_path.exists() and out.exists() and os.path.samefile(job_path,
                                                                                    out):
        raise UsageError(f"{out}: is the job file")
    try:
        if args.resume:
            if not out.exists():
                raise UsageError(f"{out}: nothing to resume (no such file)")
            if args.target_error is not None or args.target:
                raise UsageError("--target-error and --target do not go with --resume (a "
                                 "resumed run keeps its target)")
            text, seed, target_error, target = read_job_text(out, with_seed=True)
            job = parse_job(text, source=str(out))
            job.seed = seed
            job.set_target(target_error, target)
            if args.job:
                given = read_job(job_path)
                if given.text != job.text:
                    raise UsageError(f"{out}: was written for another job than {job_path}")
            results = Results.read(out, job)
            if results.complete():
                raise UsageError(f"{out}: the run is complete; nothing to resume")
        else:
            job = (read_job(job_path) if job_text is None
                   else parse_job(job_text, source="the generated job"))
            if args.seed is not None:
                job.seed = args.seed
            te, target = args.target_error, args.target
            if te is not None:
                job.set_target(te, target)
            elif target is not None:
                if job.target_error is None:
                    raise UsageError("--target names the number of --target-error; give both")
                job.set_target(job.target_error, target)
            results = None
            if out.exists() and not args.overwrite:
                raise UsageError(f"{out}: exists (use --overwrite to replace it, or --resume)")
    except (JobError, FormatError) as err:
        raise UsageError(str(err)) from None
    need, have = Results.memory_needed(job), _physical_memory()
    if have and need > have:
        raise UsageError(
            f"the job's results need {need / 2**30:.3g} GiB of memory on rank 0 "
            f"({job.replicas} replicas x {job.blocks} blocks of {len(job.scenes)} scene(s)), "
            f"more than this machine's {have / 2**30:.3g} GiB: fewer replicas, blocks or "
            "observables")
    if not os.access(out.parent, os.W_OK):
        raise UsageError(f"{out}: the folder {out.parent} is not writable")
    # rank 0 alone then makes a file there, the lock (``_lock``): a probe on
    # every rank would be a storm of files on a cluster's file system
    return job, out, results


def _physical_memory():
    """Bytes of memory of this machine (0 if the system does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 0


def _check_writable(out):
    """Refuse ``out`` unless a file can be made in its folder: a temporary
    file is made there and removed (``os.access`` cannot tell, e.g. for
    root or on a read-only mount)."""
    import tempfile

    if not os.access(out.parent, os.W_OK):
        raise UsageError(f"{out}: the folder {out.parent} is not writable")
    try:
        with tempfile.NamedTemporaryFile(dir=out.parent, prefix=f".{out.name}.", suffix=".probe"):
            pass
    except OSError as err:
        raise UsageError(f"{out}: cannot write in the folder {out.parent} "
                         f"({err.strerror or err})") from None


def cmd_run(argv):
    """``mpigran run``: returns the exit code."""
    args = _run_parser().parse_args(argv)
    code, results, out = execute(args)
    if code == 0 and results is not None:
        from .fit import fit_data, table

        print(table(fit_data(results.data())))
        print(f"wrote {out} (running took {results.run_seconds:.1f} s on {results.ranks} "
              f"rank(s): the piles, discards and blocks, without start-up and this table)")
    return code


def execute(args, job_text=None):
    """Run the job of a parsed ``run`` command line (or ``job_text``) on
    the MPI ranks this process belongs to.

    Returns
    -------
    (int, h5io.Results or None, Path or None)
        The exit code, and on rank 0 after a full run the results and the
        output file (None elsewhere).
    """
    from .ensemble import world

    if args.debug and _launcher_size() > 1:
        # every rank would run the whole job and write the same file
        return _fail(f"--debug runs the job in one process, but the launcher started "
                     f"{_launcher_size()} ranks: start it without mpiexec"), None, None
    comm = world(debug=args.debug)
    rank = comm.rank
    try:
        job, out, results = _prepare(args, job_text)
    except UsageError as err:
        return _fail(err, rank), None, None
    # one run at a time writes a file: rank 0 holds a lock on it until it ends
    lock, busy = _lock(out) if rank == 0 else (None, None)
    busy = comm.bcast(busy, root=0)
    if busy:
        return _fail(busy, rank), None, None
    try:
        return _execute(args, comm, job, out, results)
    finally:
        if lock is not None:
            _unlock(lock)


def _lock_path(out):
    return out.parent / f".{out.name}.lock"


def _lock(out):
    """Take the lock of the output ``out`` (an ``flock`` on a file beside
    it, released by the system when the process ends, even if killed).

    Returns
    -------
    (file or None, str or None)
        The open lock file, or None and the message of why it is taken (or
        of why no file can be made there); ``(None, None)`` on a file
        system without locks.
    """
    import fcntl

    path = _lock_path(out)
    while True:
        try:
            fh = open(path, "a+")
        except OSError as err:
            return None, f"{out}: cannot make its lock file {path} ({err.strerror or err})"
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "another process"
            fh.close()
            return None, (f"{out}: another run is writing it ({holder}); wait for it to "
                          "end, or stop it")
        except OSError:
            # a file system without locks (some cluster mounts): run unlocked,
            # as before there were locks
            fh.close()
            try:
                os.unlink(path)
            except OSError:
                pass
            return None, None
        try:
            if os.stat(path).st_ino == os.fstat(fh.fileno()).st_ino:
                break
        except FileNotFoundError:
            pass
        fh.close()  # the run that held it removed the file meanwhile: take a new one
    fh.seek(0)
    fh.truncate()
    fh.write(f"pid {os.getpid()}\n")
    fh.flush()
    return fh, None


def _unlock(fh):
    """Remove the lock file and release the lock."""
    try:
        os.unlink(fh.name)
    except OSError:
        pass
    fh.close()


def _execute(args, comm, job, out, results):
    """``execute`` once the command line is checked and the output locked."""
    from .ensemble import Stop, run_job, warm_up

    rank = comm.rank
    if rank == 0 and args.resume:
        from .h5io import remove_stale_temps

        remove_stale_temps(out)  # what a write killed mid-way left behind
    # the kernels first, with the default signal handlers: a signal in the
    # warm-up ends the process before any work (the output is not written
    # yet); from the install on, a signal halts the kernel and checkpoints
    warm_up(comm)
    stop = Stop()
    stop.install()
    try:
        t0 = time.perf_counter()
        try:
            results, signame = run_job(job, out, comm, results=results if rank == 0 else None,
                                       debug=args.debug, quiet=args.quiet,
                                       checkpoint_every=args.checkpoint_every, stop=stop)
        finally:
            stop.uninstall()
    except Exception as err:  # a fault on this rank ends every rank
        # even with stderr gone the other ranks must still be ended
        _to_stderr(f"mpigran: error on rank {rank}: {type(err).__name__}: {_one_line(err)}")
        if os.environ.get("MPIGRAN_TRACEBACK"):
            import traceback

            traceback.print_exc()
        if comm.size > 1:
            # Abort kills every process of the job at once, and the launcher
            # may drop what this one wrote just before (tests/test_faults.py
            # once saw the message lost): give it time to forward it
            time.sleep(ABORT_GRACE)
            comm.Abort(1)
        return 1, None, None
    if signame:
        if rank == 0:
            print(f"mpigran: interrupted by {signame}: {out} holds {results.blocks_done()} "
                  f"of {results.blocks_total()} blocks; continue with --resume",
                  file=sys.stderr, flush=True)
        return 128 + int(signal.Signals[signame]), None, None
    if rank == 0:
        results.run_seconds = time.perf_counter() - t0
    return 0, (results if rank == 0 else None), out


def _range(text, name):
    try:
        lo, hi = (float(v) for v in text.split(":"))
    except ValueError:
        raise UsageError(f"{name} {text!r}: must be LO:HI, two numbers") from None
    if not (0 < lo < hi):
        raise UsageError(f"{name} {text!r}: must have 0 < LO < HI")
    return lo, hi


def cmd_fit(argv):
    """``mpigran fit FILE``: the fits, as a table or JSON; ``/fits`` into the file."""
    p = _Parser(prog="mpigran fit", description="Fit the paper's laws with error bars.")
    p.add_argument("file")
    p.add_argument("--json", action="store_true", help="print the fits as JSON")
    p.add_argument("--markdown", action="store_true", help="print the fits as Markdown tables")
    p.add_argument("--lsq-range", metavar="LO:HI",
                   help="rho range of the least-squares fits (default: <rho> to the last "
                        "log bin with 5 avalanches)")
    p.add_argument("--ds-range", metavar="LO:HI", help="Δs range of the slope fits "
                   "(default 1e-4:1e-1)")
    p.add_argument("--no-write", action="store_true", help="do not write /fits into the file")
    args = p.parse_args(argv)
    import json

    from . import fit
    from .h5io import FormatError, add_fits, load

    lsq = _range(args.lsq_range, "--lsq-range") if args.lsq_range else None
    ds = _range(args.ds_range, "--ds-range") if args.ds_range else fit.DS_RANGE
    path = Path(args.file)
    try:
        seen = os.stat(path)
    except OSError:
        seen = None
    try:
        data = load(path)
    except FormatError as err:
        raise UsageError(str(err)) from None
    fits = fit.fit_data(data, lsq_range=lsq, ds_range=ds)
    if args.json and args.markdown:
        raise UsageError("--json and --markdown exclude each other")
    if args.json:
        print(json.dumps(fits, indent=1))
    elif args.markdown:
        print(fit.markdown(fits))
    else:
        print(fit.table(fits))
    if not args.no_write:
        if not os.access(path.parent, os.W_OK) or not os.access(path, os.W_OK):
            print(f"mpigran: {path} is not writable: /fits not written", file=sys.stderr)
        elif not add_fits(path, fits, seen):
            print(f"mpigran: {path} changed while fitting (a run is writing it): /fits not "
                  "written", file=sys.stderr)
    return 0


def _output(path_text, overwrite, inputs=()):
    out = Path(path_text)
    if not out.parent.exists():
        raise UsageError(f"{out}: the folder {out.parent} does not exist")
    if out.is_dir():
        raise UsageError(f"{out}: is a folder")
    for i in inputs:
        if Path(i).exists() and out.exists() and os.path.samefile(i, out):
            raise UsageError(f"{out}: is also an input")
    if out.exists() and not overwrite:
        raise UsageError(f"{out}: exists (use --overwrite to replace it)")
    _check_writable(out)
    return out


def cmd_merge(argv):
    """``mpigran merge A.h5 B.h5 ... -o M.h5``: one file of the runs' replicas."""
    p = _Parser(prog="mpigran merge",
                description="Merge runs of one job with different seeds into one file.")
    p.add_argument("files", nargs="+")
    p.add_argument("-o", "--output", required=True, help="the merged file")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    args = p.parse_args(argv)
    from .h5io import FormatError, MergeError, load, merge, write_data

    out = _output(args.output, args.overwrite, args.files)
    try:
        datas = [load(f) for f in args.files]
        merged = merge(datas)
    except (FormatError, MergeError) as err:
        raise UsageError(str(err)) from None
    write_data(out, merged)
    n = merged.scenes[0].replicas if merged.scenes else 0
    av = sum(int(sc.total("avalanches")) for sc in merged.scenes)
    print(f"wrote {out}: {len(merged.sources)} runs (seeds "
          f"{', '.join(str(s) for s in merged.seeds)}), {n} replicas per scene, "
          f"{av} avalanches, status {merged.status}")
    return 0


def cmd_info(argv):
    """``mpigran info FILE``: job, scenes, avalanches, status, seeds."""
    p = _Parser(prog="mpigran info", description="What an mpigran file holds.")
    p.add_argument("file")
    args = p.parse_args(argv)
    from .h5io import FormatError, load

    path = Path(args.file)
    try:
        d = load(path)
    except FormatError as err:
        raise UsageError(str(err)) from None
    print(info_text(d))
    return 0


def info_text(d):
    """What ``mpigran info`` prints for a ``RunData``."""
    seeds = ", ".join(str(s) for s in d.seeds)
    kind = f"merge of {len(d.sources)} runs, seeds {seeds}" if d.merged else (
        f"seed {seeds}, {d.ranks[0]} rank(s)")
    target = (f", target: standard error of {d.target} below {d.target_error:g} (84 % confidence)"
              if d.target_error is not None else "")
    lines = [f"{d.path}: mpigran {d.version}, status {d.status}, {kind}, "
             f"{d.blocks_done()} of {d.blocks_total()} blocks{target}"]
    for sc in d.scenes:
        p = sc.params
        obs = ",".join(sc.observe)
        nav = int(sc.total("avalanches"))
        reps = int(sc.finished().any(axis=1).sum())
        extra = ""
        if "rho" in sc.observe and nav:
            extra = f"  <rho>={int(sc.total('rho_sum')) / nav:.3f}"
        cens = int(sc.total("censored"))
        if cens:
            extra += f"  censored={cens}"
        if sc.target_blocks:
            extra += (f"  target reached after {sc.target_blocks} blocks: {d.target} = "
                      f"{sc.target_value:.4g} +- {sc.target_err:.2g}")
        Ly = sc.used.get("Ly", p.get("Ly"))
        Ly = f" Ly={Ly:g}" if Ly is not None else ""
        lines.append(f"  {sc.name}: N={p['N']} Lx={p['Lx']:g}{Ly} R={p['R']:g} "
                     f"delta={p['delta']:g} eps={p['eps']:g}  {nav} avalanches "
                     f"({reps} of {sc.replicas} replicas, discard {sc.discard})  "
                     f"observe={obs}{extra}")
    for s in d.sources:
        lines.append(f"  source {s['file']}: seed {s['seed']}, {s['replicas']} replicas, "
                     f"{s['blocks_done']} blocks, {s['avalanches']} avalanches, {s['status']}")
    if d.fits is not None:
        lines.append("  /fits: present (mpigran fit)")
    lines += diagnose_lines(d)
    return "\n".join(lines)


def diagnose_lines(d):
    """``info``'s section of ``mpigran diagnose``: R_hat per observable and
    the warnings."""
    from .diagnose import diagnose

    diags = diagnose(d)
    if not diags:
        return []
    lines = ["  diagnostics (mpigran diagnose for the variances, drift and planning):"]
    by_scene = {}
    for g in diags:
        by_scene.setdefault(g.scene, []).append(g)
    for name, gs in by_scene.items():
        rh = ", ".join(f"{g.observable} {g.rhat:.3f}" if g.rhat == g.rhat
                       else f"{g.observable} -" for g in gs)
        lines.append(f"    {name}: R_hat {rh} ({gs[0].replicas} replicas of "
                     f"{gs[0].blocks} blocks)")
        lines += [f"      ! {g.observable}: {w}" for g in gs for w in g.warnings]
    return lines


def cmd_plot(argv):
    """``mpigran plot FILE -o DIR``: the paper's figures as PNG."""
    from .plot import cmd_plot as run

    return run(argv)


def cmd_bench(argv):
    """``mpigran bench accuracy ...``: the speed-accuracy benchmark."""
    if not argv or argv[0] != "accuracy":
        raise UsageError("mpigran bench: name the benchmark: accuracy")
    from .accuracy import cmd_bench_accuracy

    return cmd_bench_accuracy(argv[1:])


def cmd_diagnose(argv):
    """``mpigran diagnose FILE``: steady state and replica scatter per scene."""
    p = _Parser(prog="mpigran diagnose",
                description="Within- and between-replica variance, R_hat, drift, and the "
                            "replicas a standard error needs, per outflow scene.")
    p.add_argument("file")
    p.add_argument("--target-error", metavar="E",
                   help="plan the replicas and avalanches for this standard error")
    p.add_argument("--json", metavar="OUT.json", help="write the diagnostics as JSON")
    p.add_argument("--figure", metavar="OUT.png",
                   help="draw every replica's running <rho>, one panel per scene")
    p.add_argument("--replicas", action="store_true",
                   help="also each replica's outflow, never-moved share, height and "
                        "packing near the hole, and their correlations")
    p.add_argument("--skip", metavar="K", default="0",
                   help="leave out the first K blocks of every replica (a longer discard)")
    p.add_argument("--scan-discard", action="store_true",
                   help="the drift tests of <rho> with 0, 1, 2, ... blocks left out")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    args = p.parse_args(argv)
    import json

    from .accuracy import write_text
    from .diagnose import diagnose, replica_table, replica_text, scan_text, text
    from .h5io import FormatError, load

    e = None
    if args.target_error is not None:
        try:
            e = float(args.target_error)
        except ValueError:
            e = float("nan")
        if not (e > 0 and math.isfinite(e)):
            raise UsageError(f"--target-error must be a positive number, got "
                             f"{args.target_error}")
    if not args.skip.isdigit():
        raise UsageError(f"--skip must be a whole number of blocks >= 0, got {args.skip}")
    skip = int(args.skip)
    outs = [_output(x, args.overwrite, [args.file]) if x else None
            for x in (args.json, args.figure)]
    if outs[0] and outs[1] and os.path.realpath(outs[0]) == os.path.realpath(outs[1]):
        raise UsageError(f"--json and --figure name the same file: {args.json}")
    try:
        data = load(Path(args.file))
    except FormatError as err:
        raise UsageError(str(err)) from None
    diags = diagnose(data, e, skip)
    if not diags:
        raise UsageError(f"{args.file}: no scene with a hole observes rho: nothing to "
                         "diagnose")
    if all(d.replicas == 0 for d in diags):
        raise UsageError(f"{args.file}: no replica has more than --skip {skip} finished "
                         "blocks")
    print(text(diags))
    if args.replicas:
        print("\n" + replica_text(data))
    if args.scan_discard:
        print("\n" + scan_text(data))
    if outs[0]:
        doc = {"file": str(args.file), "target_error": e,
               "diagnostics": [d.as_dict() for d in diags]}
        if args.replicas:
            doc["replicas"] = {sc.name: replica_table(sc) for sc in data.scenes
                               if "rho" in sc.observe and sc.params["R"] > 0}
        write_text(outs[0], json.dumps(doc, indent=1) + "\n")
    if outs[1]:
        from .plot import running_means_figure

        running_means_figure(data, outs[1])
    return 0


VERBS = {"run": cmd_run, "info": cmd_info, "fit": cmd_fit, "merge": cmd_merge,
         "plot": cmd_plot, "bench": cmd_bench, "diagnose": cmd_diagnose}
#: the verbs that read files and need no ranks: under an MPI launcher only
#: rank 0 runs them (K copies would print K times and write one file K times)
SERIAL_VERBS = ("info", "fit", "merge", "plot", "diagnose")


def main(argv=None):
    """Entry point of the ``mpigran`` script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if not argv or argv[0] in ("-h", "--help"):
            print(__doc__, flush=True)
            return 0 if argv else EXIT_USAGE
        verb, rest = argv[0], argv[1:]
        if verb not in VERBS:
            return _fail(f"unknown command '{verb}' (one of: {', '.join(VERBS)})")
        if verb in SERIAL_VERBS and _launcher_rank() != 0:
            return 0  # started by mpiexec -n K: rank 0 alone does the work
        if verb in SERIAL_VERBS:
            with terminate_unwinds():
                code = VERBS[verb](rest)
        else:
            code = VERBS[verb](rest)
        sys.stdout.flush()  # a closed pipe shows here, not at the exit
        return code
    except UsageError as err:
        return _fail(err)
    except KeyboardInterrupt:  # SIGINT outside a run (which handles its own)
        print("mpigran: interrupted by SIGINT", file=sys.stderr, flush=True)
        return 128 + int(signal.SIGINT)
    except Terminated:  # SIGTERM while files were written (terminate_unwinds)
        print("mpigran: terminated by SIGTERM", file=sys.stderr, flush=True)
        return 128 + int(signal.SIGTERM)
    except BrokenPipeError:
        # the reader of the output went away (``mpigran info F.h5 | head``):
        # stop quietly, as a command ended by SIGPIPE does
        _drop_stdout()
        return EXIT_PIPE
    except OSError as err:
        if argv[0] not in SERIAL_VERBS:
            raise
        # a write that failed (a full disk, a file-size limit, a folder that
        # cannot be made): every writer of these verbs writes a temporary
        # file and renames it, so nothing is left half-written
        _fail(f"{argv[0]}: {os_error_text(err)}")
        return EXIT_IO
