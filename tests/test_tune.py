"""DHP tuning on the surrogate end to end (tiny budget by default, the full run marked slow)."""

from dataclasses import replace

import numpy as np
import pytest

from dhp.app.stages import evaluate_on_surrogate, tune_stage
from dhp.learn.fuzzy import TSKController
from dhp.learn.train import DHPConfig, TrainingDiverged
from dhp.learn.tune import TuneConfig, initial_controller, tune
from dhp.surrogate.bicycle import BicycleParams


def test_prestructure_holds_the_reference_turn_on_the_surrogate():
    from dhp.surrogate.bicycle import steady_turn, world_derivatives

    p = BicycleParams()
    delta, kappa, beta = steady_turn(p, 0.1, 30.0)
    X = np.array([[beta, 30.0, 0.1, 0.0, 0.0, 0.0]])
    xdot, _ = world_derivatives(p, X, np.array([[delta, kappa]]))
    np.testing.assert_allclose(xdot[0, :3], 0.0, atol=1e-9)
    assert delta > p.wheelbase * 0.1 / 30.0  # the car understeers: more than l / R
    pre = initial_controller(p).metadata["prestructure"]
    assert pre["delta_f"] == pytest.approx(delta) and pre["kappa"] == pytest.approx(kappa)


def test_the_steady_prestructure_holds_each_rules_speed_where_the_papers_droops():
    """``prestructure="steady"``: every rule's slip bias holds its centre speed on a straight on
    the surrogate; the paper's linear scaling asks too little above 30 m/s (drag ~ v^2)."""
    from dhp.surrogate.bicycle import world_derivatives

    p = BicycleParams()
    steady, paper = initial_controller(p, "steady"), initial_controller(p)
    np.testing.assert_array_equal(steady.gains[:, 0], paper.gains[:, 0])  # the same steering biases
    v_c = steady.antecedents.v_c
    X = np.zeros((len(v_c), 6))
    X[:, 1] = v_c
    for ctrl, holds in ((steady, True), (paper, False)):
        v_dot = world_derivatives(p, X, np.column_stack([np.zeros(len(v_c)), ctrl.gains[:, 3]]))[0][:, 1]
        fast = v_c == v_c.max()
        assert np.all(np.abs(v_dot) < 1e-6) == holds
        assert holds or np.all(v_dot[fast] < -0.05)  # the paper's slows at 40 m/s
    assert steady.metadata["prestructure"]["how"] == "steady"
    with pytest.raises(ValueError, match=r"prestructure must be one of \('paper', 'steady', 'lqr'\), got 'ramp'"):
        TuneConfig(prestructure="ramp")


@pytest.mark.parametrize("speed_law", ["paper", "u2"])
def test_a_short_tuning_learns_to_stop_crashing(speed_law):
    # the learner's last iterate, on the paper's ten curves, with either speed law
    res = tune(BicycleParams(), TuneConfig(curriculum="paper", passes=2.0, average_from=1.0, speed_law=speed_law))
    first = sum(e.crashed for e in res.episodes if e.start < 14.0)
    second = sum(e.crashed for e in res.episodes if e.start >= 14.0)
    assert first > 5 and second < first / 2
    assert np.all(np.isfinite(res.controller.gains))
    # heading damping learned in most rules (after two passes the u2 law's leaves 5 of 25 at or above 0,
    # two of them visited: (0.1, 30) and (0.2, 30); the paper law's 2)
    assert np.mean(res.controller.gains[:, 2] < 0) >= (0.9 if speed_law == "paper" else 0.75)


def test_the_controller_is_the_mean_of_its_second_half_iterates():
    """Averaging does not feed back into training: both runs take the same steps, and the
    averaged controller's Kpsi is the mean of the second half of the shared history."""
    last = tune(BicycleParams(), TuneConfig(curriculum="paper", passes=1.0, average_from=1.0))
    mean = tune(BicycleParams(), TuneConfig(curriculum="paper", passes=1.0))
    np.testing.assert_array_equal(last.kpsi_history, mean.kpsi_history)
    half = mean.kpsi_history[len(mean.kpsi_history) // 2:]
    np.testing.assert_allclose(mean.controller.gains[:, 2], half.mean(axis=0), rtol=1e-12)
    assert mean.controller.metadata["averaged_iterates"] == len(half)
    assert not np.allclose(mean.controller.gains, last.controller.gains)
    assert "averaged_iterates" not in last.controller.metadata
    with pytest.raises(ValueError, match="average_from"):
        TuneConfig(average_from=1.5)


def test_an_exploding_update_stops_training_and_writes_nothing(tmp_path):
    config = TuneConfig(passes=0.5, dhp=replace(DHPConfig(), actor_lr=10.0))
    with pytest.raises(TrainingDiverged, match="exceeds max_gain_step"):
        tune_stage(BicycleParams(), {"source": "test"}, tmp_path, config)
    assert not (tmp_path / "controller.json").exists()


def test_tuned_controller_file_records_config_seed_and_surrogate(tmp_path):
    config = TuneConfig(curriculum="paper", passes=0.5, seed=7, attempts=1)
    ctrl, _, _ = tune_stage(BicycleParams(), {"source": "nominal"}, tmp_path, config)
    back = TSKController.load(tmp_path / "controller.json")
    meta = back.metadata
    assert meta["seed"] == 7 and meta["config"]["passes"] == 0.5
    assert BicycleParams.from_dict(meta["trained_on"]["params"]) == BicycleParams()
    assert len(meta["critic"]["weights"]) == 25 and len(meta["training"]["kpsi"]) == 25
    np.testing.assert_array_equal(back.gains, ctrl.gains)


def _identified() -> BicycleParams:
    """The surrogate the pipeline tunes on (``dhpcar run``'s identification, stored)."""
    import json
    from pathlib import Path

    d = json.loads((Path(__file__).parent / "data" / "identified_params.json").read_text())
    return BicycleParams.from_dict(d["params"])


@pytest.fixture(scope="module")
def full_runs():
    """Full U2 and U1 trainings on the identified surrogate, as ``dhpcar run`` does them.
    (On the paper's nominal parameters, seed 0, the Kpsi ordering below comes out reversed:
    -1.14 at 40 m/s against -1.78 at 20 m/s; see the README.)"""
    p = _identified()
    return {cost: tune(p, TuneConfig(cost=cost, curriculum="paper")) for cost in ("U2", "U1")}


@pytest.mark.slow
def test_u2_training_holds_every_curve_within_half_a_metre_in_its_second_half(full_runs):
    res = full_runs["U2"]
    late = res.late_episodes()
    assert late and min(e.start for e in late) >= 0.5 * res.y_e.shape[0] * 0.02  # the second half only
    assert late and not any(e.crashed for e in late)
    assert max(e.max_abs_ye for e in late) <= 0.5
    assert res.sim_seconds_to_converge(10) is not None


@pytest.mark.slow
def test_learned_heading_gain_is_more_negative_at_40_than_at_20(full_runs):
    ctrl = full_runs["U2"].controller
    assert ctrl.effective_gains(0.0, 40.0)[2] < ctrl.effective_gains(0.0, 20.0)[2] < 0


@pytest.mark.slow
def test_u1_runs_sharp_fast_curves_at_higher_lateral_acceleration_than_u2(full_runs):
    p = _identified()
    lat = {c: evaluate_on_surrogate(r.controller, p, TuneConfig().previews, c)["s_curve_10"][0]["max_sustained_lat_acc"]
           for c, r in full_runs.items()}
    assert lat["U1"] > lat["U2"] + 1.0


@pytest.mark.slow
@pytest.mark.xfail(reason="not met yet (issue 16): on the surrogate s_curve_05, 06, 08, 09 and 10 end 0.28-0.40 "
                          "m/s^2 above U2's steady level, the curvature steps' transient (docs/TUNING.md)",
                   strict=False)
def test_u2_keeps_sustained_lateral_acceleration_near_u2s_own_steady_level_on_every_curve(full_runs):
    """The envelope goal, decided in issue 16 (the fixed 4.7 m/s^2 before it is above what U2's own
    optimum holds on the sharpest curves): at most 0.2 m/s^2 above U2's steady level."""
    from tasks.criteria import LAT_ACC_TOLERANCE

    ev = evaluate_on_surrogate(full_runs["U2"].controller, _identified(), TuneConfig().previews, "U2")
    assert max(m["lat_acc_over_u2_steady"] for m, _ in ev.values()) <= LAT_ACC_TOLERANCE


def test_a_stalled_car_restarts_and_restart_offsets_stay_clipped():
    from dhp.learn.tune import RESTART_NOISE_CLIP, STALL_SPEED

    p = BicycleParams()
    braking = initial_controller(p)
    braking.gains[:, 3] = -1.0  # locked front wheels everywhere: every car stops on its road
    res = tune(p, TuneConfig(curriculum="paper", passes=1.0, restart_noise=(0.5, 0.0)), controller=braking)
    dt = 0.02
    stalls = [e for e in res.episodes if e.crashed and e.max_abs_ye < 1.5]
    assert stalls, "braking cars should have been restarted as stalled"
    for e in stalls:  # each ended with the car below the stall speed, on the road
        assert res.speed[int(round(e.end / dt)) - 1, e.car] < STALL_SPEED
    later = [e for e in res.episodes if e.start > 0]
    first_y = [abs(res.y_e[int(round(e.start / dt)), e.car]) for e in later]
    assert max(first_y) <= 0.5 * RESTART_NOISE_CLIP + 0.05  # one 20 ms step of drift at most


def test_the_envelope_curriculum_drives_new_generated_roads(monkeypatch):
    """Cars go on to a new generated road (training seeds only, none twice) when they finish one."""
    import dhp.learn.tune as tune_lib
    from tasks.generator import SELECTION_SEED

    drawn = []
    real = tune_lib.generate
    monkeypatch.setattr(tune_lib, "generate", lambda seed, *a, **k: drawn.append(seed) or real(seed, *a, **k))
    envelope = tune(BicycleParams(), TuneConfig(passes=3.0, curriculum="envelope", cars=6))
    finished = sum(not e.crashed for e in envelope.episodes)
    assert len(drawn) == 6 + finished and max(drawn) < SELECTION_SEED and len(set(drawn)) == len(drawn)
    assert envelope.y_e.shape[1] == 6 and envelope.visitation.shape == (2, 25)
    with pytest.raises(ValueError, match="curriculum must be one of"):
        TuneConfig(curriculum="nope")


def test_the_envelope_curriculum_places_each_cycle_of_roads_near_every_rule_centre():
    from dhp.learn.antecedents import RHO_CENTRES, V_CENTRES
    from dhp.learn.tune import EnvelopeCurriculum
    from tasks.generator import sharpest_turn

    curriculum = EnvelopeCurriculum(seed=3)
    cells = set()
    for _ in range(25):
        rho, v = sharpest_turn(curriculum.next_road())
        iv = int(np.argmin(np.abs(V_CENTRES - v)))
        ir = int(np.argmin(np.abs(np.abs(RHO_CENTRES[2:]) - rho)))  # |rho_hat| centres 0, 0.1, 0.2
        assert abs(v - V_CENTRES[iv]) <= 2.5 + 1e-9 and abs(rho - RHO_CENTRES[2 + ir]) <= 0.03 + 1e-9
        cells.add((ir, iv))
    assert cells == {(ir, iv) for ir in range(3) for iv in range(5)}  # every |rho_hat| centre at every speed


def test_a_tuning_that_leaves_the_road_or_diverges_is_tried_again_with_the_next_seed(tmp_path, monkeypatch, hand_tuned):
    """tune_stage keeps the first attempt whose controller drives every training road on the
    surrogate; an attempt that fails (here: seed 0's, made to crash) is reported, not kept.
    (One pass of training is too short to converge: the attempts' controllers are set to a
    failing one for seed 0 and to a hand-tuned one that drives every curve after it.)"""
    from dhp.app import stages

    real = stages.tune

    def seed_zero_fails(params, config, progress=None):
        result = real(params, config, progress)
        if config.seed == 0:
            result.controller.gains[:, 1] = 5.0  # Ky of the wrong sign and size: off the road at once
        else:
            result.controller.gains[:] = hand_tuned.gains
        return result

    monkeypatch.setattr(stages, "tune", seed_zero_fails)
    ctrl, _, evaluation = stages.tune_stage(BicycleParams(), {"source": "test"}, tmp_path,
                                            TuneConfig(curriculum="paper", passes=1.0, attempts=3))
    tried = ctrl.metadata["training"]["attempts"]
    assert [a["seed"] for a in tried] == [0, 1]
    assert tried[0]["crashed"] and not tried[0]["drives_every_road"]
    assert ctrl.metadata["seed"] == 1 and np.array_equal(ctrl.gains, hand_tuned.gains)
    one = stages.tune_stage(BicycleParams(), {"source": "test"}, tmp_path / "one",
                            TuneConfig(curriculum="paper", passes=1.0, attempts=1))
    assert one[0].metadata["seed"] == 0 and len(one[0].metadata["training"]["attempts"]) == 1
    with pytest.raises(ValueError, match=r"attempts must be an integer in \[1, 20\], got 0"):
        TuneConfig(attempts=0)
    # A tuning that diverges is a failed attempt too: the next seed is tried.
    message = "step 578: a gain update of 12.7 (Kpsi of rule 22) exceeds max_gain_step 5.0"

    def seed_zero_diverges(params, config, progress=None):
        if config.seed == 0:
            raise TrainingDiverged(message)
        return seed_zero_fails(params, config, progress)

    monkeypatch.setattr(stages, "tune", seed_zero_diverges)
    ctrl, _, _ = stages.tune_stage(BicycleParams(), {"source": "test"}, tmp_path / "diverged",
                                   TuneConfig(curriculum="paper", passes=1.0, attempts=3))
    tried = ctrl.metadata["training"]["attempts"]
    assert tried[0] == {"seed": 0, "diverged": message, "drives_every_road": False}
    assert ctrl.metadata["seed"] == 1 and tried[1]["drives_every_road"]


def test_with_candidates_the_tuning_that_drives_the_selection_roads_best_is_kept(tmp_path, monkeypatch, hand_tuned):
    """candidates=2: two tunings that drive every training road are scored on the selection roads
    on the surrogate, and the cheaper one is kept (here seed 1's: seed 0's lateral gain is halved,
    which keeps it on the goal on more roads at more cost: the goal ranks only equal costs)."""
    from dhp.app import stages

    real = stages.tune

    def seed_zero_softer(params, config, progress=None):
        result = real(params, config, progress)
        result.controller.gains[:] = hand_tuned.gains
        if config.seed == 0:
            result.controller.gains[:, 1] *= 0.5  # a softer lateral gain: off the goal less often, at more cost
        return result

    monkeypatch.setattr(stages, "tune", seed_zero_softer)
    config = TuneConfig(passes=1.0, attempts=1, curriculum="envelope", cars=2)
    assert config.n_candidates == 3 and TuneConfig(curriculum="paper").n_candidates == 1  # the defaults per curriculum
    ctrl, _, _ = stages.tune_stage(BicycleParams(), {"source": "test"}, tmp_path, replace(config, candidates=2))
    tried = ctrl.metadata["training"]["attempts"]
    assert [a["seed"] for a in tried] == [0, 1] and all(a["drives_every_road"] for a in tried)
    scores = [(a["selection"]["cost"], a["selection"]["roads_missing_goal"]) for a in tried]
    assert scores[1][0] < scores[0][0] and scores[1][1] > scores[0][1] and ctrl.metadata["seed"] == 1
    assert all(a["selection"]["roads"] == 80 for a in tried)
    with pytest.raises(ValueError, match=r"candidates must be None or an integer in \[1, 20\], got 0"):
        TuneConfig(candidates=0)


def test_keep_mean_keeps_the_candidates_mean_controller_and_critic(tmp_path, monkeypatch, hand_tuned):
    """keep="mean": the controller kept is the mean of the candidates' gains and the critic the
    mean of their critics' weights (each candidate's own, recorded), and the seeds averaged are
    recorded (and named in the training figures); "best" (the default) keeps one candidate's."""
    from dhp.app import stages

    real, critics = stages.tune, {}

    def two_laws(params, config, progress=None):
        result = real(params, config, progress)
        result.controller.gains[:] = hand_tuned.gains
        result.controller.gains[:, 1] *= 1.0 if config.seed == 0 else 0.8
        critics[config.seed] = result.critic.weights.copy()
        return result

    monkeypatch.setattr(stages, "tune", two_laws)
    config = TuneConfig(passes=1.0, attempts=1, curriculum="envelope", cars=2, candidates=2)
    assert config.keep == "best"
    best, _, _ = stages.tune_stage(BicycleParams(), {"source": "test"}, tmp_path / "best", config)
    assert "mean_of_seeds" not in best.metadata["training"]
    ctrl, _, _ = stages.tune_stage(BicycleParams(), {"source": "test"}, tmp_path / "mean", replace(config, keep="mean"))
    assert ctrl.metadata["training"]["mean_of_seeds"] == [0, 1]
    expected = hand_tuned.gains.copy()
    expected[:, 1] *= 0.9
    np.testing.assert_allclose(ctrl.gains, expected)
    assert not np.allclose(ctrl.gains, best.gains)
    np.testing.assert_allclose(ctrl.metadata["critic"]["weights"], (critics[0] + critics[1]) / 2)
    saved = TSKController.load(tmp_path / "mean" / "controller.json")
    np.testing.assert_allclose(saved.gains, expected)
    # the training figures draw one candidate's training: their name says whose, and what was kept
    assert stages.training_name("U2", best) == "U2"
    assert stages.training_name("U2", ctrl) == f"U2, seed {ctrl.metadata['seed']}'s training (the mean of 0, 1 kept)"
    with pytest.raises(ValueError, match=r"keep must be one of \('best', 'mean'\), got 'all'"):
        TuneConfig(keep="all")


def test_the_selection_ranks_by_cost_before_the_goal():
    """On the 80 selection roads the cost orders tunings as the evaluation set does in MuJoCo; the
    roads off the goal (ranked first until 2026-12-18) kept the evaluation set's worst of three."""
    from dhp.app.stages import selection_rank

    cheaper = {"cost": 214.5, "roads_missing_goal": 25}
    nearer_the_goal = {"cost": 241.7, "roads_missing_goal": 18}
    assert selection_rank(cheaper) > selection_rank(nearer_the_goal)
    equal_cost = {"cost": 214.5, "roads_missing_goal": 24}
    assert selection_rank(equal_cost) > selection_rank(cheaper)


def test_u1_tunings_are_selected_by_the_lane_half_of_the_goal_u2_tunings_by_the_whole(hand_tuned):
    """U1 does not price lateral acceleration, so its candidates are not ranked by U2's a_y level: the
    same controller on the selection roads misses the U1 selection goal (lane only) on fewer roads
    than the whole envelope goal, and every road meeting the whole goal meets its lane half."""
    from dhp.app import stages
    from tasks.generator import selection_roads

    specs = selection_roads()
    u1, u2 = (stages.selection_score(hand_tuned, BicycleParams(), TuneConfig(cost=c), specs) for c in ("U1", "U2"))
    assert (u1["goal"], u2["goal"]) == ("meets_lateral_goal", "meets_envelope_goal")
    assert u1["roads_missing_goal"] < u2["roads_missing_goal"]
    evaluation = stages.evaluate_on_surrogate(hand_tuned, BicycleParams(), TuneConfig().previews, "U2", curves=specs)
    assert all(m["meets_lateral_goal"] for m, _ in evaluation.values() if m["meets_envelope_goal"])


def test_the_mixed_curriculum_keeps_the_ten_curves_and_adds_generated_roads(monkeypatch):
    """The default curriculum: cars 0-9 drive the paper's curves throughout, the others go on to new
    generated roads; DHP's rates are scaled by 10 / cars, the updates being summed over the cars."""
    import dhp.learn.tune as tune_lib
    from tasks.curves import TRAINING_CURVES

    assert TuneConfig().curriculum == "mixed" and TuneConfig().n_candidates == 3
    drawn, seen = [], {}
    real_generate, real_loop = tune_lib.generate, tune_lib.train_loop
    monkeypatch.setattr(tune_lib, "generate", lambda seed, *a, **k: drawn.append(seed) or real_generate(seed, *a, **k))

    def loop(controller, critic, cost, model, X0, steps, config, **kw):
        seen["config"], seen["roads"] = config, list(model.roads.tracks)
        return real_loop(controller, critic, cost, model, X0, steps, config, **kw)

    monkeypatch.setattr(tune_lib, "train_loop", loop)
    res = tune(BicycleParams(), TuneConfig(passes=3.0, cars=3))
    assert res.y_e.shape[1] == 13
    assert [t.segments for t in seen["roads"][:10]] == [c.track.segments for c in TRAINING_CURVES]
    finished_generated = sum(not e.crashed for e in res.episodes if e.car >= 10)
    assert len(drawn) == 3 + finished_generated and finished_generated > 0
    assert seen["config"].actor_lr == pytest.approx(DHPConfig().actor_lr * 10 / 13)
    assert seen["config"].critic_lr == pytest.approx(DHPConfig().critic_lr * 10 / 13)



def test_a_dead_time_in_the_surrogate_shortens_the_discount_dhp_trains_with():
    """Through waiting commands DHP learns only over a shorter horizon (tune.DEAD_TIME_DISCOUNT,
    measured): a servo with a 3-period dead time trains at 0.8, one without at the configured 0.98."""
    from dataclasses import replace

    from dhp.learn.tune import DEAD_TIME_DISCOUNT
    from dhp.surrogate.servo import MAX_DEAD_TIME, Servo

    assert set(DEAD_TIME_DISCOUNT) == set(range(1, MAX_DEAD_TIME + 1))
    short = TuneConfig(curriculum="paper", passes=0.2)
    late = tune(replace(BicycleParams(), servo=Servo(0.0243, 3)), short).controller
    prompt = tune(replace(BicycleParams(), servo=Servo(0.0243)), short).controller
    assert late.metadata["discount"] == DEAD_TIME_DISCOUNT[3] == 0.8
    assert prompt.metadata["discount"] == short.dhp.gamma == 0.98


def test_a_design_dead_time_tunes_on_the_surrogate_with_that_much_more_delay():
    """TuneConfig.design_dead_time: the tuning assumes at least that many waiting periods (a
    margin against delays); the parameters tuned on carry them; a surrogate without a servo is
    refused, naming the option."""
    from dataclasses import replace

    from dhp.learn.tune import design_params
    from dhp.surrogate.servo import Servo

    identified = replace(BicycleParams(), servo=Servo(0.0243, 1))
    config = TuneConfig(curriculum="paper", passes=0.2, design_dead_time=2)
    assert design_params(identified, config).servo.dead_time == 2
    assert design_params(replace(identified, servo=Servo(0.0243, 4)), config).servo.dead_time == 4
    assert design_params(identified, TuneConfig()) is identified
    assert tune(identified, config).controller.metadata["discount"] == 0.85
    with pytest.raises(ValueError, match="design_dead_time=2 needs a surrogate with a steering servo"):
        design_params(BicycleParams(), config)
    with pytest.raises(ValueError, match=r"design_dead_time must be an integer number of control periods in \[0, 5\]"):
        TuneConfig(design_dead_time=6)


def test_a_design_grip_tunes_on_tyres_with_that_fraction_of_the_grip():
    """TuneConfig.design_grip: every axle's peak force scaled, the curves' shapes and the rest of the
    car as identified; the tuning starts from and trains on that car; out of range refused."""
    from dhp.learn.tune import design_params

    identified = BicycleParams()
    slippery = design_params(identified, TuneConfig(design_grip=0.8))
    for axle in ("front", "rear", "drive"):
        mine, theirs = getattr(slippery, axle), getattr(identified, axle)
        assert mine.D == pytest.approx(0.8 * theirs.D) and (mine.B, mine.C, mine.E) == (theirs.B, theirs.C, theirs.E)
    assert (slippery.mass, slippery.yaw_inertia, slippery.drag) == (identified.mass, identified.yaw_inertia,
                                                                    identified.drag)
    # the paper's pre-structuring holds a steady turn on the surrogate tuned on: more steer on less grip
    steer = {grip: tune(identified, TuneConfig(curriculum="paper", passes=0.1, design_grip=grip)).controller.metadata[
        "prestructure"]["delta_f"] for grip in (1.0, 0.8)}
    assert steer[0.8] > steer[1.0] > 0
    for wrong in (0.4, 1.1, "0.8"):
        with pytest.raises(ValueError, match=r"design_grip must be a fraction of the identified grip in \[0.5, 1.0\]"):
            TuneConfig(design_grip=wrong)
    with pytest.raises(ValueError, match=r"grip scale must be in \[0.1, 5.0\], got 0.0"):
        identified.scaled(grip=0.0)


def test_a_design_cg_shift_tunes_on_the_car_with_its_load_moved():
    """TuneConfig.design_cg_shift: the car tuned on has its CG that far forward (BicycleParams.scaled:
    shorter l_f, each axle's peak force with its load), and the same grip; both design changes combine;
    out of range, or not a number, refused with the range."""
    from dhp.learn.tune import design_params

    identified = BicycleParams()
    nose_heavy = design_params(identified, TuneConfig(design_cg_shift=0.2))
    assert nose_heavy == identified.scaled(cg_shift=0.2)
    assert nose_heavy.l_f == pytest.approx(identified.l_f - 0.2) and nose_heavy.front.D > identified.front.D
    assert design_params(identified, TuneConfig(design_cg_shift=-0.1, design_grip=0.9)) == identified.scaled(
        grip=0.9, cg_shift=-0.1)
    assert design_params(identified, TuneConfig()) == identified
    for wrong in (0.6, -0.51, float("nan"), "0.1"):
        with pytest.raises(ValueError, match=r"design_cg_shift must be in \[-0.5, 0.5\] m"):
            TuneConfig(design_cg_shift=wrong)


def _attempts_tried(ctrl):
    """A tune stage's ``training.attempts`` without their wall times (which differ run to run)."""
    return [{k: v for k, v in a.items() if k != "wall_time_s"} for a in ctrl.metadata["training"]["attempts"]]


def test_candidates_on_two_processes_try_the_same_seeds_and_keep_the_same_tuning(tmp_path):
    """tune_stage(workers=2) trains the candidates two at a time on spawned processes: the same
    attempts (seeds, scores on the training and selection roads), the same seed kept and the
    same gains, to the bit, as one after another; the pool is there while the stage takes its
    tunings and gone once it stops (a third seed, queued but not needed, dropped)."""
    import multiprocessing

    from dhp.app import stages

    config = TuneConfig(passes=1.0, attempts=2, curriculum="envelope", cars=2, candidates=2)
    alive = []
    one, _, _ = stages.tune_stage(BicycleParams(), {"source": "test"}, tmp_path / "w1", config)
    two, _, _ = stages.tune_stage(BicycleParams(), {"source": "test"}, tmp_path / "w2", config, workers=2,
                                  progress=lambda fraction: alive.append(len(multiprocessing.active_children())))

    assert _attempts_tried(one) == _attempts_tried(two) and len(_attempts_tried(one)) >= 2
    assert one.metadata["seed"] == two.metadata["seed"] and np.array_equal(one.gains, two.gains)
    assert alive and set(alive) == {2} and multiprocessing.active_children() == []


def test_two_stages_on_one_pool_keep_what_each_keeps_alone_and_the_second_starts_before_the_first_ends(tmp_path):
    """The main job's U2 and U1 stages share one TuningPool: each tries the same seeds and keeps
    the same gains, to the bit, as on its own one after another, and the second stage's first
    tuning is running before the first stage has taken its last result."""
    import multiprocessing

    from dhp.app import stages

    configs = {cost: TuneConfig(cost=cost, passes=1.0, attempts=2, curriculum="envelope", cars=2, candidates=2)
               for cost in ("U2", "U1")}
    alone = {cost: stages.tune_stage(BicycleParams(), {"source": "test"}, tmp_path / f"a{cost}", c)[0]
             for cost, c in configs.items()}
    started_early = []
    with stages.TuningPool(2) as pool:
        queued = {cost: pool.queue(BicycleParams(), c) for cost, c in configs.items()}

        def watch(fraction):  # each time U2's stage takes a result
            started_early.extend(k for k in pool.started if k in queued["U1"].keys)

        shared = {cost: stages.tune_stage(BicycleParams(), {"source": "test"}, tmp_path / f"s{cost}", c,
                                          progress=watch if cost == "U2" else None, queued=queued[cost])[0]
                  for cost, c in configs.items()}
        with pytest.raises(ValueError, match="queued are for another configuration"):
            stages.tune_stage(BicycleParams(), {"source": "test"}, tmp_path / "x", configs["U1"], queued=queued["U2"])
    assert multiprocessing.active_children() == []

    for cost in configs:
        assert _attempts_tried(alone[cost]) == _attempts_tried(shared[cost]) and len(_attempts_tried(alone[cost])) >= 2
        assert alone[cost].metadata["seed"] == shared[cost].metadata["seed"]
        assert np.array_equal(alone[cost].gains, shared[cost].gains)
    assert started_early  # U1's tunings did not wait for U2's stage to end


def test_ctrl_c_while_candidates_train_on_the_pool_ends_it_and_writes_nothing(tmp_path):
    """Ctrl-C (a KeyboardInterrupt in the stage's process, here from its progress callback once the
    first tuning is back) while candidates train on two processes: it reaches the caller, the
    pool's processes are gone and no controller file is written."""
    import multiprocessing

    from dhp.app import stages

    def interrupted(fraction):
        raise KeyboardInterrupt

    config = TuneConfig(passes=1.0, attempts=2, curriculum="envelope", cars=2, candidates=2)
    with pytest.raises(KeyboardInterrupt):
        stages.tune_stage(BicycleParams(), {"source": "test"}, tmp_path, config, progress=interrupted, workers=2)
    assert multiprocessing.active_children() == [] and not list(tmp_path.iterdir())


@pytest.mark.parametrize("exploring", [0.0, 1.0])
def test_exploring_starts_put_generated_roads_cars_anywhere_on_their_road_and_the_curves_at_their_start(exploring):
    """TuneConfig.exploring_starts: a restarted car on a generated road starts at a random point of
    it (at least EXPLORING_END before its end) with that probability; the paper's curves, never."""
    from dhp.learn.tune import EXPLORING_END, EnvelopeCurriculum, History, Restarts, make_surrogate
    from tasks.curves import TRAINING_CURVES

    curriculum = EnvelopeCurriculum(seed=0)
    curves = list(TRAINING_CURVES[:2]) + [curriculum.next_road() for _ in range(6)]
    sur = make_surrogate(BicycleParams(), curves=curves)
    history = History(sur, 10)
    restarts = Restarts(sur, history, np.random.default_rng(1), (0.0, 0.0), curriculum, first_generated=2,
                        exploring=exploring)
    X = sur.start(s=50.0)
    X[:, 4] = 2.0  # every car off the road: all restart
    X_next, _ = restarts(0, X, np.zeros((len(X), 2)))
    s = X_next[:, 3]
    assert np.all(s[:2] == 0.0)
    if exploring == 0.0:
        assert np.all(s == 0.0)
    else:
        length = np.array([t.length for t in sur.roads.tracks])[sur.roads.index]
        assert np.all((s[2:] > 0.0) & (s[2:] <= length[2:] - EXPLORING_END))
        assert len(set(s[2:].tolist())) == 6  # each its own point
    np.testing.assert_array_equal(X_next[:, 1], sur.v_hat)  # at each road's target speed
    for bad in (-0.1, 1.5, "half"):
        with pytest.raises(ValueError, match=r"exploring_starts must be a probability in \[0, 1\]"):
            TuneConfig(exploring_starts=bad)


def test_a_configuration_written_before_exploring_starts_existed_replays_without_them():
    """The default became 0.3 after files without the field were written: they trained with none,
    so ``from_dict`` gives them 0, while a file that names the field keeps its value."""
    from dhp.app import config as config_lib

    assert TuneConfig().exploring_starts == 0.3
    old = TuneConfig(seed=4).to_dict()
    del old["exploring_starts"]
    assert config_lib.from_dict(old) == TuneConfig(seed=4, exploring_starts=0.0)
    assert config_lib.from_dict(TuneConfig(seed=4).to_dict()) == TuneConfig(seed=4)


def test_a_configuration_written_before_the_speed_law_existed_replays_with_the_papers():
    from dhp.app import config as config_lib

    assert TuneConfig().speed_law == "u2"
    old = TuneConfig(seed=4).to_dict()
    del old["speed_law"]
    assert config_lib.from_dict(old) == TuneConfig(seed=4, speed_law="paper")
    assert config_lib.from_dict(TuneConfig(seed=4, speed_law="u2").to_dict()).speed_law == "u2"


def _servo_surrogate(dead_time: int) -> BicycleParams:
    """The nominal body behind the identified car's steering path (second-order servo, compliance)
    with ``dead_time`` waiting periods."""
    from dhp.surrogate.servo import Compliance, Servo

    return replace(BicycleParams(), servo=Servo(0.0223, dead_time, natural_frequency=81.3,
                                                compliance=Compliance((0.0,) * 3, (-0.106, 0.449, -0.137), 0.8)))


def test_the_lqr_prestructure_gives_each_steering_rule_the_static_design_through_the_dead_time():
    from dhp.learn.lq import steering_gains

    late, paper = initial_controller(_servo_surrogate(4), "lqr"), initial_controller(_servo_surrogate(4))
    np.testing.assert_array_equal(late.gains[:, [0, 3, 4, 5]], paper.gains[:, [0, 3, 4, 5]])  # the paper's biases
    assert np.all(paper.gains[:, 1:3] == 0)
    v_c = late.antecedents.v_c
    for v in np.unique(v_c):
        np.testing.assert_allclose(late.gains[v_c == v, 1:3], -steering_gains(_servo_surrogate(4), [v], 4).repeat(5, 0))
    prompt = initial_controller(_servo_surrogate(0), "lqr")
    assert np.all(late.gains[:, 1:3] < 0) and np.all(np.abs(late.gains[:, 2]) < np.abs(prompt.gains[:, 2]))
    assert late.metadata["prestructure"]["dead_time"] == 4 and prompt.metadata["prestructure"]["dead_time"] == 0
    with pytest.raises(ValueError, match="prestructure must be one of .*'lqr'.*, got 'riccati'"):
        initial_controller(BicycleParams(), "riccati")


def test_from_the_lqr_prestructure_dhp_tunes_through_a_dead_time_it_cannot_tune_through_from_zero_gains():
    """80 ms of steering dead time (4 periods) on the servo surrogate, the paper's ten curves: from
    the paper's start (zero gains) the tuning crashes; from the LQR pre-structuring (which itself
    crashes: its speed rules are the paper's biases alone) it drives every curve."""
    from dhp.evaluate.on_surrogate import drives_every_road, evaluate_on_surrogate

    p = _servo_surrogate(4)
    config = TuneConfig(passes=4.0, curriculum="paper")
    good = {}
    for how in ("lqr", "paper"):
        tuned = tune(p, replace(config, prestructure=how)).controller
        good[how] = drives_every_road(evaluate_on_surrogate(tuned, p, config.previews, config.cost))
    start = drives_every_road(evaluate_on_surrogate(initial_controller(p, "lqr"), p, config.previews, config.cost))
    assert good["lqr"][0] and not good["paper"][0] and not start[0], (good, start)


def _identified_compliant() -> BicycleParams:
    """The default's surrogate (``--steering compliant``: the servo and the compliance), stored."""
    import json
    from pathlib import Path

    d = json.loads((Path(__file__).parent / "data" / "identified_compliant_params.json").read_text())
    return BicycleParams.from_dict(d["params"])


def test_steering_signs_hold_every_heading_and_lateral_gain_at_its_stabilising_sign():
    """On the paper's ten curves on the default surrogate DHP drives the heading gain of the right-turn rules
    at 20 m/s positive (the heading error's offset in the turn used as a feedforward) and the tuning crashes a
    curve; with ``steering_signs`` no Ky or Kpsi is ever positive and the tuning drives every curve."""
    from dhp.app.stages import drives_every_road

    p = _identified_compliant()
    runs = {signs: tune(p, TuneConfig(curriculum="paper", seed=1, steering_signs=signs)) for signs in (False, True)}
    free, held = runs[False], runs[True]
    assert free.controller.metadata["steering_signs"] is False and held.controller.metadata["steering_signs"] is True
    assert free.kpsi_history[:, 0].max() > 1.0  # rule 0: rho_hat -0.2 rad/s at 20 m/s
    assert held.kpsi_history.max() <= 0.0 and np.all(held.controller.gains[:, 1:3] <= 0.0)
    good = {s: drives_every_road(evaluate_on_surrogate(r.controller, p, TuneConfig().previews, "U2"))[0]
            for s, r in runs.items()}
    assert good == {False: False, True: True}


def test_steering_signs_is_a_controllers_own_and_checked():
    """The bound is the controller's (its metadata): a file without it is not held (as tuned before it
    existed), a configuration without it replays without, and a bad value is refused by name."""
    from dhp.app import config as config_lib

    ctrl = initial_controller(BicycleParams())
    ctrl.gains[:, 1:3] = 0.5
    ctrl.constrain()
    assert np.all(ctrl.gains[:, 1:3] == 0.5)  # not held: the field is absent
    ctrl.metadata["steering_signs"] = True
    ctrl.gains[3, 2] = -1.0
    ctrl.constrain()
    assert np.all(ctrl.gains[:, 1:3] <= 0.0) and ctrl.gains[3, 2] == -1.0  # only the wrong sign is cut
    assert config_lib.from_dict({"cost": "U2"}).steering_signs is False
    doc = ctrl.to_dict()
    doc["metadata"]["steering_signs"] = "yes"
    with pytest.raises(ValueError, match="metadata.steering_signs must be true or false, got 'yes'"):
        TSKController.from_dict(doc)
    with pytest.raises(ValueError, match="steering_signs must be true or false, got 1"):
        TuneConfig(steering_signs=1)
