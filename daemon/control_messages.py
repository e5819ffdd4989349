"""The control socket's messages as types: a :class:`ControlRequest` read and checked once at the
socket, and the :class:`ControlReply` the run gives back.

On the wire both are one JSON object per line (``{"cmd": "mark", "text": "..."}``, ``{"ok": true,
...}``); inside the daemon nothing past the socket sees a dict. A request with an unknown key or a
value of the wrong type is refused with the reason, not half understood.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ControlCommand", "ControlReply", "ControlRequest", "ControlRequestError"]


class ControlCommand(str, enum.Enum):
    """What ``strainwatch ctl`` can ask of a running test."""

    STATUS = "status"
    TARE = "tare"
    REFERENCE = "reference"
    MARK = "mark"
    START = "start"
    STOP = "stop"
    SNAPSHOT = "snapshot"


class ControlRequestError(ValueError):
    """A request the daemon does not understand; the message says what is wrong with it."""


#: the keys each command may carry beside "cmd", and their types
_OPTIONS: dict[ControlCommand, dict[str, type]] = {
    ControlCommand.TARE: {"force": bool},
    ControlCommand.MARK: {"text": str},
}


@dataclass(frozen=True)
class ControlRequest:
    """One request: the command, and the options it takes (``force`` for a tare during a test,
    ``text`` for a mark)."""

    command: ControlCommand
    force: bool = False
    text: str | None = None

    @classmethod
    def from_json(cls, obj: Any) -> ControlRequest:
        """The request a decoded JSON line holds.

        Raises
        ------
        ControlRequestError
            Not an object, no or an unknown ``cmd``, a key the command does not take, or a value
            of the wrong type.
        """
        names = ", ".join(c.value for c in ControlCommand)
        if not isinstance(obj, dict):
            raise ControlRequestError(f"a request is a JSON object such as {{\"cmd\": \"status\"}}, "
                                      f"not {type(obj).__name__}")
        try:
            command = ControlCommand(obj.get("cmd"))
        except ValueError:
            raise ControlRequestError(f"unknown command {obj.get('cmd')!r}; use one of {names}") \
                from None
        allowed = _OPTIONS.get(command, {})
        options: dict[str, Any] = {}
        for key, value in obj.items():
            if key == "cmd":
                continue
            if key not in allowed:
                takes = ", ".join(allowed) or "no options"
                raise ControlRequestError(f"{command.value} does not take {key!r} (it takes {takes})")
            if not isinstance(value, allowed[key]):
                raise ControlRequestError(f"{command.value}: {key!r} must be "
                                          f"{allowed[key].__name__}, not {type(value).__name__}")
            options[key] = value
        return cls(command, **options)

    def to_json(self) -> dict[str, Any]:
        """The request as sent on the wire."""
        obj: dict[str, Any] = {"cmd": self.command.value}
        if self.force:
            obj["force"] = True
        if self.text is not None:
            obj["text"] = self.text
        return obj


@dataclass(frozen=True)
class ControlReply:
    """The run's answer: done (``ok``) or refused with the ``error`` that says why, and what the
    command gives back (a ``text`` for the user, the ``status``, the tared load, saved files)."""

    ok: bool
    error: str | None = None
    text: str | None = None
    status: dict[str, Any] | None = None
    tare_n: float | None = None
    files: tuple[str, ...] = field(default=())

    @classmethod
    def refused(cls, why: str) -> ControlReply:
        return cls(ok=False, error=why)

    def to_json(self) -> dict[str, Any]:
        """The reply as sent on the wire: ``ok`` and the fields that are set."""
        obj: dict[str, Any] = {"ok": self.ok}
        for key in ("error", "text", "status", "tare_n"):
            value = getattr(self, key)
            if value is not None:
                obj[key] = value
        if self.files:
            obj["files"] = list(self.files)
        return obj
