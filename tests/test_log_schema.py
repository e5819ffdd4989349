"""The log's channels against their schemas, and against what viewers make of them.

One real run of the daemon (the demo's simulated tensile test in lock-step, with a calibration, so
every optional key of a result is there) is read back four ways: with the mcap reader and the
schemas embedded in the file (every JSON message validated, none may carry an undeclared key);
with protobuf decoding from the embedded descriptors (the viewers' channels agree with the JSON
they were made from); with Rerun's own MCAP importer (what ``rerun run.mcap`` shows); and with a
second, independent reader in TypeScript (@mcap/core and protobufjs, from the npm registry).
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import shutil
import subprocess
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
from jsonschema import Draft202012Validator
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from daemon.events import EventKind
from daemon.log_blueprint import layout_path
from daemon.log_messages import EVENT_LEVELS
from daemon.log_overlay import DOT_COLOUR, EXTENSOMETER_COLOUR, POINT_COLOURS
from daemon.mcap_log import JSON_SCHEMAS, PROTOBUF_TYPES
from rundata import demo_config, strainwatch

FRAMES = 24  # rest, 8 reference frames, arming, the hold and the first of the elastic range
JS_DIR = Path(__file__).parent / "js"


class _JsonDecoders(McapDecoderFactory):
    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


@dataclass(frozen=True)
class Msg:
    log_ns: int
    publish_ns: int
    value: object


@dataclass(frozen=True)
class Log:
    path: Path
    schemas: dict[str, tuple[str, str, bytes]]  # topic -> (schema name, schema encoding, data)
    messages: dict[str, list[Msg]]
    clock_offset_s: float

    def ns(self, host_time: float) -> int:
        return int(round((host_time + self.clock_offset_s) * 1e9))


def read_log(path: Path) -> Log:
    """Every message of ``path``, decoded from the schemas the file itself carries."""
    messages: dict[str, list[Msg]] = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), _JsonDecoders()])
        summary = reader.get_summary()
        schemas = {ch.topic: (summary.schemas[ch.schema_id].name, summary.schemas[ch.schema_id].encoding,
                              summary.schemas[ch.schema_id].data) for ch in summary.channels.values()}
        offset = float({m.name: m.metadata for m in reader.iter_metadata()}[
            "strainwatch.clock"]["monotonic_to_unix_offset_s"])
        for _, channel, message, value in reader.iter_decoded_messages(log_time_order=True):
            messages[channel.topic].append(Msg(message.log_time, message.publish_time, value))
    return Log(path, schemas, dict(messages), offset)


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Log:
    """The demo in lock-step with a 0.08 mm/px calibration: bands, transverse extensometer,
    reference frames, dots and dot pairs, the mm keys, the arming."""
    out = tmp_path_factory.mktemp("logschema")
    r = strainwatch("calibrate", "--mm-per-px", "0.08", "--out", str(out / "cal.yaml"))
    assert r.returncode == 0, r.stderr
    cfg = demo_config(out, speed=20.0)
    cfg.write_text(cfg.read_text() + "calibration: cal.yaml\n")
    r = strainwatch("run", "-c", str(cfg), "--headless", "--frames", str(FRAMES), "--out",
                    str(out / "run"))
    assert r.returncode == 0, r.stdout + r.stderr
    return read_log(out / "run" / "run.mcap")


# --- the JSON channels against their schemas -------------------------------------------------

def _validator(log: Log, topic: str) -> Draft202012Validator:
    name, encoding, data = log.schemas[topic]
    assert encoding == "jsonschema"
    schema = json.loads(data)
    assert schema == JSON_SCHEMAS[topic] and name == schema["title"]
    Draft202012Validator.check_schema(schema)
    return Draft202012Validator(schema)


def test_every_json_message_fits_its_channel_schema(demo):
    for topic in JSON_SCHEMAS:
        validator = _validator(demo, topic)
        assert demo.messages[topic], f"no {topic} messages"
        for m in demo.messages[topic]:
            errors = [f"{'/'.join(map(str, e.absolute_path))}: {e.message}"
                      for e in validator.iter_errors(m.value)]
            assert not errors, f"{topic} message at {m.log_ns}: {errors}"


def test_the_run_has_every_optional_key_the_schema_documents(demo):
    results = [m.value for m in demo.messages["/results"]]
    converged = [r["extensometer"] for r in results if r["extensometer"]["status"] == "converged"]
    assert len(converged) == len(results) == FRAMES
    for ext in converged:
        assert {"transverse_strain", "band_points_used", "reference_frames", "l0_mm",
                "length_mm"} <= ext.keys()
        assert ext["l0_mm"] == pytest.approx(50.0, abs=1e-9)  # 625 px at 0.08 mm/px
        assert ext["length_mm"] == pytest.approx(ext["l0_mm"] * (1 + ext["strain"]), rel=1e-12)
        assert ext["band_points_used"] == [9, 9]  # nine subsets across each mark
    assert {r["extensometer"]["reference_frames"] for r in results[8:]} == {8}
    assert all(r["calibration"] == "fixed-0.08mm/px" for r in results)
    assert all("x_mm" in d for r in results for d in r["dots"])
    kinds = [m.value["kind"] for m in demo.messages["/events"]]
    assert kinds[0] == "start" and "armed" in kinds and kinds[-1] == "stop"


def test_every_event_of_the_demo_has_a_kind_of_the_enum_and_no_other_kind_passes(demo):
    kinds = [m.value["kind"] for m in demo.messages["/events"]]
    assert set(kinds) <= {k.value for k in EventKind}, set(kinds) - {k.value for k in EventKind}
    # the run's own kinds, each where it belongs (the lock-step demo reconnects nothing)
    assert kinds.count("start") == kinds.count("armed") == kinds.count("stop") == 1
    validator = _validator(demo, "/events")
    assert validator.schema["properties"]["kind"]["enum"] == [k.value for k in EventKind]
    event = copy.deepcopy(demo.messages["/events"][0].value)
    assert validator.is_valid(event)
    event["kind"] = "started"  # a near miss of "start"
    assert not validator.is_valid(event)


@pytest.mark.parametrize("topic, where", [
    ("/results", ()), ("/results", ("extensometer",)), ("/results", ("dots", 0)),
    ("/results", ("dot_pairs", 0)), ("/results", ("points",)), ("/status", ()),
    ("/status", ("clock_fit",)), ("/load", ()), ("/events", ())])
def test_a_key_the_schema_does_not_declare_is_refused(demo, topic, where):
    validator = _validator(demo, topic)
    message = next(copy.deepcopy(m.value) for m in reversed(demo.messages[topic])
                   if all(_get(m.value, where[:i + 1]) is not None for i in range(len(where))))
    assert validator.is_valid(message)
    _get(message, where)["surprise_mm"] = 1.0
    assert not validator.is_valid(message), f"an extra key at {topic} {where} passed"


def _get(obj, where):
    for k in where:
        obj = obj[k]
    return obj


# --- the viewers' channels against the JSON they were made from -------------------------------

def test_each_event_is_a_foxglove_log_with_its_level(demo):
    events, logs = demo.messages["/events"], demo.messages["/log"]
    assert demo.schemas["/log"][:2] == ("foxglove.Log", "protobuf")
    assert [m.log_ns for m in logs] == [m.log_ns for m in events]
    for e, lg in zip(events, logs):
        assert lg.value.message == f"{e.value['kind']}: {e.value['text']}"
        assert lg.value.name == e.value["source"]
        assert lg.value.level == EVENT_LEVELS.get(e.value["kind"], 2)  # INFO
        # the event's instant; the log time is that, or the previous event's if later
        assert lg.value.timestamp.ToNanoseconds() == lg.publish_ns == e.publish_ns \
            == demo.ns(e.value["host_time"]) <= lg.log_ns
    assert all(a <= b for a, b in zip([m.log_ns for m in logs], [m.log_ns for m in logs][1:]))
    levels = {e.value["kind"]: lg.value.level for e, lg in zip(events, logs)}
    assert levels["armed"] == levels["start"] == 2 and levels.get("partial", 3) == 3  # WARNING


def test_the_plot_channels_carry_the_logged_numbers(demo):
    loads, plot = demo.messages["/load"], demo.messages["/plot/load"]
    assert len(plot) == len(loads) > 100
    for j, p in zip(loads, plot):
        assert p.log_ns == j.log_ns and p.value.load_n == j.value["load_n"]
        assert p.value.HasField("load_n")  # a load of 0 N is written, not left to the default
        assert p.value.position_mm == j.value["position_mm"]
        # publish time: when the load was measured, on the synchronised clock
        assert p.publish_ns == j.publish_ns == demo.ns(j.value["sync_time"])
    assert sum(j.publish_ns != j.log_ns for j in loads) > 0.5 * len(loads)  # the device's clock
    results, strains = demo.messages["/results"], demo.messages["/plot/strain"]
    assert [s.log_ns for s in strains] == [r.log_ns for r in results]
    for r, s in zip(results, strains):
        ext, v = r.value["extensometer"], s.value
        # a frame without a load (before the first sample, or the load source gone) has none
        assert (v.frame, v.test_time_s, _present(v, "load_n")) == (
            r.value["frame"], r.value["test_time"], r.value["load_n"])
        assert v.strain_percent == pytest.approx(100 * ext["strain"], rel=1e-15)
        assert v.transverse_strain_percent == pytest.approx(100 * ext["transverse_strain"], rel=1e-15)
        assert list(v.dot_pair_strain_percent) == pytest.approx(
            [100 * p["strain"] for p in r.value["dot_pairs"]], rel=1e-15)
    assert strains[-1].value.strain_percent > 0.05  # the test was under way


def _present(message, field: str):
    """A field's value, or None where an ``optional`` field (explicit presence) is not set."""
    if message.DESCRIPTOR.fields_by_name[field].has_presence and not message.HasField(field):
        return None
    return getattr(message, field)


def _rgb(c) -> tuple[int, int, int]:
    return round(c.r * 255), round(c.g * 255), round(c.b * 255)


def test_the_annotations_draw_the_results_on_their_image(demo):
    images = {m.log_ns: m.value for m in demo.messages["/camera/image"]}
    annotations = demo.messages["/camera/annotations"]
    assert len(annotations) == len(demo.messages["/results"])
    for r, a in zip(demo.messages["/results"], annotations):
        res, ann = r.value, a.value
        assert a.log_ns == r.log_ns and r.log_ns in images  # drawn on the frame it measured
        assert ann.timestamp.ToNanoseconds() == images[r.log_ns].timestamp.ToNanoseconds() == r.log_ns
        pts = res["points"]
        by_type = defaultdict(list)
        for p in ann.points:
            by_type[p.type].append(p)
        (grid,) = by_type[1]  # POINTS
        assert len(grid.points) == len(pts["x"]) > 10
        for k, (p, colour) in enumerate(zip(grid.points, grid.outline_colors)):
            moved = pts["u"][k] is not None
            assert (p.x, p.y) == pytest.approx((pts["x"][k] + (pts["u"][k] if moved else 0),
                                               pts["y"][k] + (pts["v"][k] if moved else 0)))
            assert _rgb(colour) == POINT_COLOURS[pts["status"][k]]
        (line,) = by_type[3]  # LINE_STRIP: the extensometer
        ext = res["extensometer"]
        assert [(q.x, q.y) for q in line.points] == [tuple(ext["current_a"]), tuple(ext["current_b"])]
        assert _rgb(line.outline_color) == EXTENSOMETER_COLOUR
        texts = [t.text for t in ann.texts]
        assert texts[0] == f"{100 * ext['strain']:.3f} %"
        dots = [d for d in res["dots"] if d["status"] != "lost"]
        assert [(c.position.x, c.position.y) for c in ann.circles] == [(d["x"], d["y"]) for d in dots]
        assert texts[1:] == [str(d["id"]) for d in dots] == ["0", "1", "2", "3"]


def test_the_frames_are_raw_grey_pixels_of_the_simulated_camera(demo):
    """The default recording: foxglove.RawImage, mono8, rows of width bytes, stamped with their
    log time; the pixels are the simulated camera's (the speckled gauge section)."""
    assert demo.schemas["/camera/image"][:2] == ("foxglove.RawImage", "protobuf")
    assert demo.schemas["/camera/overlay"][:2] == ("foxglove.CompressedImage", "protobuf")
    frames = demo.messages["/camera/image"]
    assert len(frames) == FRAMES
    for m in frames:
        v = m.value
        assert (v.width, v.height, v.encoding, v.step, v.frame_id) == (1280, 800, "mono8", 1280, "camera")
        assert len(v.data) == v.step * v.height and v.timestamp.ToNanoseconds() == m.log_ns
    pixels = np.frombuffer(frames[-1].value.data, np.uint8).reshape(800, 1280)
    assert 60 < pixels[350:450, 300:900].mean() < 200 and pixels[350:450, 300:900].std() > 20


def test_the_overlay_is_a_transparent_png_of_the_frame_with_the_drawing(demo):
    images = {m.log_ns: m.value for m in demo.messages["/camera/image"]}
    overlays = demo.messages["/camera/overlay"]
    assert len(overlays) == len(demo.messages["/results"])
    for r, o in zip(demo.messages["/results"][-3:], overlays[-3:]):
        assert o.log_ns == r.log_ns and o.value.format == "png" and o.value.frame_id == "camera"
        frame = images[r.log_ns]  # a RawImage
        bgra = cv2.imdecode(np.frombuffer(o.value.data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert bgra.shape == (frame.height, frame.width, 4)
        alpha = bgra[..., 3]
        assert 0 < np.count_nonzero(alpha) < 0.05 * alpha.size  # a drawing, not a picture
        assert len(o.value.data) < 20_000
        ext = r.value["extensometer"]
        mid = np.round(np.mean([ext["current_a"], ext["current_b"]], axis=0)).astype(int)
        line = bgra[mid[1] - 1:mid[1] + 2, mid[0]]
        assert (line[:, 3] == 255).all() and tuple(line[1, 2::-1]) == EXTENSOMETER_COLOUR
        dot = r.value["dots"][1]
        ring = bgra[int(round(dot["y"])), :, :][int(dot["x"]) - 15:int(dot["x"]) + 16]
        assert any(tuple(px[2::-1]) == DOT_COLOUR for px in ring if px[3] == 255)
        k = r.value["points"]["status"].index("converged")
        p = r.value["points"]
        x, y = round(p["x"][k] + p["u"][k]), round(p["y"][k] + p["v"][k])
        assert tuple(bgra[y, x, 2::-1]) == POINT_COLOURS["converged"] and bgra[y, x, 3] == 255
        assert bgra[5, 5, 3] == 0  # far from the specimen: transparent


# --- what Rerun's MCAP importer makes of the file -------------------------------------------

def _rerun_columns(path: Path) -> dict[str, dict[str, list]]:
    import pyarrow as pa
    from rerun.chunk import McapReader

    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in McapReader(path).stream():
        batch = chunk.to_record_batch()
        for field, column in zip(batch.schema, batch.columns):
            if pa.types.is_temporal(field.type):
                column = column.cast(pa.int64())
            out[chunk.entity_path][field.name].extend(column.to_pylist())
    return out


def test_rerun_opens_the_images_the_events_and_the_numbers(demo):
    from rerun.encodings import ChannelDatatype, ColorModel

    cols = _rerun_columns(demo.path)
    # the frames (RawImage) become Images: their pixels as recorded, 8-bit grey (L, U8)
    frames, image = demo.messages["/camera/image"], cols["/camera/image"]
    assert "EncodedImage:blob" not in image
    assert [bytes(b[0]) for b in image["Image:buffer"]] == [m.value.data for m in frames]
    assert {(f[0]["width"], f[0]["height"], f[0]["color_model"], f[0]["channel_datatype"])
            for f in image["Image:format"]} == {(1280, 800, ColorModel.L.value, ChannelDatatype.U8.value)}
    # the overlay (CompressedImage, PNG) an EncodedImage
    assert len(cols["/camera/overlay"]["EncodedImage:blob"]) == len(demo.messages["/camera/overlay"])
    assert set(sum(cols["/camera/overlay"]["EncodedImage:media_type"], [])) == {"image/png"}
    # the overlay lies in the image's coordinate frame: one 2D space
    assert set(sum(cols["/camera/overlay"]["CoordinateFrame:frame"], [])) == \
        set(sum(cols["/camera/image"]["CoordinateFrame:frame"], []))
    # each event at its own instant (its Log timestamp) on Rerun's timestamp timeline. Two
    # events logged out of order share a log time (a channel's log time never goes back), and
    # Rerun may list those two either way round: its rows are compared in timestamp order
    by_instant = sorted(demo.messages["/log"], key=lambda m: m.publish_ns)
    log = cols["/log"]
    rows = sorted(zip(log["timestamp"], log["TextLog:text"]), key=lambda r: r[0])
    assert [text for _, texts in rows for text in texts] == [m.value.message for m in by_instant]
    assert [t for t, _ in rows] == [m.publish_ns for m in by_instant]
    levels = dict(zip(sum(cols["/log"]["TextLog:text"], []), sum(cols["/log"]["TextLog:level"], [])))
    assert {levels[m.value.message] for m in demo.messages["/log"]
            if m.value.message.startswith(("start:", "armed:"))} == {"INFO"}
    assert {levels[m.value.message] for m in demo.messages["/log"]
            if m.value.message.startswith("partial:")} <= {"WARN"}
    # our own protobuf schemas: struct components with every field, plottable by mapping
    loads = [row[0] for row in cols["/plot/load"]["strainwatch.plot.Load:message"] if row]
    assert [x["load_n"] for x in loads] == [m.value["load_n"] for m in demo.messages["/load"]]
    strains = [row[0] for row in cols["/plot/strain"]["strainwatch.plot.Strain:message"] if row]
    assert [x["strain_percent"] for x in strains] == pytest.approx(
        [100 * m.value["extensometer"]["strain"] for m in demo.messages["/results"]], rel=1e-15)
    # the JSON channels stay raw bytes in Rerun: that is why the protobuf copies exist
    assert "McapMessage:data" in cols["/results"]
    assert not [k for k in cols["/results"] if not k.startswith(("Mcap", "message_", "rerun."))]


def test_the_rerun_layout_maps_fields_that_exist(demo):
    from rerun.chunk import RrdReader

    path = layout_path(demo.path)
    assert path.name == "run.rbl"
    reader = RrdReader(str(path))
    (store,) = reader.blueprints()
    assert store.application_id == "run"  # Rerun's application id of run.mcap opened as a file
    fields = {f"{t.DESCRIPTOR.full_name}:message": {f.name for f in t.DESCRIPTOR.fields}
              for t in PROTOBUF_TYPES.values()}
    mapped = []
    for chunk in reader.stream(store=store):
        batch = chunk.to_record_batch()
        if "VisualizerInstruction:component_map" in batch.schema.names:
            for row in batch.column("VisualizerInstruction:component_map").to_pylist():
                mapped += row or []
    assert {m["selector"] for m in mapped} == {".load_n", ".position_mm", ".strain_percent",
                                               ".transverse_strain_percent",
                                               ".dot_pair_strain_percent[]"}
    for m in mapped:
        assert m["target"] == "Scalars:scalars"
        assert m["selector"][1:].rstrip("[]") in fields[m["source_component"]], m


# --- a second reader: TypeScript, @mcap/core and protobufjs ------------------------------------

_NETWORK_ERRORS = ("ENOTFOUND", "EAI_AGAIN", "ETIMEDOUT", "ECONNREFUSED", "ECONNRESET",
                   "ENETUNREACH", "network")


@pytest.fixture(scope="module")
def ts_reader() -> Path:
    """The compiled reader in the user's cache (``~/.cache/strainwatch/``), installed from
    ``tests/js/package-lock.json`` by ``npm ci`` the first time (a few tens of seconds)."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("the TypeScript reader needs node and npm on PATH")
    sources = ["package.json", "package-lock.json", "tsconfig.json", "read_log.ts"]
    key = hashlib.sha256(b"".join((JS_DIR / s).read_bytes() for s in sources)).hexdigest()[:16]
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "strainwatch"
    built = cache / f"ts-reader-{key}"
    if not (built / "out" / "read_log.js").exists():
        work = cache / f"ts-reader-{key}.{os.getpid()}"
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir(parents=True)
        for s in sources:
            shutil.copy(JS_DIR / s, work / s)
        r = subprocess.run([npm, "ci", "--no-audit", "--no-fund", "--prefer-offline"], cwd=work,
                           capture_output=True, text=True, timeout=600)
        if r.returncode != 0:
            shutil.rmtree(work, ignore_errors=True)
            if any(e in r.stderr for e in _NETWORK_ERRORS):
                pytest.skip(f"the npm registry is unreachable: {r.stderr.strip()[-300:]}")
            pytest.fail(f"npm ci failed:\n{r.stdout}\n{r.stderr}")
        r = subprocess.run([node, "node_modules/typescript/bin/tsc", "-p", "."], cwd=work,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, f"the TypeScript reader does not compile:\n{r.stdout}{r.stderr}"
        try:
            work.rename(built)
        except OSError:  # another run built it meanwhile
            shutil.rmtree(work, ignore_errors=True)
    return built / "out" / "read_log.js"


def _same(a, b) -> bool:
    """Equal, floats to the last bit, NaN as JS's "NaN"."""
    if isinstance(a, float) and math.isnan(a):
        return b == "NaN"
    return a == b


def test_a_second_reader_in_typescript_decodes_every_channel_alike(demo, ts_reader):
    r = subprocess.run(["node", str(ts_reader), str(demo.path)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["library"] == "strainwatch"
    assert report["problems"] == []  # every JSON key declared, every required key there
    topics = report["topics"]
    # every channel with messages (a channel registered but unused, /field with the field off, has none)
    assert {t for t, v in topics.items() if v["messages"]} == set(demo.messages)
    for topic, msgs in demo.messages.items():
        ts = topics[topic]
        assert (ts["schema"], ts["schemaEncoding"]) == demo.schemas[topic][:2]
        assert [(int(m["logTime"]), int(m["publishTime"])) for m in ts["messages"]] == \
            [(m.log_ns, m.publish_ns) for m in msgs], topic
    for topic in JSON_SCHEMAS:
        assert [m["value"] for m in topics[topic]["messages"]] == [m.value for m in demo.messages[topic]]
    for ts_msg, m in zip(topics["/plot/strain"]["messages"], demo.messages["/plot/strain"]):
        v = ts_msg["value"]
        for field in ("frame", "test_time_s", "load_n", "strain_percent", "transverse_strain_percent"):
            expected = _present(m.value, field)
            assert (v.get(field) if expected is None else v[field]) == expected, field  # both unset, or equal
        assert all(map(_same, m.value.dot_pair_strain_percent, v["dot_pair_strain_percent"]))
    assert [m["value"]["load_n"] for m in topics["/plot/load"]["messages"]] == \
        [m.value.load_n for m in demo.messages["/plot/load"]]
    assert [(m["value"]["level"], m["value"]["name"], m["value"]["message"])
            for m in topics["/log"]["messages"]] == [
        (type(m.value).Level.Name(m.value.level), m.value.name, m.value.message)
        for m in demo.messages["/log"]]
    for ts_msg, m in zip(topics["/camera/annotations"]["messages"], demo.messages["/camera/annotations"]):
        v = ts_msg["value"]
        assert [[(q["x"], q["y"]) for q in p["points"]] for p in v["points"]] == \
            [[(q.x, q.y) for q in p.points] for p in m.value.points]
        assert [t["text"] for t in v["texts"]] == [t.text for t in m.value.texts]
    for topic in ("/camera/image", "/camera/overlay"):
        assert [m["value"]["data"]["bytes"] for m in topics[topic]["messages"]] == \
            [len(m.value.data) for m in demo.messages[topic]]
    assert [tuple(m["value"][k] for k in ("width", "height", "encoding", "step"))
            for m in topics["/camera/image"]["messages"]] == \
        [(m.value.width, m.value.height, m.value.encoding, m.value.step)
         for m in demo.messages["/camera/image"]]
