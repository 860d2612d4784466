"""The kernel cache follows the kernel sources."""

import os
import shutil
from pathlib import Path

import numba
import pytest

import mpigran
from mpigran import config


def test_cache_dir_named_after_sources():
    if "NUMBA_CACHE_DIR" in os.environ:
        pytest.skip("the user's own NUMBA_CACHE_DIR is respected as it is")
    assert numba.config.CACHE_DIR.endswith(f"numba-{config.source_hash()}")


def test_editing_any_kernel_changes_the_hash(tmp_path):
    src = Path(mpigran.__file__).parent / "kernels"
    copy = tmp_path / "kernels"
    shutil.copytree(src, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = config.source_hash(copy)
    assert before == config.source_hash(src)
    p = copy / "moves.py"
    p.write_text(p.read_text() + "\n# edited\n")
    assert config.source_hash(copy) != before


def test_prune_removes_only_other_sources(tmp_path):
    current = tmp_path / "numba-aaaa"
    stale = tmp_path / "numba-bbbb"
    other = tmp_path / "keep-me"
    for d in (current, stale, other):
        d.mkdir()
        (d / "f.nbi").write_text("x")
    config.prune_caches(current)
    assert current.is_dir() and other.is_dir()
    assert not stale.exists()
