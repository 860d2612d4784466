"""The ensemble runner end to end: MPI ranks, files, resume, signals, faults.

Every test starts real processes (``mpiexec`` or ``python``) with a timeout.
"""

import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import MPIEXEC, ROOT, kill_group, mpigran, run_group, signal_and_wait

from mpigran.h5io import TIMING_FIELDS

RUN = [sys.executable, str(ROOT / "run_ensemble.py")]

JOB = """
[run]
seed = 11
replicas = 3
blocks = 3
[scene]
delta = 0.1  # the suite's speed; the default is smaller (docs/accuracy.md)
N = 150
Lx = 12.0
discard = 40
measure = 30
observe = ["rho", "ds", "phi", "snapshot"]
[sweep]
R = [1.0, 1.5]
"""

LONG = """
[run]
seed = 5
replicas = 2
blocks = 60
[scene]
delta = 0.1  # the suite's speed; the default is smaller (docs/accuracy.md)
N = 300
Lx = 15.0
discard = 50
measure = 3000
[sweep]
R = [1.0, 1.5]
"""


def sigterm_caught(pid):
    """Whether process ``pid`` has a handler of its own for SIGTERM (the
    ``SigCgt`` mask of ``/proc/PID/status``)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = next(int(ln.split()[1], 16) for ln in text.splitlines() if ln.startswith("SigCgt:"))
    return bool(mask >> (signal.SIGTERM - 1) & 1)


def run(args, ranks=None, timeout=300, env=None, **kw):
    cmd = ([MPIEXEC, "-n", str(ranks)] if ranks else []) + RUN + args
    return run_group(cmd, timeout, env=env, **kw)


def datasets(path):
    """Every dataset of a file (name -> array), and the scene attributes."""
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
        f.visititems(visit)
        for name, g in f["scenes"].items():
            for k, v in g.attrs.items():
                out[f"{name}@{k}"] = v
        out["@status"] = f.attrs["status"]
    return out


def assert_same(a, b):
    da, db = datasets(a), datasets(b)
    assert sorted(da) == sorted(db)
    for k in da:
        if k.rsplit("/", 1)[-1] in TIMING_FIELDS:  # wall-clock time: may differ
            continue
        va, vb = np.asarray(da[k]), np.asarray(db[k])
        if va.dtype == object:  # strings and variable-length arrays
            assert [np.asarray(x).tobytes() for x in va.ravel()] == \
                   [np.asarray(x).tobytes() for x in vb.ravel()], k
        elif va.dtype.kind == "f":
            assert np.array_equal(va, vb, equal_nan=True), k
        else:
            assert np.array_equal(va, vb), k


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    d = tmp_path_factory.mktemp("job")
    p = d / "small.toml"
    p.write_text(JOB)
    return p


@pytest.fixture(scope="module")
def one_rank(job, tmp_path_factory):
    out = tmp_path_factory.mktemp("one") / "one.h5"
    r = run([str(job), "-o", str(out), "--quiet"], ranks=1)
    assert r.returncode == 0, r.stderr
    return out, r


def test_one_run_writes_the_layout(one_rank):
    out, r = one_rank
    assert "s000_R1.0" in r.stdout and "wrote" in r.stdout
    with h5py.File(out, "r") as f:
        assert f.attrs["status"] == "complete"
        assert f.attrs["seed"] == 11 and f.attrs["ranks"] == 1
        assert "[sweep]" in f.attrs["job"]
        g = f["scenes/s001_R1.5"]
        assert g.attrs["R"] == 1.5 and g.attrs["N"] == 150
        # the defaults the bins used (the job sets none of them): Ly =
        # 2 N pi r^2 / (0.5 Lx) + 8 r with r = 1/sqrt(2), max_rho = 100 N
        assert "Ly" not in g.attrs
        r = 1.0 / np.sqrt(2.0)
        assert g.attrs["Ly_used"] == pytest.approx(2 * 150 * np.pi * r * r / 6.0 + 8 * r,
                                                   rel=1e-12)
        assert g.attrs["max_rho_used"] == 15000 and g.attrs["max_steps_used"] == 10**6
        rho = g["rho"][()]
        # 3 replicas x 30 avalanches, every outflow at least the trigger
        assert rho.sum() + g["rho"].attrs["overflow"] == 90
        assert rho[0] == 0
        assert g["rho"].attrs["sum"] == (np.arange(len(rho)) * rho).sum()
        assert g["blocks/rho"].shape == (3, 3, len(rho))
        assert (g["blocks/rho"][()].sum(axis=(0, 1)) == rho).all()
        assert (g["blocks/done"][()] == 3).all()
        assert g["ds/counts"].shape == (len(g["ds/edges"]) - 1,)
        assert g["phi/initial"][()].sum() > 0 and g["phi/steady"][()].sum() > 0
        assert g["state/x"].shape == (3, 150) and g["state/moved"].dtype == bool
        assert g["snapshots/x"].shape == (3, 3, 150)
        # the snapshot of the last block is the replica's latest configuration
        assert (g["snapshots/x"][:, -1] == g["state/x"][()]).all()
        # the kernel time of every block, wall-clock and processor: the
        # processor time of one thread cannot exceed its wall time (1 ms of
        # slack for the two clocks' reads)
        wall, cpu = g["blocks/time_us"][()], g["blocks/cpu_us"][()]
        assert (wall > 0).all() and (cpu > 0).all()
        assert (cpu <= wall + 1000).all(), (cpu, wall)


def test_two_ranks_give_identical_results(job, one_rank, tmp_path):
    out = tmp_path / "two.h5"
    r = run([str(job), "-o", str(out), "--quiet"], ranks=2)
    assert r.returncode == 0, r.stderr
    with h5py.File(out, "r") as f:
        assert f.attrs["ranks"] == 2
    assert_same(one_rank[0], out)


@pytest.mark.slow
def test_debug_mode_runs_in_one_process(job, one_rank, tmp_path):
    out = tmp_path / "debug.h5"
    r = run([str(job), "-o", str(out), "--debug", "--quiet"])
    assert r.returncode == 0, r.stderr
    assert_same(one_rank[0], out)  # the checks change nothing


@pytest.mark.slow
def test_debug_mode_under_a_launcher_of_two_ranks_is_refused(job, tmp_path):
    # each rank would run the whole job in a process of its own and write
    # the same file: refused on every rank, one line from rank 0
    out = tmp_path / "debug.h5"
    r = run([str(job), "-o", str(out), "--debug", "--quiet"], ranks=2, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().count("\n") == 0 and "started 2" in r.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_existing_output_is_never_overwritten(job, tmp_path):
    out = tmp_path / "taken.h5"
    out.write_bytes(b"precious")
    r = run([str(job), "-o", str(out)], ranks=2)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "exists" in r.stderr
    assert "Traceback" not in r.stderr
    assert out.read_bytes() == b"precious"


@pytest.mark.parametrize(
    "args, words",
    [
        (["/no/such/job.toml"], "no such job file"),
        (["JOB", "-o", "/no/such/folder/out.h5"], "does not exist"),
        (["JOB", "--resume", "-o", "OUT_MISSING"], "nothing to resume"),
        (["JOB", "--resume", "--overwrite"], "exclude each other"),
        (["JOB", "--bogus"], "unrecognized arguments"),
        (["JOB", "--checkpoint-every", "nan"], "--checkpoint-every nan: must be a number"),
        (["JOB", "--checkpoint-every", "inf"], "--checkpoint-every inf: must be a number"),
        (["JOB", "--checkpoint-every", "-1"], "--checkpoint-every -1.0: must be a number"),
    ],
)
def test_bad_command_lines_fail_in_one_line(job, tmp_path, args, words):
    args = [a.replace("JOB", str(job)).replace("OUT_MISSING", str(tmp_path / "none.h5"))
            for a in args]
    r = mpigran("run", *args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert words in r.stderr and r.stderr.strip().count("\n") == 0
    assert list(tmp_path.iterdir()) == []  # nothing written


@pytest.mark.slow
def test_sigterm_checkpoints_and_resume_is_identical(tmp_path):
    job = tmp_path / "long.toml"
    job.write_text(LONG)
    full = tmp_path / "full.h5"
    r = run([str(job), "-o", str(full), "--quiet"], ranks=2, timeout=600)
    assert r.returncode == 0, r.stderr
    part = tmp_path / "part.h5"
    cmd = [MPIEXEC, "-n", "2"] + RUN + [str(job), "-o", str(part), "--quiet",
                                        "--checkpoint-every", "0"]
    # a group of its own: a hang kills every rank, not mpiexec alone
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    t0 = time.time()
    while not part.exists() and time.time() - t0 < 120:
        time.sleep(0.2)
    time.sleep(1.0)
    err = signal_and_wait(p, signal.SIGTERM)
    assert p.returncode != 0
    assert "interrupted by SIGTERM" in err and "--resume" in err
    with h5py.File(part, "r") as f:
        assert f.attrs["status"] == "running"
        assert 0 < f.attrs["blocks_done"] < f.attrs["blocks_total"]
    r = run([str(job), "-o", str(part), "--resume", "--quiet"], ranks=2, timeout=600)
    assert r.returncode == 0, r.stderr
    assert_same(full, part)


@pytest.mark.slow
def test_a_fault_on_one_rank_ends_every_rank(job, tmp_path):
    out = tmp_path / "fault.h5"
    t0 = time.time()
    r = run([str(job), "-o", str(out), "--quiet", "--checkpoint-every", "0"], ranks=2,
            timeout=120, env={"MPIGRAN_TEST_FAULT": "1:1"})
    assert time.time() - t0 < 120
    assert r.returncode != 0
    assert "injected fault on rank 1" in r.stderr
    # the last checkpoint (after the first round of blocks) stays readable
    with h5py.File(out, "r") as f:
        assert f.attrs["status"] == "running"
        assert f.attrs["blocks_done"] >= 1
    r = run([str(job), "-o", str(out), "--resume", "--quiet"], ranks=2)
    assert r.returncode == 0, r.stderr


@pytest.mark.slow
def test_a_cold_start_compiles_once_for_all_ranks(job, tmp_path):
    # an empty kernel cache: rank 0 compiles and saves, rank 1 only loads
    out = tmp_path / "cold.h5"
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache"), "NUMBA_DEBUG_CACHE": "1"}
    cmd = [MPIEXEC, "-n", "2", "-l"] + RUN + [str(job), "-o", str(out), "--quiet"]
    r = run_group(cmd, 600, env=env)
    assert r.returncode == 0, r.stderr
    lines = (r.stdout + r.stderr).splitlines()
    saved = [ln for ln in lines if "[cache] data saved" in ln]
    assert saved and all(ln.startswith("[0]") for ln in saved)
    assert any(ln.startswith("[1]") and "[cache] data loaded" in ln for ln in lines)


@pytest.mark.slow
def test_debug_mode_runs_without_the_jit(tmp_path):
    # the pure-Python kernels (NUMBA_DISABLE_JIT=1) under the command line
    job = tmp_path / "tiny.toml"
    job.write_text("[run]\nseed = 1\nreplicas = 1\nblocks = 1\n"
                   "[scene]\nN = 30\nLx = 8.0\ndiscard = 1\nmeasure = 2\n")
    out = tmp_path / "tiny.h5"
    r = run([str(job), "-o", str(out), "--debug"], timeout=600,
            env={"NUMBA_DISABLE_JIT": "1"})
    assert r.returncode == 0, r.stderr
    assert "2/2 avalanches" not in r.stderr  # discarded ones count too: 3 in all
    assert "3/3 avalanches (100%)" in r.stderr
    with h5py.File(out, "r") as f:
        assert f["scenes/s000"].attrs["avalanches"] == 2


@pytest.mark.slow
def test_sigint_of_a_single_process_checkpoints(tmp_path):
    # Ctrl-C on a run without mpiexec: a checkpoint, exit 128 + 2, resumable
    job = tmp_path / "long.toml"
    job.write_text(LONG)
    part = tmp_path / "part.h5"
    p = subprocess.Popen(RUN + [str(job), "-o", str(part), "--quiet", "--checkpoint-every",
                                "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not part.exists() and time.time() - t0 < 120:
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "interrupted by SIGINT" in err
    with h5py.File(part, "r") as f:
        assert f.attrs["status"] == "running"
        done = f.attrs["blocks_done"]
    assert done >= 1
    r = run([str(job), "-o", str(part), "--resume", "--quiet"], timeout=600)
    assert r.returncode == 0, r.stderr
    with h5py.File(part, "r") as f:
        assert f.attrs["status"] == "complete"


@pytest.mark.slow
def test_console_script_and_module_give_info(one_rank):
    out, _ = one_rank
    script = Path(sys.executable).parent / "mpigran"
    cmds = [[sys.executable, "-m", "mpigran", "info", str(out)]]
    if script.exists():  # installed by pip install -e
        cmds.append([str(script), "info", str(out)])
    for cmd in cmds:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        assert "status complete, seed 11" in r.stdout
        assert "s001_R1.5: N=150" in r.stdout and "90 avalanches" in r.stdout


def test_the_job_file_is_never_the_output(job):
    before = job.read_bytes()
    r = mpigran("run", job, "-o", job, "--overwrite", "--quiet")
    assert r.returncode == 2 and "is the job file" in r.stderr, r.stderr
    assert r.stderr.strip().count("\n") == 0
    assert job.read_bytes() == before


def test_a_job_whose_results_cannot_fit_in_memory_is_refused_before_work(tmp_path):
    # 2 scenes x 100000 replicas x 10000 blocks x (4097 rho bins + 7 fields)
    # x 8 bytes = 6.12e4 GiB held by rank 0: each key alone is within its
    # limits
    job = tmp_path / "huge.toml"
    job.write_text(JOB.replace("replicas = 3", "replicas = 100000").replace(
        "blocks = 3", "blocks = 10000").replace("measure = 30", "measure = 100000").replace(
        'observe = ["rho", "ds", "phi", "snapshot"]', 'observe = ["rho"]'))
    r = mpigran("run", job, "-o", tmp_path / "huge.h5")
    assert r.returncode == 2, r.stderr
    assert "need 6.12e+04 GiB of memory on rank 0" in r.stderr
    assert r.stderr.strip().count("\n") == 0
    assert sorted(q.name for q in tmp_path.iterdir()) == ["huge.toml"]


@pytest.mark.slow
def test_one_run_at_a_time_writes_a_file(tmp_path):
    # the first run holds the lock .busy.h5.lock; a second onto the same
    # output is refused in one line naming it, and changes nothing
    job = tmp_path / "busy.toml"
    job.write_text(LONG)
    out = tmp_path / "busy.h5"
    lock = tmp_path / ".busy.h5.lock"
    p = subprocess.Popen(RUN + [str(job), "-o", str(out), "--quiet"], stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        t0 = time.time()
        # the lock, and the first checkpoint (so that there is a file to resume)
        while not (out.exists() and lock.exists() and lock.read_text().strip()) \
                and time.time() - t0 < 120:
            time.sleep(0.05)
        assert lock.read_text().strip() == f"pid {p.pid}"
        for extra in (["--overwrite"], ["--resume"]):
            r = run([str(job), "-o", str(out), "--quiet"] + extra, ranks=2, timeout=120)
            assert r.returncode == 2, r.stderr
            assert f"another run is writing it (pid {p.pid})" in r.stderr
            assert r.stderr.strip().count("\n") == 0
        assert p.poll() is None  # still running, undisturbed
    finally:
        kill_group(p)
    # a killed run leaves its lock file, unlocked: it stops nothing, and the
    # run that takes it over removes it when it ends
    small = tmp_path / "small.toml"
    small.write_text(JOB)
    r = run([str(small), "-o", str(out), "--overwrite", "--quiet"], timeout=300)
    assert r.returncode == 0, r.stderr
    assert not lock.exists()


#: A hole that does not clog, with cut-offs far beyond reach: the opening
#: flow is one kernel call that would run for days (R = 4.5 drains about
#: 9e3 grains a second here, docs/limits.md; 10^12 of them before
#: ``max_rho`` cuts it off), so only the halt can end it.
ENDLESS = """
[run]
seed = 4
replicas = 1
blocks = 1
[scene]
N = 150
Lx = 12.0
R = 4.5
delta = 0.05
max_rho = 1_000_000_000_000
max_steps = 1_000_000_000_000
discard = 0
measure = 1
observe = ["rho"]
"""


def test_a_signal_ends_a_kernel_call_that_would_not_end(tmp_path):
    # Before the kernels read bin.HALT, SIGTERM waited for the call in
    # progress: here that call never returns by itself, so the run ends
    # (within the test's timeout) only if the signal halts the kernel.
    job = tmp_path / "endless.toml"
    job.write_text(ENDLESS)
    part = tmp_path / "part.h5"
    p = subprocess.Popen(RUN + [str(job), "-o", str(part), "--quiet", "--checkpoint-every",
                                "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True)
    t0 = time.time()
    # the runner's handler is installed after the kernels' warm-up, before
    # the pile and the opening flow, kernel calls that read the halt
    while not sigterm_caught(p.pid) and time.time() - t0 < 120:
        time.sleep(0.05)
    time.sleep(1.0)  # into the pile or the opening flow
    err = signal_and_wait(p, signal.SIGTERM, timeout=60)
    assert p.returncode == 128 + signal.SIGTERM, err
    assert "interrupted by SIGTERM" in err and "0 of 1 blocks" in err, err
    # the checkpoint left is resumable: the job's text, no block done
    with h5py.File(part, "r") as f:
        assert f.attrs["status"] == "running" and f.attrs["blocks_done"] == 0


def test_stop_installed_twice_keeps_one_pipe_and_hands_signals_to_the_last(tmp_path):
    # Each install used to open a pipe and start a watcher thread of its own,
    # leaving the earlier ones behind.
    code = """
import os, signal, threading, time
from mpigran.bin import HALT
from mpigran.ensemble import Stop
a, b = Stop(), Stop()
a.install()
b.install()
watchers = [t for t in threading.enumerate() if t.name == "mpigran-signals"]
print(len(watchers))
os.kill(os.getpid(), signal.SIGTERM)
time.sleep(0.2)
print(a.signum, b.signum, int(HALT[0]))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["1", "0", str(int(signal.SIGTERM)), "1"]
