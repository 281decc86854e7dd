"""The tuning's configuration as data: ``KEY=VALUE`` settings on the dataclasses' own fields,
and a configuration read back from the ``config.json`` a run wrote.

Keys are the field names of :class:`~dhp.learn.tune.TuneConfig`, with ``dhp.`` before those
of its :class:`~dhp.learn.train.DHPConfig` (``dhp.gamma=0.99``, ``passes=24``,
``curriculum=envelope``, ``restart_noise=0.1,0.01``). Values are parsed as the field's
type; the dataclasses check the ranges. Nothing here lists the fields: a field added to a
dataclass is settable at once.
"""

from __future__ import annotations

import dataclasses
import types
import typing

from dhp.evaluate.adapt import AdaptConfig
from dhp.learn.train import DHPConfig
from dhp.learn.tune import TuneConfig


def _fields(cls) -> dict:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def keys(cls=TuneConfig, prefix: str = "") -> list[str]:
    """Every settable key, nested dataclasses as ``name.field``."""
    out = []
    for name, kind in _fields(cls).items():
        if dataclasses.is_dataclass(kind):
            out += keys(kind, f"{prefix}{name}.")
        else:
            out.append(prefix + name)
    return out


_KINDS = {int: "an integer", float: "a number", bool: "true or false", str: "a text"}


def _parse(text: str, kind, key: str):
    origin = typing.get_origin(kind)
    if origin is types.UnionType:  # X | None: "none" is None, anything else an X
        if text.lower() == "none":
            return None
        (kind,) = [a for a in typing.get_args(kind) if a is not type(None)]
        return _parse(text, kind, key)
    if origin is tuple:
        parts = [p for p in text.split(",") if p.strip()]
        args = typing.get_args(kind)
        if len(args) == 2 and args[1] is Ellipsis:  # tuple[X, ...]: any number of values
            return tuple(_parse(p.strip(), args[0], key) for p in parts)
        if len(parts) != len(args):
            raise ValueError(f"{key} takes {len(args)} comma-separated values, got {text!r}")
        return tuple(_parse(p.strip(), a, key) for p, a in zip(parts, args))
    try:
        if kind is bool:
            if text.lower() not in ("true", "false", "1", "0"):
                raise ValueError
            return text.lower() in ("true", "1")
        return kind(text)
    except (TypeError, ValueError):
        raise ValueError(f"{key} must be {_KINDS.get(kind, 'a ' + kind.__name__)}, got {text!r}") from None


def apply(config, settings: list[str] | None):
    """``config`` (a ``TuneConfig``, an ``AdaptConfig``: any configuration dataclass) with each
    ``KEY=VALUE`` of ``settings`` set (checked by the dataclasses)."""
    known = keys(type(config))
    for setting in settings or ():
        key, sep, value = setting.partition("=")
        if not sep:
            raise ValueError(f"--set takes KEY=VALUE, got {setting!r}")
        config = _set(config, key.strip().split("."), value.strip(), key.strip(), known)
    return config


def _set(obj, path: list[str], value: str, key: str, known: list[str]):
    fields = _fields(type(obj))
    if path[0] not in fields:
        raise ValueError(f"unknown setting {key!r}; known: {', '.join(known)}")
    kind = fields[path[0]]
    if dataclasses.is_dataclass(kind):
        if len(path) == 1:
            raise ValueError(f"{key} is a group; set one of its fields, e.g. {keys(kind, key + '.')[0]}")
        return dataclasses.replace(obj, **{path[0]: _set(getattr(obj, path[0]), path[1:], value, key, known)})
    if len(path) > 1:
        raise ValueError(f"unknown setting {key!r}; known: {', '.join(known)}")
    return dataclasses.replace(obj, **{path[0]: _parse(value, kind, key)})


# Fields whose default changed after files without them were written: such a file meant the value
# before the field existed, so it replays with that value, not with today's default.
BEFORE_ADDED = {TuneConfig: {"exploring_starts": 0.0, "speed_law": "paper"},
                AdaptConfig: {"bank_biases": "bank", "grip_speed": False}}


def from_dict(d: dict, cls=TuneConfig):
    """A configuration from its ``to_dict()`` (as ``config.json`` and ``controller.json`` hold it);
    a field missing from ``d`` takes its default, or its value before it existed (``BEFORE_ADDED``)."""
    if not isinstance(d, dict):
        raise ValueError(f"a {cls.__name__} must be an object, got {type(d).__name__}")
    fields = _fields(cls)
    unknown = set(d) - set(fields)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields {sorted(unknown)}; known: {sorted(fields)}")
    values = {k: v for k, v in BEFORE_ADDED.get(cls, {}).items() if k not in d}
    for name, value in d.items():
        kind = fields[name]
        if dataclasses.is_dataclass(kind):
            values[name] = from_dict(value, kind)
        elif typing.get_origin(kind) is tuple:  # a single word for a tuple: one value (the dataclass may widen it)
            values[name] = (value,) if isinstance(value, str) else tuple(value)
        else:
            values[name] = value
    try:
        return cls(**values)
    except TypeError as e:
        raise ValueError(f"bad {cls.__name__}: {e}") from None


__all__ = ["DHPConfig", "TuneConfig", "apply", "from_dict", "keys"]
