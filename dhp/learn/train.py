"""DHP training of the TSK controller and critic on a differentiable model (section 1, 7).

One step for a batch of cars (all ten training curves at once; gradients summed)::

    u        = pi(R)                                  controller, with du/dR
    R'       = F(R, u)                                model, with dR'/dR and dR'/du
    lambda'  = critic(R')
    lambda*  = dU/dR + dU/du du/dR + gamma lambda' (dR'/dR + dR'/du du/dR)    Bellman on derivatives
    dJ/du    = dU/du + gamma lambda' dR'/du                                   controller signal
    critic  <- normalised LMS step towards lambda*
    gains   <- gains - lr_actor * precond * sum_cars dJ/du du/dgains

``R``'s seven components are taken as independent coordinates of ``J``: the model's
``dR'/dR`` has zero columns for ``v_e`` and ``v_dot`` (outputs of the state), while
``U`` and the controller still depend on them. Only consequent parameters are
trained (antecedents fixed), as in the paper; a controller's ``fixed_gains`` (the ``"u2"`` speed
law's steady slip biases) are left as they are. ``precond`` divides each gain's
gradient by the square of its input's typical magnitude (gradient descent in
normalised inputs: ``y_e`` 1 m, ``psi_e`` 0.1 rad, ``v_e`` 5 m/s, ``v_dot`` 2 m/s^2).

A model's ``memory_states`` (indices of ``R``) are pure one-period memories of the action (a
drive delay's last slip: ``dhp.surrogate.bicycle.BicycleParams.drive_delay``): ``R'_q = u``,
and nothing but the next step reads them. DHP takes them as exogenous, as ``v_e`` and
``v_dot``: their columns of ``dR'/dR`` and rows of ``dR'/du`` are zeroed here (the model's own
Jacobians stay exact), so the action's effect through them (the drive delay's 11 % of a slip
step, a period late) is not propagated and their costate is zero. Measured on the drive-delay
surrogate (README, Identification; docs/IDENTIFICATION.md): through them, learned or computed
(``gamma sum_r lambda'_r dR'_r/dR_q``), 2 of 15 tuning seeds drive every training road; taken
as exogenous, 11 of 15 (the default surrogate: 6 of 10).

Faults: a non-finite value anywhere, or a gain update larger than
``max_gain_step``, stops training at once with :class:`TrainingDiverged` naming the
step and the quantity; nothing is written from a diverged run. Below that, a step
that would move some gain by more than ``trust_gain_step`` is scaled down to it (a
trust region, direction kept): a single step at a car sliding almost to a standstill
can otherwise move a heading gain by most of its range (docs/NOTES.md).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Protocol

import numpy as np

from dhp.learn import kernels
from dhp.learn.critic import TSKCritic
from dhp.learn.fuzzy import GAIN_NAMES, TSKController
from tasks.interface import ACTION_SPEC, clip_action

PRECONDITION = 1.0 / np.array([1.0, 1.0, 0.1, 1.0, 5.0, 2.0]) ** 2  # K0 Ky Kpsi Kkap Kv Kvdot


class TrainingDiverged(RuntimeError):
    """Raised when a training quantity turns non-finite or an update explodes."""


class Model(Protocol):
    """What DHP trains on. ``step(X, u).R`` is ``observe(step(X, u).X, u)[0]`` (the next step
    starts from it: :func:`train_loop` reuses it; ``tests/test_dhp_parts.py`` holds the surrogate
    to it, bit for bit on its compiled backend, to the last bit of v_dot on its numpy one)."""

    memory_states: tuple[int, ...]  # R's pure one-period memories of the action: exogenous to DHP (module docstring)

    def observe(self, X: np.ndarray, u_prev: np.ndarray): ...
    def step(self, X: np.ndarray, u: np.ndarray, jac: bool = False): ...
    def road(self, X: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class DHPConfig:
    """Learner settings (frozen; one line each)."""

    gamma: float = 0.98  # discount per 20 ms step (about a 1 s horizon)
    critic_lr: float = 0.05  # normalised LMS rate, per car (updates are summed over the batch)
    actor_lr: float = 2e-3  # controller gradient step (times PRECONDITION) at the start
    actor_lr_decay: float = 2500.0  # steps: rate actor_lr / (1 + step / actor_lr_decay); 0 = constant
    trust_gain_step: float = 0.2  # a step changing some gain by more is scaled down to this (trust region)
    max_gain_step: float = 5.0  # a step that would change some gain by more stops training (exploded)
    clip_actions: bool = True  # clip u to the task's bounds (gradient zero where clipped)

    def __post_init__(self):
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"gamma must be in (0, 1), got {self.gamma}")
        for name in ("critic_lr", "actor_lr", "trust_gain_step", "max_gain_step"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.max_gain_step >= self.trust_gain_step:
            raise ValueError(f"max_gain_step must be >= trust_gain_step ({self.trust_gain_step}), "
                             f"got {self.max_gain_step}")
        if not self.actor_lr_decay >= 0:
            raise ValueError(f"actor_lr_decay must be >= 0 steps (0 = constant rate), got {self.actor_lr_decay}")

    def actor_rate(self, step: int) -> float:
        """The controller's learning rate at ``step``: ``actor_lr`` decaying as ``1 / (1 + t / T)``."""
        if self.actor_lr_decay == 0:
            return self.actor_lr
        return self.actor_lr / (1.0 + step / self.actor_lr_decay)

    def to_dict(self) -> dict:
        return asdict(self)


def _check_finite(step: int, **arrays):
    if all(np.isfinite(a.sum()) for a in arrays.values()):  # one reduction each; a NaN or Inf makes it non-finite
        return
    for name, a in arrays.items():
        if not np.isfinite(a).all():
            raise TrainingDiverged(f"step {step}: {name} is not finite")


@dataclass
class StepResult:
    transition: object
    u: np.ndarray
    cost: np.ndarray
    critic_error: np.ndarray = field(default=None)
    firing: np.ndarray = field(default=None)  # (N, 2, 25) the steering and the speed rules' firing strengths
    road_next: np.ndarray = field(default=None)  # (N, 5) the road at the new state (when learning)


def dhp_step(controller: TSKController, critic: TSKCritic, cost, model: Model, X: np.ndarray,
             u_prev: np.ndarray, config: DHPConfig, step: int = 0, learn: bool = True,
             observed: tuple[np.ndarray, np.ndarray] | None = None) -> StepResult:
    """One DHP update for the batch ``X`` (see the module docstring); returns the transition.
    ``observed``: ``(R, road)`` of ``X`` holding ``u_prev`` when the caller has them (the last
    transition's ``R`` and ``road_next``, when nothing moved the cars since), else
    ``model.observe`` computes them."""
    R, road = model.observe(X, u_prev) if observed is None else observed
    u, du_dR, phi = controller.forward(R, road)
    firing = phi[..., 0]  # each rule's regressor starts with 1: phi[..., 0] is its firing strength
    if config.clip_actions:
        clipped = (u < ACTION_SPEC.minimum) | (u > ACTION_SPEC.maximum)
        if clipped.any():  # most steps clip nothing
            u = clip_action(u)
            du_dR = np.where(clipped[:, :, None], 0.0, du_dR)
            phi = np.where(clipped[:, :, None, None], 0.0, phi)
    tr = model.step(X, u, jac=True)
    value, dU_dR, dU_du = cost.evaluate(R, u, road)
    if not learn:
        return StepResult(tr, u, value, firing=firing)
    road_next = model.road(tr.X)
    lam_next = critic(tr.R, road_next)
    dR_dR, dR_du = tr.dR_dR, tr.dR_du
    memory = list(model.memory_states)
    if memory:  # exogenous to DHP (module docstring)
        dR_dR, dR_du = dR_dR.copy(), dR_du.copy()
        dR_dR[:, :, memory], dR_du[:, memory, :] = 0.0, 0.0
    total = dR_dR + dR_du @ du_dR  # dR'/dR along the policy
    target, dJ_du, grad = kernels.dhp_signals(total, dR_du, du_dR, dU_dR, dU_du, lam_next, phi, config.gamma)
    delta = -config.actor_rate(step) * PRECONDITION * grad
    fixed = controller.fixed_gains
    if fixed.any():  # a speed law's steady slip biases (dhp.learn.fuzzy): not learned
        delta[fixed] = 0.0
    _check_finite(step, state=tr.R, critic_target=target, controller_gradient=grad)
    worst = float(np.max(np.abs(delta)))
    if worst > config.max_gain_step:
        rule, col = np.unravel_index(np.argmax(np.abs(delta)), delta.shape)
        raise TrainingDiverged(f"step {step}: a gain update of {worst:.3g} ({GAIN_NAMES[col]} of rule {rule}) "
                               f"exceeds max_gain_step {config.max_gain_step}")
    if worst > config.trust_gain_step:
        delta *= config.trust_gain_step / worst
    before = critic(R, road)
    critic.update(R, road, target, config.critic_lr, value=before)
    _check_finite(step, critic_weights=critic.weights)
    controller.gains += delta
    controller.constrain()
    return StepResult(tr, u, value, critic_error=target - before, firing=firing, road_next=road_next)


def train_loop(controller, critic, cost, model, X0: np.ndarray, steps: int, config: DHPConfig,
               restart: Callable[[int, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
               observers: Sequence[Callable[[int, StepResult], None]] = ()) -> np.ndarray:
    """Run ``steps`` DHP updates from ``X0`` (the action held before the first is zero).

    After update ``k`` every observer sees ``(k, result)`` (``result.transition.X`` is the new
    state, ``result.u`` the action that led there); then ``restart(k, X, u)`` may put cars back
    at a start (a crash, the end of a road) and returns the ``(X, u)`` to go on from: the
    given arrays when it moved no car, else new ones (it changes neither in place; the next
    step then observes the cars anew). Returns the last state."""
    X = np.array(X0, dtype=float)
    u = np.zeros((X.shape[0], 2))
    observed = None
    for k in range(steps):
        res = dhp_step(controller, critic, cost, model, X, u, config, step=k, observed=observed)
        for observe in observers:
            observe(k, res)
        X, u = res.transition.X, res.u
        observed = res.transition.R, res.road_next  # what the next step observes (see Model)
        if restart is not None:
            X_next, u_next = restart(k, X, u)
            if X_next is not X or u_next is not u:
                observed = None  # a car was put back at a start: observe all anew
            X, u = X_next, u_next
    return X
