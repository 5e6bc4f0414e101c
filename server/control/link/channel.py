"""Command transport by name: a Unix socket next to the shared-memory block.

Queues made by ``multiprocessing`` belong to the process that spawned the loop: a restarted
front end cannot reach them. So the loop listens on a Unix socket whose path follows from
the shared state's name (in a directory only this user may enter); any front end connects
by that name. On the loop side a thread accepts connections and one thread per connection
blocks in ``recv`` (releasing the GIL) and queues what arrives; the loop drains that queue
between cycles without blocking and answers on the connection the command came from.

Answering never blocks either: a front end that sends commands but does not read the
answers fills its socket's buffer (a few hundred answers), after which a plain ``send``
would wait for it, and so would the loop. The loop only sends when the socket has room
(poll, zero timeout); otherwise it drops that front end's connection (it can reconnect).

Work on a command that takes longer than a period is done by the receiving thread, not the
loop: the loop's ``precheck`` (checking every sample of a planned trajectory) runs there
before the command is queued; the receiving threads run below the loop's priority, on its
CPU, only while it sleeps (:meth:`CommandServer.set_thread_policy`). Never more than tens of
ms of it: real-time threads together may use 95% of a CPU per second
(``sched_rt_runtime_us``); beyond that the kernel stops them all, the loop too, for the rest
of the second.
"""

from __future__ import annotations

import os
import queue
import select
import socket
import tempfile
import threading
from multiprocessing.connection import Client, Connection, Listener
from pathlib import Path
from collections.abc import Callable
from typing import Any

from server.control.link.commands import Ack, Command, Handler, Reject, Reply, check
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

    Attributes:
        precheck: called by the receiving thread on each command before it is queued; returns
            the command to queue (possibly replaced) or a Reject to answer. An exception it
            raises is answered as a Reject with its message.
    """

    def __init__(self, name: str) -> None:
        self.precheck: Callable[[Any], Any] | None = None
        self.path = socket_path(name)
        try:
            self.path.unlink()  # a crashed loop's socket; the shared block's create() guards the name
        except FileNotFoundError:
            pass
        self._listener = Listener(str(self.path), family="AF_UNIX")
        self._queue: queue.SimpleQueue[tuple[Any, Connection]] = queue.SimpleQueue()
        self._closed = False
        self._conns: list[Connection] = []
        self.dropped = 0
        """Connections dropped because their front end did not read its answers."""
        self._policy: tuple[int, set[int]] | None = None
        self._tids: set[int] = set()
        threading.Thread(target=self._accept, name="prs3-accept", daemon=True).start()

    def set_thread_policy(self, priority: int, cpus: set[int]) -> bool:
        """Run the accept and receiving threads (now and later ones) under SCHED_FIFO ``priority``
        on ``cpus``: the loop's CPU, one priority below it. They hold the GIL while they unpickle
        a command (~0.5 ms for a 10 s trajectory); as ordinary threads on the front end's CPU a
        busy front end could preempt them mid-way, and the loop would wait for the GIL that long.
        At a real-time priority below the loop's they only run while it sleeps and nothing else
        can interrupt them. True when the OS granted it."""
        self._policy = (int(priority), set(cpus))
        return all([_apply_policy(tid, *self._policy) for tid in list(self._tids)])

    def _enter(self) -> None:
        _name_os_thread(threading.current_thread().name)
        tid = threading.get_native_id()
        self._tids.add(tid)
        if self._policy is not None:
            _apply_policy(tid, *self._policy)

    def _accept(self) -> None:
        self._enter()
        while not self._closed:
            try:
                conn = self._listener.accept()
            except OSError:
                return
            self._conns.append(conn)
            threading.Thread(target=self._receive, args=(conn,), name="prs3-commands", daemon=True).start()

    def _receive(self, conn: Connection) -> None:
        self._enter()
        try:
            self._receive_until_closed(conn)
        finally:
            self._tids.discard(threading.get_native_id())

    def _receive_until_closed(self, conn: Connection) -> None:
        while True:
            try:
                item = conn.recv()
            except (EOFError, OSError):
                break
            except Exception as exc:  # an unpicklable item: answer it, keep the connection
                self._queue.put((Reject(-1, "unknown", f"malformed command: {exc}"), conn))
                continue
            precheck = self.precheck
            if precheck is not None:
                try:
                    item = precheck(item)
                except Exception as exc:  # noqa: BLE001 - answered, never raised into the loop
                    item = Reject(getattr(item, "id", -1) if isinstance(getattr(item, "id", -1), int) else -1,
                                  str(getattr(item, "kind", "unknown")), f"command check failed: {exc}")
            self._queue.put((item, conn))
        try:
            self._conns.remove(conn)
        except ValueError:
            pass
        conn.close()  # the front end left (or was dropped): release the descriptor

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
                if _has_room(conn):
                    conn.send(answer)
                else:
                    self.dropped += 1
                    _hang_up(conn)
            except (OSError, EOFError, ValueError):  # the front end went away: nothing to answer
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


def _name_os_thread(name: str) -> None:
    """Give the OS thread the Python thread's name (``top -H``, /proc/<pid>/task/<tid>/comm)."""
    try:
        import ctypes

        ctypes.CDLL(None).prctl(15, name.encode()[:15], 0, 0, 0)  # PR_SET_NAME
    except (OSError, AttributeError):
        pass


def _apply_policy(tid: int, priority: int, cpus: set[int]) -> bool:
    try:
        os.sched_setaffinity(tid, cpus)
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (OSError, AttributeError, ValueError):
        return False


def _has_room(conn: Connection) -> bool:
    """The socket takes an answer now without blocking (a Unix socket polls writable while at
    least three quarters of its send buffer are free, far more than an answer needs)."""
    poller = select.poll()
    poller.register(conn.fileno(), select.POLLOUT)
    return bool(poller.poll(0))


def _hang_up(conn: Connection) -> None:
    """Shut the connection down both ways: its receiving thread wakes with EOF and closes it."""
    with socket.socket(fileno=os.dup(conn.fileno())) as sock:
        sock.shutdown(socket.SHUT_RDWR)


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
