"""Files a run leaves: JSON only, written atomically, NaN refused; output folders checked
before work and assembled whole. Reading a user's files and checking their fields is
``tasks.files``' (re-exported here), shared with the road files."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

from tasks.files import array, mapping, number, read_json, shown  # noqa: F401  (re-exported)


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
