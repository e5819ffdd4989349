"""`strainwatch ctl tare|reference|mark TEXT|start|stop|snapshot|status` and `strainwatch status`.

The daemon answers with JSON (``--json`` prints it); these commands say in words what was done,
with the values and their units.
"""
from __future__ import annotations

import argparse
import json
import sys
import textwrap
from pathlib import Path

from daemon.control_messages import ControlCommand, ControlRequest

#: What each command does, for `ctl --help` (and the guide, docs/running-a-test.md).
COMMAND_HELP = {
    "tare": "zero the load: the load now becomes 0 N for every frame after it. Refused while a "
            "test is under way (load over 1 % of load.capacity_n, or the strain changing); "
            "--force tares anyway",
    "reference": "the next analysed frame becomes the new reference image: strain restarts at 0",
    "mark": 'put a mark with TEXT in the log, e.g. ctl mark "first crack heard" (the events, '
            "the export's mark column, the report)",
    "start": "start recording again, into a new segment (run-0001.mcap, ...)",
    "stop": "stop recording; the analysis and the live view go on",
    "snapshot": "save the last analysed frame (PNG) and its measurement (JSON) in "
                "RUN_DIR/snapshots/",
    "status": "rates, queues, disk space, load, strain, the last error (as `strainwatch status`)",
}


def reply_text(cmd: str, reply: dict, request: ControlRequest) -> str:
    """What the daemon did, in words."""
    if cmd == "tare":
        return (f"tared: the load of {reply['tare_n']:.1f} N is now zero; the loads after it are "
                "net of it")
    if cmd == "mark":
        return f"marked: {request.text!r} is in the log"
    if cmd == "snapshot":
        return "saved " + " and ".join(reply.get("files", []))
    return reply.get("text") or "done"


def _send(cmd: str, args, **options) -> int:
    from daemon.control import ControlError, send_command
    from daemon.status_text import status_text

    request = ControlRequest(ControlCommand(cmd), **options)
    try:
        reply = send_command(request, path=args.socket)
    except ControlError as err:
        print(f"strainwatch: {err}", file=sys.stderr)
        return 2
    if not reply.get("ok"):
        print(f"strainwatch: the daemon refused {cmd}: {reply.get('error')}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(reply, indent=1))
    elif cmd == "status":
        print(status_text(reply["status"]))
    else:
        print(reply_text(cmd, reply, request))
    return 0


def _ctl(args) -> int:
    if args.command == "mark" and not args.text:
        print('strainwatch: mark needs a text: strainwatch ctl mark "yield seen"', file=sys.stderr)
        return 2
    if args.text and args.command != "mark":
        print(f"strainwatch: {args.command} takes no text (only mark does)", file=sys.stderr)
        return 2
    if args.force and args.command != "tare":
        print(f"strainwatch: --force is for tare only, not {args.command}", file=sys.stderr)
        return 2
    return _send(args.command, args, text=args.text or None, force=bool(args.force))


def _common(p) -> None:
    p.add_argument("--socket", type=Path, default=None,
                   help="the daemon's control socket (default: $XDG_RUNTIME_DIR/strainwatch.sock, "
                   "else /tmp/strainwatch-UID/strainwatch.sock; the run prints it)")
    p.add_argument("--json", action="store_true", help="print the daemon's reply as JSON")


def register(sub) -> None:
    width = max(map(len, COMMAND_HELP)) + 2
    p = sub.add_parser(
        "ctl", help="control a running daemon: tare, reference, mark, start, stop, ...",
        description="Send one command to the running daemon (over its owner-only control socket) "
                    "and say what it did.",
        epilog="commands:\n" + "\n".join(
            textwrap.fill(v, 96, initial_indent=f"  {k:<{width}}", subsequent_indent=" " * (width + 2))
            for k, v in COMMAND_HELP.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("command", choices=list(COMMAND_HELP), metavar="COMMAND",
                   help="one of " + ", ".join(COMMAND_HELP) + " (below)")
    p.add_argument("text", nargs="?", default=None, help="the text of a mark")
    p.add_argument("--force", action="store_true",
                   help="tare even though a test seems to be under way")
    _common(p)
    p.set_defaults(func=_ctl)
    s = sub.add_parser("status", help="the running daemon's rates, queues, disk space, last error",
                       description=COMMAND_HELP["status"])
    _common(s)
    s.set_defaults(func=lambda a: _send("status", a))
