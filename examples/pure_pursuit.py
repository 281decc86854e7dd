"""A controller of your own for the transfer harness: ``dhpcar validate --policy examples.pure_pursuit:make``.

A feed-forward on the road's curvature plus a PD law on the lateral and heading errors, and
a speed law that slows where the road ahead asks more than 4.5 m/s^2. The factory returns
an ``act(observation) -> [delta_f, kappa]`` callable (see ``dhp.evaluate.policies``).
"""

import math


def make(params):
    """``params``: the surrogate's ``BicycleParams`` (here: its wheelbase and understeer gradient)."""
    wheelbase, k_us = params.wheelbase, params.understeer_gradient

    def act(observation):
        beta, v, rho, y_e, psi_e, v_e, v_dot = observation["state"]
        rho_hat, psi_hat, v_hat, curvature, rho_ahead = observation["road"]
        steer = (wheelbase + k_us * v * v) * curvature - 0.05 * y_e - 0.6 * psi_e
        sharp = rho_ahead / max(v, 1.0)
        target = min(v_hat, math.sqrt(4.5 / sharp)) if sharp > 1e-6 else v_hat
        return [steer, 0.01 + 0.03 * (target - v)]

    return act
