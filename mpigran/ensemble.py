"""Ensembles: a job's replicas spread over MPI ranks, run block by block.

Every replica (scene ``i``, replica ``j``) is one ``Bin`` with its own
generator seeded by ``SeedSequence(seed, spawn_key=(i, j))``, so what it
measures depends on the seed alone. The unit of work is one block of one
replica: rank 0 hands free blocks to the ranks as they ask (``Pool``), and
every finished block comes back to rank 0 with the replica's state, without
waiting (``Channel``); rank 0 keeps the results and writes the file
(``h5io``). A replica continued from its saved state on another rank follows
the very same trajectory, and histograms are integer counts, so the file is
the same, bit for bit, on any number of ranks.

Without ``mpiexec`` (or with ``--debug``) the same code runs in one process.
"""

import math
import os
import signal
import sys
import time

import numpy as np

from .bin import HALT, OBSERVE, Bin, InvariantError, observe_edges, watch_wakeup
from .h5io import RHO_BINS, Results, block_fields
from .kernels.state import C_AV

#: Seconds a kernel call aims at, so that signals and progress are handled
#: promptly.
CHUNK_SECONDS = 0.5

#: Bins a rank keeps between its blocks (the most recently run ones).
MAX_HELD = 16


class InjectedFault(RuntimeError):
    """The fault that ``MPIGRAN_TEST_FAULT`` asks for (tests of fault handling)."""


def _fault_point():
    """``MPIGRAN_TEST_FAULT="RANK:BLOCKS"``: that rank raises in the middle of
    a block once it has finished BLOCKS blocks (for the fault tests)."""
    v = os.environ.get("MPIGRAN_TEST_FAULT", "")
    if ":" not in v:
        return None
    rank, blocks = v.split(":", 1)
    return int(rank), int(blocks)


def _test_disk_limit(rank):
    """``MPIGRAN_TEST_FSIZE=BYTES``: rank 0 may write no file larger than
    that (``RLIMIT_FSIZE``, set after MPI has started; a write past it fails
    as on a full disk). For the fault tests."""
    v = os.environ.get("MPIGRAN_TEST_FSIZE", "")
    if rank == 0 and v.isdigit():
        import resource

        hard = resource.getrlimit(resource.RLIMIT_FSIZE)[1]
        resource.setrlimit(resource.RLIMIT_FSIZE, (int(v), hard))


def _inject_fault(rep, rank):
    """Run avalanches of the replica for 2 s (the other ranks go on and write
    checkpoints meanwhile), then fail in the middle of its block."""
    t = time.perf_counter()
    if rep.bin is None:
        rep.start(Stop(), lambda k: None)
    while time.perf_counter() - t < 2.0:
        rep.bin.run(1)
    raise InjectedFault(f"injected fault on rank {rank} in the middle of a block")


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
    """Set by SIGINT or SIGTERM; the runner stops at the next kernel call.

    A Python signal handler runs only once the kernel in progress returns,
    and a pile, a flow or one avalanche can take long (docs/limits.md).
    ``install`` therefore also has the signal written to a pipe
    (``signal.set_wakeup_fd``: Python's own C-level handler does it at once)
    and a thread that reads the pipe sets ``bin.HALT``, which the kernels read
    at every time step: they return within a step, while the kernel
    releases the interpreter (``nogil``) for the thread to run.
    """

    def __init__(self):
        self.signum = 0

    def __call__(self, signum, frame):
        self.signum = signum
        HALT[0] = 1

    #: the write end of the pipe whose watcher thread sets ``bin.HALT``:
    #: one per process, however often ``install`` is called
    _wakeup = None

    def install(self):
        """Handle SIGINT and SIGTERM with this object from now on.

        The first call in a process also starts the pipe and its watcher
        thread; later calls (another ``Stop``) reuse them.
        """
        HALT[0] = 0
        self._previous = {s: signal.signal(s, self) for s in (signal.SIGINT, signal.SIGTERM)}
        if Stop._wakeup is not None:
            try:  # in case something else took the wakeup fd meanwhile
                signal.set_wakeup_fd(Stop._wakeup, warn_on_full_buffer=False)
            except ValueError:
                pass
            return
        got = watch_wakeup((signal.SIGINT, signal.SIGTERM), "mpigran-signals")
        if got is not None:  # else not the main thread: signals wait for the call
            Stop._wakeup = got[0]

    def uninstall(self):
        """Give SIGINT and SIGTERM back to the handlers they had before
        ``install`` (a signal after the run, while its report is written,
        ends the process as it would have), and stop feeding the watcher."""
        for s, h in getattr(self, "_previous", {}).items():
            signal.signal(s, h)
        self._previous = {}
        if Stop._wakeup is not None:
            try:
                signal.set_wakeup_fd(-1)
            except ValueError:  # not the main thread: install set none
                pass

    @property
    def name(self):
        return signal.Signals(self.signum).name if self.signum else ""


def block_sizes(measure, blocks):
    """Avalanches in each block: as equal as possible, the larger first."""
    q, rem = divmod(measure, blocks)
    return [q + (1 if b < rem else 0) for b in range(blocks)]


class Replica:
    """One bin of the ensemble and its progress."""

    def __init__(self, job, scene, j, debug=False, chunk_seconds=CHUNK_SECONDS):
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
        self.chunk_seconds = chunk_seconds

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
        each call's ``Avalanches``, its wall-clock seconds and the processor
        seconds of this thread in it. Stops early (returns) on a signal."""
        left = n
        while left > 0:
            if stop.signum:
                return
            if self.rate is None:
                k = 1  # one avalanche to measure the rate: on a large bin it can take seconds
            else:
                k = max(1, min(left, int(self.rate * self.chunk_seconds)))
            t = time.perf_counter()
            c = time.thread_time()
            try:
                # the job's other observables (phi, snapshot) are read between calls
                out = self.bin.run(k, observe=[o for o in observe if o in OBSERVE])
            except InvariantError as err:
                raise self.failed(err) from None
            if out.halted:  # a signal: the block in progress is dropped
                return
            dt = time.perf_counter() - t
            dc = time.thread_time() - c
            if dt > 0:
                self.rate = k / dt
            left -= k
            report(k)
            yield out, dt, dc

    def failed(self, err):
        """``err`` with the scene, replica and avalanche it happened in."""
        av = int(self.bin.state_arrays.ctr[C_AV]) - 1  # 0: the opening flow
        if not self.bin.has_pile:
            when = "the initial pile"
        elif av > 0:
            when = f"avalanche {av} after the opening flow"
        else:
            when = "the opening flow"
        return InvariantError(f"scene {self.scene.name}, replica {self.j}, {when}: {err}")

    def start(self, stop, report):
        """Build the pile, open the hole and discard the transient.

        Returns False if stopped by a signal.
        """
        if self.discarded:
            return True
        self.bin = self.new_bin()
        try:
            self.bin.deposit_pile(open_hole=False)
            if self.bin.halted:
                return False
            self.phi_initial = (self.bin.phi_histogram() if "phi" in self.scene.observe
                                else np.zeros(360, dtype=np.int64))
            self.bin.open_hole()
            if self.bin.halted:
                return False
        except InvariantError as err:
            raise self.failed(err) from None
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
        seconds = 0.0
        cpu = 0.0
        for out, dt, dc in self._chunks(n, obs, stop, report):
            done += len(out.rho)
            seconds += dt
            cpu += dc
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
        res["time_us"] += round(seconds * 1e6)
        res["cpu_us"] += round(cpu * 1e6)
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


class Progress:
    """Rank 0's progress line: avalanches done of total, rate, time left.

    Every rank counts its own avalanches (discarded ones included); the
    others' counts reach rank 0 in ``progress`` messages.
    """

    def __init__(self, total, done=0, every=3.0, quiet=False, stream=sys.stderr):
        self.total = total
        self.base = done
        self.counts = {0: 0}
        self.every = every
        self.quiet = quiet
        self.stream = stream
        self.t0 = time.perf_counter()
        self.last = self.t0

    def done(self):
        return min(self.total, self.base + sum(self.counts.values()))

    def maybe_print(self, force=False):
        if self.quiet:
            return
        now = time.perf_counter()
        if not force and now - self.last < self.every:
            return
        self.last = now
        done = self.done()
        dt = now - self.t0
        rate = (done - self.base) / dt if dt > 0 else 0.0
        left = (self.total - done) / rate if rate > 0 else float("inf")
        left_s = f"{left:.0f} s" if np.isfinite(left) else "?"
        pct = 100.0 * done / self.total if self.total else 100.0
        try:
            print(f"mpigran: {done}/{self.total} avalanches ({pct:.0f}%), {rate:.0f}/s, "
                  f"{left_s} left", file=self.stream, flush=True)
        except OSError:
            # the reader of the progress lines went away (``2>&1 | head``):
            # the run goes on without them
            self.quiet = True


#: MPI tags of the runner's messages
TAG_TO_ROOT = 11  # a rank -> 0: ("ready",) ("block", ...) ("progress", n) ("done",) ("stopped", s)
TAG_TO_RANK = 12  # 0 -> a rank: ("do", i, j, b, saved) ("end",) ("stop", signum) ("bye",)


class Channel:
    """Messages between the ranks and rank 0, sent without waiting."""

    def __init__(self, comm):
        self.comm = comm
        self.rank = comm.rank
        self.size = comm.size
        self.reqs = []
        self.own = []  # rank 0's messages to itself
        if self.size > 1:
            from mpi4py import MPI

            self.MPI = MPI

    def _keep(self, req):
        self.reqs.append(req)
        if len(self.reqs) > 16:
            self.reqs = [r for r in self.reqs if not r.Test()]

    def to_root(self, msg):
        if self.rank == 0:
            self.own.append((0, msg))
        else:
            self._keep(self.comm.isend(msg, dest=0, tag=TAG_TO_ROOT))

    def to_rank(self, r, msg):
        """Rank 0: a message to rank ``r`` (not 0)."""
        self._keep(self.comm.isend(msg, dest=r, tag=TAG_TO_RANK))

    def poll(self):
        """Rank 0: every message that has arrived, as ``(source, message)``."""
        out, self.own = self.own, []
        if self.size > 1:
            st = self.MPI.Status()
            while self.comm.iprobe(source=self.MPI.ANY_SOURCE, tag=TAG_TO_ROOT, status=st):
                src = st.Get_source()
                out.append((src, self.comm.recv(source=src, tag=TAG_TO_ROOT)))
        return out

    def inbox(self):
        """A rank other than 0: the messages of rank 0 that have arrived."""
        out = []
        while self.comm.iprobe(source=0, tag=TAG_TO_RANK):
            out.append(self.comm.recv(source=0, tag=TAG_TO_RANK))
        return out

    def flush(self):
        for r in self.reqs:
            r.Wait()
        self.reqs = []


def first_block_cost(scene, blocks):
    """The expected cost of a replica's first block (pile, discard, first
    measured block), in arbitrary units, to run the longest first: moves per
    avalanche grow about as ``N / delta`` (docs/performance.md,
    docs/accuracy.md) and with the hole like the mean outflow, about as
    ``exp(R / r)`` (docs/results.md)."""
    p = scene.params
    n = scene.discard + block_sizes(scene.measure, blocks)[0]
    return n * p["N"] / p["delta"] * math.exp(p["R"] / p["r"])


class Pool:
    """Rank 0's book of which block of which replica can be run next.

    A replica's next block is free once its previous block is back at rank
    0 and no rank runs it (in a scene with a target error, once every
    replica of the scene has finished as many blocks). The free block
    expected to take longest goes out first (the longest-processing-time
    rule, which keeps the end of a run short): a replica's first block
    (pile, opening, discard) before all others, the first blocks by
    ``first_block_cost``, then by the moves of the replica's previous block.
    """

    def __init__(self, job, results):
        self.job = job
        self.results = results
        self.busy = set()
        self.first_cost = {s.index: first_block_cost(s, job.blocks) for s in job.scenes}

    def take(self):
        """A free ``(i, j, b, saved)``, or None."""
        best = None
        res = self.results
        for i, j in self.job.units():
            b = int(res.done[i][j])
            if b >= res.limit(i) or (i, j) in self.busy:
                continue
            if self.job.targeted(self.job.scenes[i]) and b > res.done[i].min():
                continue  # a targeted scene runs in rounds: wait for its slowest replica
            if b == 0:  # before all others, the longest expected first
                cost = (1, self.first_cost[i])
            else:
                cost = (0, float(res.blocks[i]["moves"][j, b - 1]))
            if best is None or cost > best[0]:
                best = (cost, i, j, b)
        if best is None:
            return None
        _, i, j, b = best
        self.busy.add((i, j))
        return (i, j, b, self.results.state[i][j] if b > 0 else None)

    def returned(self, i, j):
        self.busy.discard((i, j))

    def finished(self):
        return not self.busy and self.results.complete()


def warm_up(comm):
    """Compile (or load) every kernel once: rank 0 first, then the others
    load what it wrote to the shared on-disk cache. A cold start compiles
    once, not once per rank."""
    def touch():
        b = Bin(N=40, Lx=8.0, R=1.0, delta=0.1, seed=0)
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

    Every rank runs one block of each of its replicas in turn and sends each
    finished block (with the replica's state) to rank 0 at once, without
    waiting; rank 0 records it and writes the file when ``checkpoint_every``
    seconds have passed since the last write. No rank waits for another
    until the end, so the ranks' differences in speed do not add up.

    Parameters
    ----------
    job : job.Job
    out : path
        The HDF5 file (written atomically).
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
    _test_disk_limit(rank)
    if rank == 0:
        if results is None:
            results = Results(job, ranks=size)
        results.ranks = size
        plan = {(i, j): int(results.done[i][j]) for i, j in job.units()}
    else:
        plan = None
    plan = comm.bcast(plan, root=0)
    scenes = {s.index: s for s in job.scenes}
    total = job.avalanches() + sum(s.discard for s in job.scenes) * job.replicas
    # avalanches a resumed run has done already (discards of started replicas)
    done0 = sum((scenes[i].discard if d > 0 else 0)
                + sum(block_sizes(scenes[i].measure, job.blocks)[:d])
                for (i, _), d in plan.items())
    del plan

    def unneeded(i):
        """Avalanches scene ``i`` no longer runs once it reached its target."""
        return sum(block_sizes(scenes[i].measure, job.blocks)[results.limit(i):]) * job.replicas

    if rank == 0:  # scenes a resumed run found at their target run no further
        total -= sum(unneeded(i) for i in results.reached)
    chan = Channel(comm)
    progress = Progress(total, done0, quiet=quiet or rank != 0)
    pool = Pool(job, results) if rank == 0 else None
    held = {}  # (i, j) -> Replica: the bins this rank holds
    queue = []  # work given to this rank, not started
    st = {"signum": 0, "finished": set(), "last_write": -np.inf, "new": 0, "own": 0,
          "sent": time.perf_counter(), "waiting": [], "ended": False, "asked": 0}

    def order_stop(signum):
        st["signum"] = st["signum"] or signum
        stop.signum = stop.signum or signum
        for r in range(1, size):
            if r not in st["finished"]:
                chan.to_rank(r, ("stop", signum))

    def serve():
        """Rank 0: hand free blocks to ranks that asked; end them when done."""
        while st["waiting"] and not stop.signum:
            item = pool.take()
            if item is None:
                break
            chan.to_rank(st["waiting"].pop(0), ("do",) + item)
        if pool.finished():
            for r in st["waiting"]:
                chan.to_rank(r, ("end",))
            st["waiting"] = []

    def handle():
        """Rank 0: take in the messages that have arrived, hand out work."""
        for src, msg in chan.poll():
            kind = msg[0]
            if kind == "block":
                _, i, j, b, res, saved = msg
                results.add_block(i, j, b, res, saved)
                pool.returned(i, j)
                if results.check_target(i):
                    progress.total -= unneeded(i)
                    if not quiet:
                        _, v, e = results.reached[i]
                        print(f"mpigran: {scenes[i].name}: {job.target} = {v:.4g} +- {e:.2g} "
                              f"after {results.limit(i)} blocks per replica: target "
                              f"{job.target_error:g} reached", file=sys.stderr, flush=True)
                st["new"] += 1
            elif kind == "ready":
                st["waiting"].append(src)
            elif kind == "progress":
                progress.counts[src] = msg[1]
            elif kind == "done":
                st["finished"].add(src)
            elif kind == "stopped":
                st["finished"].add(src)
                if not stop.signum:
                    order_stop(msg[1])
        if stop.signum and not st["signum"]:
            order_stop(stop.signum)
        serve()
        now = time.perf_counter()
        if st["new"] and now - st["last_write"] >= checkpoint_every:
            results.write(out)
            st["last_write"] = now
            st["new"] = 0
        progress.maybe_print()

    def listen():
        """A rank other than 0: collect work and stop orders."""
        for msg in chan.inbox():
            if msg[0] == "do":
                queue.append(msg[1:])
                st["asked"] -= 1
            elif msg[0] == "end":
                st["ended"] = True
                st["asked"] -= 1
            elif msg[0] == "stop":
                stop.signum = stop.signum or msg[1]

    def report(k):
        """After every kernel call: count, exchange messages, look for a stop."""
        st["own"] += k
        if rank == 0:
            progress.counts[0] = st["own"]
            handle()
        else:
            now = time.perf_counter()
            if now - st["sent"] >= 1.0:
                chan.to_root(("progress", st["own"]))
                st["sent"] = now
            listen()

    def ask():
        # a rank asks for one block when it has none: a block given ahead
        # could wait there while another rank has nothing to do
        if rank != 0 and not st["ended"] and st["asked"] + len(queue) < 1:
            chan.to_root(("ready",))
            st["asked"] += 1

    def next_item():
        """The next block to run, or None at the end (or a stop)."""
        while not stop.signum:
            if rank == 0:
                handle()
                if pool.finished():
                    return None
                item = pool.take()
                if item is not None:
                    return item
            else:
                ask()
                listen()
                if queue:
                    return queue.pop(0)
                if st["ended"] and st["asked"] == 0:
                    return None
            time.sleep(0.005)
        return None

    fault = _fault_point()
    finished_here = 0
    while True:
        item = next_item()
        if item is None:
            break
        i, j, b, saved = item
        rep = held.get((i, j))
        if rep is None or rep.blocks_done != b:
            # rank 0 serves the other ranks between its kernel calls: short ones
            rep = Replica(job, scenes[i], j, debug=debug,
                          chunk_seconds=CHUNK_SECONDS if rank != 0 or size == 1 else 0.05)
            if saved is not None:
                rep.resume(saved, b)
            held[(i, j)] = rep
        if fault is not None and fault == (rank, finished_here):
            _inject_fault(rep, rank)
        res = rep.run_block(stop, report) if rep.start(stop, report) else None
        if res is None:
            held.pop((i, j), None)  # dropped midway: its bin is no longer at a block end
            break
        finished_here += 1
        chan.to_root(("block", i, j, b, res, rep.saved()))
        # keep the most recent bins only: a rank that ran many replicas
        # rebuilds an old one from its saved state, which costs little
        held[(i, j)] = held.pop((i, j))
        while len(held) > MAX_HELD:
            del held[next(iter(held))]
        report(0)
    if rank != 0:
        chan.to_root(("progress", st["own"]))
        chan.to_root(("stopped", stop.signum) if stop.signum else ("done",))
        # Receive (and drop) whatever rank 0 sent meanwhile, up to its last
        # message: a large message (a replica's state) is sent only once it
        # is received, so rank 0 could not finish its sends otherwise.
        while not any(m[0] == "bye" for m in chan.inbox()):
            time.sleep(0.005)
        chan.flush()
        signum = comm.bcast(None, root=0)
        return None, signal.Signals(signum).name if signum else ""
    # rank 0: wait for every other rank to finish or stop
    handle()
    while len(st["finished"]) < size - 1:
        time.sleep(0.01)
        handle()
    for r in range(1, size):
        chan.to_rank(r, ("bye",))  # the last message to r: nothing follows it
    signum = stop.signum or st["signum"]
    if results.complete():
        signum = 0  # a signal after the last block: the run is done, nothing to resume
    results.write(out)
    progress.maybe_print(force=True)
    chan.flush()
    comm.bcast(signum, root=0)
    return results, signal.Signals(signum).name if signum else ""
