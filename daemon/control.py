"""Control of a running daemon over a local Unix socket (owner-only; no network listener).

Protocol: one JSON object per line each way. Request ``{"cmd": "mark", "text": "..."}``, reply
``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``.
Commands: ``status``, ``tare``, ``reference``, ``mark``, ``start``, ``stop``, ``snapshot``.

The server answers clients concurrently, one thread per connection up to ``max_clients``
(further clients wait in the listen backlog), each with a deadline for its whole request and a
cap on its size, so an idle or slow client never holds up ``strainwatch ctl``. Requests reach the
handler one at a time, so the handler needs no locking of its own. Who may connect, and where the
socket may live: :mod:`daemon.control_access`.
"""
from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from daemon.config_checks import socket_path_problem
from daemon.control_access import (
    ControlError,
    check_socket_file,
    check_socket_folder,
    default_socket_path,
    ensure_socket_folder,
    fallback_socket_path,
    peer_credentials,
)
from daemon.control_messages import ControlCommand, ControlReply, ControlRequest, ControlRequestError

__all__ = ["COMMANDS", "MAX_REQUEST_BYTES", "ControlError", "ControlServer", "default_socket_path",
           "fallback_socket_path", "send_command"]

COMMANDS = tuple(c.value for c in ControlCommand)
#: A request is one short JSON line; a mark's text is a sentence, not a file.
MAX_REQUEST_BYTES = 64 * 1024
#: A status reply is a few kB; the cap keeps a confused peer from filling the client's memory.
MAX_REPLY_BYTES = 4 * 1024 * 1024


class _LineTooLong(ValueError):
    pass


def _read_line(conn: socket.socket, *, deadline: float, limit: int) -> bytes:
    """One newline-terminated line (without the newline) arriving before ``deadline``
    (``time.monotonic``); b"" if the peer closed first.

    Raises ``TimeoutError`` past the deadline, ``_LineTooLong`` past ``limit`` bytes.
    """
    buf = bytearray()
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError("deadline passed")
        conn.settimeout(remaining)
        chunk = conn.recv(min(65536, limit + 1 - len(buf)))
        if not chunk:  # the peer closed: what it sent is the line (b"" if nothing)
            return bytes(buf)
        buf += chunk
        end = buf.find(b"\n")
        if end >= 0:
            return bytes(buf[:end])
        if len(buf) > limit:
            raise _LineTooLong(f"more than {limit} bytes")


def _encode(message: dict) -> bytes:
    return json.dumps(message, default=str).encode() + b"\n"


class ControlServer:
    """Accepts control connections on ``path`` and answers each request with ``handler``.

    Parameters
    ----------
    path
        The socket. Its folder must be one only this user can write
        (:func:`daemon.control_access.check_socket_folder`); the private default folder is made.
    handler
        Called with each valid request (a :class:`ControlRequest`, one at a time), returns the
        :class:`ControlReply`.
    max_clients
        Connections served at once; more wait in the listen backlog until one ends.
    request_timeout_s
        A client has this long, from connecting, to send its whole request line.
    max_request_bytes
        Longer requests get an error reply and the connection is closed.
    backlog
        Connections the kernel queues before they are accepted; past it, clients are told
        EAGAIN and :func:`send_command` tries again until its timeout.
    """

    def __init__(self, path: Path, handler: Callable[[ControlRequest], ControlReply], *,
                 max_clients: int = 16, request_timeout_s: float = 5.0, max_request_bytes: int = MAX_REQUEST_BYTES,
                 backlog: int = socket.SOMAXCONN) -> None:
        self.path = Path(path)
        self.backlog = int(backlog)
        self.handler = handler
        self.request_timeout_s = float(request_timeout_s)
        self.max_request_bytes = int(max_request_bytes)
        self._slots = threading.BoundedSemaphore(max_clients)
        self._handler_lock = threading.Lock()
        self._stop = threading.Event()
        self._sock: socket.socket | None = None
        self._inode: int | None = None
        self._thread: threading.Thread | None = None
        self._clients: set[socket.socket] = set()
        self._clients_lock = threading.Lock()

    def start(self) -> None:
        """Bind and listen (owner-only), then serve in background threads.

        Raises
        ------
        ControlError
            The folder or an existing file at ``path`` is not the user's own, or another daemon
            is listening on ``path``.
        """
        ensure_socket_folder(self.path)
        if check_socket_file(self.path) is not None:
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
                probe.settimeout(0.5)
                try:
                    probe.connect(str(self.path))
                except OSError:
                    self.path.unlink()  # stale: left by a daemon that died
                else:
                    pid = peer_credentials(probe).pid
                    raise ControlError(f"another strainwatch daemon (pid {pid}) is listening on "
                                       f"{self.path}; stop it first or give this one another "
                                       "control socket")
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)  # owner-only from the first instant, not after a chmod
        try:
            sock.bind(str(self.path))
        except OSError as err:
            sock.close()
            # "AF_UNIX path too long" is an OSError without errno or strerror: say what to do
            why = socket_path_problem(self.path, chosen=False) or err.strerror or str(err)
            raise ControlError(f"cannot make the control socket {self.path}: {why}") from None
        finally:
            os.umask(old)
        os.chmod(self.path, 0o600)
        self._inode = os.lstat(self.path).st_ino
        sock.listen(self.backlog)
        sock.settimeout(0.25)
        self._sock = sock
        self._thread = threading.Thread(target=self._accept_loop, name="control", daemon=True)
        self._thread.start()

    def _accept_loop(self) -> None:
        assert self._sock is not None
        while not self._stop.is_set():
            if not self._slots.acquire(timeout=0.25):
                continue  # every slot busy: the client waits in the backlog
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                self._slots.release()
                continue
            except OSError:
                self._slots.release()
                return
            with self._clients_lock:
                self._clients.add(conn)
            threading.Thread(target=self._serve_client, args=(conn,), name="control-client",
                             daemon=True).start()

    def _serve_client(self, conn: socket.socket) -> None:
        try:
            with conn:
                deadline = time.monotonic() + self.request_timeout_s
                reply = self._answer(conn, deadline)
                if reply is not None:
                    conn.settimeout(max(0.5, deadline - time.monotonic()))
                    conn.sendall(_encode(reply.to_json()))
        except OSError:
            pass  # the client went away or stopped reading: nothing to answer
        finally:
            with self._clients_lock:
                self._clients.discard(conn)
            self._slots.release()

    def _answer(self, conn: socket.socket, deadline: float) -> ControlReply | None:
        peer = peer_credentials(conn)
        if peer.uid != os.getuid():
            return ControlReply.refused(f"refused: this daemon answers only its owner (uid "
                                        f"{os.getuid()}); you are uid {peer.uid}")
        try:
            line = _read_line(conn, deadline=deadline, limit=self.max_request_bytes)
        except _LineTooLong:
            return ControlReply.refused(f"request refused: longer than {self.max_request_bytes} "
                                        "bytes (a request is one short JSON line)")
        except TimeoutError:
            return ControlReply.refused(f"no complete request within {self.request_timeout_s:g} s")
        if not line:
            return None  # connected and closed (a probe): nothing to answer
        try:
            request = ControlRequest.from_json(json.loads(line))
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            return ControlReply.refused(f"the request is not JSON ({err}); send one JSON object "
                                        'per line, e.g. {"cmd": "status"}')
        except ControlRequestError as err:
            return ControlReply.refused(str(err))
        if self._stop.is_set():
            return ControlReply.refused("the daemon is stopping")
        try:
            with self._handler_lock:
                reply = self.handler(request)
        except (ValueError, KeyError, TypeError) as err:
            return ControlReply.refused(str(err))
        except Exception as err:  # a failing command must not kill the server
            return ControlReply.refused(f"{type(err).__name__}: {err}")
        if not isinstance(reply, ControlReply):
            return ControlReply.refused(f"internal error: the run answered {request.command.value} "
                                        f"with a {type(reply).__name__}, not a ControlReply")
        return reply

    def close(self) -> None:
        """Stop accepting, end open connections, remove the socket (if it is still ours)."""
        self._stop.set()
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
        if self._thread is not None:
            self._thread.join(timeout=2)
        with self._clients_lock:
            for conn in self._clients:
                with contextlib.suppress(OSError):
                    conn.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(FileNotFoundError):
            if self._inode is not None and os.lstat(self.path).st_ino == self._inode:
                self.path.unlink()


def _connect(path: Path, deadline: float) -> socket.socket:
    """A socket connected to ``path``; a full listen backlog (EAGAIN: the daemon is busy) is
    tried again, with a short backoff, until ``deadline``."""
    pause = 0.005
    while True:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(max(0.001, deadline - time.monotonic()))
        try:
            s.connect(str(path))
            return s
        except BlockingIOError:
            s.close()
            if time.monotonic() + pause > deadline:
                raise ControlError(f"the daemon at {path} accepted no connection before the "
                                   "timeout: it is busy with other clients; try again") from None
            time.sleep(pause)
            pause = min(0.1, pause * 2)
        except OSError as err:
            s.close()
            raise ControlError(f"cannot reach the daemon at {path}: {err} (a stale socket of a "
                               "daemon that died? it is removed when the next one starts)") from None


def send_command(request: ControlRequest | dict[str, Any], *, path: Path | None = None,
                 timeout: float = 10.0) -> dict:
    """Send one request to the running daemon and return its reply (the JSON object).

    ``request`` is a :class:`ControlRequest`, or the JSON object itself (sent as it is, so the
    daemon's checks of what it accepts can be tried from outside).

    Nothing is sent unless the socket's folder, the socket file and the process listening on it
    all belong to this user.

    Raises
    ------
    ControlError
        No daemon, a socket that is not this user's, no answer within ``timeout`` s, or a request
        longer than :data:`MAX_REQUEST_BYTES`.
    """
    path = default_socket_path() if path is None else Path(path)
    data = _encode(request.to_json() if isinstance(request, ControlRequest) else request)
    if len(data) > MAX_REQUEST_BYTES:
        raise ControlError(f"the request is {len(data)} bytes, more than the {MAX_REQUEST_BYTES} a "
                           "control request may be; shorten the mark's text")
    no_daemon = ControlError(f"no strainwatch daemon is running here (no control socket at {path}); "
                             "start one with `strainwatch run -c CONFIG` or give --socket")
    if not path.parent.exists():
        raise no_daemon
    check_socket_folder(path.parent)  # first: a squatted folder's content is not to be trusted
    if check_socket_file(path) is None:
        raise no_daemon
    deadline = time.monotonic() + timeout
    with _connect(path, deadline) as s:
        peer = peer_credentials(s)
        if peer.uid != os.getuid():
            raise ControlError(f"the process listening on {path} (pid {peer.pid}) runs as uid "
                               f"{peer.uid}, not as you (uid {os.getuid()}): it is not your daemon, "
                               "and nothing was sent to it")
        try:
            s.sendall(data)
            line = _read_line(s, deadline=deadline, limit=MAX_REPLY_BYTES)
        except TimeoutError:
            raise ControlError(f"the daemon at {path} did not answer within {timeout:g} s") from None
        except _LineTooLong:
            raise ControlError(f"the daemon's reply is longer than {MAX_REPLY_BYTES} bytes") from None
        except OSError as err:
            raise ControlError(f"the connection to the daemon at {path} broke: {err}") from None
    if not line:
        raise ControlError("the daemon closed the connection without answering")
    try:
        reply = json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise ControlError(f"the daemon's reply is not JSON: {line[:200]!r}") from None
    if not isinstance(reply, dict):
        raise ControlError(f"the daemon's reply is not a JSON object: {line[:200]!r}")
    return reply
