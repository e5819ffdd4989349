"""The JSON schemas of the log's JSON channels: every key declared and typed, units in the text.

Foxglove builds its message-path completion and its plot fields from these schemas, and
``docs/log-schema.md`` is their reading guide. ``additionalProperties: false`` throughout: a key
the daemon writes but the schema does not declare is a defect, and the tests validate every
message of a real run against its channel's schema to find one.

Clocks (see ``docs/log-schema.md``): ``host_time`` and ``sync_time`` are seconds of the host's
CLOCK_MONOTONIC (not Unix time); an MCAP log time is the same instant as nanoseconds since the Unix
epoch, ``(host_time + offset) * 1e9`` with the file's one offset (metadata ``strainwatch.clock``).
"""
from __future__ import annotations

from typing import Any

from daemon.events import EventKind

_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


def _num(description: str, *, nullable: bool = False) -> dict[str, Any]:
    return {"type": ["number", "null"] if nullable else "number", "description": description}


def _int(description: str, *, nullable: bool = False, minimum: int | None = 0) -> dict[str, Any]:
    out: dict[str, Any] = {"type": ["integer", "null"] if nullable else "integer",
                           "description": description}
    if minimum is not None:
        out["minimum"] = minimum
    return out


def _str(description: str, *, nullable: bool = False, enum: list[str] | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": ["string", "null"] if nullable else "string",
                           "description": description}
    if enum is not None:
        out["enum"] = enum + ([None] if nullable else [])
    return out


def _pair(description: str, item: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"type": "array", "items": item or {"type": "number"}, "minItems": 2, "maxItems": 2,
            "description": description}


def _object(title: str | None, description: str, properties: dict[str, Any], *,
            optional: tuple[str, ...] = (), nullable: bool = False) -> dict[str, Any]:
    """An object with exactly ``properties``; all required except ``optional``."""
    out: dict[str, Any] = {"type": ["object", "null"] if nullable else "object",
                           "description": description, "properties": properties,
                           "required": [k for k in properties if k not in optional],
                           "additionalProperties": False}
    if title is not None:
        out = {"$schema": _SCHEMA_DIALECT, "title": title, **out}
    return out


def _array(description: str, item: dict[str, Any], *, nullable: bool = False) -> dict[str, Any]:
    return {"type": ["array", "null"] if nullable else "array", "items": item,
            "description": description}


_HOST_TIME = ("s, host CLOCK_MONOTONIC (not Unix time); the message's MCAP log time is this "
              "instant as Unix-epoch ns")
_POINT_STATUS = ["converged", "diverged", "lost", "masked", "low_correlation"]
_DOT_STATUS = ["reference", "tracked", "lost", "recovered", "new"]

LOAD_SCHEMA = _object("strainwatch.LoadSample", "One raw reading of the load source, as received.", {
    "host_time": _num(f"{_HOST_TIME}. When the reading was taken, as well as the host can tell: "
                      "a streaming device's line is stamped when its first byte went on the wire "
                      "(the read time less the line's wire time at the baud rate), a polled "
                      "device's reply at the midpoint of the query-reply window"),
    "sync_time": _num("s, host CLOCK_MONOTONIC. The device's own time mapped onto the host clock "
                      "(lower-envelope fit, never later than host_time); equal to host_time for a "
                      "device that sends no time. Loads at frames are interpolated on this clock"),
    "device_time": _num("s, the device's own clock as it sent it (its epoch is the device's; the "
                        "simulated UTM: controller time), null if the device sends none",
                        nullable=True),
    "load_n": _num("N, the load as the device sent it (not tared)"),
    "position_mm": _num("mm, crosshead position, null if the device sends none", nullable=True),
    "raw": _str("the line as received, without its terminator"),
    "round_trip_s": _num("s, a polled device: from the query to the reply's receipt (the stamp is "
                         "within half of it of the measurement); null for a streaming device",
                         nullable=True),
    "late": {"type": "boolean", "description": "a poll reply read late (after the wait for it, or "
             "with a round trip far above the usual: the reader was starved); its stamp is less "
             "certain by its round trip"},
    "overload": {"type": "boolean", "description": "the device flagged the reading as beyond its "
                 "range (Imada judgement E, the simulated UTM's OVERLOAD): kept, so the peak is "
                 "not lost, but beyond the load cell's rating"},
})

_EXTENSOMETER = _object(None, "The virtual extensometer between two gauge marks; null without one.", {
    "point_a": _pair("px, gauge mark A on the reference image (x, y)"),
    "point_b": _pair("px, gauge mark B on the reference image (x, y)"),
    "current_a": _pair("px, mark A in this frame (x, y); NaN-free only when status is converged",
                       {"type": ["number", "null"]}),
    "current_b": _pair("px, mark B in this frame (x, y)", {"type": ["number", "null"]}),
    "l0_px": _num("px, gauge length on the reference image"),
    "length_px": _num("px, gauge length in this frame; null when lost", nullable=True),
    "strain": _num("engineering strain (L - L0) / L0, a fraction (0.01 = 1 %); on the specimen "
                   "plane in mm with a calibration, else in image px; null when lost", nullable=True),
    "status": _str("converged: both marks tracked; lost: a mark could not be tracked",
                   enum=["converged", "lost"]),
    "zncc": _pair("zero-normalised cross-correlation of each mark's subset (median over its band), "
                  "1 = perfect match; null where no subset converged", {"type": ["number", "null"]}),
    "band_points_used": _pair("subsets of each mark's band that converged and were used (only "
                              "with a band)", {"type": "integer", "minimum": 0}),
    "transverse_strain": _num("engineering strain across the specimen (width change / width), a "
                              "fraction; from the transverse extensometer's rows or the bands "
                              "(only with either); null when lost", nullable=True),
    "reference_frames": _int("frames at rest averaged into the reference this frame was measured "
                             "against (only with tracking.reference_frames > 1)", minimum=1),
    "l0_mm": _num("mm, gauge length on the specimen plane (only with a calibration and converged)"),
    "length_mm": _num("mm, gauge length in this frame on the specimen plane (only with a "
                      "calibration and converged)"),
}, optional=("band_points_used", "transverse_strain", "reference_frames", "l0_mm", "length_mm"),
    nullable=True)

_DOT = _object(None, "One dot target.", {
    "id": _int("the dot's identity, kept across frames (reading order on the reference, from 0)"),
    "x": _num("px, centre x in this frame"),
    "y": _num("px, centre y in this frame"),
    "area_px": _num("px^2, the dot's area"),
    "status": _str("tracking state of the dot", enum=_DOT_STATUS),
    "x_mm": _num("mm, centre on the specimen plane (only with a calibration, not when lost)"),
    "y_mm": _num("mm, centre on the specimen plane (only with a calibration, not when lost)"),
}, optional=("x_mm", "y_mm"))

_DOT_PAIR = _object(None, "A dot extensometer: the distance between two dots.", {
    "a": _int("id of the first dot"),
    "b": _int("id of the second dot"),
    "distance_px": _num("px, distance in this frame; null when a dot is lost", nullable=True),
    "reference_px": _num("px, distance on the reference; null if a dot was not found there",
                         nullable=True),
    "strain": _num("engineering strain of the pair, a fraction; in mm with a calibration",
                   nullable=True),
    "distance_mm": _num("mm, distance on the specimen plane (only with a calibration)",
                        nullable=True),
    "reference_mm": _num("mm, reference distance on the specimen plane (only with a calibration)",
                         nullable=True),
}, optional=("distance_mm", "reference_mm"))


def _columns(description: str, *, nullable_items: bool = True) -> dict[str, Any]:
    return _array(description, {"type": ["number", "null"] if nullable_items else "number"})


_POINTS = _object(None, "The grid of tracked points: one entry per point in each array.", {
    "x": _columns("px, point x on the reference image", nullable_items=False),
    "y": _columns("px, point y on the reference image", nullable_items=False),
    "u": _columns("px, displacement in x since the reference; null where not converged"),
    "v": _columns("px, displacement in y since the reference; null where not converged"),
    "zncc": _columns("zero-normalised cross-correlation of the point's subset (1 = perfect); "
                     "null where none"),
    "status": _array("tracking outcome of each point", {"type": "string", "enum": _POINT_STATUS}),
})

RESULT_SCHEMA = _object("strainwatch.FrameResult", "The measurement of one analysed frame.", {
    "frame": _int("the camera's frame index (the same frame's image has the same log time)"),
    "host_time": _num(f"{_HOST_TIME}. The frame's exposure (or arrival, for a camera that gives "
                      "no better stamp); equal to its image's log time"),
    "test_time": _num("s since the run started (host_time less the run's start)"),
    "device_time": _num("s, the camera's own clock at exposure (simulated rig: test time), null "
                        "if it gives none", nullable=True),
    "load_n": _num("N, the load at the frame's time, interpolated between the two load samples "
                   "around it on the synchronised clock, net of tare_n; null without load",
                   nullable=True),
    "position_mm": _num("mm, crosshead position at the frame, interpolated like load_n",
                        nullable=True),
    "load_method": _str("how load_n was found: interpolated (between two samples), "
                        "extrapolated (the nearest sample, at most a few sample periods away), "
                        "no_load (no sample near the frame: the load source was gone or silent; "
                        "load_n is null) or none (no load source, or no sample yet)",
                        enum=["interpolated", "extrapolated", "no_load", "none"]),
    "tare_n": _num("N, the tare subtracted from load_n (strainwatch ctl tare)"),
    "extensometer": _EXTENSOMETER,
    "dots": _array("dot targets (with tracking.dots), null without", _DOT, nullable=True),
    "dot_pairs": _array("dot extensometers (tracking.dots.pairs), null without", _DOT_PAIR,
                        nullable=True),
    "calibration": _str("id of the calibration that mapped px to mm, null without one",
                        nullable=True),
    "points": _POINTS,
})

#: The kinds of event the daemon and its drivers write (daemon.events.EventKind), in words.
EVENT_KINDS = {kind.value: kind.description for kind in EventKind}

EVENT_SCHEMA = _object("strainwatch.Event", "Something that happened during the run.", {
    "host_time": _num(f"{_HOST_TIME}. When it happened"),
    "kind": _str("what happened: " + "; ".join(f"{k}: {v}" for k, v in EVENT_KINDS.items()),
                 enum=list(EVENT_KINDS)),
    "source": _str("who reported it: daemon, tracker, recorder, control, calibration, camera, "
                   "load"),
    "text": _str("the message, in words"),
})

STATUS_SCHEMA = _object("strainwatch.Status", "The daemon's health, every two seconds.", {
    "host_time": _num(f"{_HOST_TIME}. When the status was taken"),
    "uptime_s": _num("s since the run started"),
    "frames_captured": _int("frames read from the camera so far"),
    "frames_recorded": _int("frames written to the MCAP so far"),
    "frames_analysed": _int("frames measured so far"),
    "frames_skipped_by_analysis": _int("frames recorded but not measured (the analysis takes "
                                       "the newest frame)"),
    "dropped": {"type": "object", "additionalProperties": {"type": "integer", "minimum": 0},
                "description": "items dropped so far, by what (frames_not_recorded, view, "
                               "load_samples, events, status, unencodable, view_images_late, view_images_behind, "
                               "control, ...): a count each"},
    "frame_rate_hz": _num("Hz, frames captured over the last 2 s"),
    "load_samples": _int("load samples received so far"),
    "load_rate_hz": _num("Hz, load samples over the last 2 s"),
    "load_n": _num("N, the last load sample (not tared), null before the first", nullable=True),
    "tare_n": _num("N, the tare in force"),
    "strain": _num("the last extensometer strain, a fraction, null before the first",
                   nullable=True),
    "clock_fit": _object(None, "the load device's clock mapped onto the host's: host = a * "
                         "device + b (s); null until the device has sent two distinct times", {
                             "a": _num("s/s, clock rate ratio (1 + drift)"),
                             "b": _num("s, host time at device time 0"),
                             "samples": _int("load samples the fit was made from"),
                             "span_s": _num("s of host time those samples cover (the rate "
                                            "is only as good as this span)")},
                         nullable=True),
    "queue_record": _int("items waiting for the recorder"),
    "queue_view": _int("items waiting for the viewer"),
    "disk_free_mb": _num("MB (1e6 bytes) free on the output folder's disk, null if unknown",
                         nullable=True),
    "recording": {"type": "boolean", "description": "whether a segment is open (ctl stop closes it)"},
    "segment": _str("path of the segment being written, null while not recording", nullable=True),
    "frames_lost": _object(None, "frames the camera exposed (or shots it was fired for) but "
                           "never delivered, since the run started, by cause", {
                               "behind": _int("exposed, then overwritten before they were read "
                                              "(the computer fell behind)"),
                               "dropped": _int("lost by the camera, its driver or the link"),
                               "shots": _int("triggered shots that gave no picture"),
                               "total": _int("the sum")}),
    "no_load_s": _num("s without a load sample, while the load is missing; null while it "
                      "arrives", nullable=True),
    "restarts": _int("device reconnections so far"),
    "last_error": _str("the last device or recording error, null if none", nullable=True),
})
