"""Faults at checkpoint time: a SIGKILL of every rank and a full disk leave
the last checkpoint intact, and ``--resume`` from it gives the very file of
an uninterrupted run."""

import os
import signal
import subprocess
import time

import h5py
import pytest
from helpers import mpigran, run_job
from test_ensemble import MPIEXEC, RUN, assert_same, run

from mpigran.h5io import load

JOB = """
[run]
seed = 21
replicas = 2
blocks = 40
[scene]
delta = 0.1
N = 300
Lx = 15.0
discard = 50
measure = 2000
[sweep]
R = [1.0, 1.5]
"""


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    return run_job(tmp_path_factory.mktemp("faults"), JOB, stem="full", ranks=2)


#: a job small enough for the refusals of the fast tier
SMALL = """
[run]
seed = 21
replicas = 2
blocks = 2
[scene]
delta = 0.1
N = 150
Lx = 12.0
discard = 10
measure = 20
"""


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return run_job(tmp_path_factory.mktemp("small"), SMALL, stem="small")


def _blocks_done(path):
    try:
        with h5py.File(path, "r") as f:
            return int(f.attrs["blocks_done"])
    except (OSError, KeyError):
        return -1


@pytest.mark.slow
def test_sigkill_leaves_the_last_checkpoint_resumable(full, tmp_path):
    job, ref = full
    part = tmp_path / "part.h5"
    cmd = [MPIEXEC, "-n", "2"] + RUN + [str(job), "-o", str(part), "--quiet",
                                        "--checkpoint-every", "0"]
    # its own process group: the kill reaches mpiexec and every rank at once
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
    t0 = time.time()
    while _blocks_done(part) < 6 and time.time() - t0 < 120:
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait(timeout=60)
    assert p.returncode == -signal.SIGKILL
    d = load(part)  # a complete file: the writes are atomic
    assert d.status == "running" and 6 <= sum(int(s.done.sum()) for s in d.scenes) < 160
    r = run([str(job), "-o", str(part), "--resume", "--quiet"], ranks=2, timeout=600,
            cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert_same(ref, part)
    # a temporary file the kill may have left beside it is gone after the resume
    assert [q.name for q in tmp_path.iterdir() if q.name.endswith(".tmp")] == []


@pytest.mark.slow
def test_full_disk_at_checkpoint_time_keeps_the_last_checkpoint(full, tmp_path):
    job, ref = full
    part = tmp_path / "part.h5"
    # rank 0 may not write a file beyond a size between its first checkpoint
    # and its final file (RLIMIT_FSIZE, set by the test hook once MPI runs: a
    # write past it fails with EFBIG, as one fails with ENOSPC on a full disk).
    # The checkpoints of this job grow by some 250 bytes a block, from about
    # 8 kB below the final size: 4 kB below it lets the first ones through.
    limit = ref.stat().st_size - 4000
    r = run([str(job), "-o", str(part), "--quiet", "--checkpoint-every", "0"], ranks=2,
            timeout=300, env={"MPIGRAN_TEST_FSIZE": str(limit)})
    p = r
    assert p.returncode != 0
    assert "mpigran: error on rank 0: OSError: [Errno 27] File too large" in p.stderr
    assert "Traceback" not in p.stderr
    d = load(part)  # the last checkpoint that fitted, intact
    assert d.status == "running"
    assert part.stat().st_size <= limit
    assert [q.name for q in tmp_path.iterdir() if q.name.endswith(".tmp")] == []
    r = run([str(job), "-o", str(part), "--resume", "--quiet"], ranks=2, timeout=600)
    assert r.returncode == 0, r.stderr
    assert_same(ref, part)


@pytest.mark.slow
def test_resume_removes_only_its_own_temporary_files(full, tmp_path):
    job, ref = full
    out = tmp_path / "x.h5"
    r = run([str(job), "-o", str(out), "--quiet", "--checkpoint-every", "0"],
            timeout=600, env={"MPIGRAN_TEST_FAULT": "0:3"})
    assert r.returncode == 1
    stale = tmp_path / ".x.h5.abc123.tmp"  # what a killed write leaves
    stale.write_bytes(b"half")
    other = tmp_path / ".y.h5.abc123.tmp"  # another file's: not ours
    other.write_bytes(b"keep")
    r = run([str(job), "-o", str(out), "--resume", "--quiet"], timeout=600)
    assert r.returncode == 0, r.stderr
    assert not stale.exists() and other.read_bytes() == b"keep"


@pytest.mark.parametrize("rank", [0, 1])
@pytest.mark.slow
def test_an_error_on_one_rank_mid_block_leaves_a_resumable_checkpoint(full, tmp_path, rank):
    # MPIGRAN_TEST_FAULT: that rank raises in the middle of a block after its
    # third; every rank ends with the one message, the last checkpoint holds
    # whole blocks only, and resuming it gives the uninterrupted file
    job, ref = full
    part = tmp_path / "part.h5"
    r = run([str(job), "-o", str(part), "--quiet", "--checkpoint-every", "0"], ranks=2,
            timeout=300, env={"MPIGRAN_TEST_FAULT": f"{rank}:3"})
    assert r.returncode == 1
    assert f"mpigran: error on rank {rank}: InjectedFault: injected fault on rank {rank}" \
        in r.stderr
    assert "Traceback" not in r.stderr
    d = load(part)
    assert d.status == "running" and 0 < d.blocks_done() < d.blocks_total()
    r = run([str(job), "-o", str(part), "--resume", "--quiet"], ranks=2, timeout=600)
    assert r.returncode == 0, r.stderr
    assert_same(ref, part)


@pytest.mark.parametrize("case, words", [
    ("truncated", "not a readable HDF5 file"),
    ("text", "not a readable HDF5 file"),
    ("foreign", "not an mpigran file"),
    ("other job", "was written for another job than"),
    ("version", "was written by mpigran 0.0.1, this is"),
])
def test_resume_refuses_a_file_it_cannot_continue_and_leaves_it(small, tmp_path, case, words):
    job, ref = small
    out = tmp_path / "x.h5"
    if case == "truncated":
        out.write_bytes(ref.read_bytes()[:5000])
    elif case == "text":
        out.write_text("seed = 21\n")
    elif case == "foreign":
        with h5py.File(out, "w") as f:
            f["x"] = [1.0, 2.0]
    elif case == "version":
        # a checkpoint of another version: its blocks and the rest would come
        # from two versions of the kernels
        out.write_bytes(ref.read_bytes())
        with h5py.File(out, "r+") as f:
            f.attrs["mpigran_version"] = "0.0.1"
            f.attrs["status"] = "running"
            f.attrs["blocks_done"] = 1
            for g in f["scenes"].values():
                g["blocks/done"][...] = 0
    else:
        other = tmp_path / "other.toml"
        other.write_text(SMALL.replace("seed = 21", "seed = 22"))
        job = other
        out.write_bytes(ref.read_bytes())
    before = out.read_bytes()
    r = mpigran("run", job, "-o", out, "--resume", "--quiet")
    assert r.returncode == 2, (r.stdout, r.stderr)
    msg = r.stderr.strip()
    assert "\n" not in msg and "Traceback" not in msg and words in msg, msg
    assert out.read_bytes() == before
    assert sorted(q.name for q in tmp_path.iterdir()) == sorted(
        ["x.h5"] + (["other.toml"] if case == "other job" else []))
