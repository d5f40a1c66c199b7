"""A service loads its cached kernels before its loop starts: after the warm-up left
them in the cache, a new process has their machine code before any call, and
compiles nothing for it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from ..conftest import REPO_ROOT

_FIRST = """
import numpy as np
from kinematics.capsules import segment_distances
a = np.zeros((2, 3)); b = np.ones((2, 3))
segment_distances(a, b, a + 1.0, b + 1.0)
"""

_SECOND = """
import json
import kinematics.capsules as c
from services.runtime.compile_watch import process_compile_watch
from services.runtime.kernel_cache import preload_cached_kernels
watch = process_compile_watch()
before = len(c._segments_kernel.overloads)
n = preload_cached_kernels(("kinematics.capsules",))
print(json.dumps({"before": before, "after": len(c._segments_kernel.overloads),
                  "loaded": n, "compiled": watch.count}))
"""


def _run(code: str, cache: Path) -> str:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    return subprocess.run(
        [sys.executable, "-c", code], cwd=REPO_ROOT, env=env,
        capture_output=True, text=True, timeout=300, check=True,
    ).stdout  # fmt: skip


def test_a_new_process_loads_the_cached_kernels_before_it_calls_them(tmp_path: Path) -> None:
    cache = tmp_path / "numba"
    _run(_FIRST, cache)  # compiles and caches, as the warm-up does
    got = json.loads(_run(_SECOND, cache).strip().splitlines()[-1])
    assert got["before"] == 0 and got["after"] >= 1 and got["loaded"] >= 1
    assert got["compiled"] == 0  # loaded from the cache, nothing compiled


def test_nothing_is_loaded_or_compiled_from_an_empty_cache(tmp_path: Path) -> None:
    got = json.loads(_run(_SECOND, tmp_path / "empty").strip().splitlines()[-1])
    assert got == {"before": 0, "after": 0, "loaded": 0, "compiled": 0}


_UNCACHED = """
import json
import kinematics.capsules
from services.runtime.kernel_cache import uncached_kernels
print(json.dumps(uncached_kernels(("kinematics.capsules",))))
"""


def test_the_kernels_left_to_compile_are_those_not_in_the_cache(tmp_path: Path) -> None:
    cache = tmp_path / "numba"
    cold = json.loads(_run(_UNCACHED, cache).strip().splitlines()[-1])
    assert "kinematics.capsules._segments_kernel" in cold, cold
    _run(_FIRST, cache)  # segment_distances compiles (and caches) _segments_kernel
    warm = json.loads(_run(_UNCACHED, cache).strip().splitlines()[-1])
    assert "kinematics.capsules._segments_kernel" not in warm, warm
    assert set(warm) < set(cold)  # what was not called is still to compile
