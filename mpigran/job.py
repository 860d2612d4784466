"""Job files: parse, check every key, expand the sweep into scenes.

A job is a TOML file with three tables (see ``docs/format.md``)::

    [run]    seed, replicas, blocks, target_error, target
    [scene]  N, Lx, Ly, r, R, delta, eps, discard, measure, observe, ...
    [sweep]  any scene parameter -> a list of values (optional)
    [zip]    scene parameters -> lists of one length, varied together (optional)

The scenes are the product of the sweep's lists, in the order the keys are
written, and (varying fastest) the entries of the zip lists taken together.
Everything is checked before any work starts; a problem is a ``JobError``
whose message is one line naming the key.
"""

import difflib
import itertools
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .bin import DELTA, EPS, R_GRAIN, default_Ly
from .kernels.state import make_geometry

#: What a scene may observe.
OBSERVABLES = ("rho", "ds", "phi", "snapshot")

#: The numbers a run's ``target_error`` can aim at (``fit.main_number``).
TARGETS = {
    "mean_rho": "the mean outflow <rho> (scenes with a hole that observe rho)",
    "P1": "P(1), the share of one-grain avalanches (scenes with a hole that observe rho)",
    "sigma": "sigma_lsq, the least-squares exponent of P(rho) (scenes with a hole)",
    "ds_slope": "the slope of P(Δs) on fit.DS_RANGE (scenes that observe ds)",
}

#: Replicas a scene needs before a run may stop it at its target error. The
#: error is a jackknife over replicas, with ``m - 1`` degrees of freedom, and
#: a run that stops on it stops where it came out low: with 4 replicas the
#: error quoted at the stop covers far less than it should
#: (``benchmarks/target_rule.py``, docs/format.md, "Accuracy on demand").
#: Blocks of one replica are no substitute: replicas scatter far more than
#: blocks of one replica (docs/results.md, "Replicas settle apart"), so a block
#: jackknife is too small.
TARGET_MIN_REPLICAS = 8


def target_applies(params, target):
    """Whether the number ``target`` (a key of ``TARGETS``) is defined for a
    scene with parameters ``params``."""
    obs = params["observe"]
    if target == "ds_slope":
        return "ds" in obs
    return "rho" in obs and params["R"] > 0


class JobError(ValueError):
    """A job that cannot run; the message is one line naming the problem."""


def _int(v):
    return isinstance(v, int) and not isinstance(v, bool)


def _num(v):
    return (isinstance(v, int | float)) and not isinstance(v, bool)


# key -> (check, description of the valid values)
_RUN = {
    "seed": (lambda v: _int(v) and 0 <= v < 2**63, "an integer in [0, 2^63)"),
    "replicas": (lambda v: _int(v) and 1 <= v <= 100000, "an integer in [1, 100000]"),
    "blocks": (lambda v: _int(v) and 1 <= v <= 10000, "an integer in [1, 10000]"),
    "target_error": (lambda v: _num(v) and math.isfinite(v) and v > 0, "a positive number"),
    "target": (lambda v: isinstance(v, str) and v in TARGETS, f"one of {list(TARGETS)}"),
}


#: The most avalanches a replica may discard or measure: 10^12 (at 100
#: avalanches a second, three centuries).
MAX_AVALANCHES = 10**12

_MULTIPLE_OF_N = re.compile(r"(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?N")


def _discard_ok(v):
    if _int(v):
        return 0 <= v <= MAX_AVALANCHES
    if isinstance(v, str) and _MULTIPLE_OF_N.fullmatch(v):
        return math.isfinite(float(v[:-1]))
    return False


def _observe_ok(v):
    return (isinstance(v, list) and len(v) > 0 and all(isinstance(o, str) for o in v)
            and all(o in OBSERVABLES for o in v) and len(set(v)) == len(v))


_SCENE = {
    "N": (lambda v: _int(v) and 1 <= v <= 10**7, "an integer in [1, 10^7]"),
    "Lx": (lambda v: _num(v) and math.isfinite(v) and v > 0, "a positive number"),
    "Ly": (lambda v: _num(v) and math.isfinite(v) and v > 0, "a positive number"),
    "r": (lambda v: _num(v) and math.isfinite(v) and v > 0, "a positive number"),
    "R": (lambda v: _num(v) and math.isfinite(v) and v >= 0, "a number >= 0"),
    "delta": (lambda v: _num(v) and math.isfinite(v) and v > 0, "a positive number"),
    "eps": (lambda v: _num(v) and math.isfinite(v) and v > 0, "a positive number"),
    "discard": (_discard_ok, 'an integer in [0, 10^12] or a multiple of N such as "2N"'),
    "measure": (lambda v: _int(v) and 1 <= v <= MAX_AVALANCHES, "an integer in [1, 10^12]"),
    "observe": (_observe_ok, f"a non-empty list of distinct names from {list(OBSERVABLES)}"),
    "max_rho": (lambda v: _int(v) and v >= 1, "an integer >= 1"),
    "max_steps": (lambda v: _int(v) and v >= 1, "an integer >= 1"),
}

_SCENE_DEFAULTS = {
    "N": 4000,
    "Lx": 50.0,
    "r": R_GRAIN,
    "R": 1.0,
    "delta": DELTA,
    "eps": EPS,
    "discard": "2N",
    "measure": 10000,
    "observe": ["rho"],
}

_TABLES = {"run": _RUN, "scene": _SCENE, "sweep": _SCENE, "zip": _SCENE}


def _unknown(key, valid, where):
    close = difflib.get_close_matches(key, list(valid), n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    return JobError(f"{where}: unknown key '{key}'{hint}")


@dataclass
class Scene:
    """One scene of a job: its index, name and parameters."""

    index: int
    name: str
    params: dict

    @property
    def N(self):
        return self.params["N"]

    @property
    def discard(self):
        """Avalanches discarded per replica (``"kN"`` resolved)."""
        d = self.params["discard"]
        if isinstance(d, str):
            return int(round(float(d[:-1]) * self.params["N"]))
        return int(d)

    @property
    def measure(self):
        return int(self.params["measure"])

    @property
    def observe(self):
        return tuple(self.params["observe"])

    def used_values(self):
        """``Ly``, ``max_rho`` and ``max_steps`` as a bin of this scene uses
        them: the job's values, or the defaults where it has none."""
        kw = self.bin_kwargs()
        Ly = kw.get("Ly", default_Ly(kw["N"], kw["Lx"], kw["r"]))
        g = make_geometry(kw["N"], kw["Lx"], Ly, kw["r"], kw["R"], kw["delta"], kw["eps"],
                          kw.get("max_rho"), kw.get("max_steps"))
        return {"Ly": float(g.Ly), "max_rho": int(g.max_rho), "max_steps": int(g.max_steps)}

    def bin_kwargs(self):
        """Keyword arguments of ``Bin`` for this scene."""
        p = self.params
        kw = {k: p[k] for k in ("N", "Lx", "r", "R", "delta", "eps")}
        for k in ("Ly", "max_rho", "max_steps"):
            if k in p:
                kw[k] = p[k]
        return kw


@dataclass
class Job:
    """A checked job: the run settings, the scenes and the job's text."""

    seed: int
    replicas: int
    blocks: int
    scenes: list = field(default_factory=list)
    text: str = ""
    source: str = ""
    target_error: float | None = None
    target: str = "mean_rho"

    def set_target(self, error, target=None):
        """Aim every applicable scene at a standard error of ``error`` in
        ``target`` (``TARGETS``); ``error`` None: measure everything.

        Raises
        ------
        JobError
            If the job has too few replicas or blocks for a trustworthy
            error, or no scene the target applies to.
        """
        target = target or self.target
        if error is None:
            self.target_error = None
            self.target = target
            return
        for key, value in (("target_error", error), ("target", target)):
            check, what = _RUN[key]
            if not check(value):
                raise JobError(f"{key} = {value!r}: must be {what}")
        if self.replicas < TARGET_MIN_REPLICAS:
            raise JobError(f"target_error needs at least {TARGET_MIN_REPLICAS} replicas for "
                           f"its jackknife error over replicas; the job has {self.replicas}")
        if not any(target_applies(s.params, target) for s in self.scenes):
            raise JobError(f"target {target!r} applies to no scene of the job "
                           f"({TARGETS[target]})")
        self.target_error = float(error)
        self.target = target

    def targeted(self, scene):
        """Whether ``scene`` stops at the target error."""
        return self.target_error is not None and target_applies(scene.params, self.target)

    def units(self):
        """Every (scene index, replica index) pair, scene by scene."""
        return [(s.index, j) for s in self.scenes for j in range(self.replicas)]

    def seed_sequence(self, i, j):
        """The seed of replica ``j`` of scene ``i``: depends on nothing else."""
        return np.random.SeedSequence(self.seed, spawn_key=(i, j))

    def avalanches(self):
        """Avalanches measured by the whole job."""
        return sum(s.measure for s in self.scenes) * self.replicas


def _check_table(name, table, where):
    valid = _TABLES[name]
    if not isinstance(table, dict):
        raise JobError(f"{where}: '{name}' must be a table [{name}]")
    for key, value in table.items():
        if key not in valid:
            raise _unknown(key, valid, f"{where} [{name}]")
        check, what = valid[key]
        if name in ("sweep", "zip"):
            if not isinstance(value, list) or len(value) == 0:
                raise JobError(f"{where} [{name}] {key}: must be a non-empty list of values")
            for v in value:
                if not check(v):
                    raise JobError(f"{where} [{name}] {key} = {v!r}: must be {what}")
        elif not check(value):
            raise JobError(f"{where} [{name}] {key} = {value!r}: must be {what}")


def _scene_name(i, sweep_values):
    parts = [f"s{i:03d}"] + [f"{k}{v}" for k, v in sweep_values.items()]
    return "_".join(parts).replace("/", "-")


def parse_job(text, source="job"):
    """Check a job's TOML text and expand it into scenes.

    Parameters
    ----------
    text : str
        The TOML text.
    source : str
        Where it came from (a file name), for the messages.

    Returns
    -------
    Job

    Raises
    ------
    JobError
        With a one-line message naming the key, for broken TOML, unknown
        tables or keys (with the closest valid name), wrong types, values out
        of range, and scenes whose parameters do not fit together.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise JobError(f"{source}: not valid TOML: {err}") from None
    for name in data:
        if name not in _TABLES:
            raise _unknown(name, _TABLES, source)
    for name, table in data.items():
        _check_table(name, table, source)
    run = data.get("run", {})
    seed = run.get("seed", 2000)
    replicas = run.get("replicas", 2)
    blocks = run.get("blocks", 4)
    base = dict(_SCENE_DEFAULTS)
    base.update(data.get("scene", {}))
    sweep = data.get("sweep", {})
    zipped = data.get("zip", {})
    lengths = {len(v) for v in zipped.values()}
    if len(lengths) > 1:
        raise JobError(f"{source} [zip]: the lists must have one length (got "
                       + ", ".join(f"{k}: {len(v)}" for k, v in zipped.items()) + ")")
    for key in zipped:
        if key in sweep:
            raise JobError(f"{source}: '{key}' is in both [sweep] and [zip]")
    keys = list(sweep)
    axes = [sweep[k] for k in keys]
    if zipped:
        axes.append(list(zip(*zipped.values(), strict=True)))
    scenes = []
    for i, values in enumerate(itertools.product(*axes)):
        chosen = dict(zip(keys, values[:len(keys)], strict=True))
        if zipped:
            chosen.update(zip(zipped, values[-1], strict=True))
        params = dict(base)
        params.update(chosen)
        for k in ("Lx", "Ly", "r", "R", "delta", "eps"):
            if k in params:
                params[k] = float(params[k])
        scene = Scene(i, _scene_name(i, chosen), params)
        where = f"{source} scene {scene.name}"
        if scene.discard > MAX_AVALANCHES:
            raise JobError(f"{where}: discard = {scene.params['discard']!r} is "
                           f"{scene.discard:.3g} avalanches, more than 10^12")
        if scene.measure < blocks:
            raise JobError(f"{where}: measure = {scene.measure} is fewer avalanches than "
                           f"blocks = {blocks}")
        try:
            kw = scene.bin_kwargs()
            Ly = kw.get("Ly", default_Ly(kw["N"], kw["Lx"], kw["r"]))
            make_geometry(kw["N"], kw["Lx"], Ly, kw["r"], kw["R"], kw["delta"], kw["eps"])
        except ValueError as err:
            raise JobError(f"{where}: {err}") from None
        scenes.append(scene)
    job = Job(seed=seed, replicas=replicas, blocks=blocks, scenes=scenes, text=text,
              source=source)
    try:
        job.set_target(run.get("target_error"), run.get("target"))
    except JobError as err:
        raise JobError(f"{source} [run]: {err}") from None
    return job


def read_job(path):
    """Read and check the job file at ``path`` (see ``parse_job``)."""
    p = Path(path)
    if p.exists() and not p.is_dir() and not p.is_file():
        # a named pipe would block the read for ever
        raise JobError(f"{path}: not a regular file")
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise JobError(f"{path}: no such job file") from None
    except IsADirectoryError:
        raise JobError(f"{path}: is a folder, not a job file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise JobError(f"{path}: cannot read the job file: {err}") from None
    return parse_job(text, source=str(path))
