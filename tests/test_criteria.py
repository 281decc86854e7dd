"""The paper's requirements as measured (``tasks.criteria``): the 1 s window behind "sustained"."""

import numpy as np
import pytest

from tasks.criteria import SUSTAIN_WINDOW, moving_average, sustained_lat_acc

DT = 0.02


def test_moving_average_is_the_mean_of_every_full_window():
    x = np.arange(10.0)
    np.testing.assert_allclose(moving_average(x, 4), [1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5])
    np.testing.assert_allclose(moving_average(x, 1), x)
    np.testing.assert_allclose(moving_average(x[:3], 4), [1.0])  # shorter than a window: the whole mean


def test_a_pulse_shorter_than_the_window_is_averaged_over_the_whole_window():
    a = np.zeros(500)
    a[100:125] = 6.0  # 0.5 s at 6 m/s^2
    assert sustained_lat_acc(a, DT) == pytest.approx(3.0)


def test_a_plateau_longer_than_the_window_counts_in_full_and_either_sign_alike():
    a = np.zeros(500)
    a[100:200] = -5.0  # 2 s at -5 m/s^2 (a right turn)
    assert sustained_lat_acc(a, DT) == pytest.approx(5.0)
    assert sustained_lat_acc(-a, DT) == sustained_lat_acc(a, DT)


def test_where_the_window_sits_in_the_trace_does_not_matter():
    """Every full window counts, so a plateau at the very start or end is seen whole."""
    steps = int(round(SUSTAIN_WINDOW / DT))
    for where in (slice(0, steps), slice(400, 400 + steps), slice(500 - steps, 500)):
        a = np.zeros(500)
        a[where] = 4.0
        assert sustained_lat_acc(a, DT) == pytest.approx(4.0)


def test_a_single_spike_barely_counts():
    a = np.zeros(500)
    a[250] = 50.0
    assert sustained_lat_acc(a, DT) == pytest.approx(50.0 / 50)
