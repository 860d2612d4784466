"""The HDF5 file of a run: the one place that knows its layout.

The layout is documented in ``docs/format.md``. Files are written whole and
atomically: into a temporary file in the same folder, flushed to disk
(``fsync``), then renamed over the target, so that a reader (or a killed
run) only ever sees a complete file, the old one or the new one.
"""

import json
import os
import tempfile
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


def block_fields(scene):
    """The per-block datasets a scene writes (name -> trailing shape)."""
    nb = len(observe_edges()) - 1
    f = {"avalanches": (), "moves": (), "attempts": (), "censored": ()}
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

    def blocks_total(self):
        return len(self.job.scenes) * self.job.replicas * self.job.blocks

    def complete(self):
        return self.blocks_done() == self.blocks_total()

    def avalanches_done(self):
        return int(sum(b["avalanches"].sum() for b in self.blocks.values()))

    # ------------------------------------------------------------- totals
    def finished(self, i):
        """Mask ``[replica, block]`` of the finished blocks of scene ``i``."""
        B = self.job.blocks
        return np.arange(B)[None, :] < self.done[i][:, None]

    def total(self, i, name):
        """Sum of a per-block field over the finished blocks of scene ``i``."""
        a = self.blocks[i][name]
        return a[self.finished(i)].sum(axis=0)

    # ------------------------------------------------------------- writing
    def write(self, path):
        """Write the whole file atomically (temporary file, fsync, rename)."""
        path = Path(path)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; a result is not
        try:
            with h5py.File(tmp, "w") as f:
                self._write(f)
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        try:
            dfd = os.open(path.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:
            pass

    def _write(self, f):
        job = self.job
        f.attrs["mpigran_version"] = __version__
        f.attrs["job"] = job.text
        f.attrs["seed"] = job.seed
        f.attrs["ranks"] = self.ranks
        f.attrs["replicas"] = job.replicas
        f.attrs["blocks"] = job.blocks
        f.attrs["status"] = "complete" if self.complete() else "running"
        f.attrs["blocks_done"] = self.blocks_done()
        f.attrs["blocks_total"] = self.blocks_total()
        gz = {"compression": "gzip", "compression_opts": 4}
        for s in job.scenes:
            i = s.index
            g = f.create_group(f"scenes/{s.name}")
            g.attrs["index"] = i
            for k, v in s.params.items():
                g.attrs[k] = np.array(v, dtype="S") if k == "observe" else v
            g.attrs["discard_avalanches"] = s.discard
            g.attrs["avalanches"] = int(self.total(i, "avalanches"))
            g.attrs["censored"] = int(self.total(i, "censored"))
            g.attrs["moves"] = int(self.total(i, "moves"))
            g.attrs["attempts"] = int(self.total(i, "attempts"))
            bl = self.blocks[i]
            if "rho" in s.observe:
                d = g.create_dataset("rho", data=self.total(i, "rho"), **gz)
                d.attrs["overflow"] = int(self.total(i, "rho_overflow"))
                d.attrs["sum"] = int(self.total(i, "rho_sum"))
            if "ds" in s.observe:
                for q in ("ds", "dx", "dy"):
                    h = g.create_group(q)
                    h["edges"] = observe_edges()
                    h["counts"] = self.total(i, f"{q}_counts")
                    h["zeros"] = self.total(i, f"{q}_zeros")
                    h.attrs["under"] = int(self.total(i, f"{q}_under"))
                    h.attrs["over"] = int(self.total(i, f"{q}_over"))
            if "phi" in s.observe:
                h = g.create_group("phi")
                h["edges"] = PHI_EDGES
                h["initial"] = self._phi_initial(i)
                h["steady"] = self.total(i, "phi")
            b = g.create_group("blocks")
            b["done"] = self.done[i]
            for k, a in bl.items():
                if k.startswith("snap_"):
                    continue
                b.create_dataset(k, data=a, **gz)
            if "snapshot" in s.observe:
                sn = g.create_group("snapshots")
                sn.create_dataset("x", data=bl["snap_x"], **gz)
                sn.create_dataset("y", data=bl["snap_y"], **gz)
            self._write_state(g.create_group("state"), s)

    def _phi_initial(self, i):
        tot = np.zeros(len(PHI_EDGES) - 1, dtype=np.int64)
        for saved in self.state[i]:
            if saved is not None:
                tot += saved["phi_initial"]
        return tot

    def _write_state(self, g, s):
        R, N = self.job.replicas, s.N
        have = np.array([st is not None for st in self.state[s.index]])
        x = np.full((R, N), np.nan)
        y = np.full((R, N), np.nan)
        moved = np.zeros((R, N), dtype=bool)
        ctr = None
        rngs = []
        nxt = []
        phi0 = np.zeros((R, len(PHI_EDGES) - 1), dtype=np.int64)
        for j, st in enumerate(self.state[s.index]):
            if st is None:
                rngs.append("")
                nxt.append(np.zeros(0, dtype=np.int64))
                continue
            x[j] = st["x"]
            y[j] = st["y"]
            moved[j] = st["moved"].astype(bool)
            if ctr is None:
                ctr = np.zeros((R, len(st["ctr"])), dtype=np.int64)
            ctr[j] = st["ctr"]
            rngs.append(json.dumps(st["rng"]))
            nxt.append(np.asarray(st["next"], dtype=np.int64))
            phi0[j] = st["phi_initial"]
        g["x"] = x
        g["y"] = y
        g["moved"] = moved
        g["have"] = have
        g["phi_initial"] = phi0
        if ctr is not None:
            g["ctr"] = ctr
        g["rng"] = np.array(rngs, dtype=h5py.string_dtype())
        vl = h5py.vlen_dtype(np.int64)
        d = g.create_dataset("next", (R,), dtype=vl)
        for j, a in enumerate(nxt):
            d[j] = a

    # ------------------------------------------------------------- reading
    @classmethod
    def read(cls, path, job):
        """Load the finished blocks and replica states of a file written
        for ``job`` (to resume it)."""
        res = cls(job)
        with open_file(path) as f:
            if f.attrs["job"] != job.text:
                raise FormatError(f"{path}: was written for a different job")
            res.ranks = int(f.attrs["ranks"])
            try:
                for s in job.scenes:
                    g = f[f"scenes/{s.name}"]
                    i = s.index
                    res.done[i][:] = g["blocks/done"][()]
                    for k in res.blocks[i]:
                        if k.startswith("snap_"):
                            res.blocks[i][k][...] = g[f"snapshots/{k[5:]}"][()]
                        else:
                            res.blocks[i][k][...] = g[f"blocks/{k}"][()]
                    st = g["state"]
                    for j in range(job.replicas):
                        if not st["have"][j]:
                            continue
                        res.state[i][j] = {
                            "x": st["x"][j], "y": st["y"][j],
                            "moved": st["moved"][j].astype(np.uint8),
                            "ctr": st["ctr"][j], "rng": json.loads(st["rng"][j]),
                            "next": np.asarray(st["next"][j], dtype=np.int64),
                            "phi_initial": st["phi_initial"][j],
                        }
            except (KeyError, ValueError, OSError) as err:
                raise FormatError(f"{path}: incomplete mpigran file ({err})") from None
        return res


def open_file(path):
    """Open an mpigran file for reading.

    Raises
    ------
    FormatError
        With one line, if there is no such file, it is no readable HDF5 file,
        or it lacks the root attributes and ``scenes`` of an mpigran file.
    """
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


def read_job_text(path):
    """The job text stored in an mpigran file (for ``--resume``)."""
    with open_file(path) as f:
        return str(f.attrs["job"])
