"""A session's log: every message in and every reply out, one JSON line each, appended and
flushed as it happens, so that a service or client that dies loses nothing.

``<log_dir>/<session>.jsonl``: the first line is the ``open`` (request with the session id the
service gave, reply), then one line per applied ``tick`` or ``configure``, and ``close`` last.
Refused messages change nothing and are not logged. The reply to a message is sent after its
line is written, so a line cut short by a crash is one whose reply nobody got: it is dropped,
and the client sends that tick again.

:func:`replay` rebuilds a session from its log by applying the logged requests again (the
simulator and the planners are deterministic for a seed) and checks that every reply comes out
as logged: a restarted service resumes each open session at its last logged tick this way.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

from hmars_rl.errors import HmarsError
from hmars_rl.service.protocol import CLIENT_ADAPTER


class ReplayError(HmarsError, RuntimeError):
    """A log that does not replay: unreadable, or a reply that comes out otherwise than logged."""


def canonical(payload: Any) -> str:
    """The JSON text a log line compares by (sorted keys, so dict order does not matter)."""
    return json.dumps(payload, sort_keys=True, separators=(",", ":"))


def compact(payload: Any) -> str:
    """The JSON text of a reply as the service sends it and logs it (no spaces)."""
    return json.dumps(payload, separators=(",", ":"))


class SessionLog:
    """Appends a session's lines to ``path`` (created; an existing log is continued).

    :param fsync: also ask the OS to put every line on the disk (survives a power cut, not only a
        killed process; costs a disk sync per tick).
    """

    def __init__(self, path: str | Path, fsync: bool = False):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fsync = fsync
        self._f = self.path.open("a", encoding="utf-8")

    def write(self, kind: str, request: Optional[dict], reply_text: str) -> None:
        """Append the line of ``request`` and its reply, given as the :func:`compact` text that
        is sent (serialised once: the reply with a heatmap is most of a tick's JSON work)."""
        self._f.write(f'{{"kind":{compact(kind)},"request":{compact(request)},"reply":{reply_text}}}\n')
        self._f.flush()
        if self.fsync:
            os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()


def read_log(path: str | Path) -> Iterator[dict]:
    """The complete lines of a log; a last line cut short by a crash is left out (see the module)."""
    try:
        lines = Path(path).read_text(encoding="utf-8").split("\n")
    except UnicodeDecodeError as exc:
        raise ReplayError(f"{path}: not a session log (byte {exc.object[exc.start]:#04x} at offset {exc.start} "
                          "is not UTF-8 text)") from None
    tail = lines.pop()  # "" after a complete last line
    for i, line in enumerate(lines):
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:
            raise ReplayError(f"{path}: line {i + 1} is not JSON") from None
        if not isinstance(entry, dict) or entry.get("kind") not in ("open", "tick", "configure", "close"):
            raise ReplayError(f"{path}: line {i + 1} is not a session log entry")
        yield entry
    if tail:
        try:
            json.loads(tail)
        except json.JSONDecodeError:
            return
        raise ReplayError(f"{path}: the last line has no newline but is complete JSON (written by another tool?)")


def replay(path: str | Path, open_session: Callable[[Any], Any], *, check: bool = True,
           on_step: Optional[Callable[[Any, dict], None]] = None) -> tuple[Any, int]:
    """The session of log ``path`` rebuilt, and the number of lines applied.

    :param open_session: builds a session from the validated ``open`` message (the service's
        :class:`~hmars_rl.service.session.Session` with its configs).
    :param check: raise ReplayError at the first reply that differs from the logged one.
    :param on_step: called with the session and each logged entry after it is applied.
    """
    session, n = None, 0
    for entry in read_log(path):
        kind, request = entry["kind"], entry["request"]
        where = f"{path}: line {n + 1} ({kind})"
        if session is None:
            if kind != "open":
                raise ReplayError(f"{where}: a log starts with its open line")
            session = open_session(CLIENT_ADAPTER.validate_python(request))
            reply = session.last_reply
        elif kind == "close":
            session.closed = True
            reply = entry["reply"]
        elif kind == "open":
            raise ReplayError(f"{where}: a second open line")
        else:
            msg = CLIENT_ADAPTER.validate_python(request)
            reply = session.tick(msg) if kind == "tick" else session.configure(msg)
        if check and canonical(reply) != canonical(entry["reply"]):
            raise ReplayError(f"{where}: the replayed reply differs from the logged one (another version of "
                              f"hmars_rl or another simulator config than the one that wrote the log?)")
        if on_step is not None:
            on_step(session, entry)
        n += 1
    if session is None:
        raise ReplayError(f"{path}: an empty log")
    return session, n
