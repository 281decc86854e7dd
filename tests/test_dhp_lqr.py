"""The textbook check: on a linear plant with quadratic cost, DHP converges to LQR.

The plant is the linearised lateral and longitudinal error dynamics at 30 m/s on a
straight (kinematic single track): ``x = [y_e, psi_e, v_e]``, ``u = [delta_f, kappa]``,
exact zero-order-hold discretisation at 20 ms, embedded in the paper's R so the same
TSK controller, TSK critic and DHP step are used unchanged.
"""

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from dhp.learn.cost import QuadraticCost
from dhp.learn.critic import TSKCritic
from dhp.learn.fuzzy import TSKController
from dhp.learn.train import DHPConfig, dhp_step

DT, V, L, ACC = 0.02, 30.0, 2.5, 20.0
A = np.array([[1.0, V * DT, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
B = np.array([[V * V * DT * DT / (2 * L), 0.0], [V * DT / L, 0.0], [0.0, ACC * DT]])
IDX = [3, 4, 5]  # x's place in R


@dataclass
class Transition:
    X: np.ndarray
    R: np.ndarray
    dR_dR: np.ndarray
    dR_du: np.ndarray


class LinearModel:
    memory_states = ()

    def _R(self, X):
        R = np.zeros((len(X), 7))
        R[:, 1] = V
        R[:, IDX] = X
        return R

    def road(self, X):
        return np.tile([0.0, 0.0, V, 0.0, 0.0], (len(X), 1))  # a straight: rho_hat = rho_ahead = 0

    def observe(self, X, u_prev):
        return self._R(X), self.road(X)

    def step(self, X, u, jac=True):
        X_next = X @ A.T + u @ B.T
        n = len(X)
        dR_dR = np.zeros((n, 7, 7))
        dR_dR[:, np.ix_(IDX, IDX)[0], np.ix_(IDX, IDX)[1]] = A
        dR_du = np.zeros((n, 7, 2))
        dR_du[:, IDX, :] = B
        return Transition(X_next, self._R(X_next), dR_dR, dR_du)


def test_dhp_converges_to_the_riccati_solution():
    gamma = 0.95
    Qx = np.diag([1.0, 13.0, 1.0 / 20.0])
    S = np.diag([20.0, 2.0])
    Q = np.zeros((7, 7))
    Q[np.ix_(IDX, IDX)] = Qx
    # Discounted LQR: the Riccati equation of (sqrt(gamma) A, sqrt(gamma) B).
    P = solve_discrete_are(np.sqrt(gamma) * A, np.sqrt(gamma) * B, Qx, S)
    K = gamma * np.linalg.solve(S + gamma * B.T @ P @ B, B.T @ P @ A)  # u = -K x

    controller, critic = TSKController(), TSKCritic()
    cost = QuadraticCost(Q, S)
    config = DHPConfig(gamma=gamma, critic_lr=0.02, actor_lr=2e-4, actor_lr_decay=0.0, max_gain_step=1.0,
                       clip_actions=False)
    rng = np.random.default_rng(0)
    model = LinearModel()
    n = 16
    scale = np.array([1.0, 0.1, 3.0])
    X = rng.normal(size=(n, 3)) * scale
    for k in range(12000):
        res = dhp_step(controller, critic, cost, model, X, np.zeros((n, 2)), config, step=k)
        X = res.transition.X
        if k % 50 == 49:  # fresh initial states keep every direction excited
            X = rng.normal(size=(n, 3)) * scale

    eff = controller.effective_gains(0.0, V)
    learned = np.array([[eff[1], eff[2], 0.0], [0.0, 0.0, eff[4]]])  # rows: delta, kappa
    np.testing.assert_allclose(learned[0, :2], -K[0, :2], rtol=0.05)
    np.testing.assert_allclose(learned[1, 2], -K[1, 2], rtol=0.05)
    assert abs(K[0, 2]) < 1e-12 and abs(K[1, 0]) < 1e-12  # the TSK form can hold the optimum
    Xt = rng.normal(size=(200, 3)) * scale
    lam = critic(model._R(Xt), model.road(Xt))[:, IDX]
    expected = 2.0 * Xt @ P
    assert np.linalg.norm(lam - expected) / np.linalg.norm(expected) < 0.05
