"""The live .rrd is written without its footer and gets it at the end, by Rerun's own migration;
where that fails, the file stays exactly as it was."""
from __future__ import annotations

import subprocess
import sys

import pytest

from rundata import rrd_columns

from daemon.rrd_footer import add_footer, has_footer
from daemon.runner import rerun_executable

WRITE = """
import sys, rerun as rr
rec = rr.RecordingStream("footer-test")
rec.save(sys.argv[1], write_footer=sys.argv[2] == "1")
for k in range(200):
    rec.set_time("frame", sequence=k)
    rec.log("load", rr.Scalars(float(k)))
    rec.log("points", rr.Points2D([[k, 2 * k]]))
rec.flush()
"""


def _rrd(path, *, footer: bool):
    subprocess.run([sys.executable, "-c", WRITE, str(path), "1" if footer else "0"], check=True,
                   capture_output=True, env={"RUST_LOG": "error", "PATH": ""})
    return path


def _rows(path) -> list[tuple[int, float]]:
    """(frame, load) of every logged load, read back with Rerun's own reader."""
    col = rrd_columns(path)["/load"]
    scalars = next(k for k in col if "Scalars:scalars" in k)
    return sorted((int(f), float(v[0])) for f, v in zip(col["frame"], col[scalars]))


def test_a_footerless_rrd_gets_its_footer_and_keeps_every_row(tmp_path):
    path = _rrd(tmp_path / "run.rrd", footer=False)
    assert not has_footer(path)
    assert add_footer(path, rerun_executable()) is None
    assert has_footer(path)
    assert not (tmp_path / "run.backup.rrd").exists()
    reference = _rrd(tmp_path / "reference.rrd", footer=True)
    assert _rows(path) == _rows(reference) == [(k, float(k)) for k in range(200)]
    from rerun.chunk import RrdReader

    RrdReader(str(path)).store()  # the reader that needs the footer's index
    assert add_footer(path, rerun_executable()) is None  # a footer there already: nothing to do


@pytest.mark.parametrize("exe", ["/bin/false", None])
def test_a_failed_migration_leaves_the_file_as_it_was(tmp_path, exe):
    path = _rrd(tmp_path / "run.rrd", footer=False)
    before = path.read_bytes()
    why = add_footer(path, exe)
    assert why is not None and ("exited with 1" in why or "not found" in why)
    assert path.read_bytes() == before and not (tmp_path / "run.backup.rrd").exists()


def test_nothing_is_done_to_what_is_not_a_file_and_a_leftover_backup_is_named(tmp_path):
    assert add_footer(tmp_path / "missing.rrd", rerun_executable()) is None
    path = _rrd(tmp_path / "run.rrd", footer=False)
    (tmp_path / "run.backup.rrd").write_bytes(b"an earlier attempt")
    why = add_footer(path, rerun_executable())
    assert "run.backup.rrd is in the way" in why and not has_footer(path)
