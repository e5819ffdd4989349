"""Control of a running daemon over a local Unix socket (owner-only; no network listener).

Protocol: one JSON object per line each way. Request ``{"cmd": "mark", "text": "..."}``, reply
``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``.
Commands: ``status``, ``tare``, ``reference``, ``mark``, ``start``, ``stop``, ``snapshot``.
"""
from __future__ import annotations

import contextlib
import json
import os
import socket
import stat
import threading
from pathlib import Path
from typing import Any, Callable

COMMANDS = ("status", "tare", "reference", "mark", "start", "stop", "snapshot")


class ControlError(RuntimeError):
    """The daemon could not be reached, or refused the command; the message says why."""


def default_socket_path() -> Path:
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and Path(runtime).is_dir():
        return Path(runtime) / "strainwatch.sock"
    return Path(f"/tmp/strainwatch-{os.getuid()}.sock")


class ControlServer:
    """Accepts control connections on ``path`` and answers each request with ``handler``."""

    def __init__(self, path: Path, handler: Callable[[dict], dict]) -> None:
        self.path = Path(path)
        self.handler = handler
        self._stop = threading.Event()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self.path.exists():
            if not stat.S_ISSOCK(self.path.stat().st_mode):
                raise ControlError(f"{self.path} exists and is not a socket; choose another path")
            with contextlib.suppress(OSError), socket.socket(socket.AF_UNIX) as probe:
                probe.settimeout(0.5)
                probe.connect(str(self.path))
                raise ControlError(f"another strainwatch daemon is running (socket {self.path}); "
                                   "stop it first or give this one another control socket")
            self.path.unlink()  # stale: left by a daemon that died
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)  # owner-only from the first instant, not after a chmod
        try:
            sock.bind(str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, 0o600)
        sock.listen(4)
        sock.settimeout(0.25)
        self._sock = sock
        self._thread = threading.Thread(target=self._serve, name="control", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        assert self._sock is not None
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with conn:
                conn.settimeout(5.0)
                try:
                    line = conn.makefile("rb").readline(65536)
                    try:
                        request = json.loads(line)
                        if not isinstance(request, dict) or request.get("cmd") not in COMMANDS:
                            raise ValueError(f"unknown command; use one of {', '.join(COMMANDS)}")
                        reply = self.handler(request)
                    except (ValueError, KeyError, TypeError) as err:
                        reply = {"ok": False, "error": str(err)}
                    except Exception as err:  # a failing command must not kill the server
                        reply = {"ok": False, "error": f"{type(err).__name__}: {err}"}
                    conn.sendall(json.dumps(reply, default=str).encode() + b"\n")
                except OSError:
                    continue

    def close(self) -> None:
        self._stop.set()
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
        if self._thread is not None:
            self._thread.join(timeout=2)
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()


def send_command(request: dict[str, Any], *, path: Path | None = None, timeout: float = 10.0) -> dict:
    """Send one request to the running daemon and return its reply."""
    path = default_socket_path() if path is None else Path(path)
    if not path.exists():
        raise ControlError(f"no strainwatch daemon is running here (no control socket at {path}); "
                           "start one with `strainwatch run -c CONFIG` or give --socket")
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        try:
            s.connect(str(path))
        except OSError as err:
            raise ControlError(f"cannot reach the daemon at {path}: {err} (a stale socket of a "
                               "daemon that died? it is removed when the next one starts)") from None
        s.sendall(json.dumps(request).encode() + b"\n")
        data = s.makefile("rb").readline()
    if not data:
        raise ControlError("the daemon closed the connection without answering")
    return json.loads(data)
