"""One replica of the clogging bin, usable alone (e.g. in a notebook).

>>> from mpigran import Bin
>>> b = Bin(N=600, Lx=20.0, R=1.0, seed=1).deposit_pile()
>>> out = b.run(100)
>>> out.rho.mean()  # doctest: +SKIP
"""

import contextlib
import operator
import os
import signal
import threading
from dataclasses import dataclass

import numpy as np

from .kernels import checks, dynamics, lists, moves, observe, pcg64, run, state
from .kernels.grid import insert, scan

#: The paper's grain radius: the diameter is a cell's diagonal.
R_GRAIN = 1.0 / np.sqrt(2.0)
#: The default largest move and contact tolerance, chosen from the
#: speed-accuracy benchmark (``mpigran bench accuracy``, docs/accuracy.md):
#: the smallest ``delta`` measured there, since no larger one was shown to
#: lie within the margins of every observable; ``delta = 0.1`` is about 6
#: times faster and biased (P(1) at R = 2 by -15 %).
DELTA = 0.00625
EPS = 1e-6

OUTCOMES = ("floor", "supported", "blocked", "fall", "roll", "out")
#: what ``Bin.run`` can record
OBSERVE = ("rho", "ds")

#: Set ``HALT[0] = 1`` (e.g. from a thread that saw a signal) and the kernel
#: a bin of this process is running, a pile, a flow or a run of avalanches,
#: returns at its next time step (or deposition) instead of at its end. The
#: bin is then ``halted``: it holds a flow in progress that no call continues,
#: and refuses to go on until ``restore``.
HALT = np.zeros(1, dtype=np.uint8)


def watch_wakeup(signals, name, seen=None):
    """Make a new pipe the wakeup fd and start a thread that sets ``HALT``
    whenever one of ``signals`` arrives on it (and notes it in ``seen``).

    Python's C-level handler writes a signal's number to the wakeup fd at
    once, while a Python handler waits for the kernel in progress to return.
    The thread runs until the write end is closed.

    Returns
    -------
    (int, threading.Thread, int) or None
        The write end, the thread and the wakeup fd it replaced; None off
        the main thread, where there is no wakeup fd to set.
    """
    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
        previous = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except ValueError:
        os.close(r)
        os.close(w)
        return None
    wanted = {int(s) for s in signals}

    def watch():
        with os.fdopen(r, "rb", buffering=0) as f:
            while data := f.read(64):
                if wanted & set(data):
                    if seen is not None:
                        seen.append(True)
                    HALT[0] = 1

    thread = threading.Thread(target=watch, daemon=True, name=name)
    thread.start()
    return w, thread, previous


@contextlib.contextmanager
def _ctrl_c_halts():
    """Let Ctrl-C halt the kernel call inside the block (in a notebook or a
    script: a kernel releases the interpreter, so a Python handler would run
    only at its end, which can be minutes away).

    Yields a list that holds the signal once SIGINT came; the caller raises
    ``KeyboardInterrupt`` after the call. Does nothing off the main thread
    or where SIGINT has a handler of its own (an ensemble's ``Stop``).
    """
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield []
        return
    hit = []

    def on_sigint(signum, frame):
        hit.append(signum)
        HALT[0] = 1

    previous = signal.signal(signal.SIGINT, on_sigint)
    seen = []
    got = watch_wakeup((signal.SIGINT,), "mpigran-ctrl-c", seen)
    if got is None:
        signal.signal(signal.SIGINT, previous)
        yield hit
        return
    w, watcher, old_fd = got
    try:
        yield hit
    finally:
        signal.set_wakeup_fd(old_fd)
        signal.signal(signal.SIGINT, previous)
        os.close(w)  # the watcher reads what is left, then the end, and closes its side
        watcher.join(timeout=5.0)
        if hit or seen:  # a halt of its own; one set by others stays
            HALT[0] = 0


def _interrupted(hit, what):
    """Raise ``KeyboardInterrupt`` if SIGINT came during ``what``."""
    if hit:
        raise KeyboardInterrupt(what)


class InvariantError(RuntimeError):
    """The configuration broke a rule of the model (overlap, grid, schedule)."""


_MESSAGES = {
    "outgrown": "grain {0} at y = {1:.6g} is outside the bin: the pile outgrew Ly = {2:g}",
    "occupied": "grain {0} landed in the cell of grain {1}: two grains closer than 2r - eps",
    "overlap": "grains {0} and {1} are {2:.17g} apart, closer than 2r - eps",
    "below-floor": "grain {0} at y = {1:.17g} is below the floor",
    "not-in-grid": "grain {0} is not in the grid",
    "grid-mismatch": "the grid cell ({1}, {2}) of grain {0} holds another grain",
    "x-not-wrapped": "grain {0} has x = {1!r} outside [0, Lx)",
    "stale-cell": "grid cell ({1}, {2}) names grain {0}, which is not there",
    "stale-ghost": "the periodic copy ({1}, {2}) of a grid cell disagrees with the cell",
    "grid-count": "the grid holds {0} grains, the bin {1}",
    "missed": "grain {0} can move (outcome {1}) but is not in the active set",
    "list-full": ("the neighbour list of grain {0} would hold more than {1} grains within "
                  "{2:.6g}: grains closer than 2r - eps"),
    "list-stale": "grain {0} moved {1:.6g} since its list was built, more than {2:.6g}",
    "list-order": "the neighbour list of grain {0} is not in increasing order",
    "list-pad": "entry {1} of grain {0}'s neighbour list, beyond its end, is {2}, not {0}",
    "list-asymmetric": "grain {1} is in the neighbour list of grain {0} but not {0} in its",
    "list-missing": "grain {1}, {2:.17g} from grain {0}, is missing from its neighbour list",
    "no-trigger": ("no grain lies beside the hole (R = {0:g}) to break the arch: the pile has "
                   "emptied the floor there (too few grains for the bin; docs/limits.md)"),
    "deposit-stuck": "deposition of grain {0} did not come to rest",
    "deposit-funnel": ("all {1} releases of grain {0} ended in the hole: the pile's surface "
                       "leads every grain into it, so the flow never ends (too few grains for "
                       "the bin; docs/limits.md)"),
    "deposit-out-closed": "grain {0} left through a closed hole",
}


def _kernel_error(err):
    """Turn a kernel's ``RuntimeError(tag, values...)`` into a readable error."""
    args = err.args
    if args and isinstance(args[0], str) and args[0] in _MESSAGES:
        return InvariantError(_MESSAGES[args[0]].format(*args[1:]))
    return err


@dataclass
class Avalanches:
    """What a run of avalanches measured; arrays have one entry per avalanche.

    Attributes
    ----------
    rho : ndarray of int64
        Grains that flowed out, the trigger grain included.
    moves, attempts, steps : ndarray of int64
        Moves made, move attempts (grains visited), time steps with a move.
    censored : ndarray of bool
        Cut off by ``max_rho`` or ``max_steps`` before the hole clogged.
    ds_counts : ndarray of int64, shape (3, len(DS_EDGES) - 1), or None
        Histograms of Δs, |Δx|, |Δy| of the grains that stayed, if measured.
    ds_zeros, ds_under, ds_over : ndarray of int64, shape (3,), or None
        Exact zeros, values below and above the edges.
    halted : bool
        The run stopped early through ``HALT``: the arrays hold the
        avalanches finished before it.
    """

    rho: np.ndarray
    moves: np.ndarray
    attempts: np.ndarray
    steps: np.ndarray
    censored: np.ndarray
    ds_counts: np.ndarray | None = None
    ds_zeros: np.ndarray | None = None
    ds_under: np.ndarray | None = None
    ds_over: np.ndarray | None = None
    halted: bool = False


class Bin:
    """One bin of the Manna-Herrmann model with its own random stream.

    Parameters
    ----------
    N : int
        Number of grains.
    Lx : float
        Width (period in x), in grid units.
    Ly : float, optional
        Height of the grid. The pile must stay below it. Default: twice the
        height of a pile of ``N`` grains at a packing fraction of 0.5.
    r : float
        Grain radius (default ``1/sqrt(2)``).
    R : float
        Half-width of the hole at ``x = Lx/2``; 0 for no hole.
    delta : float
        Largest fall in one move; a roll turns at most ``delta / 2r``.
    eps : float
        Contact tolerance: grains touch when ``|D - 2r| <= eps``.
    seed : int or numpy.random.SeedSequence, optional
        Seeds the bin's generator (PCG64). Ignored if ``rng`` is given.
    rng : numpy.random.Generator, optional
        The bin's own stream; saved and restored with ``rng_state``.
    sweep : bool
        Visit every grain in every step (the paper's scheme, a reference)
        instead of only the grains that can move.
    lanes : bool
        Propose the moves of the active set 8 grains at once (the default;
        ``kernels/lanes.py``). False proposes each alone: the same
        trajectory bit for bit, slower, kept as a reference for tests and
        benchmarks. Ignored with ``sweep``.
    debug : bool
        Check, after every move, that no pair is closer than ``2r - eps``,
        that the grid agrees with the positions, and that the active set
        holds every grain that can move. Slow: for small scenes.
    max_rho, max_steps : int, optional
        Cut an avalanche off (censored) past this outflow or this many steps.
    """

    def __init__(self, N, Lx, Ly=None, r=R_GRAIN, R=1.0, delta=DELTA, eps=EPS,
                 seed=None, rng=None, sweep=False, debug=False,
                 max_rho=None, max_steps=None, lanes=True):
        if Ly is None:
            Ly = default_Ly(N, Lx, r)
        self.geometry = state.make_geometry(N, Lx, Ly, r, R, delta, eps,
                                            max_rho=max_rho, max_steps=max_steps)
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__} "
                            "(a seed goes to seed=)")
        self.rng = rng if rng is not None else np.random.default_rng(seed)
        self.sweep = bool(sweep)
        self.lanes = bool(lanes)
        self.state_arrays = state.make_state(self.geometry)
        self.state_arrays.ctr[state.C_DEBUG] = 1 if debug else 0
        self.has_pile = False
        self.halted = False
        #: positions of the initial pile (None for a restored bin)
        self.initial = None

    # ------------------------------------------------------------------ set-up
    @property
    def N(self):
        return self.geometry.N

    @property
    def debug(self):
        return bool(self.state_arrays.ctr[state.C_DEBUG])

    def _call(self, func, *args):
        if self.halted:
            if not self.has_pile:
                raise RuntimeError("this bin was halted while building its pile (HALT): "
                                   "make a new Bin")
            raise RuntimeError("this bin was halted in the middle of a flow (HALT): "
                               "restore a saved state to go on")
        # the kernels draw PCG64's numbers inline; any other generator through
        # its own interface (checked on every call: ``rng`` may be replaced)
        self.state_arrays.fl[state.F_PCG64] = float(pcg64.uses_inline(self.rng))
        try:
            return func(self.state_arrays, self.geometry, *args)
        except RuntimeError as err:
            raise _kernel_error(err) from None

    def deposit_pile(self, open_hole=True):
        """Build the initial pile by ``N`` depositions (BDRM), hole closed.

        Then, unless ``open_hole`` is false, open the hole and run the flow
        to the first clog (the opening flow, not measured). Returns ``self``.
        """
        if self.has_pile:
            raise RuntimeError("this bin already holds its pile")
        with _ctrl_c_halts() as hit:
            built = self._call(dynamics.build_pile, self.rng, HALT)
        if not built:
            self.halted = True
            _interrupted(hit, "the pile was not finished: make a new Bin")
            return self
        self.has_pile = True
        self.initial = (self.state_arrays.x.copy(), self.state_arrays.y.copy())
        if open_hole:
            self.open_hole()
        return self

    def _need_pile(self):
        if not self.has_pile:
            raise RuntimeError("deposit the pile first: Bin.deposit_pile()")

    @property
    def scheme(self):
        """How a time step visits the grains: ``dynamics.SWEEP`` (``sweep``),
        ``dynamics.ACTIVE`` (the active set, 8 proposals at once) or
        ``dynamics.SINGLE`` (the active set, one at a time)."""
        if self.sweep:
            return dynamics.SWEEP
        return dynamics.ACTIVE if self.lanes else dynamics.SINGLE

    def _grain(self, n):
        """``n`` as a grain index, checked (the kernels do not check bounds)."""
        try:
            n = operator.index(n)
        except TypeError:
            raise TypeError(f"a grain index must be an integer, got {n!r}") from None
        if not 0 <= n < self.N:
            raise IndexError(f"grain {n} does not exist: the bin has N = {self.N} grains "
                             f"(0 to {self.N - 1})")
        return n

    def open_hole(self):
        """Open the hole and let the pile flow to its first clog.

        Returns True if that flow was censored.
        """
        self._need_pile()
        with _ctrl_c_halts() as hit:
            code = self._call(dynamics.open_hole, self.rng, self.scheme, HALT)
        self.halted = code == dynamics.HALTED
        _interrupted(hit, "halted in the opening flow: restore a saved state to go on"
                     if self.halted else "after the opening flow had ended")
        return code == dynamics.CENSORED

    @classmethod
    def from_positions(cls, x, y, Lx, hole_open=True, **kwargs):
        """A bin holding the grains at ``(x, y)`` (for tests and scenes).

        The positions are taken as they are, with no check that they are
        stable; ``check()`` tells whether they overlap.
        """
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if x.ndim != 1 or x.shape != y.shape:
            raise ValueError(f"x and y must be 1-D and of one length, got shapes {x.shape} "
                             f"and {y.shape}")
        bad = np.flatnonzero(~(np.isfinite(x) & np.isfinite(y)))
        if len(bad):
            raise ValueError(f"grain {bad[0]} is at ({x[bad[0]]}, {y[bad[0]]}): positions "
                             "must be finite")
        below = np.flatnonzero(y < 0.0)
        if len(below):
            raise ValueError(f"grain {below[0]} at y = {y[below[0]]:g} is below the floor "
                             "(y = 0)")
        b = cls(len(x), Lx, **kwargs)
        st = b.state_arrays
        st.x[:] = np.mod(x, Lx)
        st.x[st.x >= Lx] = 0.0
        st.y[:] = y
        for n in range(len(x)):
            insert_one(b, n)
        b._call(lists.build_lists)
        b.has_pile = True
        b.initial = (st.x.copy(), st.y.copy())
        st.ctr[state.C_HOLE] = 1 if (hole_open and b.geometry.R > 0) else 0
        st.ctr[state.C_WAKE] = 1
        st.ctr[state.C_MARK] = 1
        # the grains that can move start the first flow (the first avalanche
        # then lets them settle before any trigger)
        b._call(dynamics.schedule_movable)
        return b

    # --------------------------------------------------------------- dynamics
    def avalanche(self, observe=("rho",)):
        """Break the arch and run to the next clog; return what was measured.

        Returns
        -------
        Avalanches
            With one entry per array.
        """
        return self.run(1, observe)

    def run(self, n_avalanches, observe=("rho",)):
        """Run ``n_avalanches`` avalanches in one kernel call.

        Parameters
        ----------
        n_avalanches : int
        observe : sequence of str
            ``"rho"`` is always recorded; ``"ds"`` adds the displacement
            histograms, which cost a little per moved grain.

        Returns
        -------
        Avalanches
        """
        self._need_pile()
        if self.state_arrays.ctr[state.C_WAKE] == 0:
            raise RuntimeError("the hole has not been opened: call Bin.open_hole() after "
                               "deposit_pile(open_hole=False)")
        try:
            n = operator.index(n_avalanches)
        except TypeError:
            raise TypeError(f"n_avalanches must be an integer, got {n_avalanches!r}") from None
        if n < 0:
            raise ValueError(f"n_avalanches must be >= 0, got {n}")
        if isinstance(observe, str):
            observe = (observe,)
        try:
            observe = tuple(observe)
        except TypeError:
            raise TypeError(f"observe must be a sequence of names, got {observe!r}") from None
        unknown = [o for o in observe if o not in OBSERVE]
        if unknown:
            raise ValueError(f"unknown observable {unknown[0]!r}: run() records "
                             f"{' and '.join(map(repr, OBSERVE))} (the contact angles of a "
                             "configuration come from phi_histogram())")
        track = "ds" in observe
        rho = np.zeros(n, dtype=np.int64)
        mv = np.zeros(n, dtype=np.int64)
        att = np.zeros(n, dtype=np.int64)
        steps = np.zeros(n, dtype=np.int64)
        cens = np.zeros(n, dtype=np.uint8)
        nb = len(observe_edges()) - 1
        counts = np.zeros((3, nb), dtype=np.int64)
        zeros = np.zeros(3, dtype=np.int64)
        under = np.zeros(3, dtype=np.int64)
        over = np.zeros(3, dtype=np.int64)
        with _ctrl_c_halts() as hit:
            done = self._call(run.run_avalanches, self.rng, self.scheme, track, rho, mv, att,
                              steps, cens, observe_edges(), counts, zeros, under, over, HALT)
        self.halted = done < n
        _interrupted(hit, f"halted after {done} of {n} avalanches, in the middle of a flow: "
                     "restore a saved state to go on" if self.halted else
                     "after the run had ended: its results are dropped, the bin goes on")
        out = Avalanches(rho[:done], mv[:done], att[:done], steps[:done],
                         cens[:done].astype(bool), halted=self.halted)
        if track:
            out.ds_counts, out.ds_zeros, out.ds_under, out.ds_over = counts, zeros, under, over
        return out

    # ------------------------------------------------------------ observables
    def phi_histogram(self):
        """Contact-angle counts of the present configuration.

        Returns
        -------
        ndarray of int64, shape (360,)
            ``counts[j]``: contact vectors at angles in ``[j, j+1)`` degrees
            to ``+x`` (both vectors of every grain-grain contact).
        """
        self._need_pile()
        counts = np.zeros(360, dtype=np.int64)
        self._call(observe.add_phi, counts)
        return counts

    def state(self):
        """A copy of the configuration.

        Returns
        -------
        dict
            ``x``, ``y`` (float64, length N) and ``moved`` (bool: the grain
            moved at least once since the initial pile).
        """
        st = self.state_arrays
        return {"x": st.x.copy(), "y": st.y.copy(), "moved": st.moved.astype(bool)}

    def left_last(self):
        """Grains that left the bin in the last avalanche (the trigger too).

        They have been redeposited; the displacement histograms leave them out.
        """
        st = self.state_arrays
        return np.flatnonzero(st.ti[state.T_OUT] == st.ctr[state.C_AV])

    def save(self):
        """Everything needed to continue this bin exactly: a dict of copies.

        Between avalanches no step is running, so the configuration, the
        counters, the next step's list (not empty only after a censored
        avalanche, whose flow the next one continues) and the generator's
        state are the whole state; the grid is rebuilt from the positions by
        ``restore``. ``left`` (the grains of ``left_last``) is kept for a
        notebook; a save without it restores with none.
        """
        self._need_pile()
        if self.halted:
            raise RuntimeError("this bin was halted in the middle of a flow (HALT): its state "
                               "is not one to continue from; save before, or restore first")
        st = self.state_arrays
        return {
            "x": st.x.copy(),
            "y": st.y.copy(),
            "moved": st.moved.copy(),
            "ctr": _settings_cleared(st.ctr),
            "next": st.si[state.S_NXT, : st.ctr[state.C_NEXT]].copy(),
            "rng": self.rng.bit_generator.state,
            "left": self.left_last(),
        }

    def restore(self, saved):
        """Continue from a ``save()`` of a bin with the same geometry.

        The saved arrays are checked against this bin (their lengths, the
        counters, the next-step list, every grain's cell) before anything of
        it changes: a save that does not fit raises and leaves the bin as it
        was. A save holds no geometry: ``R``, ``delta`` and ``eps`` are this
        bin's.
        """
        g = self.geometry
        missing = [k for k in ("x", "y", "moved", "ctr", "rng") if k not in saved]
        if missing:
            raise ValueError(f"not a saved bin: it lacks {', '.join(missing)}")
        x = np.asarray(saved["x"], dtype=float)
        y = np.asarray(saved["y"], dtype=float)
        moved = np.asarray(saved["moved"])
        ctr = np.asarray(saved["ctr"], dtype=np.int64)
        for name, a in (("x", x), ("y", y), ("moved", moved)):
            if a.shape != (g.N,):
                raise ValueError(f"the saved {name} has shape {a.shape}, this bin N = {g.N} "
                                 "grains: a save of another bin")
        if ctr.shape != (state.N_CTR,):
            raise ValueError(f"the saved counters have shape {ctr.shape}, not ({state.N_CTR},)")
        if not (np.all((x >= 0.0) & (x < g.Lx)) and np.all(np.isfinite(y))):
            raise ValueError(f"the saved x lie outside [0, Lx = {g.Lx:g}): a save of a bin of "
                             "another width")
        nxt = np.asarray(saved.get("next", ()), dtype=np.int64)
        if len(nxt) != ctr[state.C_NEXT] or np.any((nxt < 0) | (nxt >= g.N)):
            raise RuntimeError("the saved next-step list does not match its counter")
        left = np.asarray(saved.get("left", ()), dtype=np.int64)
        if left.ndim != 1 or np.any((left < 0) | (left >= g.N)):
            raise ValueError(f"the saved grains that left are not grain indices of this bin "
                             f"(N = {g.N})")
        fresh = state.make_state(g)
        fresh.x[:] = x
        fresh.y[:] = y
        fresh.moved[:] = moved
        fresh.ctr[:] = ctr
        fresh.ctr[state.C_DEBUG] = self.state_arrays.ctr[state.C_DEBUG]  # a setting, not state
        # the next-step list: its grains are marked for the coming step
        fresh.si[state.S_NXT, : len(nxt)] = nxt
        fresh.si[state.S_NEXTSTEP, nxt] = fresh.ctr[state.C_STEP] + 1
        fresh.ti[state.T_OUT, left] = fresh.ctr[state.C_AV]
        try:
            for n in range(g.N):
                insert(g, fresh.gid, fresh.x, fresh.y, n)
            lists.build_lists(fresh, g)
        except RuntimeError as err:
            raise _kernel_error(err) from None
        rng_state = self.rng.bit_generator.state
        try:
            self.rng.bit_generator.state = saved["rng"]
        except (TypeError, ValueError, KeyError) as err:
            self.rng.bit_generator.state = rng_state
            raise ValueError(f"the saved generator state does not fit this bin's "
                             f"{type(self.rng.bit_generator).__name__}: {err}") from None
        st = self.state_arrays
        for name in st._fields:
            getattr(st, name)[...] = getattr(fresh, name)
        self.halted = False
        self.has_pile = True

    def clone(self, seed=None, rng=None, sweep=None, lanes=None):
        """A copy of this bin (same configuration) with its own stream."""
        other = Bin.__new__(Bin)
        other.geometry = self.geometry
        other.rng = rng if rng is not None else np.random.default_rng(seed)
        other.sweep = self.sweep if sweep is None else bool(sweep)
        other.lanes = self.lanes if lanes is None else bool(lanes)
        other.state_arrays = state.BinState(*[a.copy() for a in self.state_arrays])
        other.has_pile = self.has_pile
        other.halted = self.halted
        other.initial = self.initial
        return other

    def rng_state(self):
        """The generator's state (a dict), to save with a checkpoint."""
        return self.rng.bit_generator.state

    def set_rng_state(self, s):
        """Restore a state from ``rng_state``."""
        self.rng.bit_generator.state = s

    # ----------------------------------------------------------------- checks
    def check(self):
        """Raise ``InvariantError`` unless no pair overlaps, the grid agrees
        with the positions and every grain that can move is scheduled."""
        self._need_pile()
        self._call(checks.check_all, True)

    def propose(self, n):
        """What grain ``n`` would do in one move, and where it would end.

        Returns
        -------
        (str, float, float)
            The outcome (one of ``OUTCOMES``) and the new centre (``x``
            wrapped into ``[0, Lx)``).
        """
        self._need_pile()
        code, xn, yn, _ = self._propose(self._grain(n))
        return OUTCOMES[code], float(np.mod(xn, self.geometry.Lx)), float(yn)

    def _propose(self, n):
        st = self.state_arrays
        try:
            code, xn, yn, cnt, _ = moves.propose(
                self.geometry, st.ctr[state.C_HOLE], st.gid, st.x, st.y, st.nl, st.nn,
                st.nbi, st.ndx, st.ndy, st.nd2, n, st.x[n], st.y[n], False)
        except RuntimeError as err:
            raise _kernel_error(err) from None
        return code, xn, yn, cnt

    def supports(self, n):
        """The left and right pivots of grain ``n`` (-1 where none)."""
        self._need_pile()
        n = self._grain(n)
        st = self.state_arrays
        g = self.geometry
        cnt = scan(g, st.gid, st.x, st.y, st.nbi, st.ndx, st.ndy, st.nd2, st.x[n], st.y[n],
                   g.contact)
        iL, iR, _ = moves.supports(g, st.ndx, st.ndy, st.nd2, cnt)
        left = int(st.nbi[iL]) if iL >= 0 else -1
        right = int(st.nbi[iR]) if iR >= 0 else -1
        return left, right

    def move(self, n):
        """Give grain ``n`` one move (as a time step would); True if it moved."""
        self._need_pile()
        moved = self._call(dynamics.visit, self.rng, self._grain(n))
        return moved


def _settings_cleared(ctr):
    """A copy of the counters without the bin's settings (the debug flag)."""
    c = ctr.copy()
    c[state.C_DEBUG] = 0
    return c


def default_Ly(N, Lx, r=R_GRAIN):
    """The default grid height: twice the height of ``N`` grains at a packing
    fraction of 0.5, plus four diameters."""
    if not 0.5 * Lx > 0:  # a width the geometry refuses anyway
        return float("inf")
    return 2.0 * N * np.pi * r * r / (0.5 * Lx) + 8.0 * r


def observe_edges():
    """The fixed edges of the displacement histograms."""
    return observe.DS_EDGES


def insert_one(b, n):
    """File grain ``n`` of bin ``b`` in the grid."""
    st = b.state_arrays
    try:
        insert(b.geometry, st.gid, st.x, st.y, n)
    except RuntimeError as err:
        raise _kernel_error(err) from None
