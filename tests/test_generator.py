"""Generated roads (``tasks.generator``): seeded, inside their envelope, valid for the task; the evaluation set."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tasks
from tasks.generator import (
    EVALUATION_GRID,
    EVALUATION_SEED,
    SELECTION_GRID,
    SELECTION_SEED,
    Envelope,
    evaluation_roads,
    generate,
    selection_roads,
    sharpest_turn,
    training_roads,
    turns_of,
)


def test_the_same_seed_gives_the_same_road_and_another_seed_another():
    assert generate(7).track.segments == generate(7).track.segments and generate(7).speed == generate(7).speed
    assert generate(7).track.segments != generate(8).track.segments


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, EVALUATION_SEED - 1), transition=st.sampled_from([0.0, 0.5, 1.5]),
       cap=st.floats(4.0, 9.0))
def test_every_generated_road_lies_in_its_envelope(seed, transition, cap):
    env = Envelope(max_lat_acc=cap, transition_time=transition)
    spec = generate(seed, env)
    rho, v = sharpest_turn(spec)
    assert env.speed[0] <= v <= env.speed[1]
    assert 0 < rho <= env.rho_limit(v) + 1e-9 and rho * v <= cap + 1e-9
    k = spec.track.curvatures
    if transition == 0:  # turns are runs of curved pieces; a straight of at least 0.5 s lies between two
        runs = np.sum(np.diff((k != 0).astype(int)) == 1)
        assert 2 <= runs <= 5 and all(abs(r) > 0 for r, _ in turns_of(spec))
    if transition > 0:  # curvature-continuous: no step larger than a ramp's piece
        assert np.max(np.abs(np.diff(k))) <= rho / v / 8 + 1e-12 + 1e-9
    assert spec.track.curvatures[0] == 0 and spec.track.curvatures[-1] == 0  # straight lead-in and lead-out


@pytest.mark.parametrize("kwargs, words", [
    ({"rho_hat": (0.2, 0.1)}, "rho_hat must be a range"),
    ({"speed": (3.0, 30.0)}, "speed must be a range (5.0 <= low"),
    ({"max_lat_acc": 12.0}, "max_lat_acc must be in (0, 9.0]"),
    ({"turns": (1, 7)}, "turns must be a range (2 <= low"),
    ({"rho_hat": (0.3, 0.4), "max_lat_acc": 5.0}, "above max_lat_acc"),
    ({"transition_time": -1.0}, "transition_time must be in [0.0, 5.0]"),
])
def test_bad_envelopes_are_refused_by_name(kwargs, words):
    with pytest.raises(ValueError) as e:
        Envelope(**kwargs)
    assert words in str(e.value)


def test_the_evaluation_set_covers_the_envelope_one_road_per_cell_and_is_registered():
    roads = evaluation_roads()
    n_rho, n_v = EVALUATION_GRID
    assert len(roads) == n_rho * n_v >= 40
    assert [r.name for r in tasks.roads("evaluation")] == [r.name for r in roads]
    rho, v = np.array([sharpest_turn(r) for r in roads]).T
    env = Envelope()
    v_cell = np.floor((v - env.speed[0]) / (env.speed[1] - env.speed[0]) * n_v).astype(int)
    assert sorted(np.bincount(v_cell, minlength=n_v)) == [n_rho] * n_v  # every speed band holds n_rho roads
    assert rho.min() < 0.05 and rho.max() > 0.18 and v.min() < 22 and v.max() > 38
    assert [r.track.segments for r in evaluation_roads()] == [r.track.segments for r in roads]  # fixed


def test_training_seeds_stay_clear_of_the_selection_and_evaluation_seeds():
    assert len(training_roads(0, 5)) == 5
    for first in (SELECTION_SEED - 2, EVALUATION_SEED - 2):
        with pytest.raises(ValueError, match=rf"training seeds must lie in \[0, {SELECTION_SEED}\)"):
            training_roads(first, 5)


def test_the_selection_roads_cover_the_envelope_on_their_own_seeds():
    """The roads tune_stage chooses between tunings on: a grid over the envelope like the evaluation
    set's, from seeds between the curricula's and the evaluation set's, so no road is shared."""
    chosen, held = selection_roads(), evaluation_roads()
    assert len(chosen) == SELECTION_GRID[0] * SELECTION_GRID[1] == 80
    assert all(r.name.startswith("select_") for r in chosen)
    rho, v = np.array([sharpest_turn(r) for r in chosen]).T
    assert rho.max() > 0.15 and v.min() < 24 and v.max() > 36
    segments = {tuple(map(tuple, r.track.segments)) for r in held}
    assert not any(tuple(map(tuple, r.track.segments)) in segments for r in chosen)
    assert SELECTION_SEED + len(chosen) <= EVALUATION_SEED


def test_a_generated_road_drives_in_the_task():
    spec = generate(11)
    env = tasks.load("drive", track=spec.track, speed=spec.speed)
    ts = env.reset()
    for _ in range(10):
        ts = env.step([0.0, 0.0])
    assert env.task.status == "running" and np.all(np.isfinite(ts.observation["state"]))
