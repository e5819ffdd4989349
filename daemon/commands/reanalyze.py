"""`strainwatch reanalyze RUN... [-c CONFIG.yaml] [-o NEW_RUN] [--jobs N] [--json]`: the logged
frames of a run through the tracker again (other settings: grid, subset, shape function,
extensometer, reference frames, calibration), into a new run folder (``daemon.reanalysis``).

One run: ``-o`` is the new run folder (default: ``RUN-reanalysed-YYYYMMDD-HHMMSS`` beside it).
Several runs: ``-o`` is the folder the new runs go into, one per source run by its name; they run
in parallel, one process per run (``--jobs``, default one per core), with one progress line and a
summary at the end. A run that fails does not stop the others; the exit code is 1 if any failed.
"""
from __future__ import annotations

import concurrent.futures
import json
import multiprocessing
import os
import queue
import sys
import time
from datetime import datetime
from pathlib import Path


class _Progress:
    """One line on stderr every 2 s (rewritten in place on a terminal): frames, rate, runs."""

    def __init__(self, runs: int, stream=None) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.tty = self.stream.isatty()
        self.runs = runs
        self.done: dict[int, tuple[int, int | None]] = {}  # run -> (frames done, frames in log)
        self.finished = 0
        self.t0 = time.monotonic()
        self._last_t = 0.0
        self._last = ""

    def frames(self, run: int, done: int, total: int | None, *, force: bool = False) -> None:
        self.done[run] = (done, total)
        now = time.monotonic()
        if not force and now - self._last_t < 2.0:
            return
        self._last_t = now
        n = sum(d for d, _ in self.done.values())
        totals = [t for _, t in self.done.values()]
        of = f"/{sum(totals)}" if len(totals) == self.runs and None not in totals else ""
        rate = n / (now - self.t0) if now > self.t0 else 0.0
        runs = f"runs {self.finished}/{self.runs} done, " if self.runs > 1 else ""
        self._write(f"reanalyze: {runs}frames {n}{of}, {rate:.1f} frames/s")

    def _write(self, line: str) -> None:
        if self.tty:
            self.stream.write("\r" + line.ljust(len(self._last)))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self._last = line

    def message(self, text: str, *, stream=None) -> None:
        """A line of its own (on ``stream``, default stderr), the progress line cleared first."""
        if self.tty and self._last:
            self.stream.write("\r" + " " * len(self._last) + "\r")
            self.stream.flush()
        out = self.stream if stream is None else stream
        out.write(text + "\n")
        out.flush()
        self._last = ""


def _one(run: str, config: str | None, out: str, progress_q=None, run_no: int = 0) -> dict:
    """Re-analyse one run (in this process or a worker's); a JSON-able report or the error."""
    from daemon.reanalysis import ReanalysisError, open_source, reanalyze, settings_for

    def progress(done: int, total: int | None) -> None:
        if progress_q is not None and (done % 5 == 0 or done == total):
            progress_q.put((run_no, done, total))

    try:
        source = open_source(run)
        report = reanalyze(source, settings_for(source, config), out, progress=progress)
    except ReanalysisError as err:
        return {"source": run, "output": out, "error": str(err)}
    except OSError as err:  # the disk filled, a file vanished: said, the batch goes on
        return {"source": run, "output": out,
                "error": f"{err.strerror or err} ({err.filename or 'writing the new run'})"}
    return {**report.to_json(), "text": report.text()}


def _outputs(runs: list[Path], out: Path | None) -> list[Path]:
    if len(runs) == 1:
        run = runs[0]
        if out is not None:
            return [out]
        stem = run.name if run.is_dir() else run.stem
        return [run.resolve().parent / f"{stem}-reanalysed-{datetime.now():%Y%m%d-%H%M%S}"]
    names = [r.name if r.is_dir() else r.stem for r in runs]
    if len(set(names)) < len(names):
        raise ValueError("two of the runs have the same name, so their re-analyses would go into "
                         "one folder; re-analyse them in separate commands with -o")
    return [out / n for n in names]


def _reanalyze(args) -> int:
    runs = [Path(r) for r in args.runs]
    if len(runs) > 1 and args.out is None:
        print("strainwatch reanalyze: with several runs, give -o DIR: the folder their new runs "
              "go into (one per run, by its name)", file=sys.stderr)
        return 2
    if args.jobs is not None and args.jobs < 1:
        print("strainwatch reanalyze: --jobs must be at least 1", file=sys.stderr)
        return 2
    if args.config is not None and not Path(args.config).is_file():
        print(f"strainwatch reanalyze: config {args.config} is not a file; copy one from configs/ "
              "and edit it", file=sys.stderr)
        return 2
    try:
        outs = _outputs(runs, args.out)
    except ValueError as err:
        print(f"strainwatch reanalyze: {err}", file=sys.stderr)
        return 2
    config = None if args.config is None else str(args.config)
    bar = _Progress(len(runs))
    jobs = min(len(runs), args.jobs or os.cpu_count() or 1)
    reports: list[dict] = []

    def finished(rep: dict) -> None:
        reports.append(rep)
        bar.finished += 1
        if "error" in rep:
            bar.message(f"strainwatch reanalyze: {rep['source']} FAILED: {rep['error']}")
        else:  # the result: on stdout (with --json, stderr: stdout holds the JSON alone)
            bar.message(rep["text"], stream=sys.stderr if args.json else sys.stdout)

    if args.cluster is not None:
        code = _on_cluster(args.cluster, runs, outs, config, bar, finished)
        if code:
            return code
    elif jobs == 1:
        for i, (run, out) in enumerate(zip(runs, outs)):
            finished(_one(str(run), config, str(out), _Relay(bar, i), i))
    else:
        _in_processes(runs, outs, config, jobs, bar, finished)
    failed = [r for r in reports if "error" in r]
    if len(runs) > 1:
        frames = sum(r.get("frames_analysed", 0) for r in reports)
        bar.message(f"re-analysed {len(runs) - len(failed)} of {len(runs)} runs: {frames} frames "
                    f"in {time.monotonic() - bar.t0:.1f} s" + ("; FAILED: "
                    + ", ".join(r["source"] for r in failed) if failed else ""))
    if args.json:
        docs = [{k: v for k, v in r.items() if k != "text"} for r in reports]
        print(json.dumps(docs if len(runs) > 1 else docs[0], indent=2))
    elif len(runs) == 1 and "error" not in reports[0]:
        print(f"replay it: strainwatch replay {reports[0]['output']}")
    return 1 if failed else 0


class _Relay:
    """What a worker's progress queue does, in this process: straight to the progress line."""

    def __init__(self, bar: _Progress, run_no: int) -> None:
        self.bar, self.run_no = bar, run_no

    def put(self, item: tuple) -> None:
        _, done, total = item
        self.bar.frames(self.run_no, done, total, force=done == total)


def _in_processes(runs, outs, config, jobs, bar: _Progress, finished) -> None:
    """One worker process per run, at most ``jobs`` at a time (spawned: a fresh interpreter,
    not a fork of one holding threads)."""
    ctx = multiprocessing.get_context("spawn")
    with ctx.Manager() as manager:
        progress_q = manager.Queue()
        with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
            futures = {pool.submit(_one, str(r), config, str(o), progress_q, i): r
                       for i, (r, o) in enumerate(zip(runs, outs))}
            pending = set(futures)
            while pending:
                done, pending = concurrent.futures.wait(pending, timeout=0.5)
                while True:
                    try:
                        run_no, n, total = progress_q.get_nowait()
                    except queue.Empty:
                        break
                    bar.frames(run_no, n, total)
                for f in done:
                    try:
                        finished(f.result())
                    except Exception as err:  # the worker process died: said, the rest go on
                        finished({"source": str(futures[f]), "error": f"{type(err).__name__}: {err}"})


def _on_cluster(address: str, runs, outs, config, bar: _Progress, finished) -> int:
    """One Dask task per run on the cluster at ``address`` (``local:N``: a local cluster of N
    worker processes, made for this command). The workers must see the runs and the output
    folder at the same paths (shared storage): the paths are sent absolute."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        print("strainwatch reanalyze: --cluster needs Dask: pip install -e '.[cluster]' (or "
              "pip install 'dask[distributed]')", file=sys.stderr)
        return 2
    cluster = None
    if address.startswith("local:"):
        try:
            n = int(address.split(":", 1)[1])
        except ValueError:
            n = 0
        if n < 1:
            print(f"strainwatch reanalyze: --cluster {address}: give local:N with N >= 1 workers, "
                  "e.g. local:2", file=sys.stderr)
            return 2
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    else:
        try:
            client = Client(address, timeout=30)
        except OSError as err:
            print(f"strainwatch reanalyze: cannot reach the Dask scheduler at {address} ({err}); "
                  "give its address as tcp://HOST:8786", file=sys.stderr)
            return 2
    try:
        futures = [client.submit(_one, str(Path(r).resolve()), config and str(Path(config).resolve()),
                                 str(Path(o).resolve()), None, i, pure=False)
                   for i, (r, o) in enumerate(zip(runs, outs))]
        index = {f.key: i for i, f in enumerate(futures)}
        for future in as_completed(futures):
            i = index[future.key]
            try:
                rep = future.result()
            except Exception as err:  # the worker died or the task could not run: said
                rep = {"source": str(runs[i]), "error": f"{type(err).__name__}: {err}"}
            finished(rep)
            bar.frames(i, rep.get("frames_analysed", 0), rep.get("frames"), force=True)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return 0


def register(sub) -> None:
    p = sub.add_parser("reanalyze", help="analyse a run's logged frames again (other settings) "
                                         "into a new run")
    p.add_argument("runs", nargs="+", metavar="RUN",
                   help="a run.mcap, or a run's folder of segments (several: a batch)")
    p.add_argument("-c", "--config", type=Path, default=None,
                   help="a run config whose tracking, specimen and calibration to use (default: "
                        "the run's own, as logged); its camera and load sections are not used")
    p.add_argument("-o", "--out", type=Path, default=None,
                   help="the new run folder (several runs: the folder their new runs go into)")
    p.add_argument("--jobs", type=int, default=None,
                   help="runs analysed at once, one process each (default: one per core)")
    p.add_argument("--cluster", default=None, metavar="ADDRESS",
                   help="run on a Dask cluster, one task per run: tcp://HOST:8786 (an existing "
                        "scheduler; runs and -o on storage every worker sees) or local:N (N "
                        "worker processes here); needs pip install -e '.[cluster]'")
    p.add_argument("--json", action="store_true", help="print the report(s) as JSON on stdout")
    p.set_defaults(func=_reanalyze)
