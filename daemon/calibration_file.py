"""The calibration file: human-readable, versioned YAML holding a camera model and/or a plane map.

Layout (version 1)::

    strainwatch_calibration: 1
    id: cal-3f2a9c01d4          # carried by every result in mm
    created: 2026-12-15T00:00:00Z
    camera:                     # optional (absent for fixed-scale / two-point set-ups)
      image_size: [800, 600]
      fx: 1000.0  fy: 1000.0  cx: 400.0  cy: 300.0  skew: 0.0
      distortion: {k1: ..., k2: ..., p1: ..., p2: ..., k3: ...}
      model: {radial_terms: 2, tangential: true, skew: false}
      rms_px: 0.045
      board: checkerboard:9x6:20
      coverage_hull_px: [[x, y], ...]
      images: [{name: ..., verdict: used, mean_error_px: ..., reason: ok}, ...]
    plane:                      # optional: pixel <-> mm on the specimen plane
      mode: plane homography | two-point scale | fixed scale
      homography: [[...], [...], [...]]
      axis_source: board | two points | image axes
"""
from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from dic_core.calibration import (BoardSpec, CalibrationOptions, CameraCalibration, ImageReport,
                                  ImageVerdict, calibration_id)
from dic_core.plane_mapping import PlaneMapping, ScaleMode

FORMAT_VERSION = 1
_KEY = "strainwatch_calibration"


class CalibrationFileError(ValueError):
    """A calibration file that cannot be read; the message names the file, the field and the fix."""


@dataclass(frozen=True)
class CalibrationFile:
    """What a calibration file holds: a camera model, a plane map, or both."""

    id: str
    camera: CameraCalibration | None = None
    plane: PlaneMapping | None = None


def _floats(a, digits: int | None = None) -> list:
    a = np.asarray(a, dtype=float)
    return (a if digits is None else np.round(a, digits)).tolist()


def _r(v: float, digits: int = 5):
    return None if v is None or not np.isfinite(v) else round(float(v), digits)


def write_calibration(path: str | Path, *, camera: CameraCalibration | None = None,
                      plane: PlaneMapping | None = None) -> str:
    """Write the calibration as YAML; returns its id."""
    if camera is None and plane is None:
        raise ValueError("nothing to write: give a camera calibration, a plane mapping or both")
    if camera is not None:
        cid = calibration_id(camera.camera_matrix, camera.distortion)
    else:
        cid = plane.calibration_id
    doc: dict = {_KEY: FORMAT_VERSION, "id": cid,
                 "created": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")}
    if camera is not None:
        K, d = camera.camera_matrix, camera.distortion
        doc["camera"] = {
            "image_size": [int(camera.image_size[0]), int(camera.image_size[1])],
            "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
            "skew": float(K[0, 1]),
            "distortion": dict(zip(["k1", "k2", "p1", "p2", "k3"], _floats(d[:5]))),
            "model": {"radial_terms": camera.options.radial_terms,
                      "tangential": camera.options.tangential, "skew": camera.options.skew},
            "rms_px": float(camera.rms_px),
            "board": str(camera.board) if camera.board else None,
            "coverage_hull_px": _floats(camera.coverage_hull_px, 2),
            "images": [{"name": r.name, "verdict": r.verdict.value,
                        "mean_error_px": _r(r.mean_error_px), "edge_blur_px": _r(r.edge_blur_px, 3),
                        "reason": r.reason} for r in camera.images],
        }
    if plane is not None:
        doc["plane"] = {"mode": plane.mode.value, "homography": _floats(plane.homography),
                        "axis_source": plane.axis_source, "calibration_id": plane.calibration_id}
    Path(path).write_text("# strainwatch calibration -- written by `strainwatch calibrate`\n"
                          + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    return cid


def _need(d: dict, key: str, where: str, path):
    if not isinstance(d, dict) or key not in d:
        raise CalibrationFileError(f"{path}: missing '{key}' in {where}; re-create the file with "
                                   "`strainwatch calibrate` or add the field")
    return d[key]


def _num(d, key, where, path) -> float:
    v = _need(d, key, where, path)
    try:
        return float(v)
    except (TypeError, ValueError):
        raise CalibrationFileError(f"{path}: {where}.{key} must be a number, got {v!r}") from None


def read_calibration(path: str | Path) -> CalibrationFile:
    """Read a calibration file, checking every field.

    Raises
    ------
    CalibrationFileError
        If the file is missing, not YAML, of another version, or a field is missing or malformed.
    """
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise CalibrationFileError(f"{p}: no such calibration file; run `strainwatch calibrate` "
                                   "first or fix the path") from None
    except yaml.YAMLError as e:
        raise CalibrationFileError(f"{p}: not valid YAML ({e}); fix the syntax or re-create it") from None
    if not isinstance(doc, dict) or _KEY not in doc:
        raise CalibrationFileError(f"{p}: not a strainwatch calibration (no '{_KEY}: {FORMAT_VERSION}' "
                                   "line); pass the file written by `strainwatch calibrate`")
    if doc[_KEY] != FORMAT_VERSION:
        raise CalibrationFileError(f"{p}: calibration format version {doc[_KEY]!r}, this strainwatch "
                                   f"reads version {FORMAT_VERSION}; re-run `strainwatch calibrate`")
    unknown = set(doc) - {_KEY, "id", "created", "camera", "plane"}
    if unknown:
        raise CalibrationFileError(f"{p}: unknown top-level keys {sorted(unknown)}; remove them")
    cid = str(_need(doc, "id", "the top level", p))
    camera = plane = None
    if doc.get("camera") is not None:
        c = doc["camera"]
        size = _need(c, "image_size", "camera", p)
        if not (isinstance(size, list) and len(size) == 2):
            raise CalibrationFileError(f"{p}: camera.image_size must be [width, height], got {size!r}")
        K = np.array([[_num(c, "fx", "camera", p), float(c.get("skew", 0.0)), _num(c, "cx", "camera", p)],
                      [0.0, _num(c, "fy", "camera", p), _num(c, "cy", "camera", p)], [0, 0, 1.0]])
        dd = _need(c, "distortion", "camera", p)
        dist = np.array([_num(dd, k, "camera.distortion", p) if k in ("k1", "k2") else
                         float(dd.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2", "k3")])
        m = c.get("model") or {}
        try:
            opts = CalibrationOptions(radial_terms=int(m.get("radial_terms", 2)),
                                      tangential=bool(m.get("tangential", True)),
                                      skew=bool(m.get("skew", False)))
        except ValueError as e:
            raise CalibrationFileError(f"{p}: camera.model: {e}") from None
        hull = np.asarray(c.get("coverage_hull_px") or np.empty((0, 2)), dtype=float).reshape(-1, 2)
        images = []
        for k, r in enumerate(c.get("images") or []):
            try:
                verdict = ImageVerdict(r.get("verdict", "used"))
            except ValueError:
                raise CalibrationFileError(f"{p}: camera.images[{k}].verdict {r.get('verdict')!r} "
                                           f"is not one of {[v.value for v in ImageVerdict]}") from None
            me, eb = r.get("mean_error_px"), r.get("edge_blur_px")
            images.append(ImageReport(k, str(r.get("name", "")), verdict, str(r.get("reason", "")),
                                      float("nan") if me is None else float(me),
                                      float("nan") if eb is None else float(eb)))
        board = BoardSpec.parse(c["board"]) if c.get("board") else None
        camera = CameraCalibration((int(size[0]), int(size[1])), K, dist,
                                   float(c.get("rms_px", float("nan"))), tuple(images), hull, opts,
                                   board)
    if doc.get("plane") is not None:
        q = doc["plane"]
        try:
            mode = ScaleMode(_need(q, "mode", "plane", p))
        except ValueError:
            raise CalibrationFileError(f"{p}: plane.mode must be one of "
                                       f"{[m.value for m in ScaleMode]}, got {q['mode']!r}") from None
        H = np.asarray(_need(q, "homography", "plane", p), dtype=float)
        if H.shape != (3, 3) or not np.all(np.isfinite(H)) or abs(np.linalg.det(H)) < 1e-300:
            raise CalibrationFileError(f"{p}: plane.homography must be an invertible 3x3 matrix")
        if mode is ScaleMode.PLANE_HOMOGRAPHY and camera is None:
            raise CalibrationFileError(f"{p}: plane mode 'plane homography' needs the camera "
                                       "section (intrinsics and distortion)")
        plane = PlaneMapping(mode, H, str(q.get("calibration_id", cid)),
                             camera_matrix=None if camera is None else camera.camera_matrix,
                             distortion=None if camera is None else camera.distortion,
                             coverage_hull_px=None if camera is None or len(camera.coverage_hull_px) < 3
                             else camera.coverage_hull_px,
                             axis_source=str(q.get("axis_source", "board")))
    if camera is None and plane is None:
        raise CalibrationFileError(f"{p}: holds neither 'camera' nor 'plane'; re-run `strainwatch calibrate`")
    return CalibrationFile(cid, camera, plane)


def load_plane_mapping(path: str | Path) -> PlaneMapping:
    """The pixel -> mm map of a calibration file, for the daemon's config (``calibration: PATH``).

    Raises
    ------
    CalibrationFileError
        If the file is unreadable or holds a camera model but no plane map.
    """
    cal = read_calibration(path)
    if cal.plane is None:
        raise CalibrationFileError(f"{path}: has a camera model but no plane map; re-run "
                                   "`strainwatch calibrate ... --plane-image IMG` (or give a scale)")
    return cal.plane
