"""Files a user gives: JSON read strictly, and checks that name the field, the value and the range.

Shared by every reader of a user's file (roads here, controllers and surrogates in ``dhp``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np


def read_text(path: str | Path, kind: str) -> str:
    """The UTF-8 text of a user's ``kind`` file (JSON, CSV), with an error naming it when it is
    missing or not text."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such file") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a {kind} text file (byte {e.start} is not UTF-8)") from None


def read_json(path: str | Path) -> dict:
    """Read a JSON object, with an error that names the file when it is missing or corrupt.

    Refused, each with one line naming the file: a missing or unreadable file, one that is
    not UTF-8 text, invalid JSON, a number that is not finite (``NaN``, ``Infinity``, or
    one too large for a float such as ``1e400``), an integer too long to convert, nesting
    too deep to parse, and anything but an object at the top.
    """
    path = Path(path)
    text = read_text(path, "JSON")
    try:
        obj = json.loads(text, parse_constant=_refuse_constant, parse_float=_finite_float)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno})") from None
    except RecursionError:
        raise ValueError(f"{path}: not valid JSON (nested too deeply)") from None
    except ValueError as e:  # a non-finite number, an integer past Python's conversion limit
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(obj).__name__}")
    return obj


def _refuse_constant(name: str):
    raise ValueError(f"non-finite number {name}")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"number {text[:40]} is too large for a float")
    return value


# -- checking what a file holds: each raises ValueError naming the field, the value and the range --


def shown(value) -> str:
    """``repr(value)`` cut to 60 characters, for error messages (safe on any JSON value)."""
    try:
        text = repr(value)
    except ValueError:  # an integer past Python's conversion limit
        return f"an integer of {value.bit_length()} bits"
    return text if len(text) <= 60 else text[:57] + "..."


def mapping(value, name: str) -> dict:
    """``value`` if it is a JSON object, else a ValueError naming ``name``."""
    if not isinstance(value, dict):
        raise ValueError(f"{name} must be an object, got {shown(value)}")
    return value


def number(value, name: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    """``value`` as a float if it is a finite number (not a bool) in ``[lo, hi]``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number in [{lo}, {hi}], got {shown(value)}")
    try:
        x = float(value)
    except OverflowError:  # an integer too large for a float
        x = math.inf
    if not (math.isfinite(x) and lo <= x <= hi):
        raise ValueError(f"{name} must be a number in [{lo}, {hi}], got {shown(value)}")
    return x


def array(value, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float array of ``shape`` with every entry a finite number."""
    if not _numbers_only(value):
        raise ValueError(f"{name} must be a {'x'.join(map(str, shape))} array of numbers, got {shown(value)}")
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):  # ragged nesting, an integer too large for a float
        dims = "x".join(map(str, shape))
        raise ValueError(f"{name} must be a {dims} array of numbers, got {shown(value)}") from None
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    bad = np.argwhere(~np.isfinite(a))
    if len(bad):
        where = "".join(f"[{i}]" for i in bad[0])
        raise ValueError(f"{name}{where} must be finite, got {a[tuple(bad[0])]}")
    return a


def _numbers_only(value) -> bool:
    if isinstance(value, (list, tuple)):
        return all(_numbers_only(v) for v in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)
