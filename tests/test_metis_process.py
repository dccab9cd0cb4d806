"""METIS in its helper process (hmars_rl.world.metis_process): the same parts as in-process METIS,
immune to other threads' ``rand()``, and a helper that dies or fails is named, not hung on."""

from __future__ import annotations

import concurrent.futures as cf
import ctypes
import hashlib
import multiprocessing as mp
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from hmars_rl.world import metis_process
from hmars_rl.world.hierarchy import build_hierarchy
from hmars_rl.world.maps import load_map

# A C thread that calls libc's rand() in a loop, as gRPC's event_engine thread does in this process
# after the Ray tests.
_SPIN_C = r"""
#include <pthread.h>
#include <stdlib.h>
static volatile int stop_flag = 0;
static pthread_t thread;
static void *spin(void *arg) { while (!stop_flag) rand(); return NULL; }
void start_spin(void) { stop_flag = 0; pthread_create(&thread, NULL, spin, NULL); }
void stop_spin(void) { stop_flag = 1; pthread_join(thread, NULL); }
"""


def compile_spin(folder: Path) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    src, lib = folder / "spin.c", folder / "libspin.so"
    src.write_text(_SPIN_C)
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-o", str(lib), str(src), "-lpthread"], check=True)
    return lib


_IN_FRESH_PROCESS = """
import hashlib, sys
from hmars_rl.world.maps import load_map
from hmars_rl.world.metis_process import part_graph
g = load_map("Boston_0_256").graph
for k in (218, 7):
    print(hashlib.sha256(part_graph(g.indptr, g.indices, k, 3).tobytes()).hexdigest())
"""


def digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.asarray(a, dtype=np.int64).tobytes()).hexdigest()


def hierarchy_digests(h) -> list[str]:
    return [digest(level.region_of_cell) for level in h.levels]


@pytest.fixture(scope="module")
def boston():
    return load_map("Boston_0_256")


def test_the_helper_gives_in_process_metis_parts(boston) -> None:
    """The reference runs in a fresh process: in this one, threads left by earlier tests may call
    ``rand()`` and perturb in-process METIS (which is the reason for the helper)."""
    ref = subprocess.run([sys.executable, "-c", _IN_FRESH_PROCESS], capture_output=True, text=True, timeout=120)
    assert ref.returncode == 0, ref.stderr
    g = boston.graph
    got = metis_process.parts([(g.indptr, g.indices, 218, 3), (g.indptr, g.indices, 7, 3)])
    assert [digest(p) for p in got] == ref.stdout.split()
    assert [int(p.max()) + 1 for p in got] == [218, 7] and all(p.shape == (boston.n_free,) for p in got)


def test_a_native_rand_thread_changes_in_process_metis_but_not_a_build(boston) -> None:
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("needs a C compiler for the rand() thread")
    quiet = hierarchy_digests(build_hierarchy(boston, levels=3, seed=0))
    g = boston.graph
    quiet_in_process = digest(metis_process.part_graph(g.indptr, g.indices, 218, 0))
    with tempfile.TemporaryDirectory() as tmp:
        spin = ctypes.CDLL(str(compile_spin(Path(tmp))))
        spin.start_spin()
        try:
            builds = [hierarchy_digests(build_hierarchy(boston, levels=3, seed=0)) for _ in range(2)]
            in_process = [digest(metis_process.part_graph(g.indptr, g.indices, 218, 0)) for _ in range(3)]
        finally:
            spin.stop_spin()
    assert builds == [quiet, quiet]
    # The perturbation is real: without the helper, the thread changes METIS's parts.
    assert any(d != quiet_in_process for d in in_process)


def test_a_failed_partition_is_named_and_the_helper_goes_on(boston) -> None:
    g = boston.graph
    with pytest.raises(metis_process.MetisProcessError, match="METIS failed in the helper process: ValueError"):
        metis_process.parts([(np.array(["not", "indices"]), g.indices, 4, 0)])
    (part,) = metis_process.parts([(g.indptr, g.indices, 4, 0)])
    assert int(part.max()) == 3


def test_a_dead_helper_is_named_then_replaced(boston) -> None:
    g = boston.graph
    job = [(g.indptr, g.indices, 5, 0)]
    helper = metis_process.MetisProcess()
    expected = helper.parts(job)
    helper.proc.kill()
    helper.proc.wait()
    with pytest.raises(metis_process.MetisProcessError, match=rf"helper process \(pid {helper.proc.pid}\) stopped"):
        helper.parts(job)
    helper.close()
    # The module's helper: killed, the next call starts another one.
    metis_process.parts(job)
    first = metis_process._helper
    first.proc.kill()
    first.proc.wait()
    again = metis_process.parts(job)
    assert metis_process._helper is not first and digest(again[0]) == digest(expected[0])


def test_a_helper_that_dies_on_a_request_is_replaced_once(boston, monkeypatch) -> None:
    g = boston.graph
    job = [(g.indptr, g.indices, 5, 0)]
    expected = metis_process.parts(job)
    dead = metis_process._helper
    dead.proc.kill()
    dead.proc.wait()
    monkeypatch.setattr(dead.proc, "poll", lambda: None)  # seen alive: the death shows on the request
    again = metis_process.parts(job)
    assert metis_process._helper is not dead and digest(again[0]) == digest(expected[0])
    monkeypatch.undo()

    calls = []

    def always_dies(self, jobs):
        calls.append(1)
        raise metis_process.MetisProcessDied("died on purpose")

    monkeypatch.setattr(metis_process.MetisProcess, "parts", always_dies)
    with pytest.raises(metis_process.MetisProcessDied, match="died on purpose"):
        metis_process.parts(job)
    assert len(calls) == 2


def _helper_in_forked_child(indptr: np.ndarray, indices: np.ndarray) -> tuple[int, str]:
    (part,) = metis_process.parts([(indptr, indices, 9, 1)])
    return metis_process._helper.proc.pid, digest(part)


def test_a_forked_child_starts_its_own_helper(boston) -> None:
    """A forked worker (ProcessPoolExecutor's default on Linux) must not talk on its parent's pipes."""
    g = boston.graph
    (mine,) = metis_process.parts([(g.indptr, g.indices, 9, 1)])
    parent_helper = metis_process._helper.proc.pid
    with cf.ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("fork")) as pool:
        child_helper, child_digest = pool.submit(_helper_in_forked_child, g.indptr, g.indices).result(timeout=120)
    assert child_helper != parent_helper and child_digest == digest(mine)
    (after,) = metis_process.parts([(g.indptr, g.indices, 9, 1)])  # the parent's pipes are intact
    assert metis_process._helper.proc.pid == parent_helper and digest(after) == digest(mine)


def test_close_helper_ends_the_process(boston) -> None:
    g = boston.graph
    metis_process.parts([(g.indptr, g.indices, 3, 0)])
    proc = metis_process._helper.proc
    metis_process.close_helper()
    assert proc.wait(timeout=10) == 0 and metis_process._helper is None


def test_ctrl_c_is_left_to_the_parent(boston) -> None:
    """Ctrl-C signals the whole process group; the helper must not die (or print) on it."""
    import signal

    g = boston.graph
    job = [(g.indptr, g.indices, 6, 0)]
    before = metis_process.parts(job)  # answered: the child has set its handler
    helper = metis_process._helper
    helper.proc.send_signal(signal.SIGINT)
    assert digest(metis_process.parts(job)[0]) == digest(before[0])
    assert metis_process._helper is helper and helper.alive
