"""Helpers for tests that run strainwatch and read back what it wrote (MCAP and .rrd)."""
from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import yaml
from mcap.reader import make_reader

from daemon.config import bundled_config_path
from daemon.mcap_log import read_messages
from drivers.simulated.clock import MachineClock
from drivers.simulated.tensile import TensileTestModel


def strainwatch(*args: str, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    """Run the real command line in a child process."""
    return subprocess.run([sys.executable, "-m", "daemon.cli", *args], capture_output=True,
                          text=True, timeout=timeout, **kw)


def demo_config(tmp_path: Path, *, camera: str | None = None, speed: float | None = None,
                grid: bool = True, pacing: str = "lock-step", **sections) -> Path:
    """A copy of configs/demo.yaml with some settings changed (the full field off unless
    ``field={"enabled": True, ...}``). The simulated test runs in
    lock-step with the pipeline unless ``pacing="wall"``: every frame analysed, whatever the
    machine's load, and ``speed`` / fps test seconds between frames."""
    cfg = yaml.safe_load(bundled_config_path("demo").read_text())
    if camera is not None:
        cfg["camera"]["url"] = camera
    if speed is not None:
        cfg["simulation"]["speed"] = speed
    cfg["simulation"]["pacing"] = pacing
    if not grid:
        cfg["tracking"].pop("grid")
    # the full field is a process of its own: only the tests that ask for it pay for it
    cfg["field"]["enabled"] = False
    for k, v in sections.items():
        cfg.setdefault(k, {}).update(v)
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


class RunLog:
    """Everything in one run.mcap, decoded."""

    def __init__(self, path: Path):
        self.path = Path(path)
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert summary is not None, f"{path} has no summary: it was not finalised"
            self.counts = {summary.channels[c].topic: n
                           for c, n in summary.statistics.channel_message_counts.items()}
            self.metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        self.messages: dict[str, list] = defaultdict(list)
        self.log_times: dict[str, list[int]] = defaultdict(list)
        for topic, t, msg in read_messages(path):
            self.messages[topic].append(msg)
            self.log_times[topic].append(t)

    @property
    def model(self) -> TensileTestModel:
        rig = json.loads(self.metadata["strainwatch.simulation"]["rig"])
        return TensileTestModel(**rig["model"])

    @property
    def machine(self) -> MachineClock:
        """The simulated machine's whole schedule (written when the run stopped)."""
        machine = json.loads(self.metadata["strainwatch.machine"]["description"])
        return MachineClock.from_dict(machine["clock"])

    def load_test_times(self) -> list[float]:
        """The test time of every /load sample, from its device (controller) time and the
        machine's schedule: the simulated UTM's truth."""
        machine = self.machine
        return [machine.test_time(machine.epoch + m["device_time"]) for m in self.messages["/load"]]


def rrd_columns(path: Path) -> dict[str, dict[str, list]]:
    """Per entity path, every column of every chunk of a .rrd, concatenated (Rerun's own reader)."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        for field, column in zip(batch.schema, batch.columns):
            if pa.types.is_temporal(field.type):  # timelines as integer ns / sequence numbers
                column = column.cast(pa.int64())
            out[chunk.entity_path][field.name].extend(column.to_pylist())
    return out


def printed_count(text: str, prefix: str) -> int:
    """The number after ``prefix`` in the run summary printed by strainwatch."""
    for line in text.splitlines():
        if prefix in line:
            return int(line.split(prefix, 1)[1].split()[0].rstrip(","))
    raise AssertionError(f"{prefix!r} not in output:\n{text}")


def csv_rows(path) -> list[dict[str, str]]:
    """The rows of a CSV file with a header, as dicts (the file closed again)."""
    import csv

    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def close_pipes(proc) -> None:
    """Close a finished child's pipes (left open, each is an unclosed-file warning: an error)."""
    for f in (proc.stdin, proc.stdout, proc.stderr):
        if f is not None:
            f.close()
