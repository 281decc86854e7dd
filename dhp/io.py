"""Files a user may load or a run leaves: JSON only, written atomically, NaN refused; output
folders checked before work and assembled whole; the checks that name a bad field."""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np


def write_json(path: str | Path, obj) -> Path:
    """Write ``obj`` as JSON to ``path`` via a temp file and a rename (never half-written).

    Non-finite floats raise ``ValueError`` before anything is written.
    """
    path = Path(path)
    text = json.dumps(obj, indent=2, allow_nan=False, sort_keys=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; results are meant to be shared
        with os.fdopen(fd, "w") as f:
            f.write(text + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def writable_dir(path: str | Path) -> Path:
    """``path`` if it is (or can be made) a folder this process can write into; checked before
    any work, so a bad ``--out`` fails at once and writes nothing."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{path}: exists and is not a folder")
    existing = next(p for p in (path, *path.parents) if p.exists())
    if not existing.is_dir():
        raise ValueError(f"{path}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise PermissionError(f"{path}: {existing} is not writable (Permission denied)")
    return path


@contextlib.contextmanager
def staged_directory(final: str | Path, overwrite: bool = False):
    """Build a folder's contents in a temporary folder beside it and put it in place whole.

    Yields the temporary folder. On success it becomes ``final`` (an old ``final`` is
    replaced only with ``overwrite``; a non-empty one is otherwise refused before any
    work); on any exception, Ctrl-C included, it is removed and ``final`` is untouched.
    """
    final = writable_dir(final)
    if final.exists() and any(final.iterdir()) and not overwrite:
        raise ValueError(f"{final}: not empty (an earlier run?); choose another --out or pass --overwrite")
    final.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.partial-"))
    try:
        yield work
        os.chmod(work, 0o755)  # mkdtemp makes 0700; results are meant to be shared
        if final.exists():
            old = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.old-"))
            os.replace(final, old / final.name)
            os.replace(work, final)
            shutil.rmtree(old)
        else:
            os.replace(work, final)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise


@contextlib.contextmanager
def written_together(*paths: str | Path):
    """Temporary paths beside ``paths`` to write into; all are renamed into place only when the
    block ends without an error (so a ``metrics.json`` never stands beside a recording from
    another run), and removed otherwise."""
    paths = [Path(p) for p in paths]
    for p in paths:
        p.parent.mkdir(parents=True, exist_ok=True)
    temps = [p.with_name(f".{p.name}.{os.getpid()}.together") for p in paths]
    try:
        yield temps
        for tmp, p in zip(temps, paths):
            os.replace(tmp, p)
    finally:
        for tmp in temps:
            tmp.unlink(missing_ok=True)


def read_json(path: str | Path) -> dict:
    """Read a JSON object, with an error that names the file when it is missing or corrupt.

    Refused, each with one line naming the file: a missing or unreadable file, one that is
    not UTF-8 text, invalid JSON, a number that is not finite (``NaN``, ``Infinity``, or
    one too large for a float such as ``1e400``), an integer too long to convert, nesting
    too deep to parse, and anything but an object at the top.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such file") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a JSON text file (byte {e.start} is not UTF-8)") from None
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
