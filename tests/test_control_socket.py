"""The control socket itself, on real Unix sockets: concurrent clients with deadlines, bounded
requests, and nobody but the owner on either end (a squatted folder or socket, a fake daemon of
another user, a client of another user)."""
from __future__ import annotations

import contextlib
import json
import os
import select
import shutil
import socket
import stat
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from daemon import control_access
from daemon.control import MAX_REQUEST_BYTES, ControlError, ControlServer, send_command
from daemon.control_access import default_socket_path, fallback_socket_path, private_socket_dir
from daemon.control_messages import ControlCommand, ControlReply, ControlRequest

OTHER_UID = 12345  # any uid that is not ours
needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="another user's files and processes "
                                "can only be made here as root (os.chown, os.setuid)")


class Recorder:
    """A handler that keeps every request it was given (the ground truth of what got through)."""

    def __init__(self) -> None:
        self.requests: list[ControlRequest] = []
        self._lock = threading.Lock()

    def __call__(self, request: ControlRequest) -> ControlReply:
        with self._lock:
            self.requests.append(request)
            return ControlReply(ok=True, text=request.text, status={"n": len(self.requests)})


@pytest.fixture
def server(tmp_path):
    rec = Recorder()
    srv = ControlServer(tmp_path / "ctl.sock", rec, request_timeout_s=2.0)
    srv.start()
    yield srv, rec
    srv.close()


def _raw_exchange(path: Path, data: bytes) -> dict:
    """Send raw bytes, then read the one-line reply (the send may be cut short by the server)."""
    with socket.socket(socket.AF_UNIX) as s:
        s.settimeout(30)
        s.connect(str(path))
        try:
            s.sendall(data)
        except BrokenPipeError:
            pass  # refused mid-request: the reply is already queued for us
        reply = s.makefile("rb").readline()
    return json.loads(reply)


def test_idle_clients_do_not_block_a_real_request(server):
    srv, rec = server
    idle = [socket.socket(socket.AF_UNIX) for _ in range(5)]
    try:
        for s in idle:
            s.connect(str(srv.path))
        reply = send_command({"cmd": "mark", "text": "with 5 idle clients"}, path=srv.path, timeout=30)
        assert reply == {"ok": True, "text": "with 5 idle clients", "status": {"n": 1}}
        # a client that sent half a line and stalled gets a deadline error, not a hang
        idle[0].sendall(b'{"cmd": "sta')
        idle[0].settimeout(30)
        assert "no complete request within 2 s" in json.loads(idle[0].makefile("rb").readline())["error"]
    finally:
        for s in idle:
            s.close()


@pytest.mark.parametrize("backlog", [4096, 4])
def test_200_concurrent_requests_are_all_answered(tmp_path, backlog):
    # with a backlog of 4 most connects find the queue full (EAGAIN) and are tried again
    rec = Recorder()
    srv = ControlServer(tmp_path / "ctl.sock", rec, backlog=backlog)
    srv.start()
    try:
        _answer_200(srv, rec)
    finally:
        srv.close()


def _answer_200(srv: ControlServer, rec: Recorder) -> None:
    texts = [f"mark {i}" for i in range(200)]
    with ThreadPoolExecutor(max_workers=200) as pool:
        replies = list(pool.map(lambda t: send_command({"cmd": "mark", "text": t}, path=srv.path,
                                                       timeout=60), texts))
    assert [r["text"] for r in replies] == texts
    assert sorted(r["status"]["n"] for r in replies) == list(range(1, 201))  # one at a time in the handler
    assert sorted(r.text for r in rec.requests) == sorted(texts)


def test_a_request_over_the_cap_and_malformed_json_get_error_replies(server):
    srv, rec = server
    reply = _raw_exchange(srv.path, b'{"cmd": "mark", "text": "' + b"x" * (2 * MAX_REQUEST_BYTES))
    assert reply["ok"] is False and f"longer than {MAX_REQUEST_BYTES} bytes" in reply["error"]
    reply = _raw_exchange(srv.path, b"{not json\n")
    assert reply["ok"] is False and "not JSON" in reply["error"]
    reply = _raw_exchange(srv.path, b'["status"]\n')
    assert reply["ok"] is False and "is a JSON object" in reply["error"] and "not list" in reply["error"]
    assert rec.requests == []  # none of them reached the handler
    with pytest.raises(ControlError, match="more than the 65536 a control request may be"):
        send_command({"cmd": "mark", "text": "x" * MAX_REQUEST_BYTES}, path=srv.path)
    assert send_command({"cmd": "status"}, path=srv.path)["ok"]  # the server still serves


@pytest.mark.parametrize("request_obj, why", [
    ({"cmd": "calibrate"}, "unknown command 'calibrate'; use one of status, tare"),
    ({"text": "no command"}, "unknown command None"),
    ({"cmd": "status", "text": "hello"}, "status does not take 'text' (it takes no options)"),
    ({"cmd": "tare", "forse": True}, "tare does not take 'forse' (it takes force)"),
    ({"cmd": "tare", "force": "yes"}, "tare: 'force' must be bool, not str"),
    ({"cmd": "mark", "text": 42}, "mark: 'text' must be str, not int"),
])
def test_a_request_is_checked_whole_before_the_run_sees_it(server, request_obj, why):
    """An unknown key or a wrong type is refused with the reason, not half understood (a
    misspelt ``force`` must not tare as if it were absent)."""
    srv, rec = server
    reply = send_command(request_obj, path=srv.path)
    assert reply["ok"] is False and why in reply["error"]
    assert rec.requests == []


def test_the_run_gets_the_request_as_a_type_and_its_reply_goes_back_as_json(server):
    srv, rec = server
    sent = [ControlRequest(ControlCommand.TARE, force=True), ControlRequest(ControlCommand.STATUS),
            ControlRequest(ControlCommand.MARK, text="first crack heard")]
    replies = [send_command(r, path=srv.path) for r in sent]
    assert rec.requests == sent
    assert [r.to_json() for r in sent] == [{"cmd": "tare", "force": True}, {"cmd": "status"},
                                           {"cmd": "mark", "text": "first crack heard"}]
    assert replies[2] == {"ok": True, "text": "first crack heard", "status": {"n": 3}}
    assert ControlReply(ok=True, files=("a.png", "a.json")).to_json() == {
        "ok": True, "files": ["a.png", "a.json"]}


def test_a_live_socket_is_not_taken_over_and_a_stale_one_is_replaced(server, tmp_path):
    srv, rec = server
    with pytest.raises(ControlError, match=rf"another strainwatch daemon \(pid {os.getpid()}\)"):
        ControlServer(srv.path, rec).start()
    stale = tmp_path / "stale.sock"
    with socket.socket(socket.AF_UNIX) as s:
        s.bind(str(stale))  # bound, never listened on, closed: what a dead daemon leaves
    second = ControlServer(stale, rec)
    second.start()
    try:
        assert send_command({"cmd": "status"}, path=stale)["ok"]
    finally:
        second.close()
    assert not stale.exists()


def test_a_socket_path_too_long_is_refused_with_the_limit(tmp_path):
    long = tmp_path / ("x" * 120 + ".sock")
    with pytest.raises(ControlError, match=r"bytes long; a Unix socket path can be at most \d+ bytes"):
        ControlServer(long, Recorder()).start()


def test_the_default_folder_is_made_owner_only(monkeypatch):
    # a short folder: the second daemon's socket (strainwatch-PID.sock) must fit AF_UNIX's 107
    # bytes, and pytest's tmp_path can be long (a worker's folder under xdist)
    short = Path(tempfile.mkdtemp(prefix="sw-", dir="/tmp"))
    monkeypatch.setattr(control_access, "TMP", short)
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    path = default_socket_path()
    assert path == short / f"strainwatch-{os.getuid()}" / "strainwatch.sock"
    with pytest.raises(ControlError, match="no strainwatch daemon is running"):
        send_command({"cmd": "status"})
    srv = ControlServer(path, Recorder())
    srv.start()
    try:
        assert stat.S_IMODE(os.lstat(path.parent).st_mode) == 0o700
        assert stat.S_IMODE(os.lstat(path).st_mode) == 0o600
        assert send_command({"cmd": "status"})["ok"]
        # a second daemon, refused the default socket, gets one of its own beside it
        with pytest.raises(ControlError, match="another strainwatch daemon"):
            ControlServer(path, Recorder()).start()
        second = ControlServer(fallback_socket_path(), Recorder())
        second.start()
        try:
            assert second.path == path.parent / f"strainwatch-{os.getpid()}.sock"
            assert send_command({"cmd": "status"}, path=second.path)["ok"]
        finally:
            second.close()
    finally:
        srv.close()
        assert not path.exists()
        shutil.rmtree(short)


def test_xdg_runtime_dir_is_used_only_when_it_is_owner_only(tmp_path, monkeypatch):
    monkeypatch.setattr(control_access, "TMP", tmp_path)
    runtime = tmp_path / "run-user"
    runtime.mkdir(mode=0o700)
    os.chmod(runtime, 0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    assert default_socket_path() == runtime / "strainwatch.sock"
    os.chmod(runtime, 0o755)
    assert default_socket_path() == private_socket_dir() / "strainwatch.sock"


def _refused_folder(folder: Path, match: str) -> None:
    """Neither the daemon nor the client uses a socket in ``folder``."""
    with pytest.raises(ControlError, match=match):
        ControlServer(folder / "strainwatch.sock", Recorder()).start()
    with pytest.raises(ControlError, match=match):
        send_command({"cmd": "status"}, path=folder / "strainwatch.sock")


def test_a_private_folder_with_the_wrong_mode_or_a_symlink_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(control_access, "TMP", tmp_path)
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    folder = private_socket_dir()
    folder.mkdir()
    os.chmod(folder, 0o755)
    _refused_folder(folder, "has mode 0755, not 0700")
    folder.rmdir()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir(mode=0o700)
    folder.symlink_to(elsewhere)
    _refused_folder(folder, "is a symlink")
    assert list(elsewhere.iterdir()) == []
    chosen = tmp_path / "shared"
    chosen.mkdir()
    os.chmod(chosen, 0o777)
    _refused_folder(chosen, r"is writable by others \(mode 0777\)")


@needs_root
def test_a_folder_squatted_by_another_user_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(control_access, "TMP", tmp_path)
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    folder = private_socket_dir()
    folder.mkdir(mode=0o700)
    os.chown(folder, OTHER_UID, OTHER_UID)
    _refused_folder(folder, f"belongs to uid {OTHER_UID}, not to you")


@needs_root
def test_a_socket_file_of_another_user_gets_nothing_sent(server):
    srv, rec = server
    os.chown(srv.path, OTHER_UID, OTHER_UID)
    with pytest.raises(ControlError, match=f"belongs to uid {OTHER_UID}.*nothing is sent"):
        send_command({"cmd": "mark", "text": "secret"}, path=srv.path)
    assert rec.requests == []


@pytest.fixture
def shared_tmp():
    """A folder another user can reach (pytest's tmp_path is under a folder only we can enter)."""
    folder = Path(tempfile.mkdtemp(prefix="strainwatch-test-", dir="/tmp"))
    os.chmod(folder, 0o755)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


def _as_other_user(body, *pipes: tuple[int, int]) -> int:
    """Fork; the child drops to OTHER_UID, runs ``body()`` and exits (0 when it returned).
    The parent closes the write ends of ``pipes`` so that its reads end when the child does."""
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        code = 1
        try:
            os.setgid(OTHER_UID)
            os.setuid(OTHER_UID)
            body()
            code = 0
        except BaseException as err:  # said on stderr: the parent sees only the exit code
            os.write(2, f"as uid {OTHER_UID}: {type(err).__name__}: {err}\n".encode())
        finally:
            os._exit(code)
    for _, w in pipes:
        os.close(w)
    return pid


def _read(fd: int) -> bytes:
    """What the child wrote to the pipe ``fd``, up to its exit (30 s at most)."""
    ready, _, _ = select.select([fd], [], [], 30)
    return os.read(fd, 65536) if ready else b""


@needs_root
def test_a_fake_daemon_of_another_user_is_not_talked_to(shared_tmp):
    folder = shared_tmp / "ours"
    folder.mkdir()
    os.chmod(folder, 0o777)  # only while the squatter binds; ours again below
    path = folder / "strainwatch.sock"
    (ready_r, ready_w), (got_r, got_w) = ready, got = os.pipe(), os.pipe()

    def fake_daemon():
        with socket.socket(socket.AF_UNIX) as s:
            s.bind(str(path))
            s.listen(1)
            os.write(ready_w, b"r")
            conn, _ = s.accept()
            conn.settimeout(30)
            data = conn.recv(65536)  # b"" when the client hung up without sending
            os.write(got_w, data or b"-")
            with contextlib.suppress(OSError):  # the fake status nobody will read
                conn.sendall(b'{"ok": true, "status": {"frames_captured": 999}}\n')

    pid = _as_other_user(fake_daemon, ready, got)
    try:
        assert _read(ready_r) == b"r"
        os.chmod(folder, 0o755)
        os.chown(path, os.getuid(), os.getgid())  # even with the socket file looking like ours
        with pytest.raises(ControlError, match=f"runs as uid {OTHER_UID}.*nothing was sent"):
            send_command({"cmd": "mark", "text": "secret"}, path=path)
        assert _read(got_r) == b"-"
    finally:
        _, code = os.waitpid(pid, 0)
    assert code == 0


@needs_root
def test_the_daemon_answers_no_other_user(shared_tmp):
    rec = Recorder()
    srv = ControlServer(shared_tmp / "ctl.sock", rec)
    srv.start()
    # widen the socket's permissions after the start so another user's connect reaches it at all
    os.chmod(srv.path, 0o666)
    reply_r, reply_w = pipe = os.pipe()

    def client():
        with socket.socket(socket.AF_UNIX) as s:
            s.settimeout(30)
            s.connect(str(srv.path))
            try:
                s.sendall(b'{"cmd": "mark", "text": "intruder"}\n')
            except BrokenPipeError:
                pass  # refused before the request was read: the reply is already queued for us
            os.write(reply_w, s.makefile("rb").readline())

    try:
        pid = _as_other_user(client, pipe)
        reply = json.loads(_read(reply_r) or b"{}")
        _, code = os.waitpid(pid, 0)
    finally:
        srv.close()
    assert code == 0
    assert reply["ok"] is False and f"you are uid {OTHER_UID}" in reply["error"]
    assert rec.requests == []
