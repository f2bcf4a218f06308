"""Service errors (each maps to one HTTP status) and the checks of operator-supplied values.

Owns NotFoundError (404), ConflictError (409), FieldError (422, names the field), ServiceBusy (503),
InjectedFault (tests), validated (a value through a REST body's model), check_speed and resolve_change, which
raise FieldError before anything is changed.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from nav_core.state import Mode, resolve_class

from .models import SPEED_FACTOR_MAX, SPEED_FACTOR_MIN

_TYPE_TAG = re.compile(r"\[|^(constrained-|function-|lax-|json-or-python|tagged-union|nullable|union|chain)"
                       r"|^(int|float|str|bool|dict|list|none|model|dataclass)$")


def _field_path(parts: list[Any]) -> str:
    out = ""
    for part in parts:
        out += f"[{part}]" if isinstance(part, int) else ("." if out else "") + str(part)
    return out


def validation_problems(errors: list[dict[str, Any]]) -> list[dict[str, str]]:
    """FastAPI/pydantic errors as [{field, message}], one entry per field (union branches merged)."""
    merged: dict[str, list[str]] = {}
    for error in errors:
        loc = list(error.get("loc", ()))
        where = loc.pop(0) if loc and loc[0] in ("body", "query", "path", "header", "cookie") else "body"
        parts: list[Any] = []
        for part in loc:
            if isinstance(part, str) and _TYPE_TAG.search(part):
                break
            parts.append(part)
        if error.get("type") == "json_invalid":
            field, message = "body", f"invalid JSON ({error.get('ctx', {}).get('error', 'decode error')})"
        else:
            field = _field_path(parts) or where
            message = "unknown key" if error.get("type") == "extra_forbidden" else \
                str(error.get("msg", "invalid")).removeprefix("Value error, ")
            if error.get("type") == "literal_error" and "input" in error:
                message = f"{str(error.get('input'))[:40]!r}: {message[0].lower()}{message[1:]}"
        messages = merged.setdefault(field, [])
        if message not in messages:
            messages.append(message)
    return [{"field": field, "message": " or ".join(messages)} for field, messages in merged.items()]


def validated(model: type[BaseModel], data: dict[str, Any], prefix: str = "") -> BaseModel:
    """``model`` validated from ``data`` (the same rules as the REST bodies), or FieldError naming each field."""
    try:
        return model.model_validate(data)
    except ValidationError as error:
        problems = validation_problems(list(error.errors()))
        if prefix:
            problems = [{"field": prefix if p["field"] == "body" else f"{prefix}.{p['field']}",
                         "message": p["message"]} for p in problems]
        raise FieldError(problems=problems) from None


class NotFoundError(KeyError):
    """Unknown callsign or scenario (HTTP 404)."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field, self.message = field, message

    def __str__(self) -> str:
        return self.message


class ConflictError(Exception):
    """The request conflicts with the current state: duplicate, overlap, name taken (HTTP 409)."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field, self.message = field, message


class FieldError(ValueError):
    """Invalid values, each problem naming its field (HTTP 422)."""

    def __init__(self, field: str | None = None, message: str = "", problems: list[dict[str, str]] | None = None):
        self.problems = problems if problems is not None else [{"field": field or "body", "message": message}]
        super().__init__("; ".join(f"{p['field']}: {p['message']}" for p in self.problems))


class ServiceBusy(RuntimeError):
    """The runner did not take a command in time (HTTP 503); nothing was changed."""


class InjectedFault(RuntimeError):
    """Raised inside a step by :meth:`SimulationService.inject_fault` (tests)."""


def check_speed(value: float | str | None) -> float | None:
    """A run speed: a finite real-time factor in the runner's range, or None / "max" for as fast as possible."""
    if value is None or value == "max":
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise FieldError("speed", "must be a number or 'max'")
    value = float(value)
    if not math.isfinite(value) or not SPEED_FACTOR_MIN <= value <= SPEED_FACTOR_MAX:
        raise FieldError("speed", f"must be a real-time factor {SPEED_FACTOR_MIN:g}..{SPEED_FACTOR_MAX:g} or 'max'")
    return value


def resolve_change(old: tuple[int, Mode], priority: int | None, mode: Mode | None) -> tuple[int, Mode]:
    """The (class, mode) an operator's partial change means for an entity now at ``old``.

    priority only: 0 is an emergency, >= 1 normal NF control; mode only: class-0 modes take
    priority 0, normal keeps the current class (which must be >= 1); both: must agree.
    """
    if priority is None and mode is None:
        return old
    if priority is None:
        if mode != Mode.NORMAL:
            return 0, Mode(mode)
        if old[0] == 0:
            raise FieldError("priority", "mode normal needs a priority >= 1")
        return old[0], Mode.NORMAL
    try:
        return resolve_class(priority, mode)
    except ValueError as error:
        raise FieldError("mode" if mode is not None else "priority", str(error)) from None
