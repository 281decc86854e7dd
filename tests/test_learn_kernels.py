"""The compiled TSK controller and critic (dhp.learn.kernels) against their numpy references."""

import copy

import numpy as np
import pytest

from dhp.learn.antecedents import Antecedents
from dhp.learn.critic import TSKCritic
from dhp.learn.fuzzy import TSKController


def _batch(n, seed):
    """States and roads across the rules' grid and beyond it, standstill included (v = 0)."""
    rng = np.random.default_rng(seed)
    R = np.column_stack([rng.normal(0, 0.05, n), rng.uniform(10, 48, n), rng.normal(0, 0.3, n),
                         rng.normal(0, 0.8, n), rng.normal(0, 0.1, n), rng.normal(0, 4, n), rng.normal(0, 2, n)])
    R[:3, 1] = (0.0, 1e-12, -2.0)
    road = np.column_stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-3, 3, n), rng.uniform(20, 40, n),
                            rng.normal(0, 0.01, n), rng.uniform(0, 0.3, n)])
    return R, road


@pytest.mark.parametrize("sigmas", [(0.05, 2.5), (0.02, 8.0)])
def test_the_controller_equals_its_reference(sigmas):
    ctrl = TSKController(gains=np.random.default_rng(3).normal(0, 1, (25, 6)), antecedents=Antecedents(*sigmas))
    R, road = _batch(300, 0)
    for fast, ref in zip(ctrl.forward(R, road), ctrl.forward_reference(R, road)):
        assert fast.shape == ref.shape
        np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("preview", [False, True])
def test_the_critic_equals_its_reference_in_value_and_update(preview):
    rng = np.random.default_rng(4)
    critic = TSKCritic(preview=preview)
    critic.weights = rng.normal(0, 1, critic.weights.shape)
    twin = copy.deepcopy(critic)
    R, road = _batch(200, 1)
    np.testing.assert_allclose(critic(R, road), critic.value_reference(R, road), rtol=1e-12, atol=1e-12)
    target = rng.normal(0, 1, (200, 7))
    fast, ref = critic.update(R, road, target, 0.05), twin.update_reference(R, road, target, 0.05)
    assert np.max(np.abs(ref)) > 1e-3  # a real step
    assert ref.shape[2] == 7 + preview and (not preview or np.max(np.abs(ref[:, :, 7])) > 1e-3)  # the preview's learn
    np.testing.assert_allclose(fast, ref, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(critic.weights, twin.weights, rtol=1e-12, atol=1e-13)
    # The value a caller already has (dhp_step's critic output before the update) gives the same step.
    given = copy.deepcopy(critic)
    np.testing.assert_array_equal(given.update(R, road, target, 0.05, value=given(R, road)),
                                  critic.update(R, road, target, 0.05))
    np.testing.assert_array_equal(given.weights, critic.weights)


@pytest.mark.parametrize("n, m", [(10, 7), (20, 13), (1, 7)])
def test_the_dhp_signals_equal_the_einsums_to_the_bit(n, m):
    """dhp_step's three signals compiled: the same sums in the same order as numpy's einsums, so
    a training gives the same controller with either."""
    from dhp.learn import kernels

    rng = np.random.default_rng(n + m)
    total, dR_du, du_dR = rng.normal(size=(n, m, m)), rng.normal(size=(n, m, 2)), rng.normal(size=(n, 2, m))
    dU_dR, dU_du, lam, phi = rng.normal(size=(n, m)), rng.normal(size=(n, 2)), rng.normal(size=(n, m)), \
        rng.normal(size=(n, 2, 25, 3))
    target, dJ_du, grad = kernels.dhp_signals(total, dR_du, du_dR, dU_dR, dU_du, lam, phi, 0.98)
    np.testing.assert_array_equal(
        target, dU_dR + np.einsum("nj,nji->ni", dU_du, du_dR) + 0.98 * np.einsum("nk,nki->ni", lam, total))
    np.testing.assert_array_equal(dJ_du, dU_du + 0.98 * np.einsum("nk,nkj->nj", lam, dR_du))
    np.testing.assert_array_equal(grad, np.einsum("nj,njrc->rjc", dJ_du, phi).reshape(25, 6))


def test_a_preview_critic_reads_rho_ahead_and_is_saved_with_its_flag():
    """``TSKCritic(preview=True)`` (``TuneConfig.critic_preview``): each consequent also reads the
    speed rules' look-ahead, so lambda on a straight tells a turn ahead from none (the paper's
    critic cannot; compiled against the reference: the test above); saved and loaded with its
    flag, and a file without one is the paper's critic."""
    from tasks.guidance import RHO_AHEAD

    critic = TSKCritic(preview=True)
    assert critic.weights.shape == (25, 7, 8)
    critic.weights = np.random.default_rng(6).normal(0, 1, critic.weights.shape)
    R, road = _batch(200, 2)
    ahead = road.copy()
    ahead[:, RHO_AHEAD] += 0.1
    assert np.min(np.abs(critic(R, ahead) - critic(R, road))) > 0  # it reads the preview...
    plain = TSKCritic()
    plain.weights = critic.weights[:, :, :7].copy()
    np.testing.assert_array_equal(plain(R, ahead), plain(R, road))  # ...the paper's critic does not
    again = TSKCritic.from_dict(critic.to_dict())
    assert again.preview and np.array_equal(again.weights, critic.weights)
    assert "preview" not in plain.to_dict() and not TSKCritic.from_dict(plain.to_dict()).preview
    with pytest.raises(ValueError, match="critic.preview must be true or false, got 'yes'"):
        TSKCritic.from_dict({**critic.to_dict(), "preview": "yes"})
    with pytest.raises(ValueError, match=r"critic.weights"):  # a paper critic's weights under the flag
        TSKCritic.from_dict({**plain.to_dict(), "preview": True})


def test_critic_preview_must_be_a_boolean():
    from dhp.learn.tune import TuneConfig

    assert TuneConfig(critic_preview=True).critic_preview is True
    with pytest.raises(ValueError, match="critic_preview must be true or false, got 1"):
        TuneConfig(critic_preview=1)
