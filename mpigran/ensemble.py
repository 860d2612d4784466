"""Ensembles: a job's replicas spread over MPI ranks, run block by block.

Every replica (scene ``i``, replica ``j``) is one ``Bin`` with its own
generator seeded by ``SeedSequence(seed, spawn_key=(i, j))``, so what it
measures depends on the seed alone. The replicas are dealt to the ranks in
turn; each rank runs its replicas one block at a time, and after every
round of blocks the finished blocks go to rank 0, which keeps the results
and writes the file (``h5io``). Histograms are integer counts, so the totals
are the same, bit for bit, on any number of ranks.

Without ``mpiexec`` (or with ``--debug``) the same code runs in one process.
"""

import os
import signal
import sys
import time

import numpy as np

from .bin import Bin, observe_edges
from .h5io import RHO_BINS, Results, block_fields

#: Seconds a kernel call aims at, so that signals and progress are handled
#: promptly.
CHUNK_SECONDS = 0.5


class InjectedFault(RuntimeError):
    """The fault that ``MPIGRAN_TEST_FAULT`` asks for (tests of fault handling)."""


def _fault_point():
    """``MPIGRAN_TEST_FAULT="RANK:ROUNDS"``: that rank raises in the middle of
    a block once ROUNDS rounds of blocks are finished (for the fault tests)."""
    v = os.environ.get("MPIGRAN_TEST_FAULT", "")
    if ":" not in v:
        return None
    rank, blocks = v.split(":", 1)
    return int(rank), int(blocks)


class SerialComm:
    """The part of an MPI communicator the runner uses, for one process."""

    rank = 0
    size = 1

    def gather(self, obj, root=0):
        return [obj]

    def bcast(self, obj, root=0):
        return obj

    def Barrier(self):  # noqa: N802 (the MPI name)
        pass

    def allreduce(self, obj, op=None):
        return obj

    def Abort(self, code=1):  # noqa: N802
        sys.stderr.flush()
        import os

        os._exit(code)


def world(debug=False):
    """The communicator: MPI's world, or ``SerialComm`` in debug mode."""
    if debug:
        return SerialComm()
    from mpi4py import MPI

    return MPI.COMM_WORLD


class Stop:
    """Set by SIGINT or SIGTERM; the runner stops at the next kernel call."""

    def __init__(self):
        self.signum = 0

    def __call__(self, signum, frame):
        self.signum = signum

    def install(self):
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, self)

    @property
    def name(self):
        return signal.Signals(self.signum).name if self.signum else ""


def block_sizes(measure, blocks):
    """Avalanches in each block: as equal as possible, the larger first."""
    q, rem = divmod(measure, blocks)
    return [q + (1 if b < rem else 0) for b in range(blocks)]


class Replica:
    """One bin of the ensemble and its progress."""

    def __init__(self, job, scene, j, debug=False):
        self.job = job
        self.scene = scene
        self.j = j
        self.debug = debug
        self.bin = None
        self.blocks_done = 0
        self.discarded = False
        self.phi_initial = None
        self.sizes = block_sizes(scene.measure, job.blocks)
        self.rate = None  # avalanches per second, measured

    def new_bin(self):
        rng = np.random.default_rng(self.job.seed_sequence(self.scene.index, self.j))
        return Bin(**self.scene.bin_kwargs(), rng=rng, debug=self.debug)

    def resume(self, saved, blocks_done):
        """Continue from a saved state after ``blocks_done`` finished blocks."""
        self.bin = self.new_bin()
        self.bin.restore(saved)
        self.phi_initial = np.asarray(saved["phi_initial"], dtype=np.int64)
        self.blocks_done = blocks_done
        self.discarded = True

    def saved(self):
        s = self.bin.save()
        s["phi_initial"] = self.phi_initial
        return s

    def _chunks(self, n, observe, stop, report):
        """Run ``n`` avalanches in calls of about CHUNK_SECONDS each; yield
        each call's ``Avalanches``. Stops early (returns) on a signal."""
        left = n
        while left > 0:
            if stop.signum:
                return
            k = left if self.rate is None else max(1, min(left, int(self.rate * CHUNK_SECONDS)))
            if self.rate is None:
                k = min(left, 8)
            t = time.perf_counter()
            out = self.bin.run(k, observe=observe)
            dt = time.perf_counter() - t
            if dt > 0:
                self.rate = k / dt
            left -= k
            report(k)
            yield out

    def start(self, stop, report):
        """Build the pile, open the hole and discard the transient.

        Returns False if stopped by a signal.
        """
        if self.discarded:
            return True
        self.bin = self.new_bin()
        self.bin.deposit_pile(open_hole=False)
        self.phi_initial = (self.bin.phi_histogram() if "phi" in self.scene.observe
                            else np.zeros(360, dtype=np.int64))
        self.bin.open_hole()
        for _ in self._chunks(self.scene.discard, ("rho",), stop, report):
            pass
        if stop.signum:
            return False
        self.discarded = True
        return True

    def run_block(self, stop, report):
        """Measure the next block; return its histograms (None if stopped)."""
        s = self.scene
        n = self.sizes[self.blocks_done]
        obs = s.observe
        nb = len(observe_edges()) - 1
        res = {k: np.zeros(shape, dtype=np.int64) for k, shape in block_fields(s).items()}
        ds_counts = np.zeros((3, nb), dtype=np.int64)
        ds_zeros = np.zeros(3, dtype=np.int64)
        ds_under = np.zeros(3, dtype=np.int64)
        ds_over = np.zeros(3, dtype=np.int64)
        done = 0
        for out in self._chunks(n, obs, stop, report):
            done += len(out.rho)
            res["moves"] += out.moves.sum()
            res["attempts"] += out.attempts.sum()
            res["censored"] += out.censored.sum()
            if "rho" in obs:
                small = out.rho[out.rho < RHO_BINS]
                res["rho"] += np.bincount(small, minlength=RHO_BINS)
                res["rho_overflow"] += len(out.rho) - len(small)
                res["rho_sum"] += out.rho.sum()
            if "ds" in obs:
                ds_counts += out.ds_counts
                ds_zeros += out.ds_zeros
                ds_under += out.ds_under
                ds_over += out.ds_over
        if done < n:
            return None
        res["avalanches"] += n
        if "ds" in obs:
            for a, q in enumerate(("ds", "dx", "dy")):
                res[f"{q}_counts"] = ds_counts[a]
                res[f"{q}_zeros"] += ds_zeros[a]
                res[f"{q}_under"] += ds_under[a]
                res[f"{q}_over"] += ds_over[a]
        if "phi" in obs:
            res["phi"] = self.bin.phi_histogram()
        if "snapshot" in obs:
            st = self.bin.state()
            res["snap_x"] = st["x"]
            res["snap_y"] = st["y"]
        self.blocks_done += 1
        return res


def deal(units, size):
    """The units of each rank: dealt in turn, so that ranks share every
    scene's replicas (and so its cost) evenly."""
    return [units[r::size] for r in range(size)]


class Progress:
    """Rank 0's progress line: avalanches done of total, rate, time left."""

    def __init__(self, total, done=0, every=3.0, quiet=False, stream=sys.stderr):
        self.total = total
        self.base = done
        self.own = 0
        self.gathered = done
        self.size = 1
        self.every = every
        self.quiet = quiet
        self.stream = stream
        self.t0 = time.perf_counter()
        self.last = self.t0

    def add_own(self, k):
        self.own += k
        self.maybe_print()

    def estimate(self):
        return min(self.total, max(self.gathered, self.base + self.own * self.size))

    def maybe_print(self, force=False):
        if self.quiet:
            return
        now = time.perf_counter()
        if not force and now - self.last < self.every:
            return
        self.last = now
        done = self.estimate()
        dt = now - self.t0
        rate = (done - self.base) / dt if dt > 0 else 0.0
        left = (self.total - done) / rate if rate > 0 else float("inf")
        left_s = f"{left:.0f} s" if np.isfinite(left) else "?"
        pct = 100.0 * done / self.total if self.total else 100.0
        print(f"mpigran: {done}/{self.total} avalanches ({pct:.0f}%), {rate:.0f}/s, "
              f"{left_s} left", file=self.stream, flush=True)


def warm_up(comm):
    """Compile (or load) every kernel once: rank 0 first, then the others
    load what it wrote to the shared on-disk cache. A cold start compiles
    once, not once per rank."""
    def touch():
        b = Bin(N=40, Lx=8.0, R=1.0, seed=0)
        b.deposit_pile(open_hole=False)
        b.phi_histogram()
        b.open_hole()
        b.run(2, observe=("rho", "ds"))
        b.restore(b.save())

    if comm.rank == 0:
        touch()
    comm.Barrier()
    if comm.rank != 0:
        touch()


def run_job(job, out, comm, results=None, debug=False, quiet=False, checkpoint_every=5.0,
            stop=None):
    """Run (or continue) a job; rank 0 writes ``out``.

    Parameters
    ----------
    job : job.Job
    out : path
        The HDF5 file (written atomically after rounds of blocks).
    comm : communicator
        ``mpi4py.MPI.COMM_WORLD`` or ``SerialComm``.
    results : h5io.Results, optional
        On rank 0, what a previous run of the same job finished (resume).
    checkpoint_every : float
        Least seconds between two checkpoints (the last is always written).
    stop : Stop, optional
        The signal flag (installed by the command line).

    Returns
    -------
    (Results or None, str)
        Rank 0's results (None elsewhere), and the name of the signal that
        stopped the run ("" if it ran to the end).
    """
    stop = stop or Stop()
    rank, size = comm.rank, comm.size
    if rank == 0 and results is None:
        results = Results(job, ranks=size)
    if rank == 0:
        results.ranks = size
        plan = {(i, j): (results.done[i][j], results.state[i][j]) for i, j in job.units()}
    else:
        plan = None
    plan = comm.bcast(plan, root=0)
    scenes = {s.index: s for s in job.scenes}
    mine = []
    for i, j in deal(job.units(), size)[rank]:
        rep = Replica(job, scenes[i], j, debug=debug)
        done, saved = plan[(i, j)]
        if saved is not None and done > 0:
            rep.resume(saved, int(done))
        mine.append(rep)
    del plan
    total = job.avalanches() + sum(s.discard for s in job.scenes) * job.replicas
    done0 = 0
    if rank == 0:
        done0 = results.avalanches_done() + sum(
            scenes[i].discard for i, j in job.units() if results.done[i][j] > 0)
    progress = Progress(total, comm.bcast(done0, root=0), quiet=quiet or rank != 0)
    progress.size = size
    last_write = -np.inf
    fault = _fault_point()
    rounds = 0
    while True:
        finished = []
        for rep in mine:
            if rep.blocks_done >= job.blocks or stop.signum:
                continue
            if not rep.start(stop, progress.add_own):
                break
            if fault is not None and fault == (rank, rounds):
                rep.bin.run(1)
                raise InjectedFault(f"injected fault on rank {rank} in the middle of a block")
            res = rep.run_block(stop, progress.add_own)
            if res is None:
                break
            finished.append((rep.scene.index, rep.j, rep.blocks_done - 1, res, rep.saved()))
        left = sum(job.blocks - rep.blocks_done for rep in mine)
        gathered = comm.gather((finished, stop.signum, left), root=0)
        if rank == 0:
            signum = 0
            remaining = 0
            for fin, sig, lft in gathered:
                for i, j, b, res, saved in fin:
                    results.add_block(i, j, b, res, saved)
                signum = signum or sig
                remaining += lft
            progress.gathered = results.avalanches_done() + sum(
                scenes[i].discard for i, j in job.units() if results.done[i][j] > 0)
            now = time.perf_counter()
            end = remaining == 0 or signum != 0
            if end or now - last_write >= checkpoint_every:
                results.write(out)
                last_write = now
            decision = (end, signum)
        else:
            decision = None
        end, signum = comm.bcast(decision, root=0)
        rounds += 1
        if end:
            if rank == 0:
                progress.maybe_print(force=True)
            name = signal.Signals(signum).name if signum else ""
            return (results if rank == 0 else None), name
