"""The pieces of the log's viewer channels on known inputs: the overlay PNG, image sizes, the
drawing of a result (malformed ones too), the plot messages, and the schema reference's coverage."""
from __future__ import annotations

import re
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from mcap.reader import make_reader

from daemon.log_blueprint import write_layout
from daemon.log_images import LoggedImage
from daemon.log_messages import PlotStrain, event_log, plot_load, plot_strain
from daemon.log_overlay import (
    EXTENSOMETER_COLOUR,
    image_annotations,
    image_size,
    overlay_from_result,
    overlay_png,
    palette_png,
)
from daemon.mcap_log import (
    IMAGE_TOPIC,
    IMAGE_TYPES,
    JSON_SCHEMAS,
    PROTOBUF_TYPES,
    RESULTS_TOPIC,
    McapRecorder,
)

DOC = Path(__file__).resolve().parents[1] / "docs" / "log-schema.md"


def test_a_palette_png_decodes_to_exactly_its_pixels():
    rng = np.random.default_rng(3)
    palette = [(0, 0, 0, 0)] + [tuple(int(c) for c in rng.integers(0, 256, 3)) + (255,) for _ in range(9)]
    for w, h in ((7, 5), (640, 480), (1, 1)):  # odd widths pad the last nibble
        index = rng.integers(0, len(palette), (h, w)).astype(np.uint8)
        bgra = cv2.imdecode(np.frombuffer(palette_png(index, palette), np.uint8), cv2.IMREAD_UNCHANGED)
        want = np.array(palette, np.uint8)[index][..., [2, 1, 0, 3]]
        assert bgra.shape == (h, w, 4) and np.array_equal(bgra, want)
    with pytest.raises(ValueError, match="at most 16 palette entries"):
        palette_png(np.zeros((2, 2), np.uint8), palette * 2)


def test_image_sizes_are_read_from_the_headers():
    for w, h in ((1280, 800), (33, 17)):
        img = np.zeros((h, w), np.uint8)
        for fmt, ext in (("png", ".png"), ("jpeg", ".jpg")):
            assert image_size(cv2.imencode(ext, img)[1].tobytes(), fmt) == (w, h)
    assert image_size(cv2.imencode(".png", np.zeros((9, 4), np.uint16))[1].tobytes(), "png") == (4, 9)
    assert image_size(b"not an image", "png") is None and image_size(b"\xff\xd8\xff", "jpeg") is None


RESULT = {"frame": 3, "test_time": 1.5, "load_n": 10.0, "position_mm": None,
          "extensometer": {"current_a": [10.0, 20.0], "current_b": [90.0, 20.0], "strain": 0.00125,
                           "transverse_strain": None},
          "dots": [{"id": 0, "x": 50.0, "y": 40.0, "area_px": 78.5, "status": "tracked"},
                   {"id": 1, "x": 70.0, "y": 40.0, "area_px": 0.0, "status": "lost"}],
          "dot_pairs": [{"a": 0, "b": 1, "strain": None}],
          "points": {"x": [30.0, 60.0, 5.0], "y": [30.0, 30.0, 5.0], "u": [1.0, None, 0.0],
                     "v": [-1.0, None, 0.0], "status": ["converged", "lost", "diverged"]}}


def test_a_result_is_drawn_where_its_marks_and_points_are():
    overlay = overlay_from_result(RESULT)
    assert [(p.x, p.y, p.status) for p in overlay.points] == [
        (31.0, 29.0, "converged"), (60.0, 30.0, "lost"), (5.0, 5.0, "diverged")]
    assert overlay.displacements == ((30.0, 30.0, 31.0, 29.0), (5.0, 5.0, 5.0, 5.0))
    assert overlay.extensometer == (10.0, 20.0, 90.0, 20.0)
    assert overlay.extensometer_label.text == "0.125 %"
    assert overlay.dots == ((50.0, 40.0, pytest.approx(5.0, rel=1e-3)),)  # the lost one is not drawn
    bgra = cv2.imdecode(np.frombuffer(overlay_png(overlay, 100, 60), np.uint8), cv2.IMREAD_UNCHANGED)
    assert tuple(bgra[20, 50, 2::-1]) == EXTENSOMETER_COLOUR and bgra[20, 50, 3] == 255
    ann = image_annotations(overlay, 123_456_789_000)
    assert ann.timestamp.ToNanoseconds() == 123_456_789_000
    assert [t.text for t in ann.texts] == ["0.125 %", "0"]


@pytest.mark.parametrize("broken", [
    {"points": {"x": [1.0], "y": "no"}}, {"extensometer": {"current_a": [1.0]}},
    {"extensometer": {"current_a": [1, 2], "current_b": [None, 4], "strain": None}},
    {"dots": [{"id": 0, "x": "a"}, 5]}, {"extensometer": "lost"}, {}])
def test_a_malformed_result_draws_what_it_can_and_never_fails(broken):
    overlay = overlay_from_result(broken)
    assert overlay.empty
    overlay_png(overlay, 8, 8)
    image_annotations(overlay, 0)
    assert plot_strain(broken) is None  # no frame and test time: nothing to plot against


def test_a_lost_extensometer_is_said_and_its_strain_absent_not_zero():
    result = {**RESULT, "extensometer": {**RESULT["extensometer"], "strain": None}}
    assert overlay_from_result(result).extensometer_label.text == "extensometer lost"
    msg = PlotStrain.FromString(plot_strain(result).SerializeToString())
    assert not msg.HasField("strain_percent") and not msg.HasField("position_mm")
    assert msg.load_n == 10.0 and np.isnan(msg.dot_pair_strain_percent[0])
    assert plot_load({"load_n": None}) is None and plot_load({"load_n": 0.0}).HasField("load_n")


def test_event_levels_follow_the_kind():
    assert event_log({"kind": "fault", "source": "camera", "text": "gone"}, 5).level == 4  # ERROR
    assert event_log({"kind": "disconnected", "source": "load", "text": "x"}, 5).level == 3
    assert event_log({"kind": "armed", "source": "daemon", "text": "x"}, 5).level == 2
    assert event_log({"kind": "something-new", "source": "x", "text": "y"}, 5).message == "something-new: y"


def test_an_overlay_needs_its_frame_first_and_a_layout_failure_loses_nothing(tmp_path):
    rec = McapRecorder(tmp_path / "run.mcap", viewer_layout=False)
    rec.write_json(RESULTS_TOPIC, 1.0, RESULT)  # no frame yet: annotations, but no overlay
    rec.write_image(2.0, LoggedImage.from_pixels(np.zeros((60, 100), np.uint8)))  # its size: 100 x 60
    rec.write_json(RESULTS_TOPIC, 2.0, RESULT)
    rec.close()
    assert not (tmp_path / "run.rbl").exists()
    with open(tmp_path / "run.mcap", "rb") as f:
        stats = make_reader(f).get_summary()
    counts = {stats.channels[c].topic: n for c, n in stats.statistics.channel_message_counts.items()}
    assert counts["/camera/annotations"] == 2 and counts["/camera/overlay"] == 1
    with open(tmp_path / "run.mcap", "rb") as f:
        (overlay,) = [m for _, ch, m in make_reader(f).iter_messages() if ch.topic == "/camera/overlay"]
    png = CompressedImage.FromString(overlay.data).data
    assert cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED).shape == (60, 100, 4)
    assert write_layout(tmp_path / "gone" / "run.mcap") is None  # no folder: no layout, no error
    assert write_layout(tmp_path / "run.mcap") == tmp_path / "run.rbl"


def _paths(schema: dict, prefix: str = "") -> set[str]:
    out = set()
    for key, sub in schema.get("properties", {}).items():
        out.add(key)
        item = sub.get("items", {}) if "array" in sub.get("type", []) else sub
        out |= _paths(item, f"{prefix}{key}.")
    return out


def test_the_schema_reference_names_every_field_and_channel():
    text = DOC.read_text()
    named = set(re.findall(r"`([a-z_0-9]+)`", text))
    for topic, schema in JSON_SCHEMAS.items():
        assert f"`{topic}`" in text and schema["title"] in text
        assert not _paths(schema) - named, f"{topic}: {_paths(schema) - named} not in {DOC.name}"
    for topic, message_type in [*((IMAGE_TOPIC, t) for t in IMAGE_TYPES.values()),
                                *PROTOBUF_TYPES.items()]:
        assert f"`{topic}`" in text and message_type.DESCRIPTOR.full_name in text
        if message_type.DESCRIPTOR.full_name.startswith("strainwatch."):
            assert {f.name for f in message_type.DESCRIPTOR.fields} <= named


def _threads() -> int:
    status = Path("/proc/self/status").read_text().splitlines()
    return int(next(line for line in status if line.startswith("Threads:")).split()[1])


def test_later_segments_get_their_layout_without_the_process_keeping_threads(tmp_path):
    # The Rerun SDK keeps two threads per blueprint it saves, for the life of the process: a
    # long run rotating segments grew by them. Later segments' layouts come from child processes.
    from daemon.segments import SegmentedRecorder

    rec = SegmentedRecorder(tmp_path, chunk_size=1 << 20)
    before = _threads()
    for _ in range(3):
        rec.close_segment()
        rec.open_segment()
    rec.close_segment()
    assert _threads() == before
    wanted = [tmp_path / f"run-000{k}.rbl" for k in (1, 2, 3)]
    deadline = time.monotonic() + 120
    while not all(p.exists() and p.stat().st_size > 0 for p in wanted) and time.monotonic() < deadline:
        time.sleep(0.2)
    for p in [tmp_path / "run.rbl", *wanted]:
        assert p.read_bytes()[:4] == (tmp_path / "run.rbl").read_bytes()[:4]  # an .rrd stream
