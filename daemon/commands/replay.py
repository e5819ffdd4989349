"""`strainwatch replay run.mcap [--save out.rrd]`: stream a log back into Rerun."""
from __future__ import annotations

import sys
from pathlib import Path


def _input_problem(path: Path) -> str | None:
    from daemon.mcap_log import McapFileError, check_log

    try:
        check_log(path)
    except (FileNotFoundError, McapFileError) as err:
        return str(err)
    return None


def _replay(args) -> int:
    from daemon.replay import ReplayError, replay, run_specimen
    from daemon.runner import finish_recording, has_display, open_recording
    from drivers.safe_files import output_file_problem

    sink = "file" if args.save else ("serve" if args.serve else ("viewer" if has_display() else None))
    if sink is None:
        print("strainwatch: no display here; use --save out.rrd or --serve", file=sys.stderr)
        return 2
    bad = (output_file_problem(args.save) if args.save is not None else None) or _input_problem(args.mcap)
    if bad is not None:  # before the .rrd or the viewer is opened
        print(f"strainwatch: {bad}", file=sys.stderr)
        return 2
    rec, served = open_recording(sink, args.save,
                                 with_specimen=run_specimen(args.mcap, lambda p: None) is not None)
    if served is not None:
        print(f"Rerun web viewer: open {served.web_url}", flush=True)
    problems = []

    def problem(p) -> None:
        problems.append(p)
        print(f"strainwatch: {p}", file=sys.stderr, flush=True)

    try:
        counts = replay(args.mcap, rec, progress=lambda s: print(s, file=sys.stderr, flush=True),
                        on_problem=problem)
    except ReplayError as err:
        print(f"strainwatch: {err}", file=sys.stderr)
        return 2
    finally:
        rec.flush(timeout_sec=30)
    print("replayed: " + ", ".join(f"{k} {v}" for k, v in counts.items()), flush=True)
    if args.save:
        print(f"saved {args.save}", flush=True)
    if served is not None:
        print(f"serving at {served.web_url}; Ctrl+C to quit", flush=True)
        try:
            served.process.wait()
        except KeyboardInterrupt:
            served.process.terminate()
    rec.disconnect()
    if args.save:
        finish_recording(Path(args.save))
    if problems:
        print(f"strainwatch: {len(problems)} problem(s) in {args.mcap} (listed above); everything "
              "else was replayed", file=sys.stderr)
        return 1
    return 0


def register(sub) -> None:
    p = sub.add_parser("replay", help="stream a recorded run.mcap back into the Rerun viewer")
    p.add_argument("mcap", type=Path, help="the run.mcap of a run, or its folder of segments")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--save", type=Path, default=None, metavar="OUT.rrd", help="write a .rrd file")
    g.add_argument("--serve", action="store_true", help="serve Rerun's web viewer on 127.0.0.1")
    p.set_defaults(func=_replay)
