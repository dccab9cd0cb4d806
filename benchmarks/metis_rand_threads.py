"""Does a native thread calling libc's ``rand()`` change METIS's regions? (docs/BENCHMARKS.md,
"METIS hierarchy")::

    .venv/bin/python benchmarks/metis_rand_threads.py

Builds Boston_0_256's 3-level hierarchy (seed 0) without and then with a C thread that calls
``rand()`` in a loop (a small pthread library compiled with ``cc``), and prints a digest of each
build's regions per level. Equal digests throughout mean the builds do not depend on the thread.
Also lists the native symbols of pymetis's extension that draw random numbers.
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


def spin_library(folder: Path) -> ctypes.CDLL:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise SystemExit("needs a C compiler (cc or gcc) to build the rand() thread")
    src, lib = folder / "spin.c", folder / "libspin.so"
    src.write_text(_SPIN_C)
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-o", str(lib), str(src), "-lpthread"], check=True)
    return ctypes.CDLL(str(lib))


def digest(hierarchy) -> str:
    return " ".join(hashlib.sha256(level.region_of_cell.tobytes()).hexdigest()[:8] for level in hierarchy.levels)


def main() -> None:
    import pymetis

    from hmars_rl.world.hierarchy import build_hierarchy
    from hmars_rl.world.maps import load_map

    ext = next(Path(pymetis.__file__).parent.glob("_internal*.so"))
    nm = subprocess.run(["nm", "-D", str(ext)], capture_output=True, text=True).stdout if shutil.which("nm") else ""
    drawn = sorted({line.split()[-1] for line in nm.splitlines() if line.split()[-1].split("@")[0] in ("rand", "srand")})
    print(f"pymetis {metadata.version('pymetis')}: libc symbols it imports: {', '.join(drawn) or 'unknown (no nm)'}")
    grid = load_map("Boston_0_256")
    with tempfile.TemporaryDirectory() as tmp:
        spin = spin_library(Path(tmp))
        print("quiet                 ", digest(build_hierarchy(grid, levels=3, seed=0)))
        spin.start_spin()
        try:
            for _ in range(3):
                print("with a rand() thread  ", digest(build_hierarchy(grid, levels=3, seed=0)))
        finally:
            spin.stop_spin()
        print("quiet                 ", digest(build_hierarchy(grid, levels=3, seed=0)))


if __name__ == "__main__":
    main()
