"""The run's figures from real traces, including the short ones a crash leaves."""

import matplotlib.image as mpimg
import numpy as np

from dhp.app import figures
from dhp.evaluate.rollout import Trace


def _trace(seconds: float, status: str) -> Trace:
    t = np.arange(0.0, seconds, 0.02)
    n = len(t)
    state = np.zeros((n, 7))
    state[:, 1] = 30.0 - t
    return Trace(time=t, state=state, road=np.zeros((n, 5)), pose=np.zeros((n, 3)),
                 lateral_acceleration=4.0 * np.sin(t), action=np.zeros((n, 2)), cost=np.zeros(n), status=status)


def test_the_lateral_acceleration_figure_draws_a_drive_that_crashed_within_its_first_second(tmp_path):
    """A tuning that crashes a curve within 1 s leaves a trace shorter than the 1 s mean's window:
    the figure draws the other drives' means and every speed, and names the short one (it used to
    stop the run with matplotlib's shape error)."""
    traces = {"s_curve_02": {"U2": _trace(6.0, "finished"), "U1": _trace(0.5, "crashed")}}
    path = figures.lateral_acceleration(traces, tmp_path / "lateral_acceleration.png")
    image = mpimg.imread(path)
    assert image.shape[0] > 100 and image.shape[1] > 100 and np.ptp(image[..., :3]) > 0.5
