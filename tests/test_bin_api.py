"""The notebook API of ``Bin``: what a wrong call gets, and the paths that
used to go wrong quietly (each case below did, before it was tested)."""

import re
import subprocess
import sys

import numpy as np
import pytest

from mpigran import Bin
from mpigran.bin import HALT, R_GRAIN

r = R_GRAIN


@pytest.fixture(scope="module")
def piled():
    return Bin(N=200, Lx=12.0, R=1.0, delta=0.1, seed=3).deposit_pile()


def test_a_pile_built_with_the_hole_closed_runs_only_once_the_hole_opens():
    # run() used to accept it and give rho = 1 and no moves for ever: the
    # pile's build leaves the wake-ups off until the hole opens
    b = Bin(N=200, Lx=12.0, R=1.0, delta=0.1, seed=1).deposit_pile(open_hole=False)
    before = b.phi_histogram()  # the initial pile's angles, as intended
    with pytest.raises(RuntimeError, match="open_hole"):
        b.run(5)
    b.open_hole()
    out = b.run(20)
    assert out.moves.sum() > 0 and before.sum() > 0


def test_a_configuration_given_by_hand_flows_first_where_it_can_move():
    # A grain on the floor inside the hole, one in the air beside it, and a
    # floor row: from_positions used to schedule nothing, so neither moved.
    xs = [1.0 + 1.5 * i for i in range(12) if abs(1.0 + 1.5 * i - 10.0) > 2.5]
    x = np.array(xs + [10.0, 3.0])
    y = np.array([r] * len(xs) + [r, 5.0])
    b = Bin.from_positions(x, y, Lx=20.0, R=1.5, delta=0.1, seed=1)
    b.check()  # every grain that can move is scheduled
    out = b.run(1)
    left = b.left_last()
    assert len(xs) in left  # the grain in the hole left (and was redeposited)
    assert out.rho[0] >= 1
    assert b.state()["y"][len(xs) + 1] < 5.0  # the grain in the air fell


@pytest.mark.parametrize("n, error", [(200, IndexError), (-1, IndexError), (10**9, IndexError),
                                      (2.5, TypeError)])
def test_a_grain_index_out_of_range_is_refused(piled, n, error):
    # move(10**9) ended the process with a segmentation fault; propose(-1)
    # meant grain N - 1
    for call in (piled.move, piled.propose, piled.supports):
        with pytest.raises(error, match="grain"):
            call(n)


def test_a_restore_that_does_not_fit_changes_nothing(piled):
    b = piled.clone(seed=5)
    before = b.save()
    other = Bin(N=300, Lx=12.0, R=1.0, delta=0.1, seed=1)
    other.deposit_pile(open_hole=False)
    wide = Bin(N=200, Lx=30.0, R=1.0, delta=0.1, seed=1).deposit_pile(open_hole=False)
    for saved, match in ((other.save(), "N = 200"), (wide.save(), "another width"),
                         ({}, "lacks")):
        with pytest.raises(ValueError, match=match):
            b.restore(saved)
        after = b.save()
        assert all(np.array_equal(after[k], before[k]) for k in ("x", "y", "moved", "ctr"))
        assert after["rng"] == before["rng"]
    b.check()
    # and what is not saved (grid, lists, schedule) was not touched either:
    # the bin goes on exactly as a fresh bin restored from the save made
    # before the refused restores (restore rebuilds grid and lists)
    ref = Bin(N=200, Lx=12.0, R=1.0, delta=0.1, seed=123)
    ref.restore(before)
    got, want = b.run(20), ref.run(20)
    for k in ("rho", "moves", "attempts", "steps", "censored"):
        assert np.array_equal(getattr(got, k), getattr(want, k)), k
    assert got.moves.sum() > 0  # the continuation moved the pile
    for k in ("x", "y", "moved"):
        assert np.array_equal(b.state()[k], ref.state()[k]), k
    assert b.rng_state() == ref.rng_state()


def test_a_restored_bin_clones(piled):
    c = Bin(N=200, Lx=12.0, R=1.0, delta=0.1, seed=2)
    c.restore(piled.save())
    d = c.clone(seed=3)  # raised AttributeError: no initial pile
    assert d.initial is None
    assert np.array_equal(d.state()["x"], piled.state()["x"])


def test_a_restored_bin_knows_which_grains_left_last(piled):
    # left_last() used to be empty after restore: the record is not a
    # counter, so the save did not carry it
    b = piled.clone(seed=4)
    out = b.run(3)
    left = b.left_last()
    assert len(left) >= 1 and len(left) <= out.rho[-1]  # a grain can leave twice
    c = Bin(N=200, Lx=12.0, R=1.0, delta=0.1, seed=9)
    c.restore(b.save())
    assert np.array_equal(c.left_last(), left)
    # a save without the record (an older one) restores with none
    saved = b.save()
    del saved["left"]
    c.restore(saved)
    assert len(c.left_last()) == 0
    saved["left"] = np.array([200])
    with pytest.raises(ValueError, match="not grain indices"):
        c.restore(saved)


@pytest.mark.parametrize("kwargs, match", [
    (dict(max_rho=0), "max_rho must be an integer >= 1"),
    (dict(max_rho=2.5), "max_rho must be an integer >= 1"),
    (dict(max_steps=-3), "max_steps must be an integer >= 1"),
    (dict(N=10.7), "N must be an integer"),
    (dict(delta=1e-17), "delta = 1e-17 is within the rounding"),
])
def test_settings_that_make_no_progress_are_refused(kwargs, match):
    # max_rho = 0 censored every avalanche at rho = 0 for ever; delta = 1e-17
    # made moves that changed no coordinate
    args = dict(N=100, Lx=10.0) | kwargs
    with pytest.raises(ValueError, match=match):
        Bin(**args)


def test_what_run_records_is_checked(piled):
    b = piled.clone(seed=7)
    with pytest.raises(ValueError, match="phi_histogram"):
        b.run(1, observe=("phi",))  # used to be ignored
    with pytest.raises(ValueError, match="unknown observable 'words'"):
        b.run(1, observe=("rho", "words"))
    with pytest.raises(TypeError, match="observe"):
        b.run(1, observe=None)
    with pytest.raises(ValueError, match=">= 0"):
        b.run(-1)
    with pytest.raises(TypeError, match="integer"):
        b.run(2.7)  # ran 2
    out = b.run(2, observe="ds")  # a name alone is one name
    assert out.ds_counts.shape[0] == 3 and len(out.rho) == 2


@pytest.mark.parametrize("x, y, match", [
    ([1.0, 3.0, 5.0], [r], "one length"),
    ([1.0, np.nan], [r, r], "finite"),
    ([1.0, 3.0], [r, -3.0], "below the floor"),
])
def test_positions_given_by_hand_are_checked(x, y, match):
    # y = -3 was reported as "the pile outgrew Ly", nan as two grains in one cell
    with pytest.raises(ValueError, match=match):
        Bin.from_positions(x, y, Lx=12.0, R=1.0)


def test_a_bin_without_its_pile_says_so():
    b = Bin(N=50, Lx=10.0, seed=1)
    for call in (b.check, b.open_hole, b.save, b.phi_histogram, lambda: b.propose(0),
                 lambda: b.move(0), lambda: b.supports(0), lambda: b.run(1)):
        with pytest.raises(RuntimeError, match="deposit the pile first"):
            call()


def test_a_halted_bin_cannot_be_saved_and_a_seed_is_not_a_generator(piled):
    b = piled.clone(seed=9)
    b.geometry = b.geometry._replace(max_steps=10**6)
    HALT[0] = 1
    try:
        out = b.run(3)
    finally:
        HALT[0] = 0
    assert out.halted and b.halted
    with pytest.raises(RuntimeError, match="halted"):
        b.save()
    with pytest.raises(TypeError, match="numpy.random.Generator"):
        Bin(N=50, Lx=10.0, rng=42)


def test_ctrl_c_halts_a_long_run_at_once():
    # The kernel releases the interpreter: a Python handler of SIGINT would
    # run only at the end of the call (here 20000 avalanches, about a
    # minute). A thread sends SIGINT once the kernel has begun its 50th
    # avalanche (the counters are updated in place as it runs); the run must
    # stop in the avalanche in progress, not at the end, and say so.
    code = """
import os, signal, threading, time
from mpigran import Bin
from mpigran.kernels import state
b = Bin(N=600, Lx=20.0, R=1.0, delta=0.1, seed=1).deposit_pile()
b.run(2)
ctr = b.state_arrays.ctr
start = int(ctr[state.C_AV])
sent = []

def interrupt():
    while ctr[state.C_AV] < start + 50:
        time.sleep(0.001)
    sent.append(int(ctr[state.C_AV]) - start)
    os.kill(os.getpid(), signal.SIGINT)

threading.Thread(target=interrupt, daemon=True).start()
try:
    b.run(20000)
except KeyboardInterrupt as err:
    print(sent[0], int(ctr[state.C_AV]) - start, b.halted, "|", err)
print(signal.getsignal(signal.SIGINT) is signal.default_int_handler)
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 2, r.stdout  # no KeyboardInterrupt: one line only
    sent, current, halted, _, message = lines[0].split(" ", 4)
    found = re.fullmatch(r"halted after (\d+) of 20000 avalanches, in the middle of a flow: "
                         r"restore a saved state to go on", message)
    assert found and halted == "True", r.stdout
    done = int(found.group(1))
    # stopped early, after the avalanche in progress when the signal went
    # (the sent-th of the call) had begun
    assert int(sent) - 1 <= done < 20000
    # the call stopped in the avalanche after the last one it recorded,
    # which it left unfinished and unrecorded
    assert int(current) == done + 1
    assert lines[1] == "True"  # the handler given back
