"""Set up one run from a config: devices, the Rerun sink, signal handling; then run it."""
from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from datetime import datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Literal

import rerun as rr
import yaml

from daemon.children import end_child, start_child, stop_signals_interrupt, wait_until_interrupted
from daemon.config import ConfigError, RunConfig, load_config
from daemon.control import ControlError, ControlServer, default_socket_path, fallback_socket_path
from daemon.events import EventKind
from daemon.kernel_cache import preparing_text
from daemon.live_view import blueprint
from daemon.mcap_log import run_files
from daemon.measurement import prepare_kernels
from daemon.pipeline import Run, RunSummary, summary_text
from daemon.rrd_footer import add_footer
from daemon.run_lock import run_folder_locked
from drivers.base import DeviceError
from drivers.registry import camera_model_overrides, open_camera, open_load_source

Sink = Literal["viewer", "file", "serve"]


def software_version() -> str:
    try:
        return version("strainwatch")
    except PackageNotFoundError:
        return "unknown (not installed)"


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def new_output_dir(base: Path | None = None) -> Path:
    base = Path.cwd() if base is None else base
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    out = base / f"strainwatch-run-{stamp}"
    n = 1
    while out.exists():
        n += 1
        out = base / f"strainwatch-run-{stamp}-{n}"
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rerun_executable() -> str | None:
    """The native Rerun binary of the installed rerun-sdk, else ``rerun`` on PATH. The ``rerun``
    script is a Python wrapper that runs the binary as its own child: a kill of the wrapper
    would leave the binary running."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        native = Path(spec.origin).parent / "rerun"
        if os.access(native, os.X_OK):
            return str(native)
    return shutil.which("rerun", path=str(Path(sys.executable).parent) + os.pathsep
                        + os.environ.get("PATH", ""))


@dataclass
class ServedViewer:
    process: subprocess.Popen
    grpc_url: str
    web_url: str


def serve_web_viewer(*, grpc_port: int | None = None, web_port: int | None = None) -> ServedViewer:
    """Start Rerun's gRPC server + web viewer bound to 127.0.0.1 only (the SDK helper binds all
    interfaces), as a child process of ours. Call it from the main thread (or one that outlives
    the viewer): the kernel ends the child when the thread that started it ends."""
    exe = rerun_executable()
    if exe is None:
        raise RuntimeError("the Rerun viewer executable `rerun` was not found next to this Python "
                           "or on PATH; reinstall rerun-sdk in this environment")
    grpc_port = grpc_port or _free_port()
    web_port = web_port or _free_port()
    # a child that ends with us, even when we are killed with -9 (daemon/children.py)
    proc = start_child([exe, "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port),
                        "--web-viewer-port", str(web_port)],
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    grpc_url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", grpc_port), 0.2):
            break
        if proc.poll() is not None:
            raise RuntimeError(f"the Rerun web viewer exited at start (code {proc.returncode})")
        time.sleep(0.1)
    return ServedViewer(proc, grpc_url, f"http://127.0.0.1:{web_port}/?url={grpc_url}")


#: The Rerun SDK's batches are cut at this size. Its default (2 MiB) grew bench/view_memory.py's
#: memory faster (15-25 MB per 1000 frames, against 2.6 MB at 256 KiB), at the same CPU and .rrd
#: size. Most of the daemon's growth was the .rrd footer's chunk index, though (see
#: open_recording): without it a 7-minute soak grew +115 MB/h, against +430..+710 MB/h with it.
VIEW_FLUSH_NUM_BYTES = 256 * 1024
#: How long a logged item may wait in a batch: the SDK's own defaults, 0.2 s into a file and
#: 8 ms to a viewer (live).
VIEW_FLUSH_TICK_S = {"file": 0.2, "viewer": 0.008, "serve": 0.008}


def open_recording(sink: Sink, rrd_path: Path | None, *, application_id: str = "strainwatch",
                   with_specimen: bool = True):
    """A Rerun recording stream with its sink set up; returns (stream, served viewer or None)."""
    batching = rr.ChunkBatcherConfig(flush_num_bytes=VIEW_FLUSH_NUM_BYTES,
                                     flush_tick=VIEW_FLUSH_TICK_S.get(sink, 0.2))
    rec = rr.RecordingStream(application_id, batcher_config=batching)
    served = None
    bp = blueprint(with_specimen=with_specimen)
    if sink == "file":
        # No footer while it is written: the SDK would hold its index in memory all run
        # (daemon/rrd_footer.py); it is added when the file is closed (finish_recording).
        rec.save(rrd_path, default_blueprint=bp, write_footer=False)
    elif sink == "viewer":
        os.environ["PATH"] = str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", "")
        rec.spawn(default_blueprint=bp)
    elif sink == "serve":
        served = serve_web_viewer()
        rec.connect_grpc(served.grpc_url, default_blueprint=bp)
    else:
        raise ValueError(f"unknown sink {sink!r}")
    return rec, served


def _apply_reload(run: Run, config_path: Path | None) -> None:
    if config_path is None:
        run.event(EventKind.CONFIG, "daemon", "SIGHUP ignored: this run has no config file to reload")
        return
    try:
        new = load_config(config_path)
    except ConfigError as err:
        print(f"strainwatch: reload refused: {err}", file=sys.stderr, flush=True)
        run.event(EventKind.CONFIG, "daemon", f"reload refused: {err}")
        return
    applied, refused = run.reload(new)
    print(f"strainwatch: config reloaded: applied {applied or 'nothing'}"
          + (f"; refused {refused}" if refused else ""), file=sys.stderr, flush=True)


class _Refused(Exception):
    """A set-up step that refuses the run: its message is printed and the run exits with 2."""


@dataclass
class _Devices:
    camera: object
    load: object | None
    rig: object | None  # the simulated rig, when the config simulates one


def _check_control_socket(config: RunConfig, control_socket: Path | None) -> None:
    """Refuse a control socket path that cannot work, before anything opens or is written."""
    if not config.control.enabled:
        return
    from daemon.config_checks import socket_path_problem

    chosen = control_socket or config.control.socket
    problem = socket_path_problem(chosen or default_socket_path(), chosen=chosen is not None)
    if problem is not None:
        raise _Refused(f"control socket: {problem} (give --socket PATH)")


def _load_calibration(config: RunConfig, config_path: Path | None):
    """The plane mapping of the config's calibration file (a relative path is beside the config)
    and its metadata for the log; ``(None, None)`` without one."""
    if not config.calibration:
        return None, None
    from daemon.calibration_file import CalibrationFileError, load_plane_mapping

    cal_path = Path(config.calibration)
    if not cal_path.is_absolute() and config_path is not None:
        cal_path = config_path.parent / cal_path
    try:
        mapping = load_plane_mapping(cal_path)
    except CalibrationFileError as err:
        raise _Refused(str(err)) from None
    return mapping, {"path": str(cal_path.resolve()), "id": mapping.calibration_id,
                     "yaml": cal_path.read_text(encoding="utf-8")}


def _prepare_kernels(config: RunConfig) -> None:
    """Compile the DIC kernels before the clock starts, saying so (the first run takes a while)."""
    if config.tracking.extensometer is not None or config.tracking.grid is not None:
        print(f"strainwatch: {preparing_text()}", flush=True)
        print(f"strainwatch: kernels ready in {prepare_kernels(config.tracking):.1f} s", flush=True)


def _open_devices(config: RunConfig) -> _Devices:
    """Build the camera, the load source and (for a simulated test) the rig they share."""
    try:
        rig = None
        if config.uses_simulation:
            from drivers.simulated.rig import SimulatedRig

            overrides = {**config.simulation.model, **camera_model_overrides(config.camera.url)}
            rig = SimulatedRig.start(seed=config.simulation.seed, speed=config.simulation.speed,
                                     hold_s=config.simulation.hold_s,
                                     pacing=config.simulation.pacing, overrides=overrides)
        camera = open_camera(config.camera.url, rig=rig)
        load = None
        if config.load.url:
            load = open_load_source(config.load.url, baudrate=config.load.baudrate,
                                    profile=config.load.profile, rig=rig,
                                    rate_hz=config.load.rate_hz,
                                    garbage_rate=config.load.garbage_rate,
                                    unplug_after_s=config.load.unplug_after_s,
                                    unplug_for_s=config.load.unplug_for_s,
                                    paced=config.load.paced,
                                    give_up_after_s=config.load.give_up_after_s,
                                    capacity_n=config.load.capacity_n)
    except (DeviceError, ValueError) as err:  # a device URL or model field the config got wrong
        raise _Refused(str(err)) from None
    return _Devices(camera, load, rig)


def _run_metadata(config: RunConfig, config_text: str | None, devices: _Devices,
                  calibration_meta: dict | None) -> dict:
    """What the MCAP log records about this run: software, config, devices, rig, calibration."""
    camera, load, rig = devices.camera, devices.load, devices.rig
    metadata = {
        "strainwatch.run": {
            "software_version": software_version(),
            "started": datetime.now().astimezone().isoformat(),
            "config_yaml": config_text or yaml.safe_dump(config.model_dump(mode="json")),
        },
        "strainwatch.devices": {
            "camera": json.dumps(camera.describe(), default=str),
            "load": json.dumps(load.describe(), default=str) if load else "none",
        },
    }
    if rig is not None:
        metadata["strainwatch.simulation"] = {"rig": json.dumps(rig.describe())}
    if calibration_meta is not None:
        metadata["strainwatch.calibration"] = calibration_meta
    return metadata


def _start_control_server(config: RunConfig, control_socket: Path | None, run: Run,
                          stack: contextlib.ExitStack) -> None:
    """Serve ``strainwatch ctl`` for this run (closed with ``stack``), when the config enables it."""
    if not config.control.enabled:
        return
    chosen = control_socket or (Path(config.control.socket) if config.control.socket else None)
    sock = chosen or default_socket_path()
    server = ControlServer(sock, run.control)
    try:
        server.start()
    except ControlError:
        if chosen is not None:
            raise
        # another daemon holds the default socket: this one gets its own beside it
        sock = fallback_socket_path()
        server = ControlServer(sock, run.control)
        server.start()
    stack.callback(server.close)
    print(f"control: strainwatch ctl --socket {sock} status|tare|mark ...", flush=True)


def _run_with_signals(run: Run, config_path: Path | None, signalled: list[int]) -> RunSummary:
    """Run to the end with SIGINT/SIGTERM stopping it (noted in ``signalled``) and SIGHUP
    reloading the config; the previous handlers are put back afterwards."""

    def _stop(signum, _frame):
        signalled.append(signum)
        run.stop(f"signal {signal.Signals(signum).name}")

    def _reload(_signum, _frame):
        # In a thread: the signal handler must not block the main loop on file I/O.
        threading.Thread(target=_apply_reload, args=(run, config_path), daemon=True).start()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    old[signal.SIGHUP] = signal.signal(signal.SIGHUP, _reload)
    try:
        return run.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def finish_recording(rrd_path: Path | None) -> None:
    """Give a closed .rrd its footer (daemon/rrd_footer.py); say so where it cannot be."""
    if rrd_path is None:
        return
    why = add_footer(rrd_path, rerun_executable())
    if why is not None:
        print(f"strainwatch: {rrd_path} keeps no footer ({why}); viewers read it as it is, "
              "only random access into it is slower", file=sys.stderr, flush=True)


def _close_view(rec, served: ServedViewer | None, rrd_path: Path, *, keep_serving: bool) -> None:
    """Flush and close the live view's stream; a served web viewer serves on until Ctrl+C
    when ``keep_serving``, then ends."""
    if rec is not None:
        try:
            rec.flush(timeout_sec=30)
        except RuntimeError as err:  # its file could not be written (a full disk)
            print(f"strainwatch: the live view's recording {rrd_path} is incomplete ({err}): "
                  "it holds the view up to where it could be written", file=sys.stderr,
                  flush=True)
        rec.disconnect()
        finish_recording(rrd_path)
    if served is not None and keep_serving:
        print(f"the web viewer keeps serving at {served.web_url}; press Ctrl+C to quit", flush=True)
        wait_until_interrupted(served.process)
    if served is not None:
        end_child(served.process)


def _print_summary(summary: RunSummary, out_dir: Path, sink: Sink, rrd_path: Path) -> None:
    """The run's summary with its files and sizes, and how to view and replay them."""
    segments = run_files(out_dir) if any(out_dir.glob("run*.mcap")) else []
    files = {"MCAP log": segments[0]} if len(segments) == 1 else {
        f"MCAP segment {i}": p for i, p in enumerate(segments)}
    if sink == "file":
        files["Rerun recording"] = rrd_path
    print(summary_text(summary, {k: f"{v} ({v.stat().st_size / 1e6:.1f} MB)" for k, v in files.items()
                                 if v.exists()}), flush=True)
    replay_arg = segments[0] if len(segments) == 1 else out_dir
    if sink == "file":
        print(f"view it with:  rerun {rrd_path}", flush=True)
    print(f"replay the log: strainwatch replay {replay_arg}", flush=True)


@run_folder_locked  # one daemon per run folder: a second one is refused before it opens anything
@stop_signals_interrupt  # SIGTERM during set-up runs the same clean-up as Ctrl+C
def execute(config: RunConfig, *, out_dir: Path, sink: Sink, max_frames: int | None = None,
            config_path: Path | None = None, control_socket: Path | None = None,
            rrd_path: Path | None = None) -> int:
    """Run a test to the end (or until stopped); print where the files are. Returns an exit code."""
    try:
        _check_control_socket(config, control_socket)  # before anything opens or is written
        config_text = config_path.read_text(encoding="utf-8") if config_path else None
        mapping, calibration_meta = _load_calibration(config, config_path)
        _prepare_kernels(config)
        t_start = time.monotonic()
        devices = _open_devices(config)
    except _Refused as err:
        print(f"strainwatch: {err}", file=sys.stderr)
        return 2
    rrd_path = out_dir / "run.rrd" if rrd_path is None else Path(rrd_path)
    summary: RunSummary | None = None
    rec = served = None
    signalled: list[int] = []  # a run stopped by SIGINT/SIGTERM does not linger serving
    try:
        with contextlib.ExitStack() as stack:
            stack.enter_context(devices.camera)
            if devices.load is not None:
                stack.enter_context(devices.load)
            # the output folder and the viewer (or .rrd) only once the devices are there
            out_dir.mkdir(parents=True, exist_ok=True)
            rec, served = open_recording(sink, rrd_path,
                                         with_specimen=config.specimen is not None)
            if served is not None:
                print(f"Rerun web viewer: open {served.web_url}", flush=True)
            run = Run(config, camera=devices.camera, load_source=devices.load, out_dir=out_dir,
                      rec=rec, max_frames=max_frames,
                      metadata=_run_metadata(config, config_text, devices, calibration_meta),
                      t_start=t_start, mapping=mapping, machine=devices.rig,
                      view_file=rrd_path if sink == "file" else None)
            run.recorder.add_metadata("strainwatch.timeline", {"run_start_host_time": repr(run.t_start)})
            _start_control_server(config, control_socket, run, stack)
            summary = _run_with_signals(run, config_path, signalled)
    except (DeviceError, ControlError) as err:
        print(f"strainwatch: {err}", file=sys.stderr)
        return 2
    finally:
        _close_view(rec, served, rrd_path, keep_serving=summary is not None and not signalled)
    _print_summary(summary, out_dir, sink, rrd_path)
    return 1 if summary.failures() else 0
