"""The run configuration: validated models that forbid unknown keys.

A config is a YAML file (see ``configs/``). Every problem in it is reported at once, each with its
key path, e.g. ``tracking.extensometer.point_a: Field required``.
"""
from __future__ import annotations

import importlib.resources
import math
import typing
from pathlib import Path
from typing import Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator


class ConfigError(ValueError):
    """The configuration file is missing, unreadable or invalid; the message lists every problem."""


def _numeric(annotation) -> bool:
    """Whether a field's type holds numbers (int, float, or containers or unions of them)."""
    if annotation in (int, float):
        return True
    return any(_numeric(a) for a in typing.get_args(annotation) if isinstance(a, type)
               or typing.get_args(a))


def _refuse_bools_and_nan(value) -> None:
    if isinstance(value, bool):
        raise ValueError(f"{str(value).lower()} is not a number; give a number here")
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{value} is not a finite number; give a number here")
    if isinstance(value, (list, tuple)):
        for v in value:
            _refuse_bools_and_nan(v)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    @field_validator("*", mode="before")
    @classmethod
    def _numbers_are_numbers(cls, value, info):
        # pydantic turns true into 1 and accepts nan: `max_frames: true`, `step: .nan` are mistakes
        field = cls.model_fields.get(info.field_name)
        if field is not None and _numeric(field.annotation):
            _refuse_bools_and_nan(value)
        return value


#: How long a device that failed may stay away before the run stops (every device, one policy).
_GIVE_UP = dict(default=60.0, gt=0, le=86_400,
                description="seconds a failed device (unplugged, port gone) is tried again, with "
                            "at most 1 s between tries, before the run stops cleanly")


class CameraConfig(_Strict):
    #: The backend is chosen by the URL: sim://tensile?fps=10&mode=fast, file:///path/to/images?pace=fast
    url: str = Field(description="camera URL, e.g. sim://tensile or file:///data/run1")
    give_up_after_s: float = Field(**_GIVE_UP)


class LoadConfig(_Strict):
    #: sim://utm for the simulated machine, sim://mark10 (etc.) for a simulated device, or a serial
    #: port / pyserial URL (/dev/ttyUSB0, /dev/serial/by-id/..., socket://host:port).
    url: str | None = Field(default=None, description="load source URL; omit to run without load")
    baudrate: int | None = Field(default=None, gt=0,
                                 description="line speed; omit for the profile's (else 115200)")
    profile: str = Field(default="strainwatch-sim",
                         description="line profile: a shipped name (mark10, imada, omega-dp41, "
                                     "weighing-indicator, hx711-csv, generic-csv) or a YAML file")
    rate_hz: float = Field(default=50.0, gt=0, le=2000,
                           description="polls per second for a polled device (mark10, imada, "
                                       "omega-dp41); lines per second of a simulated source")
    paced: bool = Field(default=True,
                        description="the device's bytes reach the port at the baud rate (RS-232, "
                                    "USB-serial adapters): streamed lines are stamped when they "
                                    "started on the wire, not on receipt; false for native-USB "
                                    "devices whose baud rate is nominal")
    capacity_n: float | None = Field(
        default=None, gt=0, description="the load cell's rated capacity, N: a load above 1 % of it "
                                        "at the reference frame is warned about (loading under way); "
                                        "the simulated UTM reports overload beyond it")
    give_up_after_s: float = Field(**_GIVE_UP)
    garbage_rate: float = Field(default=0.0, ge=0, le=1, description="simulated sources only")
    unplug_after_s: float | None = Field(default=None, gt=0, description="simulated fault knob")
    unplug_for_s: float | None = Field(
        default=None, gt=0, description="simulated fault knob: with unplug_after_s, the port stays "
                                        "away this long before it can be opened again")

    @field_validator("profile")
    @classmethod
    def _known_profile(cls, profile: str) -> str:
        from drivers.line_profiles import get_profile

        get_profile(profile)  # a ValueError names the bad key of a YAML profile
        return profile


class SimulationConfig(_Strict):
    """The simulated rig behind sim:// devices: one seeded tensile test model and one machine clock.

    The rig holds the specimen at rest (no load, camera running) until the daemon is armed
    (kernels ready, reference taken, load arriving), then ``hold_s`` of test time more, then loads
    it. ``pacing: lock-step`` advances the test only as fast as the pipeline measures frames (every
    frame analysed, whatever the machine's speed: what tests use); ``wall`` runs it on the wall clock.
    """

    seed: int = 0
    speed: float = Field(default=5.0, gt=0, le=1000, description="test seconds per wall second")
    hold_s: float = Field(default=5.0, ge=0, le=3600,
                          description="test seconds at rest between arming and loading")
    pacing: Literal["wall", "lock-step"] = "wall"
    model: dict = Field(default_factory=dict, description="TensileTestModel fields to override")


class GaugeBandConfig(_Strict):
    """A band of subsets across the specimen at each gauge mark instead of one subset: each
    mark's displacement is an affine fit over its band (less noise; see
    ``dic_core.extensometer.mark_displacement``). Keep ``half_width_px`` plus half a subset
    inside the specimen's edges, and ``half_length_px`` plus half a subset inside the parallel
    section (the strain falls off beyond it and would bias the fit)."""

    half_length_px: float = Field(default=0.0, ge=0)
    half_width_px: float = Field(gt=0)
    step_px: float = Field(default=15.0, gt=0)


class TransverseConfig(_Strict):
    """A transverse extensometer: two rows of subsets along the gauge line, ``half_width_px``
    either side of it, over ``half_length_px`` either side of the gauge centre; the change of
    their separation is the width strain (Poisson's ratio, the r-value). Keep ``half_width_px``
    plus half a subset inside the specimen's edges and the rows inside the parallel section.
    ``half_length_px`` defaults to 40 % of the gauge length."""

    half_width_px: float = Field(gt=0)
    half_length_px: float | None = Field(default=None, ge=0)
    step_px: float = Field(default=25.0, gt=0)


class ExtensometerConfig(_Strict):
    """A two-point virtual extensometer, in reference-image pixels. With a ``band``, or a
    ``transverse`` extensometer, the width strain is measured too (a band measures it across
    its own width at each mark; ``transverse`` over the gauge length, with less noise)."""

    point_a: tuple[float, float]
    point_b: tuple[float, float]
    subset_size: int = Field(default=51, ge=11, le=301)
    band: GaugeBandConfig | None = None
    transverse: TransverseConfig | None = None

    @model_validator(mode="after")
    def _distinct(self):
        if self.point_a == self.point_b:
            raise ValueError("point_a and point_b are the same point; give two points a gauge length apart")
        return self


class GridConfig(_Strict):
    """A coarse grid of tracked points inside ``roi`` = [x_min, y_min, x_max, y_max] px."""

    roi: tuple[float, float, float, float]
    step: int = Field(default=80, ge=5)
    subset_size: int = Field(default=31, ge=11, le=301)

    @field_validator("roi")
    @classmethod
    def _ordered(cls, roi):
        return _ordered_roi(roi)


def _ordered_roi(roi):
    if roi is not None and (roi[2] <= roi[0] or roi[3] <= roi[1]):
        raise ValueError(f"roi {list(roi)} must be [x_min, y_min, x_max, y_max] with max > min")
    return roi


class DotsConfig(_Strict):
    """Dot targets (stuck-on dots, paper circles), found by threshold and tracked by identity.

    ``pairs`` lists target ids (numbered in reading order on the reference frame, from 0) whose
    distance makes a dot extensometer.
    """

    roi: tuple[float, float, float, float] | None = None
    polarity: Literal["dark", "bright"] = "dark"
    threshold: Literal["otsu", "adaptive", "manual"] = "otsu"
    manual_threshold: float | None = None
    min_area_px: float = Field(default=30.0, gt=0)
    max_area_px: float = Field(default=20_000.0, gt=0)
    min_circularity: float = Field(default=0.7, gt=0, le=1)
    min_contrast: float = Field(default=20.0, ge=0)
    centre: Literal["model-fit", "ellipse-fit", "grey-centroid", "binary-centroid"] = "model-fit"
    max_jump_px: float = Field(default=30.0, gt=0)
    pairs: list[tuple[int, int]] = Field(default_factory=list)

    @field_validator("roi")
    @classmethod
    def _ordered(cls, roi):
        return _ordered_roi(roi)

    @model_validator(mode="after")
    def _check(self):
        if self.threshold == "manual" and self.manual_threshold is None:
            raise ValueError("threshold: manual needs manual_threshold (a grey level)")
        if self.max_area_px <= self.min_area_px:
            raise ValueError("max_area_px must be larger than min_area_px")
        return self


class TrackingConfig(_Strict):
    extensometer: ExtensometerConfig | None = None
    grid: GridConfig | None = None
    dots: DotsConfig | None = None
    search_radius: int = Field(default=40, ge=2, le=400)
    #: A subset is accepted when its zero-normalised correlation with the reference reaches this
    #: (1: identical up to brightness and contrast). 0.9 suits a speckle pattern; a natural or
    #: low-contrast texture (a bare metal or composite surface, DSLR frames through glare)
    #: correlates lower at the same accuracy: 0.8 keeps its subsets. Below the threshold a point
    #: is low_correlation for that frame and tried again at the next.
    min_zncc: float = Field(default=0.9, ge=0.3, lt=1.0)
    #: The subsets' shape function. Unset (the default): ``auto`` for the grid and the field
    #: (affine subsets, quadratic where a subset is not affine, dic_core.shape_choice: the
    #: accuracy of quadratic subsets across a necking band, the noise of affine ones elsewhere,
    #: as `strainwatch analyze`), ``affine`` for the extensometer's gauge marks (with auto,
    #: the reference averaged over 8 frames at rest removes less of the marks' noise,
    #: tests/test_gauge_band.py: the score test switches a few band subsets frame by frame).
    #: Set, it applies to all of them.
    shape_function: Literal["auto", "affine", "quadratic"] | None = None

    @property
    def grid_shape_function(self) -> str:
        """The grid's and the field's shape function."""
        return self.shape_function or "auto"

    @property
    def extensometer_shape_function(self) -> str:
        """The gauge marks' (and the transverse extensometer's) shape function."""
        return self.shape_function or "affine"
    #: Frames of the specimen at rest averaged into the reference image (1: the first frame
    #: alone). The reference's own noise is in every later strain as a constant offset; the mean
    #: of 8 frames removes most of it (bench/extensometer.py --reference-frames). Collection
    #: stops, with an event, at the first frame where the tracked points have moved more than
    #: ``reference_rest_px`` (median displacement: the test has started); start strainwatch
    #: before the machine. The same check, at arming, warns that loading was under way.
    reference_frames: int = Field(default=1, ge=1, le=200)
    reference_rest_px: float = Field(default=0.05, gt=0)


class RecordingConfig(_Strict):
    #: How ``/camera/image`` keeps each frame (daemon/log_images.py): ``raw`` (the default) its
    #: pixels as foxglove.RawImage, lossless and cheap; ``png`` lossless too, and a frame that
    #: arrived as a PNG or JPEG file keeps that file's bytes; ``jpeg`` is smaller but biases a
    #: DIC re-analysis. Measured here (bench/recording.py, December 2026: the recorder thread's
    #: CPU per frame through McapRecorder, median of 7 passes of 8 speckle frames, the mcap
    #: writer's zstd chunks at its fixed level 3; bytes per pixel of the file):
    #:   2448 x 2048,  8 bit: raw 35 ms, 0.95 B/px;  png (zlib level 1) 140-160 ms, 0.70 B/px
    #:   2448 x 2048, 16 bit: raw 34-38 ms, 2.0 B/px; png 406 ms, 1.83 B/px
    #:   1280 x 800,   8 bit: raw 4.1 ms, 0.95 B/px;  png 27-28 ms, 0.70 B/px
    #: Most of raw's cost at 5 Mpx is zstd level 3, which the Python mcap writer does not let us
    #: change: at level 1 the same frames would cost 16 ms at the same size (the bench's
    #: "raw zstd-1" row). The demo's frames (1280 x 800, mostly plain background) are 0.59 B/px
    #: raw and 0.57 png, whole file.
    image_format: Literal["raw", "png", "jpeg"] = "raw"
    jpeg_quality: int = Field(default=95, ge=10, le=100)
    chunk_size: int = Field(default=4 * 1024 * 1024, ge=64 * 1024)
    #: Frames waiting for the recorder hold at most this many MB (5 Mpx frames: ~100, 3 s at
    #: 30 frames/s). When the disk or the encoding cannot keep up (png of 5 Mpx frames at
    #: 30 frames/s needs 3-4 cores), frames beyond it are not recorded, counted and said, rather
    #: than memory growing until the system kills the run.
    queue_mb: float = Field(default=512.0, gt=0, le=65536)
    #: Long runs rotate into segments run.mcap, run-0001.mcap, ... by size and/or age.
    segment_mb: float | None = Field(default=None, gt=1)
    segment_minutes: float | None = Field(default=None, gt=0)

    @field_validator("chunk_size")
    @classmethod
    def _readable_chunks(cls, size: int) -> int:
        from daemon.mcap_read import CHUNK_SIZE_LIMIT

        if size > CHUNK_SIZE_LIMIT // 4:  # a frame larger than a chunk makes the chunk larger
            raise ValueError(f"chunks of {size} bytes: at most {CHUNK_SIZE_LIMIT // 4} (the log "
                             f"reader refuses chunks over {CHUNK_SIZE_LIMIT >> 20} MiB as hostile)")
        return size


class ControlConfig(_Strict):
    #: Unix socket for `strainwatch ctl` (owner-only, in a folder only the user can write).
    #: Default: $XDG_RUNTIME_DIR/strainwatch.sock, else /tmp/strainwatch-UID/strainwatch.sock.
    #: There is no network listener.
    socket: str | None = None
    enabled: bool = True

    @field_validator("socket")
    @classmethod
    def _socket_path(cls, path: str | None) -> str | None:
        from daemon.config_checks import socket_path_problem

        problem = None if path is None else socket_path_problem(path)
        if problem:
            raise ValueError(problem)
        return path


class DisplayConfig(_Strict):
    #: The live view gets JPEG frames (small, fast); the MCAP keeps the lossless original.
    jpeg_quality: int = Field(default=75, ge=10, le=100)
    grid_arrow_scale: float = Field(default=1.0, gt=0, description="displacement arrow magnification")
    #: The live view never shows a frame older than this: it skips pictures to catch up.
    max_lag_s: float = Field(default=2.0, gt=0)
    #: At most about this many pictures a second in the live view (null: every analysed
    #: frame's). The numbers (strain, points, load) are drawn at every frame; a person reads no
    #: more than ~15 pictures a second, and a 5 Mpx camera at 30 frames/s would cost the view
    #: most of a core in JPEG encoding and its .rrd ~30 MB a second (bench/live.py).
    picture_rate_hz: float | None = Field(default=15.0, gt=0, le=1000)


class FieldConfig(_Strict):
    """The full-field strain map: a dense grid of subsets over the specimen, updated beside the
    extensometer whenever the field worker is free (it never holds the extensometer up).

    On by default. Subset and step are chosen from the reference image's pattern unless given
    (``auto``): the subset for ``target_noise_px`` of displacement noise, the step for at most
    ``max_points`` points (dic_core.field_grid). On a quiet 2-core PC, 8,165 points on 1280 x
    800 frames updated 6.6 times a second beside an extensometer at 10 frames/s (bench/field.py);
    on a busy one the field, at a lower priority, updates less often, the extensometer not."""

    enabled: bool = True
    #: the specimen region [x_min, y_min, x_max, y_max], reference-image px; default: the
    #: whole frame, where its subsets hold a pattern (the specimen, not the background)
    roi: tuple[float, float, float, float] | None = None
    #: px, or auto: the smallest subset whose predicted displacement noise is within
    #: target_noise_px and that spans two speckles
    subset_size: int | Literal["auto"] = "auto"
    #: grid spacing, px, or auto: the smallest (at least a third of the subset) that keeps the
    #: grid within max_points
    step: int | Literal["auto"] = "auto"
    target_noise_px: float = Field(default=0.02, gt=0, le=1.0)
    max_points: int = Field(default=10_000, ge=10, le=1_000_000)
    #: odd number of grid points on a side of each strain fit; virtual strain gauge
    #: (strain_window - 1) * step + subset_size px
    strain_window: int = Field(default=7, ge=3, le=31)
    component: Literal["exx", "eyy", "exy", "e1", "e2", "von_mises"] = "exx"
    #: colour scale of the map, % strain: "auto" (the 2nd..98th percentile of each update) or
    #: [low, high]
    range_percent: Literal["auto"] | tuple[float, float] = "auto"
    #: 0 = as often as the worker can; else at most one update per interval_s seconds
    interval_s: float = Field(default=0.0, ge=0, le=3600)
    #: opacity of the strain map over the image (0 transparent .. 1 opaque)
    opacity: float = Field(default=0.55, ge=0.05, le=1.0)

    @field_validator("subset_size", "step")
    @classmethod
    def _sizes(cls, v, info):
        lo, hi = {"subset_size": (11, 301), "step": (2, 200)}[info.field_name]
        if v != "auto" and not lo <= v <= hi:
            raise ValueError(f"{v} px is outside {lo}..{hi} px; give a size in that range, or auto")
        return v

    @field_validator("strain_window")
    @classmethod
    def _odd(cls, n: int) -> int:
        if n % 2 == 0:
            raise ValueError(f"strain_window must be odd (a window centred on its point), got {n}")
        return n

    @field_validator("roi")
    @classmethod
    def _ordered(cls, roi):
        return _ordered_roi(roi)

    @field_validator("range_percent")
    @classmethod
    def _range(cls, r):
        if r != "auto" and r[1] <= r[0]:
            raise ValueError(f"range_percent {list(r)} must be [low, high] with high > low, or auto")
        return r

    @property
    def runtime_keys(self) -> tuple[str, ...]:
        """Keys a SIGHUP may change while the field runs (what is drawn, not what is measured)."""
        return ("component", "range_percent", "opacity")


class SpecimenConfig(_Strict):
    """The specimen under test: its original cross-section and gauge length, for stress and results.

    Give a flat (rectangular) section as ``width_mm`` and ``thickness_mm``, or a round one as
    ``diameter_mm``; ``area_mm2`` overrides either (a measured or irregular section). The gauge
    length is the extensometer's original gauge length L0 (ISO 6892-1 ``Le``).
    """

    id: str | None = Field(default=None, description="specimen id, printed in the report")
    material: str | None = Field(default=None, description="material label, e.g. 'Al 6061-O'")
    shape: Literal["flat", "round"] | None = Field(
        default=None, description="flat (width x thickness) or round (diameter); inferred if omitted")
    width_mm: float | None = Field(default=None, gt=0, le=10_000)
    thickness_mm: float | None = Field(default=None, gt=0, le=10_000)
    diameter_mm: float | None = Field(default=None, gt=0, le=10_000)
    area_mm2: float | None = Field(default=None, gt=0, le=1e8,
                                   description="original cross-section S0; overrides the dimensions")
    gauge_length_mm: float | None = Field(default=None, gt=0, le=100_000,
                                          description="original gauge length L0 (Le)")

    @model_validator(mode="after")
    def _section(self):
        flat = self.width_mm is not None or self.thickness_mm is not None
        round_ = self.diameter_mm is not None
        if flat and round_:
            raise ValueError("give either width_mm and thickness_mm (flat) or diameter_mm (round), "
                             "not both")
        shape = self.shape or ("round" if round_ else "flat" if flat else None)
        if shape == "flat" and self.area_mm2 is None and (self.width_mm is None
                                                            or self.thickness_mm is None):
            raise ValueError("a flat specimen needs both width_mm and thickness_mm (or area_mm2)")
        if shape == "round" and self.area_mm2 is None and self.diameter_mm is None:
            raise ValueError("a round specimen needs diameter_mm (or area_mm2)")
        if shape is None and self.area_mm2 is None:
            raise ValueError("give the cross-section: width_mm and thickness_mm (flat), "
                             "diameter_mm (round) or area_mm2")
        if self.shape == "flat" and round_ or self.shape == "round" and flat:
            raise ValueError(f"shape: {self.shape} does not match the dimensions given")
        return self

    @property
    def cross_section_mm2(self) -> float:
        """The original cross-section S0, mm^2."""
        if self.area_mm2 is not None:
            return float(self.area_mm2)
        if self.diameter_mm is not None:
            return float(np.pi * self.diameter_mm ** 2 / 4.0)
        return float(self.width_mm * self.thickness_mm)

    def describe(self) -> str:
        """One line for consoles and reports, e.g. ``flat 12.5 x 3 mm (37.5 mm^2), L0 50 mm``."""
        if self.area_mm2 is not None:
            section = f"S0 {self.area_mm2:g} mm^2"
        elif self.diameter_mm is not None:
            section = f"round d {self.diameter_mm:g} mm ({self.cross_section_mm2:.4g} mm^2)"
        else:
            section = (f"flat {self.width_mm:g} x {self.thickness_mm:g} mm "
                       f"({self.cross_section_mm2:.4g} mm^2)")
        parts = [p for p in (self.id, self.material) if p]
        parts.append(section)
        if self.gauge_length_mm is not None:
            parts.append(f"L0 {self.gauge_length_mm:g} mm")
        return ", ".join(parts)


class RunConfig(_Strict):
    camera: CameraConfig
    load: LoadConfig = LoadConfig()
    simulation: SimulationConfig = SimulationConfig()
    tracking: TrackingConfig = TrackingConfig()
    recording: RecordingConfig = RecordingConfig()
    display: DisplayConfig = DisplayConfig()
    control: ControlConfig = ControlConfig()
    #: the full-field strain map (live view and the /field channel of the log)
    field: FieldConfig = FieldConfig()
    #: The specimen (cross-section, gauge length): with it, results carry stress and the test's
    #: results (E, Rp0.2, Rm, ...); without it, load and strain only.
    specimen: SpecimenConfig | None = None
    #: A calibration file from `strainwatch calibrate` (relative paths: to the config's folder).
    #: With it, results carry millimetres and the calibration's id.
    calibration: str | None = None
    max_frames: int | None = Field(default=None, ge=1, description="stop after this many frames")

    @property
    def uses_simulation(self) -> bool:
        return self.camera.url.startswith("sim://") or (self.load.url or "").startswith("sim://")


def _format_errors(err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        path = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key (check its spelling and indentation)"
        lines.append(f"  {path}: {msg}")
    return "\n".join(lines)


def parse_config(data: dict, *, source: str = "<config>") -> RunConfig:
    """Validate a config mapping; raise :class:`ConfigError` listing every problem with its key path."""
    from daemon.config_checks import cross_check

    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the top level must be a mapping of sections (camera:, load:, ...)")
    try:
        config = RunConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"{source}: {err.error_count()} problem(s):\n{_format_errors(err)}") from None
    problems = cross_check(config)  # devices' URLs, knobs and geometry, none opened
    if problems:
        lines = "\n".join(f"  {path}: {msg}" for path, msg in problems)
        raise ConfigError(f"{source}: {len(problems)} problem(s):\n{lines}")
    return config


def load_config(path: str | Path) -> RunConfig:
    """Read and validate a YAML config file."""
    from daemon.yaml_files import YamlFileError, read_yaml

    path = Path(path)
    if not path.exists() and not path.is_symlink():
        raise ConfigError(f"config file {path} does not exist; copy one from configs/ and edit it")
    try:  # a FIFO, a folder, UTF-16, 5,000 levels of nesting: refused, each with the fix
        data = read_yaml(path, what="config file")
    except YamlFileError as err:
        raise ConfigError(str(err)) from None
    return parse_config(data, source=str(path))


def bundled_config_path(name: str) -> Path:
    """Path of a config shipped with strainwatch (``configs/NAME.yaml``)."""
    return Path(str(importlib.resources.files("configs") / f"{name}.yaml"))


def load_specimen(path: str | Path) -> SpecimenConfig:
    """Read and validate a specimen YAML file (the keys of a config's ``specimen:`` section)."""
    from daemon.yaml_files import YamlFileError, read_yaml

    path = Path(path)
    try:
        data = read_yaml(path, what="specimen file")
    except YamlFileError as err:
        raise ConfigError(str(err)) from None
    if isinstance(data, dict) and set(data) == {"specimen"}:
        data = data["specimen"]  # a config-style file with the one section
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected the specimen's keys (width_mm, thickness_mm, "
                          "gauge_length_mm, ...) at the top level")
    try:
        return SpecimenConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"{path}: {err.error_count()} problem(s):\n{_format_errors(err)}") from None
