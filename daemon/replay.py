"""Stream a recorded run (run.mcap) back into Rerun, with the same layout as live."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from daemon.live_view import LiveView
from daemon.mcap_log import EVENTS_TOPIC, IMAGE_TOPIC, LOAD_TOPIC, RESULTS_TOPIC, open_reader, read_messages, run_files
from daemon.pipeline import encode_image
from dic_core.tracking import PointStatus


class ReplayError(ValueError):
    """The file is not a strainwatch MCAP that can be replayed; the message says why."""


def _run_start(path: Path) -> float | None:
    with open(run_files(path)[0], "rb") as f:
        for md in open_reader(f).iter_metadata():
            if md.name == "strainwatch.timeline":
                return float(md.metadata["run_start_host_time"])
    return None


def _points(result: dict):
    p = result["points"]
    arr = lambda k: np.array([np.nan if x is None else x for x in p[k]], dtype=float)  # noqa: E731
    status = np.array([PointStatus[s.upper()] for s in p["status"]], dtype=np.int8)
    return np.column_stack([arr("x"), arr("y")]).reshape(-1, 2), arr("u"), arr("v"), status


def replay(path: Path, rec, *, jpeg_quality: int = 75, progress=None) -> dict[str, int]:
    """Log every frame, load, result and event of ``path`` (a run.mcap, or a run's folder of
    segments) to ``rec``; return message counts."""
    path = Path(path)
    try:
        run_files(path)
    except FileNotFoundError as err:
        raise ReplayError(str(err)) from None
    try:
        t_start = _run_start(path)
    except Exception as err:  # the mcap reader raises many types for a broken file
        raise ReplayError(f"{path} is not a readable MCAP file ({type(err).__name__}: {err}); "
                          "if the run was cut off, the file may need recovering first") from None
    view = LiveView(rec)
    counts = {IMAGE_TOPIC: 0, LOAD_TOPIC: 0, RESULTS_TOPIC: 0, EVENTS_TOPIC: 0}
    images: dict[int, bytes] = {}
    pending: dict[int, dict] = {}

    def show(result: dict, img_bytes: bytes | None) -> None:
        jpeg = None
        if img_bytes is not None:
            img = cv2.imdecode(np.frombuffer(img_bytes, np.uint8), cv2.IMREAD_UNCHANGED)
            jpeg = encode_image(img, "jpeg", jpeg_quality=jpeg_quality) if img is not None else None
        pts, u, v, status = _points(result)
        view.frame(frame=result["frame"], test_time=result["test_time"], jpeg=jpeg, points=pts,
                   u=u, v=v, status=status, extensometer=result.get("extensometer"),
                   load_n=result.get("load_n"), dots=result.get("dots"),
                   dot_pairs=result.get("dot_pairs"))

    try:
        for topic, log_ns, msg in read_messages(path):
            counts[topic] = counts.get(topic, 0) + 1
            if topic == IMAGE_TOPIC:
                if log_ns in pending:
                    show(pending.pop(log_ns), bytes(msg.data))
                else:
                    images[log_ns] = bytes(msg.data)
                    while len(images) > 32:  # frames that were never analysed
                        images.pop(next(iter(images)))
            elif topic == RESULTS_TOPIC:
                if t_start is None:
                    t_start = msg["host_time"] - msg["test_time"]
                if log_ns in images:
                    show(msg, images.pop(log_ns))
                else:
                    pending[log_ns] = msg
            elif topic == LOAD_TOPIC and t_start is not None:
                view.load(msg.get("sync_time", msg["host_time"]) - t_start, msg["load_n"], msg.get("position_mm"))
            elif topic == EVENTS_TOPIC and t_start is not None:
                view.event(msg["host_time"] - t_start, msg["kind"], msg["text"])
            if progress is not None and counts[IMAGE_TOPIC] and topic == IMAGE_TOPIC \
                    and counts[IMAGE_TOPIC] % 50 == 0:
                progress(f"replayed {counts[IMAGE_TOPIC]} frames")
    except ReplayError:
        raise
    except Exception as err:
        raise ReplayError(f"{path}: reading stopped at a damaged record ({type(err).__name__}: {err}); "
                          f"replayed what came before it") from None
    for result in pending.values():
        show(result, None)
    return counts
