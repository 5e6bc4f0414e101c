"""The command socket by name: typed binary frames over a Unix socket, one selector thread.

The loop listens on a Unix socket whose path follows from the shared state's name
(:func:`socket_path`: a directory of the loop's user with mode 0700, checked; the socket
0600). Only peers of the loop's own user, or root, are admitted (``SO_PEERCRED``): root could
anyway write the shared memory or signal the loop, so refusing it protects nothing, while a
supervising service running as root may need to stop the robot. Frames are those of
:mod:`server.control.link.wire` (no pickle anywhere).

On the loop's side one thread (``prs3-commands``, :mod:`selectors`) accepts connections and
reads and writes every one of them, all non-blocking; what it does per frame is bounded (a
frame is at most :data:`~server.control.link.wire.MAX_COMMAND_FRAME` bytes):

- at most ``max_connections`` peers; one more gets a rejection frame and is closed;
- a connection's input buffer holds at most two frames; a frame longer than the cap (broken
  framing) closes the connection, with the reason logged;
- at most ``max_pending`` of a connection's commands wait for the loop: beyond that the
  thread stops reading it (the peer's own frames wait in its socket), so a client that
  pipelines cannot crowd out another, and the loop's queue stays bounded;
- a token bucket of ``rate`` commands/s per connection; beyond it a command is rejected
  ("rate limit ..."); a peer that keeps sending past the limit for a second is dropped;
- answers wait in a per-connection output buffer of ``max_output`` bytes: a peer that does
  not read them is dropped, never waited for;
- an :class:`~server.control.link.commands.EStop` is never queued behind other commands:
  the thread writes the shared block's e-stop word at once (the loop latches it at the
  start of its next period), even when the frame's fields are malformed, and acknowledges;
- a trajectory plan (``RunTrajectory.plan``) is copied and checked by a second thread
  (``prs3-plans``, :attr:`CommandServer.precheck`), chunk by chunk, before it is queued.

The loop's :meth:`CommandServer.drain` takes at most ``max_commands`` queued commands per
period and no new one past a time budget, never blocks, and hands the answers to the
selector thread, which encodes and writes them (the JSON of a status is made there too). The helper
threads may run under SCHED_FIFO one priority below the loop on its CPU
(:meth:`CommandServer.set_thread_policy`): then they only run while it sleeps and nothing
else can preempt them while they hold the GIL. Each numpy or decoding call they make is short,
and with the switch interval the loop process sets (0.2 ms), the loop never waits on the GIL
for longer than that.
"""

from __future__ import annotations

import collections
import logging
import os
import queue
import selectors
import socket
import stat
import struct
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from server.control.link import commands as cmd
from server.control.link.commands import Ack, Command, Handler, Reject, Reply, check
from server.control.link.wire import (
    COMMAND_CODEC,
    MAX_COMMAND_FRAME,
    REPLY_CODEC,
    frame_length,
)
from server.errors import CommandError, SharedStateError, WireError

__all__ = ["CommandClient", "CommandServer", "socket_path"]

log = logging.getLogger("prs3.link")

_UCRED = struct.Struct("3i")
_MAX_PATH = 107  # sun_path holds 108 bytes with the terminating NUL


def socket_path(name: str) -> Path:
    """Socket of the loop whose shared state is ``name``, in the user's private directory.

    The directory (``<tmp>/prs3-<uid>``) is created with mode 0700 if missing; an existing
    one must be a real directory owned by this user with no group or world access.

    Raises:
        SharedStateError: a bad name, or a directory of another owner or a wider mode.
    """
    if not isinstance(name, str) or not name or "/" in name or name in (".", "..") or "\x00" in name:
        raise SharedStateError(f"shared-state name must be a non-empty string without '/' or NUL, got {name!r}")
    uid = os.getuid()
    base = Path(tempfile.gettempdir()) / f"prs3-{uid}"
    try:
        base.mkdir(mode=0o700)
    except FileExistsError:
        pass
    st = os.lstat(base)
    mode = stat.S_IMODE(st.st_mode)
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != uid or mode & 0o077:
        kind = "directory" if stat.S_ISDIR(st.st_mode) else "not a directory"
        raise SharedStateError(f"socket directory {base} ({kind}, mode {mode:04o}, owner uid {st.st_uid}) must be a "
                               f"directory of uid {uid} with mode 0700: remove it or fix its owner and mode")
    path = base / f"{name}.sock"
    if len(os.fsencode(path)) > _MAX_PATH:
        raise SharedStateError(f"socket path {path} is longer than {_MAX_PATH} bytes: use a shorter name")
    return path


class _Conn:
    """One peer: its socket, buffers, rate bucket and commands waiting for the loop."""

    __slots__ = ("closed", "fd", "inbuf", "mask", "outbuf", "over", "peer", "pending", "sock", "stamp", "tokens")

    def __init__(self, sock: socket.socket, rate: float, peer: str) -> None:
        self.sock, self.fd, self.peer = sock, sock.fileno(), peer
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.pending = 0
        self.tokens = rate
        self.stamp = time.monotonic()
        self.over = 0
        self.closed = False
        self.mask = 0


class CommandServer:
    """Loop side: admits front ends, reads their frames, queues their commands, answers each.

    Args:
        name: the loop's shared-state name (the socket path follows from it).
        state: the shared block whose e-stop word an EStop writes at once (None: the EStop
            is queued in front of every other command instead).
        max_connections: peers served at once.
        rate: commands per second per connection (token bucket of one second).
        max_pending: a connection's commands waiting for the loop at most.
        max_output: bytes of unread answers per connection before it is dropped.

    Attributes:
        precheck: called on the plans thread with each command of a ``slow_types`` type
            before it is queued; returns the command to queue (possibly replaced) or a
            Reply to answer. An exception it raises is answered as a Reject.
        slow_types: command types handed to :attr:`precheck` (the rest is queued at once).
        dropped: connections dropped because their front end did not read its answers.
        refused: connections refused (cap, foreign user).

    Raises:
        SharedStateError: a loop already answers on the socket, or the directory is unsafe.
    """

    def __init__(self, name: str, *, state: Any = None, max_connections: int = 64, rate: float = 2000.0,
                 max_pending: int = 8, max_output: int = 1 << 18) -> None:
        self.precheck: Callable[[Any], Any] | None = None
        self.slow_types: tuple[type, ...] = (cmd.RunTrajectory,)
        self.state = state
        self.max_connections, self.rate, self.max_pending = int(max_connections), float(rate), int(max_pending)
        self.max_output = int(max_output)
        self.dropped = 0
        self.refused = 0
        self.path = socket_path(name)
        _clear_stale(self.path)
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._listener.bind(str(self.path))
        os.chmod(self.path, 0o600)
        self._listener.listen(128)
        self._listener.setblocking(False)
        self._inbox: collections.deque[tuple[_Conn, Command | Reject, bool]] = collections.deque()
        self._outbox: collections.deque[tuple[_Conn, Any, Any]] = collections.deque()
        self._plans: queue.Queue[tuple[_Conn, Command] | None] = queue.Queue(maxsize=2)
        self._wake_r, self._wake_w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._listener, selectors.EVENT_READ, "listen")
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._conns: dict[int, _Conn] = {}
        self._logged: dict[str, tuple[float, int]] = {}
        self._closed = False
        self._policy: tuple[int, set[int]] | None = None
        self._tids: set[int] = set()
        self._threads = [threading.Thread(target=self._serve, name="prs3-commands", daemon=True),
                         threading.Thread(target=self._check_plans, name="prs3-plans", daemon=True)]
        for t in self._threads:
            t.start()

    # -- threads -------------------------------------------------------------------------------
    def set_thread_policy(self, priority: int, cpus: set[int]) -> bool:
        """Run the command and plan threads under SCHED_FIFO ``priority`` on ``cpus`` (the loop's
        CPU, one priority below it): they then run only while it sleeps, and nothing preempts
        them while they hold the GIL. True when the OS granted it."""
        self._policy = (int(priority), set(cpus))
        granted = [_apply_policy(tid, *self._policy) for tid in list(self._tids)]  # every thread, no short cut
        return all(granted)

    def _enter(self) -> None:
        _name_os_thread(threading.current_thread().name)
        tid = threading.get_native_id()
        self._tids.add(tid)
        if self._policy is not None:
            _apply_policy(tid, *self._policy)

    def _serve(self) -> None:
        self._enter()
        while not self._closed:
            try:
                events = self._sel.select()
            except (OSError, ValueError):
                return
            for key, mask in events:
                if key.data == "listen":
                    self._accept()
                elif key.data == "wake":
                    _drain_pipe(self._wake_r)
                else:
                    conn: _Conn = key.data
                    if mask & selectors.EVENT_WRITE:
                        self._flush(conn)
                    if mask & selectors.EVENT_READ and not conn.closed:
                        self._read(conn)
            self._deliver()

    def _accept(self) -> None:
        for _ in range(64):
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("command socket: accept failed: %s", exc)
                return
            sock.setblocking(False)
            why = self._admit(sock)
            if why:
                self.refused += 1
                self._log("connection refused", why)
                try:
                    sock.send(REPLY_CODEC.encode(Reject(-1, "connection", why)))
                except OSError:
                    pass
                sock.close()
                continue
            conn = _Conn(sock, self.rate, "")
            self._conns[conn.fd] = conn
            conn.mask = selectors.EVENT_READ
            self._sel.register(sock, conn.mask, conn)

    def _admit(self, sock: socket.socket) -> str:
        try:
            pid, uid, _ = _UCRED.unpack(sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size))
        except OSError as exc:
            return f"peer credentials unavailable: {exc}"
        if uid not in (os.getuid(), 0):
            return f"peer pid {pid} runs as uid {uid}; only the loop's user (uid {os.getuid()}) or root may command it"
        if len(self._conns) >= self.max_connections:
            return f"too many connections: at most {self.max_connections} front ends at once"
        return ""

    def _read(self, conn: _Conn) -> None:
        room = 2 * (MAX_COMMAND_FRAME + 4) - len(conn.inbuf)
        if room > 0:
            try:
                data = conn.sock.recv(room)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._drop(conn, "")
                return
            if not data:
                self._drop(conn, "")
                return
            conn.inbuf += data
        self._frames(conn)

    def _frames(self, conn: _Conn) -> None:
        buf = conn.inbuf
        while not conn.closed and conn.pending < self.max_pending and len(buf) >= 4:
            try:
                n = frame_length(bytes(buf[:4]), MAX_COMMAND_FRAME)
            except WireError as exc:
                self._answer_now(conn, Reject(-1, "unknown", f"framing broken, connection closed: {exc}"))
                self._flush(conn)
                self._drop(conn, f"framing broken: {exc}")
                return
            if len(buf) < 4 + n:
                break
            frame = bytes(buf[4:4 + n])
            del buf[:4 + n]
            self._frame(conn, frame)
        self._update(conn)

    def _frame(self, conn: _Conn, frame: bytes) -> None:
        kind = COMMAND_CODEC.kind_of(frame)
        if kind is cmd.EStop:
            self._estop(conn, frame)
            return
        if not self._spend(conn):
            return
        try:
            command: Command = COMMAND_CODEC.decode(frame)
        except WireError as exc:
            self._answer_now(conn, Reject(exc.id, exc.kind, f"malformed command: {exc}"))
            return
        conn.pending += 1
        if isinstance(command, self.slow_types) and self.precheck is not None:
            try:
                self._plans.put_nowait((conn, command))
            except queue.Full:
                conn.pending -= 1
                self._answer_now(conn, Reject(command.id, command.kind,
                                              "busy: two trajectory or gain commands are being checked; send this one "
                                              "when one is answered"))
            return
        self._inbox.append((conn, command, True))

    def _estop(self, conn: _Conn, frame: bytes) -> None:
        """The e-stop word now, whatever the frame's fields say (without a shared block: the
        command first in the loop's queue)."""
        try:
            command: cmd.EStop | None = COMMAND_CODEC.decode(frame)
            cause: object = command.cause  # type: ignore[union-attr]
        except WireError as exc:
            command, cause = None, "operator"
            ident = exc.id
        else:
            ident = command.id  # type: ignore[union-attr]
        if self.state is not None:
            self.state.request_estop(cause)
            self._answer_now(conn, Ack(ident, "estop", "e-stop requested through the shared e-stop word"))
            return
        if command is None:
            command = cmd.EStop(id=ident)
        conn.pending += 1
        self._inbox.appendleft((conn, command, True))

    def _spend(self, conn: _Conn) -> bool:
        now = time.monotonic()
        conn.tokens = min(self.rate, conn.tokens + (now - conn.stamp) * self.rate)
        conn.stamp = now
        if conn.tokens >= 1.0:
            conn.tokens -= 1.0
            conn.over = 0
            return True
        conn.over += 1
        if conn.over > self.rate:
            self._drop(conn, f"kept sending past the rate limit of {self.rate:g} commands/s")
        else:
            self._answer_now(conn, Reject(-1, "unknown", f"rate limit: at most {self.rate:g} commands/s per "
                                                           "connection; command not read"))
        return False

    def _answer_now(self, conn: _Conn, reply: Reply) -> None:
        self._queue_out(conn, _encode_reply(reply))

    def _queue_out(self, conn: _Conn, data: bytes) -> None:
        if conn.closed:
            return
        if len(conn.outbuf) + len(data) > self.max_output:
            self.dropped += 1
            self._drop(conn, f"front end does not read its answers ({len(conn.outbuf)} bytes unread)")
            return
        conn.outbuf += data

    def _flush(self, conn: _Conn) -> None:
        if conn.closed or not conn.outbuf:
            return
        try:
            sent = conn.sock.send(conn.outbuf)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self._drop(conn, "")
            return
        del conn.outbuf[:sent]
        self._update(conn)

    def _update(self, conn: _Conn) -> None:
        if conn.closed:
            return
        mask = selectors.EVENT_WRITE if conn.outbuf else 0
        if conn.pending < self.max_pending and len(conn.inbuf) < 2 * (MAX_COMMAND_FRAME + 4):
            mask |= selectors.EVENT_READ
        if mask == conn.mask:
            return
        if conn.mask == 0:
            self._sel.register(conn.sock, mask, conn)
        elif mask == 0:  # nothing to write and enough waiting: leave it alone until answers come
            self._sel.unregister(conn.sock)
        else:
            self._sel.modify(conn.sock, mask, conn)
        conn.mask = mask

    def _deliver(self) -> None:
        """Answers from the loop and the plans thread into the output buffers; resume readers."""
        touched: dict[int, _Conn] = {}
        while self._outbox:
            conn, answer, _command = self._outbox.popleft()  # the command's memory is freed here, not in the loop
            conn.pending -= 1
            if not conn.closed:
                self._queue_out(conn, _encode_reply(answer))
                touched[conn.fd] = conn
        for conn in touched.values():
            self._flush(conn)
            if not conn.closed and conn.inbuf:
                self._frames(conn)  # frames held back while the connection had max_pending waiting

    def _drop(self, conn: _Conn, why: str) -> None:
        if conn.closed:
            return
        conn.closed = True
        if why:
            self._log("connection dropped", why)
        self._conns.pop(conn.fd, None)
        if conn.mask:
            try:
                self._sel.unregister(conn.sock)
            except (KeyError, ValueError):
                pass
            conn.mask = 0
        conn.sock.close()
        conn.inbuf.clear()
        conn.outbuf.clear()

    def _log(self, what: str, why: str) -> None:
        """Warn at most once a second per kind of event (a flood must not turn into a log flood)."""
        now = time.monotonic()
        last, count = self._logged.get(what, (-1e9, 0))
        if now - last >= 1.0:
            more = f" ({count} more since the last line)" if count else ""
            log.warning("command socket: %s: %s%s", what, why, more)
            self._logged[what] = (now, 0)
        else:
            self._logged[what] = (last, count + 1)

    def _check_plans(self) -> None:
        self._enter()
        while True:
            item = self._plans.get()
            if item is None or self._closed:
                return
            conn, command = item
            try:
                out = self.precheck(command) if self.precheck is not None else command
            except Exception as exc:  # answered, never raised into the loop
                out = Reject(command.id, command.kind, f"command check failed: {type(exc).__name__}: {exc}")
            if isinstance(out, Command):
                self._inbox.append((conn, out, True))
            else:
                self._outbox.append((conn, out, command))
                self._wake()
            del item, command, out

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"\x01")
        except (BlockingIOError, OSError):
            pass  # the pipe is full: the selector is woken already

    # -- the loop's side ------------------------------------------------------------------------
    def drain(self, handler: Handler, max_commands: int = 16, *, prevalidated: tuple[type, ...] = (),
              budget: float = 3e-4) -> int:
        """Hand queued commands to ``handler``; returns how many were handled.

        Never blocks, and bounded: at most ``max_commands``, and no new one once ``budget``
        [s] has been spent (at least one is handled per call). The answers go to the
        selector thread, which encodes (long strings truncated) and writes them. ``handler``
        returns an Ack/Reject, a rejection reason (str) or None (accepted); a
        :class:`CommandError` it raises becomes a Reject with its message, any other
        exception a Reject "internal error: ...". Commands of the ``prevalidated`` types skip
        :func:`check` (their handler validates them itself).
        """
        n = 0
        inbox, outbox = self._inbox, self._outbox
        if not inbox:
            return 0
        clock = time.perf_counter
        deadline = clock() + budget
        while n < max_commands and inbox:
            conn, item, answer_it = inbox.popleft()
            n += 1
            checked = item if isinstance(item, Reject) else (
                item if isinstance(item, prevalidated) else check(item))
            answer = checked if isinstance(checked, Reject) else _answer(handler, checked)
            if answer_it:
                outbox.append((conn, answer, item))
            if clock() > deadline:
                break
        self._wake()
        return n

    def close(self) -> None:
        """Stop the threads, close every connection and remove the socket file."""
        if self._closed:
            return
        self._closed = True
        self._wake()
        try:
            self._plans.put_nowait(None)
        except queue.Full:
            pass  # it sees _closed after the plan at hand
        for t in self._threads:
            t.join(timeout=1.0)
        for conn in list(self._conns.values()):
            self._drop(conn, "")
        self._sel.close()
        self._listener.close()
        os.close(self._wake_r)
        os.close(self._wake_w)
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass


def _clear_stale(path: Path) -> None:
    """Remove a crashed loop's socket; refuse if a live loop answers on it."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(st.st_mode):
        raise SharedStateError(f"{path} exists and is not a socket: remove it")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    probe.settimeout(0.5)
    try:
        probe.connect(str(path))
    except (ConnectionRefusedError, FileNotFoundError):
        path.unlink(missing_ok=True)
        return
    except OSError as exc:
        raise SharedStateError(f"command socket {path} cannot be probed ({exc}): is another loop starting?") from None
    finally:
        probe.close()
    raise SharedStateError(f"a control loop already answers on {path}: stop it first (one loop per name)")


def _drain_pipe(fd: int) -> None:
    try:
        while os.read(fd, 4096):
            pass
    except (BlockingIOError, OSError):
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


def _encode_reply(reply: Any) -> bytes:
    """The frame of an answer; one that cannot be encoded becomes a Reject saying so."""
    try:
        return REPLY_CODEC.encode(reply)
    except WireError as exc:
        ident = getattr(reply, "id", -1)
        ident = ident if isinstance(ident, int) and not isinstance(ident, bool) and abs(ident) < (1 << 63) else -1
        kind = getattr(reply, "kind", "unknown")
        return REPLY_CODEC.encode(Reject(ident, kind if isinstance(kind, str) else "unknown",
                                         f"internal error: the answer cannot be sent: {exc}"))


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
    """Front-end side: send a command, wait for its answer (matched by id), with a timeout.

    Args:
        name: the loop's shared-state name.
        timeout: default wait for an answer [s].

    Raises:
        SharedStateError: no socket (the loop is not running), or an unsafe socket directory.
    """

    def __init__(self, name: str, *, timeout: float = 5.0) -> None:
        self.path = socket_path(name)
        self.name = name
        if not self.path.exists():
            raise SharedStateError(f"no command socket {self.path}: is the control loop {name!r} running?")
        self.timeout = timeout
        self._lock = threading.Lock()
        self._ids = iter(range(1, 1 << 62))
        self._early: collections.OrderedDict[int, Reply] = collections.OrderedDict()
        self._buf = bytearray()
        self._sock: socket.socket | None = None
        self._connect()

    def _connect(self) -> None:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(self.timeout)
        deadline = time.monotonic() + self.timeout
        while True:
            try:
                sock.connect(str(self.path))
                break
            except BlockingIOError:  # the listen backlog is full (a connection flood): retry until the timeout
                if time.monotonic() > deadline:
                    sock.close()
                    raise SharedStateError(f"command socket {self.path}: no room in its backlog within "
                                           f"{self.timeout:g} s") from None
                time.sleep(1e-3)
            except OSError as exc:
                sock.close()
                raise SharedStateError(f"command socket {self.path}: {exc.strerror or exc}: is the control loop "
                                       f"{self.name!r} running?") from None
        self._sock, self._buf = sock, bytearray()

    def next_id(self) -> int:
        with self._lock:
            return next(self._ids)

    def request(self, command: Command, timeout: float | None = None) -> Reply:
        """Send ``command`` and wait for its answer.

        Returns a Reject "timeout: ..." if none comes within ``timeout`` [s], and a Reject
        "link: ..." if the loop closed the connection (the next request reconnects).

        Raises:
            WireError: the command cannot be encoded (a field beyond its range or cap).
        """
        wait = self.timeout if timeout is None else float(timeout)
        frame = COMMAND_CODEC.encode(command)
        with self._lock:
            if self._sock is None:
                self._connect()
            sock = self._sock
            assert sock is not None
            try:
                sock.settimeout(wait)
                sock.sendall(frame)
            except OSError as exc:
                self._hang_up()
                return Reject(command.id, command.kind, f"link: the command could not be sent ({exc})")
            deadline = time.monotonic() + wait
            while True:
                if command.id in self._early:
                    return self._early.pop(command.id)
                try:
                    reply = self._receive(deadline)
                except TimeoutError:
                    return Reject(command.id, command.kind, f"timeout: no answer within {wait:g} s")
                except (OSError, WireError) as exc:
                    self._hang_up()
                    return Reject(command.id, command.kind, f"link: connection lost before the answer ({exc})")
                if reply.id == command.id or reply.id == -1:
                    return reply
                self._early[reply.id] = reply
                while len(self._early) > 64:
                    self._early.popitem(last=False)

    def _receive(self, deadline: float) -> Reply:
        sock, buf = self._sock, self._buf
        assert sock is not None
        while True:
            if len(buf) >= 4:
                n = frame_length(bytes(buf[:4]), REPLY_CODEC.max_frame)
                if len(buf) >= 4 + n:
                    frame = bytes(buf[4:4 + n])
                    del buf[:4 + n]
                    reply = REPLY_CODEC.decode(frame)
                    return reply
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError
            sock.settimeout(left)
            try:
                data = sock.recv(1 << 16)
            except TimeoutError:
                raise TimeoutError from None
            if not data:
                raise ConnectionResetError("the control loop closed the connection")
            buf += data

    def _hang_up(self) -> None:
        if self._sock is not None:
            self._sock.close()
        self._sock = None

    def close(self) -> None:
        with self._lock:
            self._hang_up()

