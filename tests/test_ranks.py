"""The number of ranks changes nothing: a run killed on some number of ranks
and resumed on another, and a run on 3 ranks (more than the machine's 2
cores), write the very file of an uninterrupted run on one; and every job
file of ``jobs/`` reads as the scenes it says.

Every test that starts processes does so in a process group of its own, with
a timeout that kills the whole group."""

import itertools
import math
import os
import signal
import subprocess
import time
import tomllib

import h5py
import pytest
from helpers import ROOT, kill_group, run_group
from test_ensemble import MPIEXEC, RUN, assert_same, run

from mpigran.h5io import FormatError, load
from mpigran.job import parse_job, read_job

#: The cheap job of the fast-tier resume: one hole, three replicas, no
#: ``rho`` (so the fit table each finished run prints skips the tail fits of
#: P(rho), seconds on a loaded host); the trajectories are compared whole
#: through the snapshots and the final states.
CHEAP = """
[run]
seed = 41
replicas = 3
blocks = 6
[scene]
delta = 0.1
N = 150
Lx = 12.0
R = 1.0
discard = 40
measure = 120
observe = ["ds", "phi", "snapshot"]
"""

#: The job of the slow tests: two holes, every observable.
FULL = """
[run]
seed = 43
replicas = 3
blocks = 6
[scene]
delta = 0.1
N = 150
Lx = 12.0
discard = 40
measure = 150
observe = ["rho", "ds", "phi", "snapshot"]
[sweep]
R = [1.0, 1.5]
"""


#: Seconds one run may take (its whole process group is killed past it). A
#: test's own timeout is above the sum of its runs' (the module fixture's
#: included), so that run_group, not pytest-timeout, ends a hung run.
RUN_TIMEOUT = 90
KILL_TIMEOUT = 60


def _command(job, out, ranks, *extra):
    """The run command on ``ranks`` ranks: plain ``python`` for None."""
    launcher = [MPIEXEC, "-n", str(ranks)] if ranks else []
    return launcher + RUN + [str(job), "-o", str(out), "--quiet", *extra]


def _blocks(path):
    """``(blocks done, blocks total)`` of a checkpoint, None before the first."""
    try:
        d = load(path)
    except FormatError:
        return None
    return d.blocks_done(), d.blocks_total()


def killed_mid_run(job, part, ranks, at=None, timeout=KILL_TIMEOUT):
    """Start ``job`` on ``ranks`` ranks (checkpoints after every block) and
    SIGKILL its whole process group once ``at`` blocks (default a third of
    them) are in the file. Returns the checkpoint left, ``h5io.RunData``."""
    p = subprocess.Popen(_command(job, part, ranks, "--checkpoint-every", "0"),
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        t0 = time.time()
        while time.time() - t0 < timeout and p.poll() is None:
            b = _blocks(part)
            if b is not None and b[0] >= max(1, b[1] // 3 if at is None else at):
                break
            time.sleep(0.02)
        assert p.poll() is None, f"the run ended before the kill: {p.communicate()[1]}"
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        kill_group(p)
    assert p.returncode == -signal.SIGKILL
    d = load(part)  # the last complete checkpoint: writes are atomic
    assert d.status == "running" and d.ranks == [ranks or 1]
    assert 0 < d.blocks_done() < d.blocks_total(), (d.blocks_done(), d.blocks_total())
    return d


def _reference(folder, text, stem):
    """The job ``text`` run uninterrupted in one plain process."""
    job = folder / f"{stem}.toml"
    job.write_text(text)
    out = folder / f"{stem}.h5"
    r = run_group(_command(job, out, None), RUN_TIMEOUT)
    assert r.returncode == 0, r.stderr
    return job, out


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    return _reference(tmp_path_factory.mktemp("ranks"), FULL, "full")


def _ranks(path):
    with h5py.File(path, "r") as f:
        return int(f.attrs["ranks"])


@pytest.mark.timeout(2 * RUN_TIMEOUT + KILL_TIMEOUT + 60)
def test_killed_on_two_ranks_resumed_on_one_equals_the_uninterrupted_run(tmp_path):
    # the fast tier's resume across rank counts
    job, ref = _reference(tmp_path, CHEAP, "cheap")
    part = tmp_path / "part.h5"
    killed_mid_run(job, part, ranks=2)
    r = run_group(_command(job, part, None, "--resume"), RUN_TIMEOUT)  # no mpiexec
    assert r.returncode == 0, r.stderr
    assert _ranks(part) == 1
    assert_same(ref, part)


@pytest.mark.slow
@pytest.mark.timeout(2 * RUN_TIMEOUT + KILL_TIMEOUT + 60)  # the fixture's run included
def test_killed_on_one_rank_resumed_on_three_equals_the_uninterrupted_run(full, tmp_path):
    job, ref = full
    part = tmp_path / "part.h5"
    # one plain process, killed early: some replicas have a saved state, the
    # others (the ones with the cheapest first blocks) have not started
    d = killed_mid_run(job, part, ranks=None, at=2)
    started = [int(n) for sc in d.scenes for n in sc.done > 0]
    assert 0 < sum(started) < len(started), started
    r = run_group(_command(job, part, 3, "--resume"), RUN_TIMEOUT)
    assert r.returncode == 0, r.stderr
    assert _ranks(part) == 3
    assert_same(ref, part)


@pytest.mark.slow
@pytest.mark.timeout(2 * RUN_TIMEOUT + 60)
def test_three_ranks_on_two_cores_give_the_file_of_one(full, tmp_path):
    job, ref = full
    out = tmp_path / "three.h5"
    r = run([str(job), "-o", str(out), "--quiet"], ranks=3, timeout=RUN_TIMEOUT)
    assert r.returncode == 0, r.stderr
    assert _ranks(out) == 3 and _ranks(ref) == 1
    assert_same(ref, out)


# ------------------------------------------------------------- job files
JOB_FILES = sorted((ROOT / "jobs").glob("*.toml"))


def test_the_job_files_are_found():
    assert "default.toml" in [p.name for p in JOB_FILES]


def _same(value, given):
    """A scene parameter against the file's value (a list as a list)."""
    return (list(value) if isinstance(given, list) else value) == given


@pytest.mark.parametrize("path", JOB_FILES, ids=lambda p: p.name)
def test_every_job_file_reads_as_the_scenes_it_says(path):
    text = path.read_text()
    data = tomllib.loads(text)
    job = read_job(path)
    assert job.text == text
    assert parse_job(text, source=str(path)).scenes == job.scenes
    run_table = data.get("run", {})
    for key in ("seed", "replicas", "blocks"):
        if key in run_table:
            assert getattr(job, key) == run_table[key], key
    if "target_error" in run_table:
        assert job.target_error == float(run_table["target_error"])
    else:
        assert job.target_error is None
    sweep, zipped = data.get("sweep", {}), data.get("zip", {})
    # the product of the sweep's lists, the zip's lists varying together
    # (fastest)
    axes = list(sweep.values()) + ([list(zip(*zipped.values(), strict=True))] if zipped else [])
    combos = list(itertools.product(*axes))
    assert len(job.scenes) == math.prod(len(v) for v in sweep.values()) * (
        len(next(iter(zipped.values()))) if zipped else 1)
    assert len(job.scenes) == len(combos)
    varied = list(sweep) + list(zipped)
    for i, (scene, combo) in enumerate(zip(job.scenes, combos, strict=True)):
        values = list(combo[:len(sweep)]) + (list(combo[-1]) if zipped else [])
        assert scene.index == i and scene.name.startswith(f"s{i:03d}")
        for key, v in zip(varied, values, strict=True):  # the name says the values
            assert f"_{key}{v}" in scene.name, (scene.name, key)
        expected = dict(data.get("scene", {}))
        expected.update(zip(varied, values, strict=True))
        for key, given in expected.items():
            assert _same(scene.params[key], given), (scene.name, key)
        d = expected.get("discard")
        if isinstance(d, str):  # "kN": k times the scene's N
            assert scene.discard == round(float(d[:-1]) * scene.N)
        elif d is not None:
            assert scene.discard == d
        assert scene.measure >= job.blocks
        # every parameter the file does not set keeps one value over scenes
        for key in scene.params:
            if key not in varied:
                assert scene.params[key] == job.scenes[0].params[key], (scene.name, key)
