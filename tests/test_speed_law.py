"""The speed rules' steady speeds against U2's optimum (``dhp.learn.speed_law``, ``dhpcar speed-law``)."""

import json

import numpy as np
import pytest

import tasks
from dhp.evaluate.rollout import drive_surrogate
from dhp.learn import speed_law
from dhp.learn.cost import PaperCost
from dhp.learn.fuzzy import TSKController
from dhp.surrogate.bicycle import Roads, Surrogate, steady_turn

CONTROLLER = "tests/data/controller.json"


@pytest.fixture(scope="module")
def controller():
    return TSKController.load(CONTROLLER)


def test_steady_slip_is_steady_turns_slip_batched_and_refuses_a_turn_beyond_the_tyres(controller):
    params = controller.surrogate_params()
    rho, v = np.array([0.0, 0.05, 0.12, 0.2]), np.array([38.0, 30.0, 35.0, 21.0])
    batched = speed_law.steady_slip(params, rho, v)
    np.testing.assert_allclose(batched, [steady_turn(params, r, s)[1] for r, s in zip(rho, v)], rtol=0, atol=1e-10)
    with pytest.raises(ValueError, match=r"no steady turn at rho=0\.6 rad/s, v=40 m/s"):
        speed_law.steady_slip(params, [0.1, 0.6], [30.0, 40.0])  # 24 m/s^2: beyond any tyre


def test_the_predicted_steady_speed_is_where_the_surrogates_car_settles_on_a_straight(controller):
    """Driven on the surrogate along a long straight at 36 m/s target, the car settles at the
    speed the speed law's root says (the droop is not an artefact of the analysis)."""
    predicted = speed_law.steady_speed_error(controller, rho_hats=[0.0], target_speeds=[36.0])["error"][0, 0]
    track = tasks.Track.from_segments([(2500.0, 0.0)])
    sur = Surrogate(controller.surrogate_params(), Roads([track]), [36.0], **controller.previews)
    trace = drive_surrogate(sur, controller.policy, PaperCost("U2"), max_time=60.0)[0]
    settled = trace.state[-100:, 1]  # the last 2 s
    assert np.ptp(settled) < 0.01  # it has settled
    assert abs(predicted) > 0.05  # this controller droops (or rises) there: the check below is not 0 = 0
    assert settled.mean() - 36.0 == pytest.approx(predicted, abs=0.02)


def test_the_fitted_biases_hold_u2s_optimum_closer_and_change_nothing_else(controller):
    fitted = speed_law.fit_speed_biases(controller)
    before, after = (speed_law.summary(speed_law.steady_speed_error(c)) for c in (controller, fitted))
    assert after["rms_where_u2_keeps_target"] < 0.6 * before["rms_where_u2_keeps_target"]
    assert after["worst_asking_up_to_4"] < before["worst_asking_up_to_4"]
    changed = np.any(fitted.gains != controller.gains, axis=0)
    assert changed.tolist() == [False, False, False, True, False, False]  # Kkap alone
    assert fitted.metadata["speed_law_fit"]["ridge"] > 0
    assert np.all(np.isfinite(fitted.gains))


def test_speed_law_command_prints_both_laws_and_writes_the_fit(tmp_path, controller):
    from typer.testing import CliRunner

    from dhp.app.cli import app

    out = tmp_path / "fit" / "controller.json"
    res = CliRunner().invoke(app, ["speed-law", "--controller", CONTROLLER, "--fit", str(out)])
    assert res.exit_code == 0, res.output
    assert "its slip biases refitted" in res.output and "rho_hat" in res.output
    written = TSKController.load(out)
    np.testing.assert_array_equal(written.gains, speed_law.fit_speed_biases(controller).gains)
    assert json.loads(out.read_text())["metadata"]["speed_law_fit"]
    missing = CliRunner().invoke(app, ["speed-law", "--controller", str(tmp_path / "none.json")])
    assert missing.exit_code != 0 and "none.json" in missing.output
