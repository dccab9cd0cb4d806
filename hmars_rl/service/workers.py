"""Where the sessions of ``hmars serve`` live and run: threads of the service's process, or
worker processes.

A :class:`SessionStore` holds the open sessions of one process and their logs and applies
messages to them (:meth:`SessionStore.call` turns every failure into an error tuple, so both
backends report alike). :class:`ThreadWorkers` keeps one store in the service's process and
runs its calls in a bounded thread pool: the planners are Python and numpy, so the threads
share one interpreter lock and, in effect, one core. :class:`ProcessWorkers` keeps a store in
each of ``workers`` processes (spawned), places every new session on the one with the fewest
and routes each message to its owner, so sessions plan on as many cores as there are workers.
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import gc
import multiprocessing
import sys
import threading
import traceback
from pathlib import Path
from typing import Any, Optional

import pydantic
import torch

from hmars_rl.envs.config import EnvConfig
from hmars_rl.errors import HmarsError
from hmars_rl.guidance.config import GuidanceConfig
from hmars_rl.service.log import ReplayError, SessionLog, compact, replay
from hmars_rl.service.protocol import OpenMessage
from hmars_rl.service.session import Session, SessionError, WorldCache

#: What a store call gives back: ("ok", reply) or ("error", code, message); the reply of
#: ``open`` and ``apply`` is its JSON text (what is sent and logged).
Outcome = tuple


def settle_gc() -> None:
    """Collect once, then keep what lives now (the modules, the worlds, the open sessions: some
    400,000 objects) out of the cyclic collector's later passes (``gc.freeze``).

    A tick allocates thousands of short-lived lists (messages, heatmap rows); every so often
    they set off a full collection, which walks every live object: 10-200 ms in the middle of
    some tick (a state-PMF stream's p95 tick went from 200 to 23-33 ms, the default streams'
    mean CPU per tick from 8.4 to 6.5 ms). Run when a session opens, is resumed or closes (a
    closed session's own cycles are freed by the collection before the next freeze); reference
    counting frees everything else as before.
    """
    gc.unfreeze()
    gc.collect()
    gc.freeze()


class SessionStore:
    """The open sessions of one process, their logs, and the messages applied to them.

    :param log_dir: folder of the per-session logs.
    :param fsync: sync every log line to the disk.
    """

    def __init__(self, log_dir: str | Path, fsync: bool, env_config: EnvConfig, guidance: GuidanceConfig):
        self.log_dir, self.fsync = Path(log_dir), fsync
        self.env_config, self.guidance = env_config, guidance
        self.worlds = WorldCache(env_config)
        self.sessions: dict[str, tuple[Session, SessionLog]] = {}

    def open_session(self, request: OpenMessage) -> Session:
        return Session(request, self.env_config, self.guidance, self.worlds)

    def open(self, msg: OpenMessage) -> str:
        """A new session (``msg.session`` set) and its log's first line; the ``opened`` reply's text."""
        session = self.open_session(msg)
        log = SessionLog(self.log_dir / f"{msg.session}.jsonl", self.fsync)
        text = compact(session.last_reply)
        log.write("open", msg.model_dump(mode="json"), text)
        self.sessions[session.id] = (session, log)
        settle_gc()
        return text

    def apply(self, sid: str, msg: Any) -> str:
        """One message of an open session, the reply's text; its line is logged before it is returned."""
        if sid not in self.sessions:
            raise SessionError("unknown_session", f"session: no open session {sid!r}")
        session, log = self.sessions[sid]
        if msg.type == "resume":
            return compact(session.resumed(msg.id))
        if msg.type == "close":
            text = compact({"type": "closed", "id": msg.id, "session": sid, "t": session.t})
            session.closed = True
            log.write("close", msg.model_dump(mode="json"), text)
            log.close()
            del self.sessions[sid]
            del session
            settle_gc()
            return text
        reply = session.configure(msg) if msg.type == "configure" else session.tick(msg)
        text = compact(reply)
        if not reply.get("replayed"):
            log.write(msg.type, msg.model_dump(mode="json"), text)
        return text

    def resume(self, paths: list[str]) -> tuple[dict[str, int], dict[str, str]]:
        """Replay the logs ``paths``; the sessions resumed (lines replayed) and the logs that failed."""
        resumed, failed = {}, {}
        for path in map(Path, paths):
            try:
                session, n = replay(path, self.open_session)
            except (ReplayError, HmarsError, pydantic.ValidationError) as exc:
                failed[path.stem] = str(exc).splitlines()[0]
                continue
            if not session.closed:
                self.sessions[session.id] = (session, SessionLog(path, self.fsync))
                resumed[session.id] = n
        settle_gc()
        return resumed, failed

    def call(self, op: str, *args: Any) -> Outcome:
        """``getattr(self, op)(*args)`` as an outcome tuple: an error never escapes."""
        try:
            return ("ok", getattr(self, op)(*args))
        except SessionError as exc:
            return ("error", exc.code, str(exc))
        except HmarsError as exc:  # a config the message makes: a map not found, a bad checkpoint
            return ("error", "invalid", str(exc).splitlines()[0])
        except Exception as exc:  # noqa: BLE001 - one bad message must not take the service down
            traceback.print_exc(file=sys.stderr)
            return ("error", "internal", f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}")

    def close(self) -> None:
        for _, log in self.sessions.values():
            log.close()
        self.sessions.clear()


class ThreadWorkers:
    """One store in this process, its calls in a pool of ``workers`` threads."""

    def __init__(self, store: SessionStore, workers: int):
        self.store = store
        self.pool = cf.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="hmars-serve")

    async def open(self, msg: OpenMessage) -> Outcome:
        return await asyncio.get_running_loop().run_in_executor(self.pool, self.store.call, "open", msg)

    async def apply(self, sid: str, msg: Any) -> Outcome:
        return await asyncio.get_running_loop().run_in_executor(self.pool, self.store.call, "apply", sid, msg)

    async def resume(self, paths: list[str]) -> tuple[dict[str, int], dict[str, str]]:
        outcome = await asyncio.get_running_loop().run_in_executor(self.pool, self.store.call, "resume", paths)
        return outcome[1] if outcome[0] == "ok" else ({}, {"*": outcome[2]})

    def shutdown(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)
        self.store.close()


def worker_main(conn, log_dir: str, fsync: bool, env_config: EnvConfig, guidance: GuidanceConfig) -> None:
    """A worker process: a store answering ``(op, args)`` requests on ``conn`` until ``stop``."""
    torch.set_num_threads(1)
    store = SessionStore(log_dir, fsync, env_config, guidance)
    try:
        while True:
            try:
                op, args = conn.recv()
            except EOFError:
                break
            if op == "stop":
                break
            conn.send(store.call(op, *args))
    finally:
        store.close()


class ProcessWorkers:
    """A store in each of ``workers`` spawned processes; sessions placed on the least loaded."""

    def __init__(self, log_dir: str, fsync: bool, env_config: EnvConfig, guidance: GuidanceConfig, workers: int,
                 start_timeout_s: float = 120.0):
        ctx = multiprocessing.get_context("spawn")
        self.conns, self.procs, self.locks = [], [], []
        for _ in range(workers):
            here, there = ctx.Pipe()
            proc = ctx.Process(target=worker_main, args=(there, log_dir, fsync, env_config, guidance), daemon=True)
            proc.start()
            there.close()
            self.conns.append(here)
            self.procs.append(proc)
            self.locks.append(threading.Lock())
        self.owner: dict[str, int] = {}
        self.load = [0] * workers
        # Two threads a worker: a call waiting on a busy worker never holds up one for an idle worker.
        self.pool = cf.ThreadPoolExecutor(max_workers=2 * workers, thread_name_prefix="hmars-serve-pipe")

    def _call(self, worker: int, op: str, *args: Any) -> Outcome:
        with self.locks[worker]:
            try:
                self.conns[worker].send((op, args))
                return self.conns[worker].recv()
            except (EOFError, BrokenPipeError, ConnectionResetError):
                return ("error", "internal", f"worker process {worker} died; restart the service to resume "
                                             f"its sessions from their logs")

    async def _run(self, worker: int, op: str, *args: Any) -> Outcome:
        return await asyncio.get_running_loop().run_in_executor(self.pool, self._call, worker, op, *args)

    async def open(self, msg: OpenMessage) -> Outcome:
        worker = min(range(len(self.load)), key=self.load.__getitem__)
        self.load[worker] += 1
        outcome = await self._run(worker, "open", msg)
        if outcome[0] == "ok":
            self.owner[str(msg.session)] = worker
        else:
            self.load[worker] -= 1
        return outcome

    async def apply(self, sid: str, msg: Any) -> Outcome:
        worker: Optional[int] = self.owner.get(sid)
        if worker is None:
            return ("error", "unknown_session", f"session: no open session {sid!r}")
        outcome = await self._run(worker, "apply", sid, msg)
        if msg.type == "close" and outcome[0] == "ok":
            self.owner.pop(sid, None)
            self.load[worker] -= 1
        return outcome

    async def resume(self, paths: list[str]) -> tuple[dict[str, int], dict[str, str]]:
        shares = [paths[i::len(self.conns)] for i in range(len(self.conns))]
        outcomes = await asyncio.gather(*(self._run(i, "resume", share) for i, share in enumerate(shares)))
        resumed, failed = {}, {}
        for i, outcome in enumerate(outcomes):
            if outcome[0] != "ok":
                failed[f"worker {i}"] = outcome[2]
                continue
            r, f = outcome[1]
            resumed.update(r)
            failed.update(f)
            for sid in r:
                self.owner[sid] = i
                self.load[i] += 1
        return resumed, failed

    def shutdown(self, timeout_s: float = 30.0) -> None:
        for worker, conn in enumerate(self.conns):
            with self.locks[worker]:
                try:
                    conn.send(("stop", ()))
                except (BrokenPipeError, OSError):
                    pass
        for proc in self.procs:
            proc.join(timeout_s)
            if proc.is_alive():
                proc.kill()
                proc.join(5)
        self.pool.shutdown(wait=True, cancel_futures=True)
