"""The live view's .rrd gets its footer when the run ends.

The Rerun SDK's file sink keeps the footer's chunk index in memory until the file is closed: a
wide row per chunk (250 columns for the demo's entities), ~20 kB per frame of the live view, so
a run's memory grew by 430-710 MB an hour (bench/soak.py). The daemon writes the file without a
footer and, once it is closed, has Rerun's own ``rerun rrd migrate`` write it anew with one
(a child process, a few seconds for a demo's 50 MB): readers that need the index (Rerun's
``store()``, random access into a big file) then work, and the daemon's memory stays flat.
A run killed before its end keeps a footerless file, which viewers stream as it is.
"""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

#: Rerun's migration rewrites the file: seconds allowed per MB, on top of a minute
_S_PER_MB = 0.1


def has_footer(path: Path) -> bool:
    """Whether the .rrd at ``path`` ends with a footer (its chunk index)."""
    from rerun_bindings import check_for_rrd_footer

    return bool(check_for_rrd_footer(str(path)))


def add_footer(path: Path, rerun_exe: str | None) -> str | None:
    """Give the closed, footerless .rrd at ``path`` its footer; None when done (or nothing to do:
    not a regular file, empty, footer there already), else why not — the file is then as it was.
    """
    path = Path(path)
    try:
        if not path.is_file() or path.stat().st_size == 0 or has_footer(path):
            return None
    except OSError as err:
        return f"cannot read {path}: {err}"
    if rerun_exe is None:
        return "the Rerun executable `rerun` was not found next to this Python or on PATH"
    backup = path.with_name(path.stem + ".backup.rrd")  # where `rrd migrate` keeps the original
    if backup.exists():
        return f"{backup} is in the way (left by an earlier attempt?): move it, then run " \
               f"`rerun rrd migrate {path}`"
    timeout = 60.0 + _S_PER_MB * path.stat().st_size / 1e6
    env = {**os.environ, "RUST_LOG": "error"}
    try:
        r = subprocess.run([rerun_exe, "rrd", "migrate", str(path)], capture_output=True,
                           text=True, timeout=timeout, env=env, stdin=subprocess.DEVNULL)
        why = None if r.returncode == 0 else \
            f"`rerun rrd migrate` exited with {r.returncode}: {(r.stderr or r.stdout).strip()[-300:]}"
    except (OSError, subprocess.TimeoutExpired) as err:
        why = f"`rerun rrd migrate` failed: {err}"
    if why is None and not has_footer(path):
        why = "`rerun rrd migrate` wrote no footer"
    if why is None:
        backup.unlink(missing_ok=True)
        return None
    if backup.exists():  # put the original back: nothing that was recorded is lost
        os.replace(backup, path)
    return why
