"""``hmars serve``: sessions over WebSockets (the ``websockets`` library), many at once.

The event loop only reads, checks and routes messages; opening a session and every tick (the
planner, the guidance, the simulator step and the log line) run on
:attr:`ServiceConfig.workers` threads, or as many worker processes with ``processes``
(:mod:`hmars_rl.service.workers`), one message at a time per session (a lock each), so a slow
session never holds up the replies of the others. Per connection:

* a shared-secret token (``?token=`` or ``Authorization: Bearer``), when the service has one, is
  checked in the handshake: a wrong or missing one gets HTTP 401 and no connection;
* a message over :attr:`ServiceConfig.max_message_bytes`, one that is not JSON, one with an
  unknown field or a value of the wrong type, or one naming an unknown session gets an
  ``error`` reply naming the problem; nothing is applied and the connection stays;
* more than ``max_messages_per_s`` messages a second (beyond a burst of ``burst``), or more
  than ``max_pending`` unanswered at once, close the connection (code 1008, "flood"); the
  sessions it drove go on and can be picked up by a new connection (``resume``);
* a client that disconnects in the middle of a tick loses only the reply: the tick is applied
  and logged, and a repeat of it after reconnecting is answered from the session (``replayed``).

Sessions outlive connections: any connection may drive any session by its id. With
``resume`` on (the default), a starting service replays every log in ``log_dir`` that has no
close line (:func:`~hmars_rl.service.log.replay`), so its sessions continue at their last
logged tick.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import hmac
import json
import threading
import time
import urllib.parse
import uuid
from http import HTTPStatus
from pathlib import Path
from typing import Any, Optional

import pydantic
from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed

from hmars_rl.config import check, fld
from hmars_rl.envs.config import EnvConfig
from hmars_rl.guidance.config import GuidanceConfig
from hmars_rl.service.log import compact
from hmars_rl.service.protocol import CLIENT_ADAPTER, OpenMessage
from hmars_rl.service.session import Session
from hmars_rl.service.workers import ProcessWorkers, SessionStore, ThreadWorkers

#: WebSocket close code for a wrong token or a flood (RFC 6455: policy violation).
POLICY_VIOLATION = 1008


@dataclasses.dataclass
class ServiceConfig:
    """``hmars serve``: where it listens, how much it takes, where the logs go."""

    host: str = fld("127.0.0.1", "interface to listen on (loopback by default; 0.0.0.0 exposes it)")
    port: int = fld(8765, "TCP port (0: any free port, printed at start)")
    token: Optional[str] = fld(None, "shared secret a client must send (?token= or Authorization: Bearer); null: none")
    log_dir: str = fld("out/serve", "folder of the per-session logs (<session>.jsonl)")
    resume: bool = fld(True, "at start, resume every session whose log has no close line")
    workers: int = fld(2, "threads (or processes) that run openings and ticks, at most one per session at a time")
    max_sessions: int = fld(64, "open sessions at most; another open gets a 'busy' error")
    max_message_bytes: int = fld(1 << 20, "larger messages get a 'too_large' error (4x larger: the connection closes)")
    max_messages_per_s: float = fld(200.0, "sustained messages a second per connection before it is closed as a flood")
    burst: int = fld(400, "messages per connection allowed above the rate in a burst")
    max_pending: int = fld(32, "unanswered messages per connection before it is closed as a flood")
    fsync: bool = fld(False, "sync every log line to the disk (survives a power cut, not only a killed service)")
    processes: bool = fld(False, "run the sessions in `workers` processes (all cores) instead of threads (one core)")

    def validate(self) -> None:
        check(0 <= self.port <= 65535, f"port: must lie in [0, 65535], got {self.port}")
        check(self.token is None or len(self.token) >= 1, "token: must not be empty (leave it out for none)")
        for name in ("workers", "max_sessions", "max_message_bytes", "burst", "max_pending"):
            check(getattr(self, name) >= 1, f"{name}: must be >= 1, got {getattr(self, name)}")
        check(self.max_messages_per_s > 0, f"max_messages_per_s: must be > 0, got {self.max_messages_per_s}")


class RateLimit:
    """A token bucket: ``rate`` per second sustained, ``burst`` at once."""

    def __init__(self, rate: float, burst: int):
        self.rate, self.burst = rate, float(burst)
        self.tokens, self.stamp = float(burst), time.monotonic()

    def allow(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.stamp) * self.rate)
        self.stamp = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


def error_reply(code: str, message: str, *, request_id: Optional[str] = None, session: Optional[str] = None) -> dict:
    return {"type": "error", "id": request_id, "session": session, "code": code, "message": message}


def validation_text(exc: pydantic.ValidationError) -> str:
    """One line for the first problem pydantic found: where, and what."""
    err = exc.errors(include_url=False)[0]
    where = ".".join(str(x) for x in err["loc"] if not (isinstance(x, str) and x in _MESSAGE_TAGS)) or "message"
    if err["type"] == "extra_forbidden":
        return f"{where}: unknown field"
    if err["type"] == "union_tag_invalid":
        return f"type: unknown message type {err.get('input', {}).get('type')!r} (known: {', '.join(_MESSAGE_TAGS)})"
    if err["type"] == "union_tag_not_found":
        return f"type: missing (one of {', '.join(_MESSAGE_TAGS)})"
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return f"{where}: {err['msg']}{more}"


_MESSAGE_TAGS = ("open", "tick", "configure", "resume", "close")


class Service:
    """The service (module docstring): sessions, their logs and the workers that run them.

    :param config: where to listen and the limits.
    :param env_config: the simulator config sessions start from (sensors, mines, defusing).
    :param guidance: the guidance config the streams start from.
    """

    def __init__(self, config: ServiceConfig, env_config: EnvConfig, guidance: GuidanceConfig):
        config.validate()
        guidance.validate()
        self.config, self.env_config, self.guidance = config, env_config, guidance
        self.log_dir = Path(config.log_dir)
        # The offline analysis and the tests build sessions in this process alike.
        self.store = SessionStore(self.log_dir, config.fsync, env_config, guidance)
        self.workers = (ProcessWorkers(str(self.log_dir), config.fsync, env_config, guidance, config.workers)
                        if config.processes else ThreadWorkers(self.store, config.workers))
        self.locks: dict[str, asyncio.Lock] = {}  # one per open session: its messages in order
        self.resumed: dict[str, int] = {}  # session -> lines replayed at start
        self.resume_errors: dict[str, str] = {}
        self._opening: set[str] = set()

    def open_session(self, request: OpenMessage) -> Session:
        return self.store.open_session(request)

    async def resume_logs(self) -> None:
        """Replay every open session's log (service start); a log that fails is named and skipped."""
        paths = sorted(str(p) for p in self.log_dir.glob("*.jsonl")) if self.log_dir.is_dir() else []
        if paths:
            self.resumed, self.resume_errors = await self.workers.resume(paths)
            self.locks.update({sid: asyncio.Lock() for sid in self.resumed})

    async def dispatch(self, raw: Any) -> str:
        """The reply to one raw WebSocket message, as JSON text (never raises)."""
        reply = await self.reply(raw)
        return reply if isinstance(reply, str) else compact(reply)

    async def reply(self, raw: Any) -> str | dict:
        """The reply to one raw message: a session's text (serialised in its worker), or an error."""
        if isinstance(raw, bytes):
            try:
                raw = raw.decode("utf-8")
            except UnicodeDecodeError:
                return error_reply("malformed", "message: a binary frame that is not UTF-8 text")
        if len(raw) > self.config.max_message_bytes:
            return error_reply("too_large", f"message: {len(raw):,} bytes, the limit is {self.config.max_message_bytes:,}")
        try:
            payload = json.loads(raw)
        except json.JSONDecodeError as exc:
            return error_reply("malformed", f"message: not JSON ({exc.msg} at character {exc.pos})")
        if not isinstance(payload, dict):
            return error_reply("malformed", f"message: a JSON object is expected, got {type(payload).__name__}")
        rid = payload.get("id") if isinstance(payload.get("id"), str) else None
        sid = payload.get("session") if isinstance(payload.get("session"), str) else None
        try:
            msg = CLIENT_ADAPTER.validate_python(payload)
        except pydantic.ValidationError as exc:
            return error_reply("invalid", validation_text(exc), request_id=rid, session=sid)
        if msg.type == "open":
            outcome = await self.open(msg)
        elif msg.session not in self.locks:
            outcome = ("error", "unknown_session", f"session: no open session {msg.session!r}")
        else:
            async with self.locks[msg.session]:
                outcome = await self.workers.apply(msg.session, msg)
            if msg.type == "close" and outcome[0] == "ok":
                self.locks.pop(msg.session, None)
        if outcome[0] == "ok":
            return outcome[1]
        return error_reply(outcome[1], outcome[2], request_id=rid, session=sid)

    async def open(self, msg: OpenMessage):
        sid = msg.session or uuid.uuid4().hex[:12]
        if sid in self.locks or sid in self._opening or (self.log_dir / f"{sid}.jsonl").exists():
            return ("error", "session_exists", f"session: {sid!r} exists (resume it, or open another id)")
        if len(self.locks) + len(self._opening) >= self.config.max_sessions:
            return ("error", "busy", f"open: the service holds {self.config.max_sessions} sessions (max_sessions)")
        self._opening.add(sid)
        try:
            outcome = await self.workers.open(msg.model_copy(update={"session": sid}))
            if outcome[0] == "ok":
                self.locks[sid] = asyncio.Lock()
        finally:
            self._opening.discard(sid)
        return outcome

    # ------------------------------------------------------------------ connections

    def check_token(self, connection: ServerConnection, request) -> Any:
        """``process_request``: refuse the handshake (401) without the right token."""
        if self.config.token is None:
            return None
        query = urllib.parse.parse_qs(urllib.parse.urlsplit(request.path).query)
        given = (query.get("token") or [""])[0]
        auth = request.headers.get("Authorization", "")
        if auth.startswith("Bearer "):
            given = auth[len("Bearer "):]
        if hmac.compare_digest(given.encode(), self.config.token.encode()):
            return None
        return connection.respond(HTTPStatus.UNAUTHORIZED, "hmars serve: wrong or missing token\n")

    async def handler(self, ws: ServerConnection) -> None:
        limit = RateLimit(self.config.max_messages_per_s, self.config.burst)
        pending: set[asyncio.Task] = set()

        async def answer(raw: Any) -> None:
            reply = await self.dispatch(raw)
            with contextlib.suppress(ConnectionClosed):
                await ws.send(reply)

        try:
            async for raw in ws:
                if not limit.allow() or len(pending) >= self.config.max_pending:
                    why = (f"flood: more than {self.config.max_pending} unanswered messages"
                           if len(pending) >= self.config.max_pending
                           else f"flood: more than {self.config.max_messages_per_s:g} messages a second")
                    await ws.close(POLICY_VIOLATION, why)
                    break
                task = asyncio.create_task(answer(raw))
                pending.add(task)
                task.add_done_callback(pending.discard)
        except ConnectionClosed:
            pass
        # The session work of a dropped connection finishes (and is logged) all the same.
        if pending:
            await asyncio.gather(*pending, return_exceptions=True)

    @contextlib.asynccontextmanager
    async def running(self):
        """Listen while inside; yields the port (the real one when the config asks for port 0)."""
        if self.config.resume:
            await self.resume_logs()
        hard = 4 * self.config.max_message_bytes
        async with serve(self.handler, self.config.host, self.config.port, process_request=self.check_token,
                         max_size=hard, max_queue=self.config.max_pending, compression=None) as server:
            port = server.sockets[0].getsockname()[1] if server.sockets else self.config.port
            try:
                yield port
            finally:
                server.close()

    def shutdown(self) -> None:
        """Stop the workers and close the logs (the sessions stay resumable from their logs)."""
        self.workers.shutdown()
        self.store.close()
        self.locks.clear()


class ServiceThread:
    """A service on its own event loop in a background thread (tests, benchmarks, notebooks).

    ``with ServiceThread(service) as port:`` listens until the block ends; the stop is bounded
    (``stop_timeout_s``), so no server outlives the block.
    """

    def __init__(self, service: Service, start_timeout_s: float = 60.0, stop_timeout_s: float = 30.0):
        self.service, self.start_timeout_s, self.stop_timeout_s = service, start_timeout_s, stop_timeout_s
        self.port: Optional[int] = None
        self._loop: Optional[asyncio.AbstractEventLoop] = None
        self._stop: Optional[asyncio.Event] = None
        self._ready = threading.Event()
        self._error: Optional[BaseException] = None
        self._thread = threading.Thread(target=self._run, name="hmars-serve-loop", daemon=True)

    def _run(self) -> None:
        async def main() -> None:
            self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
            async with self.service.running() as port:
                self.port = port
                self._ready.set()
                await self._stop.wait()

        try:
            asyncio.run(main())
        except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
            self._error = exc
        finally:
            self._ready.set()

    def __enter__(self) -> int:
        self._thread.start()
        if not self._ready.wait(self.start_timeout_s):
            raise TimeoutError(f"the service did not start within {self.start_timeout_s} s")
        if self._error is not None or self.port is None:
            raise RuntimeError(f"the service did not start: {self._error!r}")
        return self.port

    def __exit__(self, *exc) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(self.stop_timeout_s)
        self.service.shutdown()
        if self._thread.is_alive():
            raise TimeoutError(f"the service did not stop within {self.stop_timeout_s} s")
