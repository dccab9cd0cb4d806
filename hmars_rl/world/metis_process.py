"""METIS in a helper process of its own, so that no other thread can change its regions.

The METIS that pymetis bundles draws its random numbers from libc's process-wide ``rand()``. It
re-seeds at every call, but a native thread that calls ``rand()`` during a partition changes the
result; gRPC's threads, left behind by an in-process Ray, do (docs/BENCHMARKS.md, "METIS
hierarchy"). This module runs every partition in one long-lived child process that runs nothing
else, so the same graph, part count and seed give the same parts whatever the caller's threads do.

The child is this file run as a script. It imports only numpy and pymetis (no torch, no package
import), so it starts in a fraction of a second, once per process that builds a hierarchy. It
exits when its parent closes the pipe or dies, and leaves Ctrl-C to the parent. Requests and
replies are pickled frames on its stdin and stdout, a batch of partitions per request. A forked
child of the caller starts a helper of its own (the pipes are the parent's).
"""

from __future__ import annotations

import atexit
import logging
import os
import pickle
import struct
import subprocess
import sys
import threading
from collections.abc import Sequence

import numpy as np

log = logging.getLogger(__name__)

#: One partition: CSR row pointers, column indices, part count, METIS seed.
Job = tuple[np.ndarray, np.ndarray, int, int]

_HEADER = struct.Struct("<Q")


def part_graph(indptr: np.ndarray, indices: np.ndarray, k: int, seed: int) -> np.ndarray:
    """METIS part id per vertex, ``k`` contiguous parts where METIS manages (some may be empty)."""
    import pymetis

    dtype = pymetis.zero_copy_dtype()
    adjacency = pymetis.CSRAdjacency(np.asarray(indptr, dtype=dtype), np.asarray(indices, dtype=dtype))
    try:
        result = pymetis.part_graph(k, adjacency=adjacency, options=pymetis.Options(contig=1, seed=seed))
    except RuntimeError as exc:
        # METIS can refuse contiguity on awkward small graphs; the caller's fragment merge restores it.
        log.debug("METIS contig=1 failed (%s); retrying without contiguity", exc)
        result = pymetis.part_graph(k, adjacency=adjacency, options=pymetis.Options(seed=seed))
    return np.asarray(result.vertex_part, dtype=np.int64)


def _write_frame(fd: int, obj) -> None:
    # Unbuffered, straight to the descriptor: a forked copy of this process holds no half-written
    # frame to flush into the helper's input when it drops the parent's pipes.
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    for part in (_HEADER.pack(len(data)), data):
        view, done = memoryview(part), 0
        while done < len(view):
            done += os.write(fd, view[done:])


def _read_exact(fd: int, size: int) -> bytes:
    parts, left = [], size
    while left:
        chunk = os.read(fd, min(left, 1 << 24))
        if not chunk:
            break
        parts.append(chunk)
        left -= len(chunk)
    return b"".join(parts)


def _read_frame(fd: int):
    """The next object on ``fd``, or ``None`` at a clean end of stream."""
    head = _read_exact(fd, _HEADER.size)
    if not head:
        return None
    if len(head) != _HEADER.size:
        raise EOFError("truncated frame header")
    (size,) = _HEADER.unpack(head)
    data = _read_exact(fd, size)
    if len(data) != size:
        raise EOFError(f"truncated frame: {len(data)} of {size} bytes")
    return pickle.loads(data)


class MetisProcessError(RuntimeError):
    """The helper process died or answered with an error."""


class MetisProcessDied(MetisProcessError):
    """The helper process stopped before it answered."""


class MetisProcess:
    """One helper process and the pipes to it; :meth:`parts` runs a batch of partitions there."""

    def __init__(self) -> None:
        # One BLAS thread: the child does no linear algebra, and fewer threads is less to go wrong.
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        # -P: the script's folder (this package's) does not lead the child's sys.path, so none of
        # its modules can shadow one that numpy or pymetis imports.
        self.proc = subprocess.Popen([sys.executable, "-P", os.path.abspath(__file__), "--serve"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, bufsize=0)
        self.lock = threading.Lock()

    def parts(self, jobs: Sequence[Job]) -> list[np.ndarray]:
        with self.lock:
            try:
                _write_frame(self.proc.stdin.fileno(),
                             [(np.asarray(p), np.asarray(i), int(k), int(s)) for p, i, k, s in jobs])
                reply = _read_frame(self.proc.stdout.fileno())
            except (OSError, EOFError, pickle.UnpicklingError) as exc:
                reply = ("died", f"{type(exc).__name__}: {exc}")
            if reply is None:
                reply = ("died", "it closed its output")
            status, payload = reply
            if status == "ok":
                return payload
            if status == "died":
                code = self.proc.poll()
                raise MetisProcessDied(f"the METIS helper process (pid {self.proc.pid}) stopped: {payload}"
                                        + ("" if code is None else f"; exit status {code}"))
            raise MetisProcessError(f"METIS failed in the helper process: {payload}")

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self) -> None:
        """End the helper: it exits when its input closes."""
        for stream in (self.proc.stdin, self.proc.stdout):
            try:
                stream.close()
            except OSError:
                pass
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


_helper: MetisProcess | None = None
_helper_lock = threading.Lock()


def parts(jobs: Sequence[Job]) -> list[np.ndarray]:
    """Run ``jobs`` in this process's METIS helper (started on first use); one part-id array per
    job, in order. A helper found dead, or that dies on these jobs, is replaced and the jobs are
    sent once more; a second death is raised (:class:`MetisProcessDied`)."""
    helper = _current_helper()
    try:
        return helper.parts(jobs)
    except MetisProcessDied as exc:
        log.warning("%s; starting another and sending the partitions again", exc)
        _discard(helper)
        return _current_helper().parts(jobs)


def _current_helper() -> MetisProcess:
    global _helper
    with _helper_lock:
        if _helper is None or not _helper.alive:
            _helper = MetisProcess()
        return _helper


def _discard(helper: MetisProcess) -> None:
    global _helper
    with _helper_lock:
        if _helper is helper:
            _helper = None
    helper.close()


def close_helper() -> None:
    """Stop this process's METIS helper, if any (the next :func:`parts` starts a new one)."""
    if _helper is not None:
        _discard(_helper)


def _forget_inherited_helper() -> None:
    """In a forked child: the helper and its pipes are the parent's; start afresh."""
    global _helper, _helper_lock
    _helper, _helper_lock = None, threading.Lock()


atexit.register(close_helper)
os.register_at_fork(after_in_child=_forget_inherited_helper)


def serve(inp: int, out: int) -> None:
    """The helper's loop: a batch of jobs in, ``("ok", parts)`` or ``("error", text)`` out."""
    while True:
        jobs = _read_frame(inp)
        if jobs is None:
            return
        try:
            reply = ("ok", [part_graph(*job) for job in jobs])
        except Exception as exc:  # the parent raises it, named
            reply = ("error", f"{type(exc).__name__}: {exc}")
        _write_frame(out, reply)


def _main() -> None:
    import signal

    # Ctrl-C reaches the whole process group: the parent handles it, and its exit ends this loop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # The protocol owns the original stdout; anything the C library prints goes to stderr.
    out = os.dup(1)
    os.dup2(2, 1)
    serve(0, out)


if __name__ == "__main__":
    if sys.argv[1:] != ["--serve"]:
        raise SystemExit("usage: metis_process.py --serve (started by hmars_rl.world.metis_process)")
    _main()
