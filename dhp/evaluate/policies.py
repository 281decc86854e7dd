"""Any controller through the transfer harness: the protocol, and the controllers known by name.

A user's controller is a *factory*, named ``package.module:factory`` (importable from the
current folder or the environment), that returns an
``act(observation) -> action`` callable: ``observation`` is the task's observation dict
(``state`` R (7,), ``road`` (5,), and in MuJoCo also ``pose``, ``lateral_acceleration``,
``progress``; on the surrogate ``state`` and ``road`` only), ``action`` is
``[delta_f rad, kappa]``, clipped to ``tasks.ACTION_SPEC`` by the harness. The factory
may take one argument, the surrogate's ``BicycleParams``, if it wants the model. Where several
cars drive at once (a validation's roads, ``tasks.batch``), each car gets its own copy of the
callable (``copy.deepcopy``): an object that keeps state between calls (a filter, an integrator)
sees only its own car; a plain function is the same function for all.

Known by name: ``lqr`` (the scheduled LQR designed on the surrogate) and ``untuned`` (the
pre-structured TSK controller before DHP).
"""

from __future__ import annotations

import importlib
import inspect
import os
import sys

import numpy as np

from dhp.evaluate.baselines import ScheduledLQR, untuned
from dhp.surrogate.bicycle import BicycleParams
from tasks.guidance import PREVIEW_DEFAULTS
from tasks.interface import clip_action

NAMED = ("lqr", "untuned")


class ObservationPolicy:
    """An ``act(observation)`` callable made to look like the harness's controllers
    (``policy(R, road)`` batched, ``act``, ``previews``, ``surrogate_params``, ``metadata``)."""

    wants_observation = True  # the harness hands it the task's whole observation in MuJoCo

    def __init__(self, act, params: BicycleParams, name: str):
        self._act, self._params, self.name = act, params, name
        self.metadata = {"kind": "policy", "factory": name}
        self.previews = dict(PREVIEW_DEFAULTS)

    def act(self, observation: dict) -> np.ndarray:
        u = np.asarray(self._act(observation), dtype=float)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise ValueError(f"policy {self.name}: act() must return 2 finite numbers [delta_f, kappa], got {u!r}")
        return clip_action(u)

    def policy(self, R: np.ndarray, road: np.ndarray) -> np.ndarray:
        return np.stack([self.act({"state": r, "road": w}) for r, w in zip(R, road)])

    def surrogate_params(self) -> BicycleParams:
        return self._params


def resolve(spec: str, params: BicycleParams):
    """The controller ``spec`` names: ``lqr``, ``untuned`` or ``package.module:factory``; a bad
    spec is one ``ValueError`` naming it and what is wrong."""
    if spec == "lqr":
        return ScheduledLQR(params)
    if spec == "untuned":
        return untuned(params)
    module_name, sep, attr = spec.partition(":")
    if not (sep and module_name and attr):
        raise ValueError(f"--policy {spec!r}: expected one of {', '.join(NAMED)} or package.module:factory")
    if os.getcwd() not in sys.path:  # a module beside the user, as ``python -m`` would find it
        sys.path.insert(0, os.getcwd())
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise ValueError(f"--policy {spec!r}: cannot import {module_name!r} ({e})") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise ValueError(f"--policy {spec!r}: {module_name} has no callable {attr!r}")
    takes_params = len(inspect.signature(factory).parameters) >= 1
    try:
        act = factory(params) if takes_params else factory()
    except Exception as e:  # noqa: BLE001  (a user's factory: any failure is reported, in one line)
        raise ValueError(f"--policy {spec!r}: the factory raised {type(e).__name__}: {e}") from None
    if not callable(act):
        raise ValueError(f"--policy {spec!r}: the factory must return an act(observation) callable, "
                         f"got {type(act).__name__}")
    return ObservationPolicy(act, params, spec)
