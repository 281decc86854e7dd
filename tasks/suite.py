"""The registry of named tasks, tagged as dm_control's suite is (``containers.TaggedTasks``).

Every named road is a task: the paper's ten training s-curves (tag ``"training"``),
the held-out validation roads (tag ``"held_out"``) and the fixed evaluation set of 40
generated roads over the paper's envelope (tag ``"evaluation"``, ``tasks.generator``). ``load(name, **kwargs)``
builds one; ``"drive"`` takes any ``track=`` and ``speed=``. ``roads(tag)`` lists the
roads of a tag in registration order, so every stage that drives "the training
curves" or "the held-out roads" drives the same ones.
"""

from __future__ import annotations

import collections.abc  # noqa: F401  (dm_control's containers module uses it without importing it)

from dm_control.utils import containers

from tasks.curves import HELD_OUT_ROADS, TRAINING_CURVES
from tasks.generator import evaluation_roads

SUITE = containers.TaggedTasks()
TAGS = {"training": TRAINING_CURVES, "held_out": HELD_OUT_ROADS, "evaluation": evaluation_roads()}


def _register(spec, *tags) -> None:
    def factory(**kwargs):
        from tasks.driving import make_environment

        for key in ("track", "speed"):
            if key in kwargs:
                raise ValueError(f"task {spec.name!r} fixes its own {key}; use 'drive' to choose one")
        return make_environment(spec.track, spec.speed, **kwargs)

    factory.__name__ = spec.name
    factory.spec = spec
    SUITE.add(*tags)(factory)


for _tag, _specs in TAGS.items():
    for _spec in _specs:
        _register(_spec, _tag)

TASK_NAMES = ("drive", *SUITE)


def load(name: str = "drive", **kwargs):
    """The environment registered as ``name`` (keyword arguments go to
    :func:`tasks.driving.make_environment`); ``"drive"`` needs ``track=`` and ``speed=``."""
    if name == "drive":
        missing = {"track", "speed"} - kwargs.keys()
        if missing:
            raise ValueError(f"task 'drive' needs track= and speed=, missing {sorted(missing)}")
        from tasks.driving import make_environment

        return make_environment(**kwargs)
    if name not in SUITE:
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(TASK_NAMES)}")
    return SUITE[name](**kwargs)


def roads(*tags: str) -> list:
    """The road specs (``name``, ``track``, ``speed``) of every task tagged with all of ``tags``,
    in registration order; unknown tags are refused."""
    unknown = set(tags) - set(SUITE.tags())
    if unknown:
        raise ValueError(f"unknown road tag(s) {sorted(unknown)}; known: {SUITE.tags()}")
    tagged = SUITE.tagged(*tags)
    return [SUITE[name].spec for name in SUITE if name in tagged]


def road(name: str):
    """The spec of the registered road ``name``."""
    if name not in SUITE:
        raise ValueError(f"unknown road {name!r}; known roads: {', '.join(SUITE)}")
    return SUITE[name].spec


def tags_of(name: str) -> list[str]:
    """The tags of the registered road ``name`` (none for a road that is not registered)."""
    return [tag for tag in SUITE.tags() if name in SUITE.tagged(tag)]
