"""Export a recorded run: a per-frame CSV table and the frames as image files."""
from __future__ import annotations

import csv
from pathlib import Path
from typing import Callable

from daemon.mcap_log import IMAGE_TOPIC, RESULTS_TOPIC, read_messages

CSV_COLUMNS = ["frame", "test_time_s", "host_time_s", "device_time_s", "load_n", "load_method",
               "crosshead_mm", "extensometer_strain", "extensometer_length_px", "points_converged",
               "points_total"]


def _row(r: dict) -> dict:
    ext = r.get("extensometer") or {}
    status = r["points"]["status"]
    return {"frame": r["frame"], "test_time_s": r["test_time"], "host_time_s": r["host_time"],
            "device_time_s": r.get("device_time"), "load_n": r.get("load_n"),
            "load_method": r.get("load_method"), "crosshead_mm": r.get("position_mm"),
            "extensometer_strain": ext.get("strain"), "extensometer_length_px": ext.get("length_px"),
            "points_converged": sum(s == "converged" for s in status), "points_total": len(status)}


def export_run(mcap: Path, *, csv_path: Path | None = None, frames_dir: Path | None = None,
               progress: Callable[[int], None] | None = None) -> dict[str, int]:
    """Write the CSV and/or frame images of ``mcap``; return counts of rows and images written."""
    if csv_path is None and frames_dir is None:
        raise ValueError("nothing to export: give --csv OUT.csv and/or --frames DIR")
    topics = ([RESULTS_TOPIC] if csv_path else []) + ([IMAGE_TOPIC] if frames_dir else [])
    counts = {"rows": 0, "images": 0}
    if frames_dir is not None:
        frames_dir.mkdir(parents=True, exist_ok=True)
    csv_file = open(csv_path, "w", newline="", encoding="utf-8") if csv_path else None
    try:
        writer = csv.DictWriter(csv_file, CSV_COLUMNS) if csv_file else None
        if writer:
            writer.writeheader()
        n = 0
        for topic, log_ns, msg in read_messages(mcap, topics):
            n += 1
            if topic == RESULTS_TOPIC:
                writer.writerow(_row(msg))
                counts["rows"] += 1
            else:
                ext = "jpg" if msg.format == "jpeg" else msg.format
                (frames_dir / f"frame_{counts['images']:06d}.{ext}").write_bytes(msg.data)
                counts["images"] += 1
            if progress is not None and n % 100 == 0:
                progress(n)
    finally:
        if csv_file:
            csv_file.close()
    return counts
