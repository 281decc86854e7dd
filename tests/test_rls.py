"""The local model learned online (dhp.evaluate.rls): it finds a plant's increments' map from a
wrong prior, refuses to go non-finite, and stands in for the surrogate's derivatives."""

import numpy as np
import pytest

from dhp.evaluate.rls import COORDINATES, V_E, RecursiveLeastSquares, RLSConfig

rng = np.random.default_rng(0)
F_TRUE = 0.5 * np.eye(5) + 0.05 * rng.normal(size=(5, 5))  # a stable map of increments
G_TRUE = 0.5 * rng.normal(size=(5, 2))


def _jacobians(F, G, m=9):
    dR, du = np.zeros((1, m, m)), np.zeros((1, m, 2))
    dR[0, :5, :5], du[0, :5] = F, G
    dR[0, 6, 6], du[0, 6] = 7.0, 3.0  # a row the local model does not estimate (v_dot's)
    return dR, du


def test_the_local_model_finds_the_increments_map_from_a_wrong_prior():
    weak_prior = RLSConfig(forgetting=1.0, prior_variance=1e4, max_variance=1e6)
    rls = RecursiveLeastSquares(*[a[0] for a in _jacobians(np.eye(5), np.zeros((5, 2)))], weak_prior)
    R = [np.zeros(9), np.zeros(9)]
    u = [np.zeros(2), np.zeros(2)]
    for _ in range(1500):  # a plant whose increments follow F, G, excited by random actions and disturbances
        u.append(u[-1] + rng.normal(0.0, 0.01, 2))
        dR = np.zeros(9)
        dR[:5] = F_TRUE @ (R[-1] - R[-2])[:5] + G_TRUE @ (u[-1] - u[-2]) + rng.normal(0.0, 1e-3, 5)
        R.append(R[-1] + dR)
        rls.update(R[-3], R[-2], R[-1], u[-2], u[-1])  # u[-1] acted at R[-2] and led to R[-1]
    prior = _jacobians(np.eye(5), np.zeros((5, 2)))
    dR, du = rls.jacobians(*prior)
    c = list(COORDINATES)
    np.testing.assert_allclose(dR[0][np.ix_(c, c)], F_TRUE, atol=0.03)  # the prior was off by 0.5 on the diagonal
    np.testing.assert_allclose(du[0][c], G_TRUE, atol=0.03)  # and by up to 1.2 here
    np.testing.assert_allclose(dR[0, V_E, c], dR[0, 1, c])  # v_e moves with v
    assert dR[0, 6, 6] == 7.0 and np.all(du[0, 6] == 3.0)  # the rest is the surrogate's
    assert rls.updates > 1490 and rls.failed is None


def test_a_non_finite_estimate_is_refused_and_the_surrogate_stands_in():
    prior = _jacobians(F_TRUE, G_TRUE)
    rls = RecursiveLeastSquares(prior[0][0], prior[1][0])
    before = rls.theta.copy()
    R = np.zeros(9)
    bad = R.copy()
    bad[3] = np.inf
    rls.update(R, R + 0.01, bad, np.zeros(2), np.ones(2) * 0.01)
    assert rls.failed and "non-finite" in rls.failed
    np.testing.assert_array_equal(rls.theta, before)
    dR, du = rls.jacobians(*prior)
    assert dR is prior[0] and du is prior[1]
    with pytest.raises(ValueError, match=r"forgetting must be in \[0.9, 1\], got 0.5"):
        RLSConfig(forgetting=0.5)
