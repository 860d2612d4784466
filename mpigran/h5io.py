"""The HDF5 file of a run: the one place that knows its layout.

The layout is documented in ``docs/format.md``. Files are written whole and
atomically: into a temporary file in the same folder, flushed to disk
(``fsync``), then renamed over the target, so that a reader (or a killed
run) only ever sees a complete file, the old one or the new one.
"""

import glob
import io
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from . import __version__
from .bin import observe_edges
from .kernels.observe import PHI_EDGES

#: ``rho[k]`` counts avalanches with outflow ``k`` for ``k < RHO_BINS``;
#: larger outflows are counted in the ``overflow`` attribute (their sum is
#: in ``sum`` all the same).
RHO_BINS = 4097


#: Per-block fields that measure the machine, not the model: the wall-clock
#: and the processor microseconds of a block's kernel calls on the rank that
#: ran it. Everything else in a file is the same on any number of ranks.
TIMING_FIELDS = ("time_us", "cpu_us")


def block_fields(scene):
    """The per-block datasets a scene writes (name -> trailing shape)."""
    nb = len(observe_edges()) - 1
    f = {"avalanches": (), "moves": (), "attempts": (), "censored": ()}
    f.update({k: () for k in TIMING_FIELDS})
    obs = scene.observe
    if "rho" in obs:
        f.update({"rho": (RHO_BINS,), "rho_overflow": (), "rho_sum": ()})
    if "ds" in obs:
        for q in ("ds", "dx", "dy"):
            f.update({f"{q}_counts": (nb,), f"{q}_zeros": (), f"{q}_under": (),
                      f"{q}_over": ()})
    if "phi" in obs:
        f["phi"] = (len(PHI_EDGES) - 1,)
    return f


class FormatError(ValueError):
    """A file that is not a readable mpigran file; one-line message."""


@dataclass
class SceneData:
    """One scene of a file: parameters, per-block samples, replica states.

    Attributes
    ----------
    name : str
    index : int
    params : dict
        The scene's parameters (``observe`` a tuple of names).
    discard : int
        Avalanches discarded per replica.
    done : ndarray of int64, shape (replicas,)
        Finished blocks of each replica.
    blocks : dict of ndarray
        Per-block samples, ``[replica, block, ...]`` (``block_fields``).
    state : dict
        ``x``, ``y``, ``moved``, ``have``, ``phi_initial``, ``ctr``, ``rng``,
        ``next`` of each replica.
    snapshots : dict or None
        ``x``, ``y`` ``[replica, block, N]`` where the scene observes them.
    replica_seed, replica_index : ndarray of int64, shape (replicas,)
        The master seed of the run each replica came from and its index
        there (a merge concatenates the replicas of several runs).
    target_blocks : int
        Blocks per replica after which the run's target error was reached
        (0: not reached, or no target).
    target_value, target_err : float
        The targeted number and its jackknife error when it was reached.
    used : dict
        ``Ly``, ``max_rho`` and ``max_steps`` as the run used them (the
        defaults filled in; empty in files written before they were kept).
    """

    name: str
    index: int
    params: dict
    discard: int
    done: np.ndarray
    blocks: dict
    state: dict
    snapshots: dict | None
    replica_seed: np.ndarray
    replica_index: np.ndarray
    target_blocks: int = 0
    target_value: float = float("nan")
    target_err: float = float("nan")
    used: dict = field(default_factory=dict)

    @property
    def observe(self):
        return tuple(self.params["observe"])

    @property
    def replicas(self):
        return len(self.done)

    def finished(self):
        """Mask ``[replica, block]`` of the finished blocks."""
        B = self.blocks["avalanches"].shape[1]
        return np.arange(B)[None, :] < self.done[:, None]

    def total(self, name):
        """Sum of a per-block field over the finished blocks."""
        return self.blocks[name][self.finished()].sum(axis=0)

    def phi_initial(self):
        """Contact vectors of the initial piles of all replicas."""
        return self.state["phi_initial"][self.state["have"]].sum(axis=0)


@dataclass
class RunData:
    """Everything an mpigran file holds (see ``docs/format.md``).

    ``seeds``, ``ranks`` have one entry per run the file rests on: one for
    the file of a run, several for a merge (``sources`` then lists them).
    """

    path: str
    version: str
    job_text: str
    status: str
    seeds: list
    ranks: list
    blocks: int
    scenes: list
    sources: list = field(default_factory=list)
    fits: dict | None = None
    target_error: float | None = None
    target: str | None = None

    @property
    def merged(self):
        return len(self.sources) > 0

    def blocks_done(self):
        return sum(int(sc.done.sum()) for sc in self.scenes)

    def blocks_total(self):
        """Blocks the file's runs plan (a scene that reached its target
        error plans only the blocks it needed; a merge: what its sources
        planned)."""
        if self.merged and all("blocks_total" in s for s in self.sources):
            return sum(s["blocks_total"] for s in self.sources)
        return sum(sc.replicas * (sc.target_blocks or self.blocks) for sc in self.scenes)

    def scene(self, name):
        for sc in self.scenes:
            if sc.name == name:
                return sc
        raise KeyError(name)


class Results:
    """Everything a run has finished, held by rank 0 and written as a file.

    Parameters
    ----------
    job : job.Job
    ranks : int
        Number of MPI ranks of the run (recorded in the file).
    """

    def __init__(self, job, ranks=1):
        self.job = job
        self.ranks = ranks
        R, B = job.replicas, job.blocks
        self.blocks = {}
        self.done = {}
        self.state = {}
        for s in job.scenes:
            self.blocks[s.index] = {k: np.zeros((R, B) + shape, dtype=np.int64)
                                    for k, shape in block_fields(s).items()}
            self.done[s.index] = np.zeros(R, dtype=np.int64)
            self.state[s.index] = [None] * R
            if "snapshot" in s.observe:
                self.blocks[s.index]["snap_x"] = np.zeros((R, B, s.N))
                self.blocks[s.index]["snap_y"] = np.zeros((R, B, s.N))
        # scene -> (blocks per replica, value, error) once its target is met
        self.reached = {}
        self.run_seconds = None  # wall-clock seconds of the run (set by cli.execute)

    @staticmethod
    def memory_needed(job):
        """Bytes that rank 0 holds for ``job``: every scene's per-block
        fields and snapshots and its replicas' states (positions, flags,
        contact angles)."""
        R, B = job.replicas, job.blocks
        total = 0
        for s in job.scenes:
            per_block = sum(int(np.prod(shape, dtype=np.int64))
                            for shape in block_fields(s).values())
            if "snapshot" in s.observe:
                per_block += 2 * s.N
            total += 8 * R * B * per_block
            total += R * (17 * s.N + 8 * (len(PHI_EDGES) - 1))
        return total

    # ------------------------------------------------------------- progress
    def add_block(self, i, j, b, result, saved):
        """Record block ``b`` of replica ``j`` of scene ``i`` and the
        replica's state at its end (blocks of a replica arrive in order)."""
        if b != self.done[i][j]:
            raise RuntimeError(f"block {b} of scene {i} replica {j} arrived out of order")
        for k, v in result.items():
            self.blocks[i][k][j, b] = v
        self.done[i][j] = b + 1
        self.state[i][j] = saved

    def set_state(self, i, j, saved):
        """The state of a replica that has not finished a block yet."""
        self.state[i][j] = saved

    def blocks_done(self):
        return int(sum(d.sum() for d in self.done.values()))

    def limit(self, i):
        """Blocks per replica scene ``i`` runs: all, or those after which
        its target error was reached."""
        return self.reached[i][0] if i in self.reached else self.job.blocks

    def blocks_total(self):
        return sum(self.job.replicas * self.limit(s.index) for s in self.job.scenes)

    def complete(self):
        return all((self.done[s.index] >= self.limit(s.index)).all() for s in self.job.scenes)

    def check_target(self, i):
        """After a block of scene ``i``: if every replica has finished the
        same number ``b`` of blocks (a round is complete), evaluate the
        scene's targeted number on them and stop the scene at ``b`` blocks if
        its error is below the target with ``fit.TARGET_CONFIDENCE``
        (``fit.target_reached``). Returns True if the scene stopped.

        Only complete rounds are evaluated, and the pool lets no replica
        start a block before the round is complete (``ensemble.Pool``), so
        where a scene stops depends on its blocks only, not on the ranks.
        """
        from .fit import main_number, target_reached

        s = self.job.scenes[i]
        d = self.done[i]
        if not self.job.targeted(s) or i in self.reached or d.min() != d.max():
            return False
        b = int(d[0])
        if b == 0 or b >= self.job.blocks:
            return False
        v, e, units = main_number(self.scene_data(s, with_state=False), self.job.target)
        if target_reached(e, units, self.job.target_error):
            self.reached[i] = (b, float(v), float(e))
            return True
        return False

    def recheck_targets(self):
        """Find, for a resumed run, where each targeted scene stopped: the
        first complete round that reached the target (what the
        interrupted run decided, since it evaluated the same blocks)."""
        self.reached = {}
        full = {i: d.copy() for i, d in self.done.items()}
        try:
            for s in self.job.scenes:
                i = s.index
                for b in range(1, int(full[i].min()) + 1):
                    self.done[i] = np.minimum(full[i], b)
                    if self.check_target(i):
                        break
        finally:
            self.done = full

    def avalanches_done(self):
        return int(sum(b["avalanches"].sum() for b in self.blocks.values()))

    # ------------------------------------------------------------- writing
    def data(self):
        """What the file holds, as a ``RunData`` (the writer's input)."""
        job = self.job
        return RunData(path="", version=__version__, job_text=job.text,
                       status="complete" if self.complete() else "running",
                       seeds=[job.seed], ranks=[self.ranks], blocks=job.blocks,
                       scenes=[self.scene_data(s) for s in job.scenes],
                       target_error=job.target_error,
                       target=job.target if job.target_error is not None else None)

    def scene_data(self, s, with_state=True):
        """Scene ``s`` (a ``job.Scene``) as a ``SceneData``; without
        ``with_state`` its ``state`` is empty (the blocks are all a fit of
        the measurements reads)."""
        job = self.job
        i = s.index
        bl = {k: v for k, v in self.blocks[i].items() if not k.startswith("snap_")}
        snaps = None
        if "snapshot" in s.observe:
            snaps = {"x": self.blocks[i]["snap_x"], "y": self.blocks[i]["snap_y"]}
        b, v, e = self.reached.get(i, (0, float("nan"), float("nan")))
        return SceneData(
            name=s.name, index=i, params=dict(s.params), discard=s.discard,
            done=self.done[i], blocks=bl, state=self._state_arrays(s) if with_state else {},
            snapshots=snaps,
            replica_seed=np.full(job.replicas, job.seed, dtype=np.int64),
            replica_index=np.arange(job.replicas, dtype=np.int64),
            target_blocks=b, target_value=v, target_err=e, used=s.used_values())

    def write(self, path):
        """Write the whole file atomically (temporary file, fsync, rename)."""
        write_data(path, self.data())

    def _state_arrays(self, s):
        R, N = self.job.replicas, s.N
        st = {
            "x": np.full((R, N), np.nan), "y": np.full((R, N), np.nan),
            "moved": np.zeros((R, N), dtype=bool),
            "have": np.array([v is not None for v in self.state[s.index]]),
            "phi_initial": np.zeros((R, len(PHI_EDGES) - 1), dtype=np.int64),
            "ctr": None, "rng": [], "next": [],
        }
        for j, v in enumerate(self.state[s.index]):
            if v is None:
                st["rng"].append("")
                st["next"].append(np.zeros(0, dtype=np.int64))
                continue
            st["x"][j] = v["x"]
            st["y"][j] = v["y"]
            st["moved"][j] = v["moved"].astype(bool)
            if st["ctr"] is None:
                st["ctr"] = np.zeros((R, len(v["ctr"])), dtype=np.int64)
            st["ctr"][j] = v["ctr"]
            st["rng"].append(json.dumps(v["rng"]))
            st["next"].append(np.asarray(v["next"], dtype=np.int64))
            st["phi_initial"][j] = v["phi_initial"]
        return st

    # ------------------------------------------------------------- reading
    @classmethod
    def read(cls, path, job):
        """Load the finished blocks and replica states of a file written
        for ``job`` (to resume it)."""
        res = cls(job)
        data = load(path)
        if data.merged:
            raise FormatError(f"{path}: is a merge of {len(data.sources)} runs; "
                              "resume its sources instead")
        if data.job_text != job.text:
            raise FormatError(f"{path}: was written for a different job")
        if data.version != __version__:
            raise FormatError(f"{path}: was written by mpigran {data.version}, this is "
                              f"{__version__}: resume it with that version (its blocks and "
                              "the rest would come from two versions)")
        res.ranks = data.ranks[0]
        try:
            for s in job.scenes:
                sc = data.scene(s.name)
                i = s.index
                res.done[i][:] = sc.done
                for k in res.blocks[i]:
                    if k.startswith("snap_"):
                        res.blocks[i][k][...] = sc.snapshots[k[5:]]
                    else:
                        res.blocks[i][k][...] = sc.blocks[k]
                st = sc.state
                for j in range(job.replicas):
                    if not st["have"][j]:
                        continue
                    res.state[i][j] = {
                        "x": st["x"][j], "y": st["y"][j],
                        "moved": st["moved"][j].astype(np.uint8),
                        "ctr": st["ctr"][j], "rng": json.loads(st["rng"][j]),
                        "next": st["next"][j], "phi_initial": st["phi_initial"][j],
                    }
        except (KeyError, ValueError, TypeError) as err:
            raise FormatError(f"{path}: incomplete mpigran file ({err})") from None
        res.recheck_targets()
        return res


def _atomic(path, fill, copy=False, unchanged=None):
    """Write ``path`` by ``fill(h5py.File)`` atomically.

    The file is built in memory (HDF5 into a ``BytesIO``), then written to
    a temporary file in the same folder, ``fsync``-ed and renamed over
    ``path``. HDF5 never writes to the disk itself, so a full disk (or any
    write error) is a plain ``OSError`` of the final write: the temporary
    file is removed and ``path`` keeps its previous content.

    Parameters
    ----------
    copy : bool
        Start from the file at ``path`` (opened ``r+``) instead of an empty
        one; the result keeps its permissions.
    unchanged : callable, optional
        Asked just before the rename; if it returns False the temporary file
        is dropped and ``path`` left as it is.

    Returns
    -------
    bool
        Whether ``path`` was replaced.
    """
    path = Path(path)
    buf = io.BytesIO(path.read_bytes() if copy else b"")
    with h5py.File(buf, "r+" if copy else "w") as f:
        fill(f)
    image = buf.getbuffer()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(image)
            fh.flush()
            os.fsync(fh.fileno())
        if copy:
            shutil.copymode(path, tmp)
        else:
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; a result is not
        if unchanged is not None and not unchanged():
            Path(tmp).unlink(missing_ok=True)
            return False
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    finally:
        del image
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass
    return True


def remove_stale_temps(path):
    """Remove the temporary files a killed write of ``path`` left beside it
    (``.NAME.*.tmp``, see ``_atomic``); return their names."""
    path = Path(path)
    gone = []
    for q in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        q.unlink(missing_ok=True)
        gone.append(q.name)
    return gone


def write_data(path, data):
    """Write a ``RunData`` as a whole file, atomically."""
    _atomic(path, lambda f: _write_data(f, data))


_GZ = {"compression": "gzip", "compression_opts": 4}


def _write_data(f, data):
    f.attrs["mpigran_version"] = data.version
    f.attrs["job"] = data.job_text
    if data.merged:
        f.attrs["seed"] = np.asarray(data.seeds, dtype=np.int64)
        f.attrs["ranks"] = np.asarray(data.ranks, dtype=np.int64)
    else:
        f.attrs["seed"] = int(data.seeds[0])
        f.attrs["ranks"] = int(data.ranks[0])
    f.attrs["replicas"] = data.scenes[0].replicas if data.scenes else 0
    f.attrs["blocks"] = data.blocks
    f.attrs["status"] = data.status
    f.attrs["blocks_done"] = data.blocks_done()
    f.attrs["blocks_total"] = data.blocks_total()
    if data.target_error is not None:
        f.attrs["target_error"] = float(data.target_error)
        f.attrs["target"] = data.target
    for sc in data.scenes:
        _write_scene(f.create_group(f"scenes/{sc.name}"), sc)
    if data.merged:
        g = f.create_group("sources")
        src = data.sources
        g["file"] = np.array([s["file"] for s in src], dtype=h5py.string_dtype())
        for k in ("seed", "replicas", "blocks_done", "avalanches"):
            g[k] = np.array([s[k] for s in src], dtype=np.int64)
        if all("blocks_total" in s for s in src):
            g["blocks_total"] = np.array([s["blocks_total"] for s in src], dtype=np.int64)
        g["status"] = np.array([s["status"] for s in src], dtype=h5py.string_dtype())
    if data.fits is not None:
        write_fits(f, data.fits)


def _write_scene(g, sc):
    g.attrs["index"] = sc.index
    for k, v in sc.params.items():
        g.attrs[k] = np.array(v, dtype="S") if k == "observe" else v
    g.attrs["discard_avalanches"] = sc.discard
    for k, v in sc.used.items():
        g.attrs[f"{k}_used"] = v
    if sc.target_blocks:
        g.attrs["target_blocks"] = int(sc.target_blocks)
        g.attrs["target_value"] = float(sc.target_value)
        g.attrs["target_err"] = float(sc.target_err)
    for k in ("avalanches", "censored", "moves", "attempts"):
        g.attrs[k] = int(sc.total(k))
    obs = sc.observe
    if "rho" in obs:
        d = g.create_dataset("rho", data=sc.total("rho"), **_GZ)
        d.attrs["overflow"] = int(sc.total("rho_overflow"))
        d.attrs["sum"] = int(sc.total("rho_sum"))
    if "ds" in obs:
        for q in ("ds", "dx", "dy"):
            h = g.create_group(q)
            h["edges"] = observe_edges()
            h["counts"] = sc.total(f"{q}_counts")
            h["zeros"] = sc.total(f"{q}_zeros")
            h.attrs["under"] = int(sc.total(f"{q}_under"))
            h.attrs["over"] = int(sc.total(f"{q}_over"))
    if "phi" in obs:
        h = g.create_group("phi")
        h["edges"] = PHI_EDGES
        h["initial"] = sc.phi_initial()
        h["steady"] = sc.total("phi")
    b = g.create_group("blocks")
    b["done"] = sc.done
    for k, a in sc.blocks.items():
        b.create_dataset(k, data=a, **_GZ)
    b["replica_seed"] = sc.replica_seed
    b["replica_index"] = sc.replica_index
    if sc.snapshots is not None:
        sn = g.create_group("snapshots")
        sn.create_dataset("x", data=sc.snapshots["x"], **_GZ)
        sn.create_dataset("y", data=sc.snapshots["y"], **_GZ)
    st = sc.state
    h = g.create_group("state")
    for k in ("x", "y", "moved", "have", "phi_initial"):
        h[k] = st[k]
    if st["ctr"] is not None:
        h["ctr"] = st["ctr"]
    h["rng"] = np.array(st["rng"], dtype=h5py.string_dtype())
    d = h.create_dataset("next", (sc.replicas,), dtype=h5py.vlen_dtype(np.int64))
    for j, a in enumerate(st["next"]):
        d[j] = a


def write_fits(f, fits):
    """Write the ``fit`` results (a nested dict of numbers, strings, None
    and lists) as the group ``/fits``: a dict is a group, a leaf an attribute
    (``None`` as NaN with ``null`` in the attribute list ``nulls``)."""
    if "fits" in f:
        del f["fits"]
    _write_tree(f.create_group("fits"), fits)


def add_fits(path, fits, seen):
    """Write ``fits`` as ``/fits`` into the file at ``path``: a copy in the
    same folder gets the group, is flushed and renamed over the file, so a
    reader never sees half of it.

    Parameters
    ----------
    seen : os.stat_result
        The file's status when it was read; if it has changed since (a run
        wrote a checkpoint meanwhile), nothing is replaced.

    Returns
    -------
    bool
        Whether the file now holds the fits.
    """
    def unchanged():
        now = os.stat(path)
        return ((now.st_ino, now.st_mtime_ns, now.st_size)
                == (seen.st_ino, seen.st_mtime_ns, seen.st_size))

    return _atomic(path, lambda f: write_fits(f, fits), copy=True, unchanged=unchanged)


def _write_tree(g, tree):
    nulls = []
    for k, v in tree.items():
        if isinstance(v, dict):
            _write_tree(g.create_group(k), v)
        elif isinstance(v, list) and v and all(isinstance(e, dict) for e in v):
            h = g.create_group(k)
            h.attrs["list_of"] = len(v)
            for n, e in enumerate(v):
                _write_tree(h.create_group(str(n)), e)
        elif isinstance(v, list) and v and all(isinstance(e, str) for e in v):
            g.attrs[k] = np.array(v, dtype=h5py.string_dtype())
        elif v is None:
            g.attrs[k] = np.nan
            nulls.append(k)
        elif isinstance(v, str):
            g.attrs[k] = v
        else:
            g.attrs[k] = np.asarray(v)
    if nulls:
        g.attrs["nulls"] = np.array(nulls, dtype=h5py.string_dtype())


def _read_tree(g):
    if "list_of" in g.attrs:
        return [_read_tree(g[str(n)]) for n in range(int(g.attrs["list_of"]))]
    nulls = {_str(v) for v in g.attrs.get("nulls", [])}
    out = {}
    for k, v in g.attrs.items():
        if k == "nulls":
            continue
        if k in nulls:
            out[k] = None
        elif isinstance(v, str | bytes):
            out[k] = v.decode() if isinstance(v, bytes) else v
        elif np.ndim(v) == 0:
            out[k] = v.item()
        elif np.asarray(v).dtype.kind in "OSU":
            out[k] = [_str(e) for e in v]
        else:
            out[k] = np.asarray(v).tolist()
    for k, sub in g.items():
        out[k] = _read_tree(sub)
    return out


def load(path):
    """Read a whole mpigran file (a run's, a checkpoint's or a merge's).

    Returns
    -------
    RunData

    Raises
    ------
    FormatError
        One line, for a missing, unreadable, truncated or foreign file.
    """
    with open_file(path) as f:
        try:
            a = f.attrs
            root_seed = int(np.atleast_1d(a["seed"])[0])
            nblocks = int(a["blocks"])
            scenes = [_read_scene(name, g, root_seed, nblocks)
                      for name, g in f["scenes"].items()]
            scenes.sort(key=lambda sc: sc.index)
            sources = []
            if "sources" in f:
                s = f["sources"]
                for k in range(len(s["file"])):
                    sources.append({
                        "file": _str(s["file"][k]), "seed": int(s["seed"][k]),
                        "replicas": int(s["replicas"][k]),
                        "blocks_done": int(s["blocks_done"][k]),
                        "avalanches": int(s["avalanches"][k]),
                        "status": _str(s["status"][k])})
                    if "blocks_total" in s:  # not in merges of earlier versions
                        sources[-1]["blocks_total"] = int(s["blocks_total"][k])
            return RunData(
                path=str(path), version=str(a["mpigran_version"]), job_text=str(a["job"]),
                status=str(a["status"]),
                seeds=[int(v) for v in np.atleast_1d(a["seed"])],
                ranks=[int(v) for v in np.atleast_1d(a["ranks"])],
                blocks=int(a["blocks"]), scenes=scenes, sources=sources,
                fits=_read_tree(f["fits"]) if "fits" in f else None,
                target_error=float(a["target_error"]) if "target_error" in a else None,
                target=_str(a["target"]) if "target" in a else None)
        except FormatError as err:
            raise FormatError(f"{path}: {err}") from None
        except (KeyError, ValueError, OSError, TypeError, AttributeError, IndexError) as err:
            raise FormatError(f"{path}: incomplete mpigran file ({err})") from None


def _str(v):
    return v.decode() if isinstance(v, bytes) else str(v)


#: Scene attributes that are not scene parameters.
_SCENE_ATTRS = ("index", "discard_avalanches", "avalanches", "censored", "moves", "attempts",
                "target_blocks", "target_value", "target_err", "Ly_used", "max_rho_used",
                "max_steps_used")


def _read_scene(name, g, root_seed, nblocks):
    params = {}
    for k, v in g.attrs.items():
        if k in _SCENE_ATTRS:
            continue
        if k == "observe":
            params[k] = tuple(_str(o) for o in v)
        elif isinstance(v, np.integer):
            params[k] = int(v)
        elif isinstance(v, np.floating):
            params[k] = float(v)
        else:
            params[k] = v
    b = g["blocks"]
    done = b["done"][()]
    skip = ("done", "replica_seed", "replica_index")
    blocks = {k: b[k][()] for k in b if k not in skip}
    for k in TIMING_FIELDS:
        if k not in blocks:  # written before the field existed
            blocks[k] = np.zeros_like(blocks["avalanches"])
    R = len(done)
    rseed = (b["replica_seed"][()] if "replica_seed" in b
             else np.full(len(done), root_seed, dtype=np.int64))
    rindex = b["replica_index"][()] if "replica_index" in b else np.arange(R, dtype=np.int64)
    st = g["state"]
    state = {k: st[k][()] for k in ("x", "y", "moved", "have", "phi_initial")}
    state["ctr"] = st["ctr"][()] if "ctr" in st else None
    state["rng"] = [_str(v) for v in st["rng"][()]]
    state["next"] = [np.asarray(v, dtype=np.int64) for v in st["next"][()]]
    snaps = None
    if "snapshots" in g:
        snaps = {"x": g["snapshots/x"][()], "y": g["snapshots/y"][()]}
    if "ds" in params["observe"] and not np.array_equal(g["ds/edges"][()], observe_edges()):
        raise FormatError(f"scene {name}: its Δs bin edges differ from this version's")
    if "phi" in params["observe"] and not np.array_equal(g["phi/edges"][()], PHI_EDGES):
        raise FormatError(f"scene {name}: its phi bin edges differ from this version's")
    if "rho" in blocks and blocks["rho"].shape[-1] != RHO_BINS:
        raise FormatError(f"scene {name}: its rho histogram has {blocks['rho'].shape[-1]} bins, "
                          f"not {RHO_BINS}")
    sc = SceneData(name=name, index=int(g.attrs["index"]), params=params,
                   discard=int(g.attrs["discard_avalanches"]), done=done, blocks=blocks,
                   state=state, snapshots=snaps, replica_seed=rseed, replica_index=rindex,
                   target_blocks=int(g.attrs.get("target_blocks", 0)),
                   target_value=float(g.attrs.get("target_value", np.nan)),
                   target_err=float(g.attrs.get("target_err", np.nan)),
                   used={k: g.attrs[f"{k}_used"].item() for k in ("Ly", "max_rho", "max_steps")
                         if f"{k}_used" in g.attrs})
    _check_layout(sc, nblocks)
    return sc


def _check_layout(sc, nblocks):
    """Raise ``FormatError`` naming the first dataset of scene ``sc`` that is
    missing or has the wrong shape for its replicas, ``nblocks`` blocks and
    observables (a damaged or hand-edited file)."""
    where = f"scene {sc.name}"
    done = np.asarray(sc.done)
    if done.ndim != 1 or not np.issubdtype(done.dtype, np.integer):
        raise FormatError(f"{where}: blocks/done must be one integer per replica, "
                          f"has shape {done.shape}")
    R = len(done)
    if ((done < 0) | (done > nblocks)).any():
        raise FormatError(f"{where}: blocks/done must lie in [0, {nblocks}]")
    N = int(sc.params.get("N", -1))
    want = {f"blocks/{k}": (R, nblocks) + t for k, t in block_fields(sc).items()}
    want.update({"blocks/replica_seed": (R,), "blocks/replica_index": (R,),
                 "state/x": (R, N), "state/y": (R, N), "state/moved": (R, N),
                 "state/have": (R,), "state/phi_initial": (R, len(PHI_EDGES) - 1),
                 "state/rng": (R,), "state/next": (R,)})
    if sc.state["ctr"] is not None:
        want["state/ctr"] = (R, np.shape(sc.state["ctr"])[-1])
    if "snapshot" in sc.observe:
        want.update({"snapshots/x": (R, nblocks, N), "snapshots/y": (R, nblocks, N)})
    have = {f"blocks/{k}": v for k, v in sc.blocks.items()}
    have.update({"blocks/replica_seed": sc.replica_seed, "blocks/replica_index": sc.replica_index})
    have.update({f"state/{k}": v for k, v in sc.state.items() if v is not None})
    if sc.snapshots is not None:
        have.update({f"snapshots/{k}": v for k, v in sc.snapshots.items()})
    for k, shape in want.items():
        if k not in have:
            raise FormatError(f"{where}: {k} is missing")
        v = have[k]
        got = (len(v),) if isinstance(v, list) else np.shape(v)  # lists: one entry a replica
        if got != shape:
            raise FormatError(f"{where}: {k} has shape {got}, not {shape}")


def open_file(path):
    """Open an mpigran file for reading.

    Raises
    ------
    FormatError
        With one line, if there is no such file, it is no readable HDF5 file,
        or it lacks the root attributes and ``scenes`` of an mpigran file.
    """
    if Path(path).is_dir():
        raise FormatError(f"{path}: is a folder, not a file")
    if Path(path).exists() and not Path(path).is_file():
        # a named pipe or a device: HDF5 would wait on it for ever
        raise FormatError(f"{path}: not a regular file")
    try:
        f = h5py.File(path, "r")
    except FileNotFoundError:
        raise FormatError(f"{path}: no such file") from None
    except OSError as err:
        raise FormatError(f"{path}: not a readable HDF5 file ({err})") from None
    if "mpigran_version" not in f.attrs or "job" not in f.attrs or "scenes" not in f:
        f.close()
        raise FormatError(f"{path}: not an mpigran file")
    return f


def read_job_text(path, with_seed=False):
    """The job text stored in an mpigran file (for ``--resume``), and with
    ``with_seed`` the run's settings that may differ from the text: the
    master seed (the job's or ``--seed``'s) and the target (``target_error``,
    ``target``: None, None without one), as ``(text, seed, target_error,
    target)``."""
    with open_file(path) as f:
        text = str(f.attrs["job"])
        if not with_seed:
            return text
        seed = np.atleast_1d(f.attrs["seed"])
        if len(seed) != 1:
            raise FormatError(f"{path}: is a merge of {len(seed)} runs; resume its sources "
                              "instead")
        a = f.attrs
        te = float(a["target_error"]) if "target_error" in a else None
        return text, int(seed[0]), te, (_str(a["target"]) if "target" in a else None)


class MergeError(ValueError):
    """Files that cannot be merged; one-line message."""


def _sources_of(data):
    if data.merged:
        return [dict(s) for s in data.sources]
    return [{"file": data.path, "seed": data.seeds[0], "replicas": data.scenes[0].replicas
             if data.scenes else 0,
             "blocks_done": sum(int(sc.done.sum()) for sc in data.scenes),
             "avalanches": sum(int(sc.total("avalanches")) for sc in data.scenes),
             "blocks_total": data.blocks_total(), "status": data.status}]


def merge(datas):
    """Merge runs of one job with different seeds into one ``RunData``.

    The replicas of every scene are concatenated (their finished blocks,
    states and seeds), so every total is the sum of the inputs' totals and
    resampling over replicas sees all of them.

    Parameters
    ----------
    datas : list of RunData
        Files of the same job (same scenes, parameters and blocks) with
        pairwise different seeds; checkpoints of interrupted runs count with
        their finished blocks; merged files with their sources.

    Raises
    ------
    MergeError
        With one line naming the files and what differs.
    """
    if len(datas) < 2:
        raise MergeError("give at least two files to merge")
    a = datas[0]
    seen = {}
    for d in datas:
        for s in d.seeds:
            if s in seen:
                raise MergeError(f"{seen[s]} and {d.path} share seed {s} (the same data twice)")
            seen[s] = d.path
    for d in datas[1:]:
        if d.version != a.version:
            raise MergeError(f"{a.path} and {d.path}: written by mpigran {a.version} and "
                             f"{d.version}")
        if d.blocks != a.blocks:
            raise MergeError(f"{a.path} and {d.path}: blocks differ ({a.blocks} and {d.blocks})")
        na, nd = [sc.name for sc in a.scenes], [sc.name for sc in d.scenes]
        if na != nd:
            raise MergeError(f"{a.path} and {d.path}: the scenes differ ({', '.join(na)} and "
                             f"{', '.join(nd)})")
        for sa, sd in zip(a.scenes, d.scenes, strict=True):
            keys = sorted(set(sa.params) | set(sd.params))
            for k in keys:
                va, vd = sa.params.get(k), sd.params.get(k)
                if va != vd:
                    raise MergeError(f"{a.path} and {d.path}: scene {sa.name} differs in {k} "
                                     f"({va} and {vd})")
            if sa.discard != sd.discard:
                raise MergeError(f"{a.path} and {d.path}: scene {sa.name} differs in discard "
                                 f"({sa.discard} and {sd.discard})")
    scenes = []
    for parts in zip(*(d.scenes for d in datas), strict=True):
        s0 = parts[0]
        blocks = {k: np.concatenate([p.blocks[k] for p in parts]) for k in s0.blocks}
        state = {k: np.concatenate([p.state[k] for p in parts])
                 for k in ("x", "y", "moved", "have", "phi_initial")}
        ctrs = [p.state["ctr"] for p in parts]
        width = next((c.shape[1] for c in ctrs if c is not None), None)
        state["ctr"] = (None if width is None else np.concatenate(
            [c if c is not None else np.zeros((p.replicas, width), dtype=np.int64)
             for c, p in zip(ctrs, parts, strict=True)]))
        state["rng"] = [v for p in parts for v in p.state["rng"]]
        state["next"] = [v for p in parts for v in p.state["next"]]
        snaps = None
        if s0.snapshots is not None:
            snaps = {k: np.concatenate([p.snapshots[k] for p in parts]) for k in ("x", "y")}
        scenes.append(SceneData(
            name=s0.name, index=s0.index, params=dict(s0.params), discard=s0.discard,
            done=np.concatenate([p.done for p in parts]), blocks=blocks, state=state,
            snapshots=snaps, replica_seed=np.concatenate([p.replica_seed for p in parts]),
            replica_index=np.concatenate([p.replica_index for p in parts]),
            used=dict(s0.used)))
    sources = [s for d in datas for s in _sources_of(d)]
    status = "complete" if all(s["status"] == "complete" for s in sources) else "partial"
    same_target = len({(d.target_error, d.target) for d in datas}) == 1
    return RunData(path="", version=a.version, job_text=a.job_text, status=status,
                   seeds=[s for d in datas for s in d.seeds],
                   ranks=[r for d in datas for r in d.ranks], blocks=a.blocks,
                   scenes=scenes, sources=sources,
                   target_error=a.target_error if same_target else None,
                   target=a.target if same_target else None)
