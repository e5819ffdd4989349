"""The `strainwatch` command line."""
from __future__ import annotations

import argparse
import importlib
import sys

from daemon.diagnostics import configure_logging

#: Sub-command modules under daemon.commands, in the order `--help` lists them.
COMMANDS = ["demo", "run", "ctl", "replay", "export", "results", "report", "recover", "reanalyze", "analyze",
            "calibrate", "targets", "devices", "check", "import_utm"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="strainwatch",
        description="Live non-contact strain measurement: camera + load cell -> Rerun + MCAP.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        importlib.import_module(f"daemon.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        configure_logging()
    except ValueError as err:
        print(f"strainwatch: {err}", file=sys.stderr)
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
