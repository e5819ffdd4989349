"""The simulated UTM: a separate process that streams load and crosshead lines over a real pty.

Run as ``python -m drivers.simulated.utm --fd N --model-json '{...}' --clock-fds R,W --epoch E``
with ``N`` the master side of a pseudo-terminal: it writes ``t=12.3456 F=1234.567N X=1.23456mm`` +
CRLF lines (the ``strainwatch-sim`` line profile) at ``--rate`` Hz of wall time. ``t`` is the
controller's own clock: seconds since ``E`` (host CLOCK_MONOTONIC), as a real controller counts
from power-on -- not test time, which stands still while the machine holds. Each line carries the
model's load and crosshead at the test time of its sampling instant, which the simulator asks the
rig's :class:`~drivers.simulated.clock.MachineClock` in the parent for over a pipe pair (``R``
for its requests, ``W`` for the answers): the machine may hold before it is started and, in
lock-step, at every frame, and only the parent knows when. An answer is final for any instant
already past, so the UTM and the camera describe the same test at the same instant. When the
machine comes to a hold between two ticks, the controller also sends a line for that instant (a
real controller reports the position reached). ``--t0 T --speed S`` instead gives the simulator a
linear clock of its own (test time 0 at host time ``T``; the printed clock counts from ``T``).

Ptys do not pace bytes, so the simulator does: a line of L bytes occupies the wire for
``10 L / baud`` s (8N1), and is written when its last byte would have arrived. If the wire is still
busy at the next tick, that tick is skipped, as a real controller streaming faster than its baud
rate allows would. If nobody reads the port and the pty buffer fills, lines are dropped (counted),
as bytes are lost on a real serial line.

It prints ``ready`` on stdout once it has started (importing the model takes about a second),
streams from its epoch until the test time passes the end of the test (fracture plus
``after_fracture_s``), lingers briefly so the reader drains the last lines, prints a one-line JSON
report on stdout, and exits 0. It exits early when its parent dies or the pty goes away.

:class:`SimulatedUTM` is the :class:`~drivers.base.LoadSource` that runs this process behind
``os.openpty()`` and reads the slave side with :class:`~drivers.serial_load.SerialLoadSource`, so
the daemon reads it through pyserial exactly as it would read a real port.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import sys
import threading
import time
from typing import Any

from drivers.base import DeviceConfigError
from drivers.simulated.pty_source import PtySimulatedSource

__all__ = ["SimulatedUTM", "format_line", "main"]

# the parent as early as possible: the heavy imports below may outlast a parent that dies fast
_PARENT_AT_START = os.getppid()

BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit
BANNER_LINES = (b"StrainWatch simulated UTM controller, firmware 1.0\r\n", b"Load cell 50 kN ready\r\n")


def format_line(model: Any, device_time: float, test_time: float) -> bytes:
    """The line the simulated UTM sends for a sample at controller time ``device_time`` (printed
    to 0.1 ms) of the test at ``test_time``."""
    load = model.load_n(test_time)
    cross = model.crosshead_mm(test_time)
    return f"t={device_time:.4f} F={float(load):.3f}N X={float(cross):.5f}mm\r\n".encode("ascii")


class _LinearClock:
    """``--t0 --speed``: a test clock of the simulator's own."""

    def __init__(self, t0: float, speed: float) -> None:
        self.epoch, self.speed = t0, speed

    def query(self, h0: float, h1: float) -> tuple[float, list[tuple[float, float]]]:
        return (h1 - self.epoch) * self.speed, []


class _RigClock:
    """``--clock-fds R,W``: the rig's machine clock in the parent, asked over a pipe pair."""

    def __init__(self, request_fd: int, answer_fd: int, epoch: float) -> None:
        self.epoch = epoch
        self._out = os.fdopen(request_fd, "w", buffering=1)
        self._in = os.fdopen(answer_fd, "r")

    def query(self, h0: float, h1: float) -> tuple[float, list[tuple[float, float]]]:
        """Test time at host time ``h1`` and the holds that began in ``(h0, h1]``."""
        self._out.write(f"{h0!r} {h1!r}\n")
        answer = self._in.readline().split()
        if not answer:
            raise OSError("the rig's clock went away (parent closed the pipe)")
        values = [float(x) for x in answer]
        return values[0], list(zip(values[1::2], values[2::2]))


def serve_clock(clock: Any, request_fd: int, answer_fd: int) -> None:
    """Answer a simulator's clock queries (the parent side of :class:`_RigClock`) until it hangs
    up; closes both descriptors. Runs in a thread of the process that owns ``clock``."""
    with os.fdopen(request_fd, "r") as requests, os.fdopen(answer_fd, "w", buffering=1) as answers:
        try:
            for line in requests:
                h0, h1 = (float(x) for x in line.split())
                holds = clock.holds_between(h0, h1)
                answers.write(" ".join(repr(float(v)) for v in
                                       (clock.test_time(h1), *(x for hold in holds for x in hold)))
                              + "\n")
        except (OSError, ValueError):  # the simulator died mid-line: it is being replaced
            pass


_NOISE = [b for b in range(256) if b not in (0x0A, 0x0D)]
_VISIBLE = [b for b in _NOISE if not bytes([b]).isspace()]


def _garbage_line(rng: random.Random) -> bytes:
    # noise bytes, never CR or LF and never all blank, so every one counts as one garbage line
    body = [rng.choice(_NOISE) for _ in range(rng.randint(2, 40))]
    body.insert(rng.randint(0, len(body)), rng.choice(_VISIBLE))
    return bytes(body) + b"\r\n"


class _Wire:
    """Write lines to the pty master paced at the baud rate; drop what does not fit."""

    def __init__(self, fd: int, baud: int) -> None:
        self.fd = fd
        self.byte_time = BITS_PER_BYTE / baud
        self.free_at = time.monotonic()
        self._written_at = -float("inf")
        self.dropped_lines = 0
        os.set_blocking(fd, False)

    def send(self, data: bytes, *, not_before: float) -> bool:
        """Send ``data`` as if transmitted from ``not_before``; returns False if it was dropped."""
        start = max(not_before, self.free_at)
        wire = len(data) * self.byte_time
        end = start + wire
        self.free_at = end  # the controller's schedule (ticks it has no room for are skipped)
        # and the bytes never leave faster than the baud rate, however late this process runs:
        # a UART cannot send a line in less than its wire time after the one before
        _sleep_until(max(end, self._written_at + wire))
        try:
            written = os.write(self.fd, data)
        except BlockingIOError:
            self.dropped_lines += 1
            return False
        finally:
            self._written_at = time.monotonic()
        if written < len(data):  # buffer filled mid-line: the rest is lost, as on a real line
            self.dropped_lines += 1
            return False
        return True


def _sleep_until(t: float) -> None:
    while True:
        remaining = t - time.monotonic()
        if remaining <= 0:
            return
        time.sleep(remaining)


def run_simulator(args: argparse.Namespace) -> dict[str, Any]:
    """Stream the test; returns the report printed at exit."""
    from drivers.simulated.tensile import TensileTestModel

    model = TensileTestModel(**json.loads(args.model_json))
    if args.clock_fds is not None:
        request_fd, answer_fd = (int(x) for x in args.clock_fds.split(","))
        clock: Any = _RigClock(request_fd, answer_fd, args.epoch)
    else:
        clock = _LinearClock(args.t0, args.speed)
    rng = random.Random(args.seed)
    wire = _Wire(args.fd, args.baud)
    parent = args.parent_pid if args.parent_pid is not None else _PARENT_AT_START
    report: dict[str, Any] = {
        "lines": 0, "garbage_lines": 0, "partial_lines": 0, "banner_lines": 0, "overload_lines": 0,
        "skipped_ticks": 0, "dropped_lines": 0, "first_t": None, "last_t": None,
        "end": "test-finished",
    }
    print("ready", flush=True)  # imports done: SimulatedUTM.open(wait_ready=True) returns now
    if args.partial_first_line:
        # the port was opened in the middle of a line: only its tail arrives
        line = format_line(model, 0.0, 0.0)
        wire.send(line[len(line) // 2:], not_before=time.monotonic())
        report["partial_lines"] = 1
    if args.banner:
        for line in BANNER_LINES:
            wire.send(line, not_before=time.monotonic())
            report["banner_lines"] += 1
    period = 1.0 / args.rate
    start = max(time.monotonic(), clock.epoch)
    unplug_at = None if args.unplug_after is None else time.monotonic() + args.unplug_after
    tick = 0
    last = start - period  # the sampling instant of the previous tick

    def send_sample(device_time: float, t: float, sampled: float) -> None:
        if args.overload_n is not None and abs(model.load_n(t)) > args.overload_n:
            # past the load cell's range the controller says overload, beside the reading
            if wire.send(b"OVERLOAD " + format_line(model, device_time, t), not_before=sampled):
                report["overload_lines"] += 1
                report["last_t"] = device_time
        elif wire.send(format_line(model, device_time, t), not_before=sampled):
            report["lines"] += 1
            report["last_t"] = device_time
            if report["first_t"] is None:
                report["first_t"] = device_time
    try:
        while True:
            if unplug_at is not None and time.monotonic() >= unplug_at:
                # the cable is pulled: the port vanishes mid-stream, no goodbye, no linger
                report["end"] = "unplugged"
                return report
            due = start + tick * period
            # wait in short slices so a dead parent is noticed even during a long lead-in
            while due - time.monotonic() > 0.2 and os.getppid() == parent:
                time.sleep(0.2)
            _sleep_until(due)
            if os.getppid() != parent:
                report["end"] = "parent-died"
                break
            # The controller samples on its own crystal: at the tick, however late the OS woke
            # us. The instant is the printed one (0.1 ms), so a reader that maps the printed
            # clock back to host time gets exactly the sampled test time.
            device_time = round(due - clock.epoch, 4)
            sampled = clock.epoch + device_time
            t, holds = clock.query(last, sampled)
            last = sampled
            for hold_at, hold_t in holds:  # the machine stopped since the last tick: say where
                # printed rounded up: the instant on the wire is one of the hold's. A hold within
                # the last 0.1 ms before this tick prints as the tick's own instant: the tick says
                # it (two lines with one time would be a controller's clock going backwards).
                hold_time = math.ceil((hold_at - clock.epoch) * 1e4) / 1e4
                after_last = report["last_t"] is None or hold_time > report["last_t"]
                if hold_t <= model.end_s and after_last and hold_time < device_time:
                    send_sample(hold_time, hold_t, sampled)
            if t > model.end_s:
                break
            if tick > 0 and args.garbage_rate > 0 and rng.random() < args.garbage_rate:
                if wire.send(_garbage_line(rng), not_before=sampled):
                    report["garbage_lines"] += 1
            send_sample(device_time, t, sampled)
            # skip ticks the wire had no room for, and ticks already past: a simulator starved of
            # CPU (or kept waiting by the rig's clock) must not send a backlog of old samples, which
            # no real controller does (its tty buffer would overflow first) and which makes every
            # sample arrive late by the backlog, for as long as it lasts
            next_tick = tick + 1
            while start + next_tick * period < max(wire.free_at, time.monotonic() - period):
                next_tick += 1
                report["skipped_ticks"] += 1
            tick = next_tick
    except OSError as exc:  # EIO: the pty went away
        report["end"] = f"pty-closed: {exc}"
    report["dropped_lines"] = wire.dropped_lines
    time.sleep(args.linger)  # let the reader drain the pty before the hang-up
    return report


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m drivers.simulated.utm",
        description="Simulated UTM: stream load/crosshead lines to a pty master fd.",
    )
    p.add_argument("--fd", type=int, required=True, help="pty master file descriptor to write to")
    p.add_argument("--model-json", required=True, help="TensileTestModel.to_dict() as JSON")
    p.add_argument("--clock-fds", default=None, metavar="R,W",
                   help="pipe descriptors to ask the rig's machine clock (requests, answers)")
    p.add_argument("--epoch", type=float, default=None,
                   help="with --clock-fds: host time the controller's clock counts from")
    p.add_argument("--t0", type=float, default=None,
                   help="without --clock-fds: time.monotonic() at test time 0 (a linear clock)")
    p.add_argument("--speed", type=float, default=1.0, help="with --t0: test seconds per wall second")
    p.add_argument("--rate", type=float, default=50.0, help="lines per wall second")
    p.add_argument("--baud", type=int, default=115200, help="line speed that paces the bytes")
    p.add_argument("--garbage-rate", type=float, default=0.0,
                   help="probability of a garbage line before each good line")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault knobs")
    p.add_argument("--banner", action="store_true", help="send a boot banner first")
    p.add_argument("--partial-first-line", action="store_true",
                   help="send the tail of a line first, as if the port opened mid-line")
    p.add_argument("--overload-n", type=float, default=None,
                   help="send OVERLOAD instead of the reading while |load| exceeds this, N")
    p.add_argument("--parent-pid", type=int, default=None,
                   help="exit when this process is no longer our parent (default: the parent "
                        "at start-up)")
    p.add_argument("--unplug-after", type=float, default=None,
                   help="fault knob: vanish after this many wall seconds, as a pulled cable does")
    p.add_argument("--linger", type=float, default=0.3,
                   help="wall seconds to stay after the last line before exiting")
    return p


def main(argv: list[str] | None = None) -> int:
    # A Ctrl+C at the terminal reaches the whole process group; the daemon stops its simulator
    # itself once it has read every line, so the simulator does not die of the keystroke first.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    args = _parser().parse_args(argv)
    if args.rate <= 0 or args.baud <= 0 or not 0.0 <= args.garbage_rate <= 1.0:
        print("rate and baud must be > 0, garbage-rate within [0, 1]", file=sys.stderr)
        return 2
    if (args.clock_fds is None) == (args.t0 is None) or (args.clock_fds and args.epoch is None):
        print("give either --clock-fds R,W with --epoch, or --t0 (and --speed)", file=sys.stderr)
        return 2
    report = run_simulator(args)
    print(json.dumps(report), flush=True)
    return 3 if report["end"] == "unplugged" else 0


class SimulatedUTM(PtySimulatedSource):
    """A simulated UTM on a real pseudo-terminal, read with pyserial.

    Parameters
    ----------
    model : TensileTestModel
        The test whose load and crosshead are streamed.
    clock : MachineClock or TestClock
        The rig's test clock (shared with the simulated camera); the simulator process asks it
        for the test time of every sample over a pipe pair, answered by a thread here.
    rate_hz : float
        Lines per wall second.
    baudrate : int
        Line speed the simulator paces its bytes at.
    garbage_rate : float
        Probability of a garbage line before each good line.
    partial_first_line : bool
        Start with the tail of a line, as a port opened mid-line does.
    banner : bool
        Send a two-line boot banner first.
    seed : int
        Seed of the fault knobs.
    overload_n : float or None
        Load cell range: while |load| exceeds it the simulator sends ``OVERLOAD`` lines (with
        the reading: ``OVERLOAD t=... F=...N X=...mm``).
    unplug_after_s, unplug_for_s : float or None
        Fault knob, one-shot: the simulator vanishes after ``unplug_after_s``, and the port
        cannot be opened again for ``unplug_for_s`` more (default: at once).
    queue_size : int
        Samples held for the consumer.
    start_timeout_s : float
        With ``wait_ready``, how long ``open`` waits for the simulator process to start.
    wait_ready : bool
        Make ``open`` block until the simulator has started (it imports the model: about 1 s) and
        raise DeviceError there if it cannot start. Without it, ``open`` returns at once and a
        simulator that fails to start shows as DeviceDisconnected at ``read``. With a linear
        ``TestClock``, give it a lead longer than the start-up for the stream to begin at t = 0.
    """

    name = "simulated UTM"
    finished_end = "test-finished"

    def __init__(
        self,
        model: Any,
        clock: Any,
        *,
        rate_hz: float = 50.0,
        baudrate: int = 115200,
        garbage_rate: float = 0.0,
        partial_first_line: bool = True,
        banner: bool = False,
        seed: int = 0,
        queue_size: int = 10000,
        start_timeout_s: float = 30.0,
        wait_ready: bool = False,
        overload_n: float | None = None,
        unplug_after_s: float | None = None,
        unplug_for_s: float | None = None,
    ) -> None:
        if rate_hz <= 0:
            raise DeviceConfigError(f"rate_hz must be > 0 lines per second, got {rate_hz}")
        if baudrate <= 0:
            raise DeviceConfigError(f"baudrate must be > 0, got {baudrate}")
        if not 0.0 <= garbage_rate <= 1.0:
            raise DeviceConfigError(f"garbage_rate is a probability in [0, 1], got {garbage_rate}")
        super().__init__(baudrate=baudrate, profile="strainwatch-sim", queue_size=queue_size,
                         start_timeout_s=start_timeout_s, wait_ready=wait_ready,
                         unplug_after_s=unplug_after_s, unplug_for_s=unplug_for_s)
        self.model = model
        self.clock = clock
        self.rate_hz = float(rate_hz)
        self.garbage_rate = float(garbage_rate)
        self.partial_first_line = partial_first_line
        self.banner = banner
        self.seed = int(seed)
        self.overload_n = None if overload_n is None else float(overload_n)
        self._clock_fds: tuple[int, int] | None = None  # the parent's ends: requests, answers
        self._child_clock_fds: tuple[int, int] = (-1, -1)
        self._clock_server: threading.Thread | None = None

    def _child_fds(self) -> tuple[int, ...]:
        request_r, request_w = os.pipe()
        answer_r, answer_w = os.pipe()
        self._clock_fds = (request_r, answer_w)
        self._child_clock_fds = (request_w, answer_r)
        return self._child_clock_fds

    def _process_started(self) -> None:
        request_r, answer_w = self._clock_fds
        self._clock_fds = None  # the server owns them now and closes them at the hang-up
        self._clock_server = threading.Thread(target=serve_clock, args=(self.clock, request_r, answer_w),
                                              name="simulated UTM clock", daemon=True)
        self._clock_server.start()

    def _process_stopped(self) -> None:
        if self._clock_fds is not None:  # never started: nobody else will close them
            for fd in self._clock_fds:
                os.close(fd)
            self._clock_fds = None
        if self._clock_server is not None:
            self._clock_server.join(timeout=2.0)  # the simulator is gone: its pipe is at EOF
            self._clock_server = None

    def _command(self, master: int) -> list[str]:
        cmd = [
            sys.executable, "-m", "drivers.simulated.utm",
            "--fd", str(master),
            "--model-json", json.dumps(self.model.to_dict()),
            "--clock-fds", ",".join(str(fd) for fd in self._child_clock_fds),
            "--epoch", repr(float(self.clock.epoch)),
            "--rate", repr(self.rate_hz),
            "--baud", str(self.baudrate),
            "--garbage-rate", repr(self.garbage_rate),
            "--seed", str(self.seed),
            "--parent-pid", str(os.getpid()),
        ]
        if self.banner:
            cmd.append("--banner")
        if self.overload_n is not None:
            cmd += ["--overload-n", repr(self.overload_n)]
        if self.partial_first_line:
            cmd.append("--partial-first-line")
        return cmd + self._unplug_args()

    @property
    def nominal_rate_hz(self) -> float:
        """The configured stream rate (lines per wall second)."""
        return self.rate_hz

    def describe(self) -> dict[str, Any]:
        return {
            **self._describe_base(),
            "rate_hz": self.rate_hz,
            "garbage_rate": self.garbage_rate,
            "partial_first_line": self.partial_first_line,
            "banner": self.banner,
            "overload_n": self.overload_n,
            "seed": self.seed,
            "clock_epoch": self.clock.epoch,
        }


if __name__ == "__main__":
    sys.exit(main())
