"""The daemon's seams are types: event kinds from one enum, queue items of small classes that the
consumers dispatch on (an unknown one reported, never skipped), counters that several threads add
to without losing a count, and diagnostics through ``logging`` set up once."""
from __future__ import annotations

import ast
import io
import json
import logging
import queue
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from jsonschema import Draft202012Validator

import drivers
from daemon.config import load_config
from daemon.diagnostics import LOG_LEVEL_VARIABLE, configure_logging
from daemon.events import ERROR_KINDS, WARNING_KINDS, Event, EventKind, UnknownEventKind, device_event_kind
from daemon.log_messages import EVENT_LEVELS
from daemon.log_schemas import EVENT_SCHEMA
from daemon.mcap_log import EVENTS_TOPIC, read_messages
from daemon.pipeline import Run
from daemon.queue_items import (END, RecordFrame, RecordLoad, RecordMetadata, RecordResult,
                                SetRecording, StatusReport, UnexpectedItem, ViewDrop, ViewLoad,
                                item_name, item_stamp)
from daemon.run_health import FAULT_KINDS, NOTICE_KINDS
from daemon.workers import Count, Tally, put_or_count
from drivers.base import Frame, LoadSample
from drivers.file_camera import FileCamera
from drivers.line_reader import EVENT_KINDS as READER_KINDS
from rundata import demo_config

DRIVERS = Path(drivers.__file__).parent


# --- event kinds -----------------------------------------------------------------------------

def test_an_event_is_logged_byte_for_byte_as_the_plain_strings_were():
    e = Event(EventKind.NO_LOAD, "load", "no load for 1.2 s", 12.5)
    plain = {"host_time": 12.5, "kind": "no-load", "source": "load", "text": "no load for 1.2 s"}
    for sep in ((",", ":"), (", ", ": ")):
        assert json.dumps(e.to_json(), separators=sep) == json.dumps(plain, separators=sep)
    assert f"{e.kind}: {e.text}" == "no-load: no load for 1.2 s" and str(e.kind) == "no-load"
    assert EventKind("end-of-test") is EventKind.END_OF_TEST


def test_an_unknown_kind_cannot_be_emitted():
    with pytest.raises(TypeError, match="must be an EventKind"):
        Event("fault", "camera", "a plain string, even a known one", 0.0)  # type: ignore[arg-type]
    with pytest.raises(UnknownEventKind, match=r"'unpluged'.*add it to daemon.events.EventKind"):
        device_event_kind("unpluged", "camera")
    assert isinstance(UnknownEventKind("x"), ValueError)
    assert device_event_kind("late-reply", "load") is EventKind.LATE_REPLY


def _string_kinds(node: ast.AST) -> list[str]:
    """The string constants a kind expression can be (``"a" if c else "b"``: both)."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]
    if isinstance(node, ast.IfExp):
        return _string_kinds(node.body) + _string_kinds(node.orelse)
    return []


def _driver_event_kinds() -> dict[str, str]:
    """Every kind literal the drivers report from ``events()``, with the file each is in:
    ``_event("kind", ...)`` calls and ``(time, "kind", text)`` tuples (the time not a literal)."""
    found: dict[str, str] = {}
    for path in DRIVERS.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Call) and node.args and (
                    getattr(node.func, "attr", None) == "_event"
                    or getattr(node.func, "id", None) == "_event"):
                kinds = _string_kinds(node.args[0])
            elif isinstance(node, ast.Tuple) and len(node.elts) == 3 \
                    and not isinstance(node.elts[0], ast.Constant):
                kinds = _string_kinds(node.elts[1])
            else:
                continue
            for kind in kinds:
                found.setdefault(kind, path.name)
    return found


def test_every_kind_a_driver_reports_is_an_event_kind():
    kinds = _driver_event_kinds()
    # the scan finds what it must (else it would pass by finding nothing)
    assert {"lost", "incomplete", "image-size", "dropped", "fault", "no-reply",
            "profile-mismatch", "overload", "queue-overflow"} <= kinds.keys()
    known = {k.value for k in EventKind}
    unknown = {k: where for k, where in kinds.items() if k not in known}
    assert not unknown, f"driver event kinds missing from EventKind: {unknown}"
    assert set(READER_KINDS) <= known
    # a simulated UTM that finished hangs up as end-of-test (in a comprehension)
    assert kinds["end-of-test"] == "pty_source.py"


def test_the_kind_sets_are_made_of_event_kinds():
    for kinds in (FAULT_KINDS, NOTICE_KINDS, ERROR_KINDS, WARNING_KINDS, EVENT_LEVELS.keys()):
        assert kinds and all(isinstance(k, EventKind) for k in kinds)
    assert not ERROR_KINDS & WARNING_KINDS and FAULT_KINDS < NOTICE_KINDS
    # a lookup by the string read back from a log finds the member
    assert EVENT_LEVELS["fault"] == EVENT_LEVELS[EventKind.FAULT] and "no-load" in NOTICE_KINDS


def test_the_events_schema_lists_exactly_the_enum():
    v = Draft202012Validator(EVENT_SCHEMA)
    kind = EVENT_SCHEMA["properties"]["kind"]
    assert kind["enum"] == [k.value for k in EventKind] and len(kind["enum"]) == len(EventKind) == 42
    assert all(f"{k.value}: {k.description}" in kind["description"] for k in EventKind)
    for k in EventKind:
        assert v.is_valid(json.loads(json.dumps(Event(k, "daemon", "x", 1.0).to_json())))
    assert not v.is_valid({"host_time": 1.0, "kind": "unit change", "source": "load", "text": ""})


# --- queue items -----------------------------------------------------------------------------

def _frame(index: int = 3, host_time: float = 7.25) -> Frame:
    return Frame(index=index, host_time=host_time, image=np.full((32, 48), 128, np.uint8))


def test_item_stamps_and_names_are_those_of_what_they_carry():
    sample = LoadSample(host_time=4.5, load_n=12.0)
    assert item_stamp(RecordFrame(_frame())) == 7.25
    assert item_stamp(RecordLoad(sample, sync_time=4.4)) == 4.5
    assert item_stamp(Event(EventKind.MARK, "control", "yield seen", 9.0)) == 9.0
    assert item_stamp(StatusReport({"host_time": 11.0})) == 11.0
    assert item_stamp(RecordMetadata("a", {})) is None and item_stamp(SetRecording(True)) is None
    assert [item_name(i) for i in (RecordFrame(_frame()), ViewLoad(sample), ViewDrop(), END)] == \
        ["frame", "load", "drop", "end"]
    assert item_name(("frame", None)) == "tuple"
    with pytest.raises(AttributeError):
        RecordFrame(_frame()).frame = _frame(4)  # type: ignore[misc]  (frozen)
    assert isinstance(UnexpectedItem("recorder", 1), TypeError)


@pytest.fixture()
def run(tmp_path):
    """A real Run (not started) over a real file camera, its MCAP in ``tmp_path/run``."""
    images = tmp_path / "images"
    images.mkdir()
    for i in range(2):
        cv2.imwrite(str(images / f"img_{i}.png"), np.full((48, 64), 100 + i, np.uint8))
    config = load_config(demo_config(tmp_path, field={"enabled": False}))
    (tmp_path / "run").mkdir()
    r = Run(config, camera=FileCamera(images), load_source=None, out_dir=tmp_path / "run")
    yield r
    r.stop_event.set()


def _wait_for(predicate, what: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"waited {timeout} s for {what}"
        time.sleep(0.01)


def test_the_recorder_reports_an_item_it_does_not_handle_and_records_on(run, capsys):
    worker = threading.Thread(target=run._record)
    worker.start()
    run._record_q.put(("metadata", ("strainwatch.old", {"a": "b"})))  # yesterday's tuple
    run._record_q.put(RecordFrame(_frame(index=0, host_time=time.monotonic())))
    _wait_for(lambda: run.summary.dropped.get("unexpected") == 1, "the report")
    run.event(EventKind.MARK, "control", "after it")
    run._record_q.put(END)
    worker.join(timeout=60)
    assert not worker.is_alive()
    err = capsys.readouterr().err
    said = ("the recorder was given a tuple, which it does not handle; this is a defect of "
            "strainwatch: please report it with this message")
    assert f"strainwatch: {said}\n" in err
    events = [m for topic, _, m in read_messages(run.out_dir / "run.mcap") if topic == EVENTS_TOPIC]
    assert [(e["kind"], e["source"], e["text"]) for e in events] == [
        ("error", "daemon", said), ("mark", "control", "after it")]
    assert run.summary.frames_recorded == 1  # the frame after it was recorded, the file closed


def test_the_live_view_refuses_an_item_it_does_not_handle(run, capsys):
    with pytest.raises(UnexpectedItem, match="the live view was given a tuple"):
        run._draw(("load", LoadSample(host_time=1.0, load_n=2.0)))
    with pytest.raises(UnexpectedItem, match="given a RecordFrame"):  # a record item, not a view one
        run._draw(RecordFrame(_frame()))
    with pytest.raises(UnexpectedItem, match="the recorder was given a ViewDrop"):
        run._write(ViewDrop())
    assert capsys.readouterr().err == ""


def test_record_items_are_written_as_before(run):
    """A typed result and a metadata record land where the tuples' did."""
    run._write(RecordMetadata("strainwatch.test", {"k": "v"}))
    run._write(SetRecording(False))
    assert not run.recorder.recording
    item = run._record_q.get_nowait()  # the recording event the switch logs
    assert isinstance(item, Event) and item.kind is EventKind.RECORDING
    assert item.text == f"recording stopped: {run.recorder.closed_segments[-1]}"
    with pytest.raises(UnexpectedItem):
        run._write(RecordResult)  # the class, not an item of it


# --- counters shared by threads --------------------------------------------------------------

THREADS, EACH = 8, 5000


def _hammer(fn, each: int = EACH) -> None:
    start = threading.Barrier(THREADS)

    def work(i: int) -> None:
        start.wait()
        for _ in range(each):
            fn(i)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(THREADS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def test_a_tally_added_to_from_many_threads_loses_no_count():
    tally = Tally()
    _hammer(lambda i: (tally.add("view"), tally.add(f"thread{i % 2}", 2)))
    assert tally.snapshot() == {"view": THREADS * EACH, "thread0": THREADS * EACH,
                                "thread1": THREADS * EACH}
    assert dict(tally) == tally.snapshot() and tally.get("absent", 0) == 0 and len(tally) == 3
    # printed as the dict was ("DROPPED: {...}" in the summary)
    assert f"{Tally({'view': 2})}" == repr({"view": 2}) == repr(Tally({"view": 2}))


def test_a_count_added_to_from_many_threads_loses_none():
    count = Count()
    _hammer(lambda i: count.add())
    assert count.value == THREADS * EACH


def test_items_dropped_by_many_threads_are_counted_exactly():
    q: queue.Queue = queue.Queue(maxsize=10)
    tally = Tally()
    _hammer(lambda i: put_or_count(q, i, tally, "view"))
    assert q.qsize() == 10 and tally["view"] == THREADS * EACH - 10


def test_reconnections_from_the_camera_and_load_threads_all_count(run):
    each = 1000  # each is an event too: fewer than the record queue holds
    _hammer(lambda i: run._device_event(EventKind.RECONNECTED, ("camera", "load")[i % 2], "back"),
            each)
    assert run.summary.restarts == THREADS * each == run.status()["restarts"]
    assert run._record_q.qsize() == THREADS * each  # every one logged


# --- diagnostics -----------------------------------------------------------------------------

@pytest.fixture()
def restore_logging():
    saved = {n: (lg.handlers[:], lg.level, lg.propagate)
             for n in ("daemon", "drivers") for lg in [logging.getLogger(n)]}
    yield
    for n, (handlers, level, propagate) in saved.items():
        lg = logging.getLogger(n)
        lg.handlers[:] = handlers
        lg.setLevel(level)
        lg.propagate = propagate


def test_diagnostics_go_through_logging_at_the_level_asked(restore_logging):
    out = io.StringIO()
    assert configure_logging("info", stream=out) == logging.INFO
    configure_logging("INFO", stream=out)  # once more: still one handler, no line twice
    logging.getLogger("daemon.segments").info("segment %d opened", 2)
    logging.getLogger("daemon.supervision").debug("not at info")
    logging.getLogger("drivers.serial_load").warning("a driver's too")
    assert out.getvalue().splitlines() == [
        "strainwatch: INFO: daemon.segments: segment 2 opened",
        "strainwatch: WARNING: drivers.serial_load: a driver's too"]
    with pytest.raises(ValueError, match=rf"{LOG_LEVEL_VARIABLE}='loud' is not a log level"):
        configure_logging("loud")


def test_a_bad_log_level_stops_the_command_line_with_the_fix(monkeypatch, capsys, restore_logging):
    from daemon.cli import main

    monkeypatch.setenv(LOG_LEVEL_VARIABLE, "verbose")
    assert main(["recover", "/nonexistent.mcap"]) == 2
    assert capsys.readouterr().err == ("strainwatch: STRAINWATCH_LOG='verbose' is not a log level: "
                                       "use one of debug, info, warning, error (or leave it unset)\n")


def test_the_daemons_threads_and_sinks_log_under_their_module_names():
    import daemon.field_worker
    import daemon.pipeline
    import daemon.segments
    import daemon.supervision
    import daemon.workers

    for module in (daemon.pipeline, daemon.workers, daemon.supervision, daemon.field_worker,
                   daemon.segments):
        assert module.logger is logging.getLogger(module.__name__)


def test_after_a_failed_recording_an_unexpected_item_is_still_reported(run, capsys):
    run.recording_error = "OSError: [Errno 28] No space left on device"  # nothing is written now
    worker = threading.Thread(target=run._record)
    worker.start()
    run._record_q.put(RecordFrame(_frame()))
    run._record_q.put(("frame", None))
    _wait_for(lambda: run.summary.dropped.get("unexpected") == 1, "the report")
    run._record_q.put(END)
    worker.join(timeout=60)
    assert run.summary.dropped.snapshot() == {"frames_not_recorded": 1, "unexpected": 1}
    assert "strainwatch: the recorder was given a tuple" in capsys.readouterr().err
