"""Command transport by name: a Unix socket next to the shared-memory block.

Queues made by ``multiprocessing`` belong to the process that spawned the loop: a restarted
front end cannot reach them. So the loop listens on a Unix socket whose path follows from
the shared state's name (in a directory only this user may enter); any front end connects
by that name. On the loop side a thread accepts connections and one thread per connection
blocks in ``recv`` (releasing the GIL) and queues what arrives; the loop drains that queue
between cycles without blocking and answers on the connection the command came from.
"""

from __future__ import annotations

import os
import queue
import tempfile
import threading
from multiprocessing.connection import Client, Connection, Listener
from pathlib import Path
from typing import Any

from server.control.commands import Ack, Command, Handler, Reject, Reply, check
from server.errors import CommandError, SharedStateError

__all__ = ["CommandClient", "CommandServer", "socket_path"]


def socket_path(name: str) -> Path:
    """Socket of the loop whose shared state is ``name``."""
    base = Path(tempfile.gettempdir()) / f"prs3-{os.getuid()}"
    base.mkdir(mode=0o700, exist_ok=True)
    return base / f"{name}.sock"


class CommandServer:
    """Loop side: accepts front ends, queues their commands, answers each one.

    ``drain(handler)`` has the semantics of :meth:`CommandChannel.drain`, so the loop works
    with either.
    """

    def __init__(self, name: str) -> None:
        self.path = socket_path(name)
        try:
            self.path.unlink()  # a crashed loop's socket; the shared block's create() guards the name
        except FileNotFoundError:
            pass
        self._listener = Listener(str(self.path), family="AF_UNIX")
        self._queue: queue.SimpleQueue[tuple[Any, Connection]] = queue.SimpleQueue()
        self._closed = False
        self._conns: list[Connection] = []
        threading.Thread(target=self._accept, name="prs3-accept", daemon=True).start()

    def _accept(self) -> None:
        while not self._closed:
            try:
                conn = self._listener.accept()
            except OSError:
                return
            self._conns.append(conn)
            threading.Thread(target=self._receive, args=(conn,), name="prs3-commands", daemon=True).start()

    def _receive(self, conn: Connection) -> None:
        while True:
            try:
                item = conn.recv()
            except (EOFError, OSError):
                break
            except Exception as exc:  # an unpicklable item: answer it, keep the connection
                self._queue.put((Reject(-1, "unknown", f"malformed command: {exc}"), conn))
                continue
            self._queue.put((item, conn))
        try:
            self._conns.remove(conn)
        except ValueError:
            pass

    def drain(self, handler: Handler, max_commands: int = 16, *, prevalidated: tuple[type, ...] = ()) -> int:
        """Hand each queued command to ``handler`` and answer it; returns how many were handled.

        Commands of the ``prevalidated`` types skip :func:`check`: the handler validates them
        itself with a more precise message (gains against the running law's bounds).
        """
        n = 0
        for _ in range(max_commands):
            try:
                item, conn = self._queue.get_nowait()
            except queue.Empty:
                break
            n += 1
            answer = item if isinstance(item, Reject) else (
                item if isinstance(item, prevalidated) and isinstance(item, Command) else check(item))
            if not isinstance(answer, Reject):
                answer = _answer(handler, answer)
            try:
                conn.send(answer)
            except (OSError, EOFError):  # the front end went away: nothing to answer
                pass
        return n

    def close(self) -> None:
        self._closed = True
        self._listener.close()
        for conn in list(self._conns):
            conn.close()
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass


def _answer(handler: Handler, command: Command) -> Reply:
    try:
        answer = handler(command)
    except CommandError as exc:
        answer = str(exc)
    except Exception as exc:  # a handler bug must not take the loop down; report it
        answer = f"internal error: {type(exc).__name__}: {exc}"
    if answer is None:
        return Ack(command.id, command.kind)
    if isinstance(answer, str):
        return Reject(command.id, command.kind, answer)
    return answer


class CommandClient:
    """Front-end side: send a command, wait for its answer (matched by id)."""

    def __init__(self, name: str, *, timeout: float = 5.0) -> None:
        path = socket_path(name)
        if not path.exists():
            raise SharedStateError(f"no command socket {path}: is the control loop {name!r} running?")
        self._conn = Client(str(path), family="AF_UNIX")
        self._lock = threading.Lock()
        self._ids = iter(range(1, 1 << 62))
        self._early: dict[int, Reply] = {}
        self.timeout = timeout

    def next_id(self) -> int:
        with self._lock:
            return next(self._ids)

    def request(self, command: Command, timeout: float | None = None) -> Reply:
        """Send and wait for the answer; a Reject with reason "timeout" if none comes."""
        wait = self.timeout if timeout is None else timeout
        with self._lock:
            self._conn.send(command)
            while True:
                if command.id in self._early:
                    return self._early.pop(command.id)
                if not self._conn.poll(wait):
                    return Reject(command.id, command.kind, f"timeout: no answer within {wait:g} s")
                reply = self._conn.recv()
                if reply.id == command.id:
                    return reply
                self._early[reply.id] = reply

    def close(self) -> None:
        self._conn.close()
