"""Line profiles: how one ASCII line from a load device becomes a load in newtons.

A :class:`LineProfile` says how lines are terminated, which regular expression picks the load (and
optionally its unit, the crosshead position, the device's own time and a status field) out of a
line, how to convert the unit to newtons and millimetres, the scale and offset for devices that send
raw counts, and which lines mean "overload" or "device error".

Parsing never raises anything but :class:`LineParseError` for a line it cannot read, so a reader
loop can count the line and carry on with the next one.
"""
from __future__ import annotations

import enum
import re
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "FORCE_UNITS_N",
    "LENGTH_UNITS_MM",
    "LineKind",
    "LineParseError",
    "LineProfile",
    "ParsedLine",
    "PROFILES",
    "get_profile",
    "newtons_per_unit",
    "millimetres_per_unit",
]

# Exact definitions: 1 lbf = 0.45359237 kg * g_n, 1 ozf = lbf / 16, g_n = 9.80665 m/s^2.
_G_N = 9.80665
_LBF_N = 0.45359237 * _G_N

#: Newtons per unit of force, keyed by the lower-case spelling devices print.
FORCE_UNITS_N: dict[str, float] = {
    "n": 1.0,
    "mn": 1e-3,
    "kn": 1e3,
    "lbf": _LBF_N,
    "lb": _LBF_N,
    "klbf": 1e3 * _LBF_N,
    "kgf": _G_N,
    "kg": _G_N,  # weighing indicators print mass units for a force reading
    "gf": 1e-3 * _G_N,
    "g": 1e-3 * _G_N,
    "ozf": _LBF_N / 16.0,
    "oz": _LBF_N / 16.0,
}

#: Millimetres per unit of length.
LENGTH_UNITS_MM: dict[str, float] = {
    "mm": 1.0,
    "um": 1e-3,
    "µm": 1e-3,
    "cm": 10.0,
    "m": 1000.0,
    "in": 25.4,
}


class LineParseError(ValueError):
    """A line could not be read with the profile; the message names the line."""


class LineKind(enum.Enum):
    """What a line said."""

    READING = "reading"
    OVERLOAD = "overload"
    DEVICE_ERROR = "device-error"


@dataclass(frozen=True)
class ParsedLine:
    """The result of parsing one line. ``load_n`` is None unless ``kind`` is READING."""

    kind: LineKind
    raw: str
    load_n: float | None = None
    position_mm: float | None = None
    device_time: float | None = None
    status: str | None = None


def newtons_per_unit(unit: str) -> float:
    """Newtons in one ``unit`` (case-insensitive: ``N``, ``kN``, ``lbF``, ``kgf``, ``gf``, ``ozf``...)."""
    try:
        return FORCE_UNITS_N[unit.strip().lower()]
    except KeyError:
        raise ValueError(
            f"unknown force unit {unit!r}: use one of {sorted(FORCE_UNITS_N)}"
        ) from None


def millimetres_per_unit(unit: str) -> float:
    """Millimetres in one ``unit`` (``mm``, ``um``, ``cm``, ``m``, ``in``)."""
    try:
        return LENGTH_UNITS_MM[unit.strip().lower()]
    except KeyError:
        raise ValueError(
            f"unknown length unit {unit!r}: use one of {sorted(LENGTH_UNITS_MM)}"
        ) from None


def _show(line: str | bytes, limit: int = 80) -> str:
    text = repr(line)
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass(frozen=True)
class LineProfile:
    """How to read the lines of one kind of load device.

    Parameters
    ----------
    name : str
        Profile name, recorded with every run.
    pattern : str
        Regular expression that must match the whole stripped line. Named groups: ``load``
        (required), and optionally ``unit``, ``position``, ``device_time``, ``status``.
    terminator : bytes
        Line terminator; surrounding whitespace (a stray CR or LF) is stripped from each line.
    load_unit : str
        Unit of the load when the line has no ``unit`` group or it is empty.
    position_unit : str
        Unit of the ``position`` group.
    scale, offset : float
        ``load = float(load) * scale + offset`` in ``load_unit`` (or the line's unit), before the
        conversion to newtons; for devices that send raw counts.
    device_time_scale : float
        Seconds per unit of ``device_time`` (0.001 for a device that prints milliseconds).
    overload_pattern, error_pattern : str or None
        Regular expressions searched in the line before the reading pattern: a match makes the line
        an OVERLOAD or DEVICE_ERROR (no load value).
    encoding : str
        Text encoding of the lines.
    max_line_length : int
        Longest line (bytes, without terminator) a reader accepts before cutting it.
    example : str
        A line the device sends, quoted in error messages (checked to parse at construction).
    """

    name: str
    pattern: str
    terminator: bytes = b"\r\n"
    load_unit: str = "N"
    position_unit: str = "mm"
    scale: float = 1.0
    offset: float = 0.0
    device_time_scale: float = 1.0
    overload_pattern: str | None = None
    error_pattern: str | None = None
    encoding: str = "ascii"
    max_line_length: int = 256
    example: str = ""
    _regex: re.Pattern = field(init=False, repr=False, compare=False)
    _overload: re.Pattern | None = field(init=False, repr=False, compare=False)
    _error: re.Pattern | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.terminator, bytes) or not self.terminator:
            raise ValueError(
                f"profile {self.name!r}: terminator must be non-empty bytes such as b'\\r\\n'"
            )
        if self.max_line_length < 1:
            raise ValueError(f"profile {self.name!r}: max_line_length must be >= 1")
        regexes = {}
        for attr in ("pattern", "overload_pattern", "error_pattern"):
            text = getattr(self, attr)
            if text is None:
                regexes[attr] = None
                continue
            try:
                regexes[attr] = re.compile(text)
            except re.error as exc:
                raise ValueError(
                    f"profile {self.name!r}: {attr} {text!r} is not a valid regular expression "
                    f"({exc}); fix the expression"
                ) from None
        if "load" not in regexes["pattern"].groupindex:
            raise ValueError(
                f"profile {self.name!r}: pattern must have a named group (?P<load>...) for the load"
            )
        newtons_per_unit(self.load_unit)
        millimetres_per_unit(self.position_unit)
        object.__setattr__(self, "_regex", regexes["pattern"])
        object.__setattr__(self, "_overload", regexes["overload_pattern"])
        object.__setattr__(self, "_error", regexes["error_pattern"])
        if self.example:
            try:
                self.parse(self.example)
            except LineParseError as exc:
                raise ValueError(
                    f"profile {self.name!r}: its example {self.example!r} does not parse ({exc}); "
                    f"fix the pattern or the example"
                ) from None

    # --- parsing -------------------------------------------------------------------------------
    def decode(self, raw: bytes) -> str:
        """Bytes of one line (without terminator) to stripped text; LineParseError if undecodable."""
        try:
            return raw.decode(self.encoding).strip()
        except UnicodeDecodeError:
            raise LineParseError(
                f"line {_show(raw)} is not {self.encoding} text (profile {self.name!r})"
            ) from None

    def parse_bytes(self, raw: bytes) -> ParsedLine:
        """Parse one framed line given as bytes (terminator removed)."""
        return self.parse(self.decode(raw))

    def parse(self, line: str) -> ParsedLine:
        """Parse one line of text.

        Returns
        -------
        ParsedLine
            READING with the load in newtons (and position in mm, device time in s when the
            profile has them), or OVERLOAD / DEVICE_ERROR.

        Raises
        ------
        LineParseError
            When the line matches neither the reading pattern nor an overload/error pattern.
        """
        text = line.strip()
        if self._error is not None and self._error.search(text):
            return ParsedLine(LineKind.DEVICE_ERROR, raw=text)
        if self._overload is not None and self._overload.search(text):
            return ParsedLine(LineKind.OVERLOAD, raw=text)
        match = self._regex.fullmatch(text)
        if match is None:
            hint = f"lines like {self.example!r}" if self.example else f"{self.pattern!r}"
            raise LineParseError(
                f"line {_show(text)} does not match profile {self.name!r} (expected {hint})"
            )
        groups = match.groupdict()
        try:
            value = float(groups["load"])
        except (TypeError, ValueError):
            raise LineParseError(
                f"line {_show(text)}: load {groups['load']!r} is not a number"
            ) from None
        unit = groups.get("unit") or self.load_unit
        try:
            factor = newtons_per_unit(unit)
        except ValueError as exc:
            raise LineParseError(f"line {_show(text)}: {exc}") from None
        load_n = (value * self.scale + self.offset) * factor
        position_mm = None
        if groups.get("position") not in (None, ""):
            try:
                position_mm = float(groups["position"]) * millimetres_per_unit(self.position_unit)
            except ValueError:
                raise LineParseError(
                    f"line {_show(text)}: position {groups['position']!r} is not a number"
                ) from None
        device_time = None
        if groups.get("device_time") not in (None, ""):
            try:
                device_time = float(groups["device_time"]) * self.device_time_scale
            except ValueError:
                raise LineParseError(
                    f"line {_show(text)}: device time {groups['device_time']!r} is not a number"
                ) from None
        return ParsedLine(
            LineKind.READING,
            raw=text,
            load_n=load_n,
            position_mm=position_mm,
            device_time=device_time,
            status=groups.get("status"),
        )

    # --- configuration -------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON/YAML types (terminator as text with escapes)."""
        return {
            "name": self.name,
            "pattern": self.pattern,
            "terminator": self.terminator.decode("latin-1"),
            "load_unit": self.load_unit,
            "position_unit": self.position_unit,
            "scale": self.scale,
            "offset": self.offset,
            "device_time_scale": self.device_time_scale,
            "overload_pattern": self.overload_pattern,
            "error_pattern": self.error_pattern,
            "encoding": self.encoding,
            "max_line_length": self.max_line_length,
            "example": self.example,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "LineProfile":
        """Build a profile from plain types (as from YAML); unknown keys are an error."""
        allowed = set(cls.__dataclass_fields__) - {"_regex", "_overload", "_error"}
        unknown = set(data) - allowed
        if unknown:
            raise ValueError(
                f"unknown line-profile keys {sorted(unknown)}: allowed keys are {sorted(allowed)}"
            )
        values = dict(data)
        if isinstance(values.get("terminator"), str):
            values["terminator"] = values["terminator"].encode("latin-1")
        return cls(**values)


_NUM = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"

#: The simulated UTM's lines: ``t=12.3456 F=1234.567N X=1.23456mm`` + CRLF
#: (device test time in s, load with unit, crosshead in mm). Overload: ``OVERLOAD``; error: ``ERR ...``.
STRAINWATCH_SIM = LineProfile(
    name="strainwatch-sim",
    pattern=(
        rf"t=(?P<device_time>{_NUM})\s+F=(?P<load>{_NUM})\s*(?P<unit>[A-Za-z]+)"
        rf"\s+X=(?P<position>{_NUM})\s*mm"
    ),
    overload_pattern=r"^OVERLOAD\b",
    error_pattern=r"^ERR\b",
    example="t=12.3456 F=1234.567N X=1.23456mm",
)

#: Generic CSV: ``time_s,load_N[,position_mm]`` separated by comma, semicolon or tab, LF or CRLF.
GENERIC_CSV = LineProfile(
    name="generic-csv",
    pattern=(
        rf"(?P<device_time>{_NUM})\s*[,;\t]\s*(?P<load>{_NUM})"
        rf"(?:\s*[,;\t]\s*(?P<position>{_NUM}))?\s*[,;\t]?"
    ),
    terminator=b"\n",
    example="12.345,1234.5,1.234",
)

PROFILES: dict[str, LineProfile] = {p.name: p for p in (STRAINWATCH_SIM, GENERIC_CSV)}


def get_profile(profile: "LineProfile | str") -> LineProfile:
    """A profile object, or the built-in profile of that name."""
    if isinstance(profile, LineProfile):
        return profile
    try:
        return PROFILES[profile]
    except KeyError:
        raise ValueError(
            f"unknown line profile {profile!r}: use one of {sorted(PROFILES)} or give a LineProfile"
        ) from None
