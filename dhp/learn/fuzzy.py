"""The paper's 25-rule TSK fuzzy controller (section 4), batched, with its derivatives.

Antecedents: Gaussians on ``(rho, v)`` centred on the grid
``rho_hat_i in {-0.2, -0.1, 0, 0.1, 0.2}`` rad/s x ``v_i in {20, 25, 30, 35, 40}`` m/s::

    m_i = exp(-(rho - rho_hat_i)^2 / (2 sigma_rho^2) - (v - v_i)^2 / (2 sigma_v^2))

with ``sigma_rho = 0.05`` rad/s and ``sigma_v = 2.5`` m/s (half the grid spacing; the
paper does not give them), normalised ``w_i = m_i / sum_j m_j``. The steering
consequents fire on ``rho = rho_hat`` (short preview), the speed consequents on
``rho = rho_ahead`` (the road's sharpness 2 s ahead and 0.5 s behind, >= 0; see
``tasks.guidance``): our one departure from the paper's structure, which fires both
on ``rho_hat``. With both previews 0 the speed rules see ``rho_ahead = |rho_hat|``:
the paper's input with left and right turns folded together (its rules at negative
``rho_hat_i`` then never fire for speed). Consequents, per rule::

    delta_f_i = K0_i   + Ky_i * y_e + Kpsi_i * psi_e
    kappa_i   = Kkap_i + Kv_i  * v_e + Kvdot_i * v_dot

**The speed law's structure** (``metadata["speed_law"]``, a choice where the paper's speed rules
droop: docs/TUNING.md, "the envelope"): ``"paper"`` is the consequent above (a controller file without
``speed_law`` has it; U1's tunings keep it). ``"u2"`` (the U2 tunings' default since 2026-12-18)
measures the speed error from U2's own speed for the road ahead instead of the target,
``v - v_ref`` with ``v_ref`` U2's steady optimum in a turn of the preview's sharpest curvature
``k_sharp = rho_ahead / v`` (``tasks.cost.u2_steady_speeds``: ``v_hat`` where that turn asks at
most 4.5 m/s², a little above ``sqrt(4.5 / k_sharp)`` where it asks more), and the rows of
rules whose turn U2 never slows for (``rho_hat_i * 40 m/s <= 4.5 m/s²``: ``rho_hat_i <= 0.1``)
hold their slip bias at the surrogate's steady slip for their centre, not learned
(``fixed_gains``; DHP tunes every other gain; :meth:`TSKController.constrain` keeps each ``Kv``
at most 0, each slip bias at least -0.05 and each ``Kvdot`` at most 0.03). Braking for a sharp
turn is then the feedback gains' work on ``v - v_ref``, and no bias learns it where gentle
roads would pay for it. ``v_ref`` is constant in ``v`` with the previewed curvature held (the
convention of ``du/dR`` below), so the derivatives keep their form.

Output ``u = sum_i w_i u_i``. Parameters are stored in the paper's units (rad per m,
rad per rad, slip per m/s, ...) as ``gains`` of shape (25, 6) in the column order
``K0, Ky, Kpsi, Kkap, Kv, Kvdot``.

Derivatives (analytic, tested against finite differences): ``du/dgains`` is
``w_i`` times the consequent's regressor ``[1, y_e, psi_e]`` or ``[1, v_e, v_dot]``;
``du/dR`` has the consequents' gains and the antecedents' dependence on ``v``
(directly and through ``rho = v k``, with the previewed curvature ``k`` held).
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np

from dhp import io
from dhp.learn import kernels
from dhp.learn.antecedents import N_RULES, RHO_CENTRES, SIGMA_RANGES, V_CENTRES, Antecedents
from dhp.learn.critic import TSKCritic
from dhp.surrogate.bicycle import BicycleParams
from tasks.cost import u2_steady_speeds
from tasks.guidance import MAX_PREVIEW_TIME, PREVIEW_DEFAULTS, RHO_AHEAD, RHO_HAT, V_HAT, sharpness_from
from tasks.interface import clip_action
from tasks.vehicles import PAPER, Vehicle

GAIN_NAMES = ("K0", "Ky", "Kpsi", "Kkap", "Kv", "Kvdot")
INPUTS = {"steering": "rho_hat", "speed": "rho_ahead"}  # what each consequent's rules fire on
GAIN_LIMIT = 1e6  # a file's gains beyond this are refused: the outputs could overflow, no tuning gets there
SPEED_LAWS = ("paper", "u2")  # the speed consequents' structure (module docstring)


class TSKController:
    """Maps the task's observation to ``u = [delta_f, kappa]``; see the module docstring."""

    def __init__(self, gains: np.ndarray | None = None, antecedents: Antecedents | None = None,
                 metadata: dict | None = None):
        self.antecedents = antecedents or Antecedents()
        self.gains = np.zeros((N_RULES, 6)) if gains is None else np.array(gains, dtype=float)
        if self.gains.shape != (N_RULES, 6):
            raise ValueError(f"gains must have shape ({N_RULES}, 6), got {self.gains.shape}")
        if not np.all(np.isfinite(self.gains)):
            raise ValueError("controller gains must be finite")
        self.metadata = dict(metadata or {})
        # the tyres' grip the "u2" speed law slows for, relative to the surrogate's (speed_reference); 1 as
        # tuned. Not part of a controller file: an adapting drive sets it from its estimate (dhp.evaluate.grip)
        self.grip = 1.0

    # -- evaluation ------------------------------------------------------------------

    def forward(self, R: np.ndarray, road: np.ndarray):
        """Batched: ``R`` (N, M), ``road`` (N, 5) -> ``u`` (N, 2), ``du/dR`` (N, 2, M),
        and the regressors ``phi`` (N, 2, 25, 3) with ``du_j / dgains[:, 3j:3j+3] = phi_j``.
        ``R``'s first seven components are the task's; the rules read nothing after them (a
        model's servo states), so their columns of ``du/dR`` are zero. Compiled
        (``dhp.learn.kernels``); :meth:`forward_reference` is the numpy original."""
        road = np.asarray(road, dtype=float)
        R = self._speed_regressor(np.ascontiguousarray(R, dtype=float), road)
        a = self.antecedents
        return kernels.controller_forward(np.ascontiguousarray(self.gains, dtype=float), a.rho_c, a.v_c,
                                          a.sigma_rho, a.sigma_v, R, np.ascontiguousarray(road[:, RHO_HAT]),
                                          np.ascontiguousarray(road[:, RHO_AHEAD]))

    def forward_reference(self, R: np.ndarray, road: np.ndarray):
        """:meth:`forward` in numpy (the reference the compiled one is tested against)."""
        road = np.asarray(road, dtype=float)
        R = self._speed_regressor(np.asarray(R, dtype=float), road)
        w, dw_dv = self.firing_both(road, R[:, 1])  # (N, 2, 25): steering rules, speed rules
        ones = np.ones(len(R))
        reg = np.stack([np.stack([ones, R[:, 3], R[:, 4]], axis=1),
                        np.stack([ones, R[:, 5], R[:, 6]], axis=1)], axis=1)  # (N, 2, 3)
        g = self.gains.reshape(N_RULES, 2, 3)
        rule_u = np.einsum("njc,rjc->nrj", reg, g)  # (N, 25, 2)
        u = np.einsum("njr,nrj->nj", w, rule_u)
        du_dR = np.zeros((len(R), 2, R.shape[1]))
        eff = np.einsum("njr,rjc->njc", w, g)  # effective gains (N, 2, 3)
        du_dR[:, 0, 3], du_dR[:, 0, 4] = eff[:, 0, 1], eff[:, 0, 2]
        du_dR[:, 1, 5], du_dR[:, 1, 6] = eff[:, 1, 1], eff[:, 1, 2]
        du_dR[:, :, 1] = np.einsum("njr,nrj->nj", dw_dv, rule_u)
        phi = w[:, :, :, None] * reg[:, :, None, :]  # (N, 2, 25, 3)
        return u, du_dR, phi

    @property
    def speed_law(self) -> str:
        """The speed consequents' structure, ``"paper"`` or ``"u2"`` (module docstring)."""
        return self.metadata.get("speed_law", {}).get("kind", "paper")

    @property
    def fixed_gains(self) -> np.ndarray:
        """(25, 6) bool: the gains DHP leaves as they are (``"u2"``'s steady slip biases)."""
        mask = np.zeros((N_RULES, 6), dtype=bool)
        mask[self.metadata.get("speed_law", {}).get("fixed_slip_rules", []), GAIN_NAMES.index("Kkap")] = True
        return mask

    @property
    def steering_signs(self) -> bool:
        """Whether the steering feedback gains are held at their stabilising sign (``metadata``;
        a controller file without the field: not held)."""
        return bool(self.metadata.get("steering_signs", False))

    def constrain(self) -> None:
        """Hold the gains (in place) to what the controller allows after a learning step. With
        ``steering_signs`` every steering rule's ``Ky`` and ``Kpsi`` at most 0: the car is steered
        back towards the road, never away from it (a tuning that learned ``Kpsi`` of +2 to +4 in the
        rules of right turns at 20-25 m/s used the heading error's offset in the turn as a
        feedforward, and crashed: docs/TUNING.md, "The steering gains' sign"). With the ``"u2"`` speed law
        each speed rule's error gain ``Kv`` at most 0 (a car slower than U2's speed for the
        turn ahead is never braked harder for it: tunings that learned ``Kv > 0`` in the sharp rules
        braked cars to a standstill), each slip bias at least -0.05 and each ``Kvdot`` at most 0.03
        (the runaways' biases reached -0.37 and their ``Kvdot`` 0.24, a positive feedback of the
        car's deceleration; the tunings that drive keep well inside: docs/TUNING.md, the envelope). The
        paper's law constrains no speed gain."""
        if self.steering_signs:
            np.minimum(self.gains[:, 1:3], 0.0, out=self.gains[:, 1:3])
        if self.speed_law == "u2":
            np.minimum(self.gains[:, 4], 0.0, out=self.gains[:, 4])
            np.maximum(self.gains[:, 3], -0.05, out=self.gains[:, 3])
            np.minimum(self.gains[:, 5], 0.03, out=self.gains[:, 5])

    def speed_reference(self, v_hat: np.ndarray, k_sharp: np.ndarray) -> np.ndarray:
        """The speed the speed consequents' error is measured from: the target ``v_hat``
        (``"paper"``), or U2's speed for the sharpest turn ahead (``"u2"``); on tyres of
        :attr:`grip` less than the surrogate's, U2's speed for a turn ``1 / grip`` as sharp (U2's
        lateral level 4.5 m/s² times the grip, as the told LQR's speed law holds it)."""
        v_hat = np.asarray(v_hat, dtype=float)
        if self.speed_law != "u2":
            return v_hat
        return u2_steady_speeds(np.asarray(k_sharp, dtype=float) / self.grip, v_hat)

    def _speed_regressor(self, R: np.ndarray, road: np.ndarray) -> np.ndarray:
        """``R`` with its ``v_e`` column replaced by the speed consequents' error (a copy where it differs)."""
        if self.speed_law == "paper":
            return R
        v_hat = road[:, V_HAT]
        R = R.copy()
        R[:, 5] += v_hat - self.speed_reference(v_hat, sharpness_from(road[:, RHO_AHEAD], R[:, 1]))
        return R

    def firing_both(self, road: np.ndarray, v: np.ndarray):
        """Firing strengths (N, 2, 25) of the steering and the speed consequents, and
        their derivatives w.r.t. ``v``."""
        w_steer, dw_steer = self.antecedents(road[:, RHO_HAT], v)
        w_speed, dw_speed = self.antecedents(road[:, RHO_AHEAD], v)
        return np.stack([w_steer, w_speed], axis=1), np.stack([dw_steer, dw_speed], axis=1)

    def act(self, observation: dict) -> np.ndarray:
        """One task observation (``state`` (7,), ``road`` (5,)) -> ``[delta_f, kappa]``."""
        u, _, _ = self.forward(np.asarray(observation["state"])[None], np.asarray(observation["road"])[None])
        return u[0]

    __call__ = act

    def policy(self, R: np.ndarray, road: np.ndarray) -> np.ndarray:
        """Batched actions (N, 2) clipped to the task's action spec: what either plant is given."""
        return clip_action(self.forward(R, road)[0])

    # -- what the controller carries about itself (controller.json's metadata) ---------

    @property
    def previews(self) -> dict:
        """The look-aheads it was tuned with (``metadata["config"]``), else the task's defaults,
        as keyword arguments of the task and the surrogate."""
        cfg = self.metadata.get("config", {})
        return {name: float(cfg.get(name, default)) for name, default in PREVIEW_DEFAULTS.items()}

    def surrogate_params(self) -> BicycleParams:
        """The surrogate it was tuned on (``metadata["trained_on"]``), else the nominal one."""
        trained = self.metadata.get("trained_on", {})
        return BicycleParams.from_dict(trained["params"]) if "params" in trained else BicycleParams()

    @property
    def vehicle(self) -> Vehicle:
        """The MuJoCo car its surrogate was identified on (``metadata["trained_on"]["vehicle"]``),
        else the paper's."""
        trained = self.metadata.get("trained_on", {})
        return Vehicle.from_dict(trained["vehicle"], "metadata.trained_on.vehicle") if "vehicle" in trained else PAPER

    def firing(self, road: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Steering rules' firing strengths (N, 25) (the speed rules': :meth:`firing_both`)."""
        return self.antecedents(np.asarray(road)[:, RHO_HAT], v)[0]

    def effective_gains(self, rho_hat: float, v: float, rho_ahead: float | None = None) -> np.ndarray:
        """The firing-weighted gains (6,) at one operating point: steering gains at
        ``rho_hat``, speed gains at ``rho_ahead`` (default ``|rho_hat|``)."""
        rho_ahead = abs(rho_hat) if rho_ahead is None else rho_ahead
        w_steer, _ = self.antecedents(np.array([rho_hat]), np.array([v]))
        w_speed, _ = self.antecedents(np.array([rho_ahead]), np.array([v]))
        return np.concatenate([w_steer[0] @ self.gains[:, :3], w_speed[0] @ self.gains[:, 3:]])

    # -- files -----------------------------------------------------------------------

    def to_dict(self) -> dict:
        return {
            "kind": "TSKController",
            "sigma_rho": self.antecedents.sigma_rho,
            "sigma_v": self.antecedents.sigma_v,
            "rho_centres": RHO_CENTRES.tolist(),
            "v_centres": V_CENTRES.tolist(),
            "gain_names": list(GAIN_NAMES),
            "inputs": dict(INPUTS),
            "gains": self.gains.tolist(),
            "metadata": self.metadata,
        }

    def save(self, path: str | Path) -> Path:
        if not np.all(np.isfinite(self.gains)):
            raise ValueError("refusing to write a controller with non-finite gains")
        return io.write_json(path, self.to_dict())

    def critic(self) -> TSKCritic | None:
        """The critic trained beside it (``metadata["critic"]``), or ``None``."""
        d = self.metadata.get("critic")
        return None if d is None else TSKCritic.from_dict(d, "metadata.critic", self.antecedents)

    @classmethod
    def from_dict(cls, d: dict, source: str = "controller") -> TSKController:
        """A controller from its file's contents; anything missing, mistyped or out of range
        (here or in the metadata that the stages read) is one ``ValueError`` naming ``source``
        and the field."""
        try:
            return cls._from_dict(io.mapping(d, "the file"))
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from None

    @classmethod
    def _from_dict(cls, d: dict) -> TSKController:
        if d.get("kind") != "TSKController":
            raise ValueError(f"not a TSK controller file (kind={io.shown(d.get('kind'))})")
        if d.get("inputs") != INPUTS:
            raise ValueError(f"rules fire on {io.shown(d.get('inputs'))}, this version expects {INPUTS} "
                             "(a file from before the speed rules had their own preview): tune again")
        for key in ("gains", "sigma_rho", "sigma_v"):
            if key not in d:
                raise ValueError(f"no {key!r}")
        gains = io.array(d["gains"], "gains", (N_RULES, 6))
        if np.max(np.abs(gains)) > GAIN_LIMIT:
            rule, col = np.unravel_index(np.argmax(np.abs(gains)), gains.shape)
            raise ValueError(f"gains[{rule}][{col}] ({GAIN_NAMES[col]} of rule {rule}) must be within "
                             f"+/-{GAIN_LIMIT:g}, got {gains[rule, col]:g}")
        ante = Antecedents(*(io.number(d[name], name, *SIGMA_RANGES[name]) for name in ("sigma_rho", "sigma_v")))
        ctrl = cls(gains, ante, io.mapping(d.get("metadata", {}), "metadata"))
        ctrl._check_metadata()
        return ctrl

    def _check_metadata(self) -> None:
        """What the stages read from the metadata is checked once, here: the look-aheads, the
        surrogate it was tuned on, the critic."""
        m = self.metadata
        config = io.mapping(m.get("config", {}), "metadata.config")
        for name in PREVIEW_DEFAULTS:
            if name in config:
                io.number(config[name], f"metadata.config.{name}", 0.0, MAX_PREVIEW_TIME)
        trained = io.mapping(m.get("trained_on", {}), "metadata.trained_on")
        if "params" in trained:
            try:
                BicycleParams.from_dict(io.mapping(trained["params"], "metadata.trained_on.params"))
            except ValueError as e:
                raise ValueError(f"metadata.trained_on.params: {e}") from None
        self.vehicle  # noqa: B018  (a bad car is refused here, with its field named)
        law = io.mapping(m.get("speed_law", {}), "metadata.speed_law")
        if law.get("kind", "paper") not in SPEED_LAWS:
            raise ValueError(f"metadata.speed_law.kind must be one of {SPEED_LAWS}, got {io.shown(law.get('kind'))}")
        if not isinstance(m.get("steering_signs", False), bool):
            raise ValueError(f"metadata.steering_signs must be true or false, got {io.shown(m['steering_signs'])}")
        rules = law.get("fixed_slip_rules", [])
        if not (isinstance(rules, list) and all(isinstance(r, int) and not isinstance(r, bool) and 0 <= r < N_RULES
                                                for r in rules)):
            raise ValueError(f"metadata.speed_law.fixed_slip_rules must be a list of rule indices 0-{N_RULES - 1}, "
                             f"got {io.shown(rules)}")
        critic = self.critic()
        width = self.surrogate_params().r_width
        if critic is not None and len(critic.r_scale) != width:
            raise ValueError(f"metadata.critic takes R of {len(critic.r_scale)} components, but the surrogate it "
                             f"was tuned on (metadata.trained_on.params) has R of {width}")

    @classmethod
    def load(cls, path: str | Path) -> TSKController:
        return cls.from_dict(io.read_json(path), source=str(path))


def prestructure(delta_star: float, kappa_star: float, rho_star: float = 0.1, v_star: float = 30.0,
                 antecedents: Antecedents | None = None, slip=None) -> TSKController:
    """The paper's initialisation: biases scaled linearly by the rule centres, gains zero.

    ``delta_star, kappa_star`` hold a ``rho_star`` turn at ``v_star``. Our reading of
    "scale linearly by each rule's centre": the steering bias is proportional to the
    rule's ``rho_hat_i`` (``delta_i = delta* rho_i / rho*``) and the slip bias to its
    ``v_i`` (``kappa_i = kappa* v_i / v*``). ``slip``, if given, is a function of speed that
    sets each rule's slip bias at its ``v_i`` instead (``dhp.learn.tune``'s ``"steady"``).
    """
    if not all(math.isfinite(x) for x in (delta_star, kappa_star)):
        raise ValueError(f"pre-structure values must be finite, got {delta_star}, {kappa_star}")
    ctrl = TSKController(antecedents=antecedents)
    ctrl.gains[:, 0] = delta_star * ctrl.antecedents.rho_c / rho_star
    if slip is None:
        ctrl.gains[:, 3] = kappa_star * ctrl.antecedents.v_c / v_star
    else:
        speeds = np.unique(ctrl.antecedents.v_c)
        by_speed = dict(zip(speeds.tolist(), (float(slip(v)) for v in speeds)))
        ctrl.gains[:, 3] = [by_speed[v] for v in ctrl.antecedents.v_c.tolist()]
    return ctrl


def blend(controllers: list[TSKController], weights: list[float] | None = None) -> TSKController:
    """The controller whose gains are the ``weights``-weighted mean of ``controllers``' (default:
    equal weights): the rules' actions are linear in their consequents, so with one structure
    (antecedents, speed law, look-aheads; another is refused) its action at every state is the
    same mean of theirs. Its metadata is a copy of the first's."""
    if not controllers:
        raise ValueError("blend needs at least one controller")
    weights = [1.0 / len(controllers)] * len(controllers) if weights is None else list(weights)
    if len(weights) != len(controllers) or not all(
            isinstance(w, (int, float)) and math.isfinite(w) and w >= 0 for w in weights) or not (
            math.isclose(sum(weights), 1.0)):
        raise ValueError(f"blend's weights must be {len(controllers)} non-negative numbers that sum to 1, "
                         f"got {weights!r}")
    first = controllers[0]
    for other in controllers[1:]:
        _one_structure("blend", first, other)
    gains = sum(w * c.gains for w, c in zip(weights, controllers))
    return TSKController(gains, first.antecedents, copy.deepcopy(first.metadata))


def grafted(controller: TSKController, donor: TSKController, names: tuple[str, ...] = ("K0",)) -> TSKController:
    """``controller`` with ``donor``'s consequents ``names`` (of ``GAIN_NAMES``) in every rule, the
    rest its own; one structure only (as :func:`blend`). Its metadata is a copy of ``controller``'s."""
    unknown = [n for n in names if n not in GAIN_NAMES]
    if unknown or not names:
        raise ValueError(f"grafted: consequents to take must be some of {GAIN_NAMES}, got {names!r}")
    _one_structure("grafted", controller, donor)
    gains = controller.gains.copy()
    columns = [GAIN_NAMES.index(n) for n in names]
    gains[:, columns] = donor.gains[:, columns]
    return TSKController(gains, controller.antecedents, copy.deepcopy(controller.metadata))


def _one_structure(what: str, first: TSKController, other: TSKController) -> None:
    """Refuses two controllers whose consequents mean different things: other antecedents, speed
    law or look-aheads."""
    for part, mine, theirs in (
            ("antecedents", (first.antecedents.sigma_rho, first.antecedents.sigma_v),
             (other.antecedents.sigma_rho, other.antecedents.sigma_v)),
            ("speed law", first.metadata.get("speed_law"), other.metadata.get("speed_law")),
            ("look-aheads", first.previews, other.previews)):
        if mine != theirs:
            raise ValueError(f"{what}: controllers of one structure only; their {part} differ "
                             f"({mine!r} against {theirs!r})")
