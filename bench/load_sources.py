"""Load sources: how fast lines are parsed, and how well a polled reading is stamped.

    python bench/load_sources.py [--repeats 5]

Prints each figure (median of the repeats) beside its target:
- parse rate of every shipped profile through the reader's framing and classification (5 % of
  the lines garbage), against 10x the most lines a 115200-baud wire can carry (~1 000 lines/s);
- for each polled twin (a separate process on a real pty, paced at its baud rate): the query
  round trip and the error of the midpoint stamp against the moment the twin measured, against
  half the round trip;
- for each streaming twin: how late the stamp is (receipt less the line's wire time), against
  the wire time that the stamp on receipt carried before.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from drivers.base import EndOfStream
from drivers.line_profiles import PROFILES
from drivers.serial_load import LineReader
from drivers.simulated.load_devices import DEVICES, SimulatedLoadDevice

WIRE_LINES_PER_S = 115200 / 10 / 11  # 8N1, an 11-byte line such as "4.285 N\r\n" + margin


def parse_rate(name: str, n: int = 20000) -> float:
    profile = PROFILES[name]
    good = profile.example.encode() + profile.terminator
    junk = b"\x8f#garbage" + profile.terminator
    stream = b"".join(junk if i % 20 == 7 else good for i in range(n))
    reader = LineReader(profile)
    t = time.perf_counter()
    for k in range(0, len(stream), 4096):
        reader.feed(stream[k:k + 4096], 0.0)
    return n / (time.perf_counter() - t)


def _drain(src) -> list:
    """Every sample of an open twin, until its simulated run ends."""
    samples = []
    while True:
        try:
            s = src.read(1.0)
        except EndOfStream:
            return samples
        if s is not None:
            samples.append(s)


def twin_timing(device: str) -> tuple[float | None, np.ndarray]:
    ramp = 1000.0 if device != "imada" else 10000.0
    src = SimulatedLoadDevice(device, poll_rate_hz=50.0, ramp=ramp, duration_s=2.0, rate_hz=50.0,
                              boot_s=0.2, linger_s=0.15)
    with src:
        samples = _drain(src)
        rtt = src.round_trip_s()
    lateness = np.array([s.host_time - (s.load_n / ramp + src.t0) for s in samples])
    return rtt, lateness


def arduino_clock_fit() -> tuple[float, float]:
    """The hx711 twin's millis() mapped onto the host clock by the daemon's lower-envelope fit:
    median |error| of the fitted stamps and of the host stamps (wire-corrected), against the truth."""
    from daemon.clock_sync import lower_envelope_fit

    ramp = 1000.0
    src = SimulatedLoadDevice("hx711", ramp=ramp, duration_s=3.0, rate_hz=80.0, boot_s=0.2,
                              linger_s=0.15)
    with src:
        samples = _drain(src)
    truth = np.array([s.load_n / ramp + src.t0 for s in samples])
    device = np.array([s.device_time for s in samples])
    host = np.array([s.host_time for s in samples])
    a, b = lower_envelope_fit(device, host)
    return float(np.median(np.abs(a * device + b - truth))), float(np.median(host - truth))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    target = 10 * WIRE_LINES_PER_S
    print(f"parse rate (lines/s, median of {args.repeats}); target >= {target:,.0f}")
    for name in sorted(PROFILES):
        rate = statistics.median(parse_rate(name) for _ in range(args.repeats))
        print(f"  {name:20s} {rate:12,.0f}  {'ok' if rate >= target else 'BELOW TARGET'}")
    print(f"stamp timing (median over {args.repeats} runs of 2 s each)")
    for device in sorted(DEVICES):
        runs = [twin_timing(device) for _ in range(args.repeats)]
        late = np.concatenate([r[1] for r in runs])
        if DEVICES[device].poll:
            rtt = statistics.median(r[0] for r in runs)
            p95 = np.percentile(np.abs(late), 95)
            print(f"  {device:20s} poll: round trip {1e3 * rtt:6.2f} ms; stamp error median "
                  f"{1e3 * np.median(late):+.3f} ms, p95 |.| {1e3 * p95:.3f} ms, max |.| "
                  f"{1e3 * np.abs(late).max():.3f} ms; target p95 <= half the median round trip "
                  f"({5e2 * rtt:.2f} ms; every poll is within half of its own round trip)")
        else:
            baud = DEVICES[device].default_baud
            wire = 1e4 * (len(DEVICES[device].reading(1.0, device_ms=1000, changed_unit=False))) / baud
            print(f"  {device:20s} stream: stamp late by median {1e3 * np.median(late):.3f}"
                  f" ms, p95 {1e3 * np.percentile(late, 95):.3f} ms (wire time of a line at {baud} "
                  f"baud, {wire:.2f} ms, taken off; target: well below it)")
    fits = [arduino_clock_fit() for _ in range(args.repeats)]
    print(f"  hx711 millis() clock fit: median |error| {1e3 * statistics.median(f[0] for f in fits):.3f}"
          f" ms against wire-corrected stamps late by {1e3 * statistics.median(f[1] for f in fits):.3f}"
          f" ms; target: below their error (millis() itself resolves 1 ms)")


if __name__ == "__main__":
    main()
