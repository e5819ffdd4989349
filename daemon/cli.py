"""The `strainwatch` command line."""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from daemon.diagnostics import configure_logging

#: Sub-command modules under daemon.commands, in the order `--help` lists them.
COMMANDS = ["demo", "run", "ctl", "replay", "export", "results", "report", "recover", "reanalyze", "analyze",
            "calibrate", "targets", "devices", "check", "import_utm"]


#: The module of each command whose name is not its module's: a command given on the command
#: line imports its own module only (each pulls in what it needs: OpenCV's calibration, the
#: report's plotting, the daemon's config models) — `strainwatch analyze` starts ~1 s sooner.
MODULE_OF = {"status": "ctl", "import-utm": "import_utm"}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or of ``command``'s module alone when it names one."""
    parser = argparse.ArgumentParser(
        prog="strainwatch",
        description="Live non-contact strain measurement: camera + load cell -> Rerun + MCAP.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    module = MODULE_OF.get(command or "", command)
    for name in [module] if module in COMMANDS else COMMANDS:
        importlib.import_module(f"daemon.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # The live .rrd is written without its footer (daemon/rrd_footer.py: it made memory grow);
    # Rerun's SDK would warn of it at every run. Set before rerun is imported; a filter of the
    # user's stands.
    os.environ.setdefault("RUST_LOG", "warn,re_log_encoding::rrd::file_sink=error")
    args = build_parser(argv[0] if argv else None).parse_args(argv)
    try:
        configure_logging()
    except ValueError as err:
        print(f"strainwatch: {err}", file=sys.stderr)
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
