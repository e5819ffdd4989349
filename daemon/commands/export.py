"""`strainwatch export run.mcap --csv out.csv --frames DIR`."""
from __future__ import annotations

import sys
from pathlib import Path


def _export(args) -> int:
    from daemon.export import export_run
    from daemon.mcap_log import IMAGE_TOPIC, RESULTS_TOPIC, message_counts

    try:
        total = sum(message_counts(args.mcap).get(t, 0) for t in
                    ([RESULTS_TOPIC] if args.csv else []) + ([IMAGE_TOPIC] if args.frames else []))
    except Exception as err:  # the reader raises many types for a damaged file
        print(f"strainwatch: {args.mcap} is not a readable, finalised MCAP ({type(err).__name__}: {err}); "
              f"try `strainwatch recover {args.mcap}` first", file=sys.stderr)
        return 2

    def progress(n: int) -> None:
        print(f"\rexporting: {n}/{total} messages ({100 * n / max(total, 1):.0f} %)", end="",
              file=sys.stderr, flush=True)

    try:
        counts = export_run(args.mcap, csv_path=args.csv, frames_dir=args.frames, progress=progress)
    except ValueError as err:
        print(f"strainwatch: {err}", file=sys.stderr)
        return 2
    print("", file=sys.stderr)
    if args.csv:
        print(f"wrote {counts['rows']} rows to {args.csv}")
    if args.frames:
        print(f"wrote {counts['images']} images to {args.frames}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("export", help="export a run.mcap to a per-frame CSV and/or image files")
    p.add_argument("mcap", type=Path, help="a run.mcap, or a run's folder of segments")
    p.add_argument("--csv", type=Path, default=None, metavar="OUT.csv",
                   help="per-frame time, load, extensometer strain, crosshead, tracked points")
    p.add_argument("--frames", type=Path, default=None, metavar="DIR", help="write every frame here")
    p.set_defaults(func=_export)
