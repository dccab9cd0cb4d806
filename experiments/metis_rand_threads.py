"""Does a native thread calling libc's ``rand()`` change METIS's regions? (CHANGELOG.md,
"METIS hierarchy")::

    .venv/bin/python experiments/metis_rand_threads.py

Partitions Boston_0_256 without and then with a C thread that calls ``rand()`` in a loop (a small
pthread library compiled with ``cc``), two ways, and prints a digest of each result:
- ``in-process``: one METIS call in this process (218 parts, seed 0), as builds ran until
  2026-12-17; with the thread, the digests differ from build to build;
- ``build_hierarchy``: the 3-level hierarchy (seed 0), whose METIS runs in a helper process
  (:mod:`hmars_rl.world.metis_process`); equal digests throughout mean it does not depend on
  the thread.
Also lists the native symbols of pymetis's extension that draw random numbers.

``--who-calls CMD ...`` instead runs ``CMD`` with ``rand()`` interposed (``LD_PRELOAD`` of a
small counting shim) and prints, per process and thread name, how often ``rand()`` was called:
which threads of a process would perturb a METIS build. What found gRPC's ``event_engine``
thread in the pytest process after the Ray collector tests::

    .venv/bin/python experiments/metis_rand_threads.py --who-calls \
        .venv/bin/python -m pytest -q -p no:cacheprovider tests/test_collectors.py
"""

from __future__ import annotations

import ctypes
import hashlib
import shutil
import subprocess
import tempfile
from importlib import metadata
from pathlib import Path

_SPIN_C = r"""
#include <pthread.h>
#include <stdlib.h>
static volatile int stop_flag = 0;
static pthread_t thread;
static void *spin(void *arg) { while (!stop_flag) rand(); return NULL; }
void start_spin(void) { stop_flag = 0; pthread_create(&thread, NULL, spin, NULL); }
void stop_spin(void) { stop_flag = 1; pthread_join(thread, NULL); }
"""

_COUNT_C = r"""
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
static int (*real_rand)(void) = NULL;
static char names[64][16];
static long counts[64];
static int n = 0;
static pthread_mutex_t mu = PTHREAD_MUTEX_INITIALIZER;
int rand(void) {
    if (!real_rand) real_rand = dlsym(RTLD_NEXT, "rand");
    char name[16] = {0};
    pthread_getname_np(pthread_self(), name, sizeof name);
    pthread_mutex_lock(&mu);
    int i;
    for (i = 0; i < n; i++) if (!strcmp(names[i], name)) break;
    if (i == n && n < 64) { strcpy(names[n], name); n++; }
    if (i < n) counts[i]++;
    pthread_mutex_unlock(&mu);
    return real_rand();
}
__attribute__((destructor)) static void dump(void) {
    const char *path = getenv("RAND_CALLS_OUT");
    FILE *f = path ? fopen(path, "a") : NULL;
    if (!f) return;
    for (int i = 0; i < n; i++) fprintf(f, "%d %s %ld\n", getpid(), names[i], counts[i]);
    fclose(f);
}
"""


def compile_library(folder: Path, name: str, source: str) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise SystemExit("needs a C compiler (cc or gcc)")
    src, lib = folder / f"{name}.c", folder / f"lib{name}.so"
    src.write_text(source)
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-o", str(lib), str(src), "-ldl", "-lpthread"], check=True)
    return lib


def who_calls(command: list[str]) -> None:
    import os

    with tempfile.TemporaryDirectory() as tmp:
        shim, out = compile_library(Path(tmp), "countrand", _COUNT_C), Path(tmp) / "calls.txt"
        env = {**os.environ, "LD_PRELOAD": str(shim), "RAND_CALLS_OUT": str(out)}
        proc = subprocess.Popen(command, env=env)
        print(f"command pid {proc.pid}")
        rc = proc.wait()
        rows = out.read_text().split("\n") if out.exists() else []
        print(f"exit {rc}; rand() calls by process and thread (pid, thread name, calls):")
        print("\n".join(r for r in rows if r) or "none")


def digest(hierarchy) -> str:
    return " ".join(hashlib.sha256(level.region_of_cell.tobytes()).hexdigest()[:8] for level in hierarchy.levels)


def main() -> None:
    import sys

    if sys.argv[1:2] == ["--who-calls"]:
        if len(sys.argv) < 3:
            raise SystemExit("usage: metis_rand_threads.py --who-calls CMD [ARGS ...]")
        return who_calls(sys.argv[2:])
    import pymetis

    from hmars_rl.world.maps import load_map

    ext = next(Path(pymetis.__file__).parent.glob("_internal*.so"))
    nm = subprocess.run(["nm", "-D", str(ext)], capture_output=True, text=True).stdout if shutil.which("nm") else ""
    drawn = sorted({line.split()[-1] for line in nm.splitlines() if line.split()[-1].split("@")[0] in ("rand", "srand")})
    print(f"pymetis {metadata.version('pymetis')}: libc symbols it imports: {', '.join(drawn) or 'unknown (no nm)'}")
    grid = load_map("Boston_0_256")
    with tempfile.TemporaryDirectory() as tmp:
        spin = ctypes.CDLL(str(compile_library(Path(tmp), "spin", _SPIN_C)))
        for label in ("quiet", "with a rand() thread", "with a rand() thread", "with a rand() thread", "quiet"):
            if label != "quiet":
                spin.start_spin()
            try:
                print(f"{label:22s} {digests(grid)}", flush=True)
            finally:
                if label != "quiet":
                    spin.stop_spin()


def digests(grid) -> str:
    """In-process METIS's parts and build_hierarchy's regions, as digests."""
    from hmars_rl.world.hierarchy import build_hierarchy
    from hmars_rl.world.metis_process import part_graph

    graph = grid.graph
    in_process = hashlib.sha256(part_graph(graph.indptr, graph.indices, 218, 0).tobytes()).hexdigest()[:8]
    return f"in-process {in_process}   build_hierarchy {digest(build_hierarchy(grid, levels=3, seed=0))}"


if __name__ == "__main__":
    main()
