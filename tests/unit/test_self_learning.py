"""iPoWER / gPoWER / Algorithm 1 (peghole_learner.self_learning) on toy episodes."""
from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest

from peghole_dmp.dmp import DMP
from peghole_learner.power import PoWERConfig
from peghole_learner.self_learning import (
    GPoWER,
    IPoWER,
    LearnerConfig,
    RolloutOutcome,
    RolloutRequest,
    algorithm1,
    decide,
    load_learning_config,
)

DT = 0.02
T0 = 30
_t = np.linspace(0.0, 1.0, T0)
MIN_JERK = 10 * _t**3 - 15 * _t**4 + 6 * _t**5
DMP2 = DMP(2, 8).fit(np.stack([MIN_JERK, 0.5 * np.sin(np.pi * _t)], axis=1))
_rng = np.random.default_rng(1)
W_STAR = DMP2.weights_ + 0.3 * _rng.normal(size=DMP2.weights_.shape) * np.sqrt(
    np.mean(DMP2.weights_**2, axis=1, keepdims=True))
X_STAR = DMP2.with_weights(W_STAR).rollout(T0).positions  # the known optimal path


def tracking_fn(request: RolloutRequest) -> RolloutOutcome:
    """2-D DMP; reward exp(-|X(t) - X*(t)|^2 / 0.05): the optimum is W_STAR (return 1)."""
    run = DMP2.with_weights(request.weights).rollout(request.length, goal=request.target,
                                                      exploration=request.exploration)
    rewards = np.exp(-np.sum((run.positions - X_STAR[: run.n_steps]) ** 2, axis=1) / 0.05)
    wrench = np.zeros((run.n_steps, 6))
    return RolloutOutcome(rewards=rewards, activations=run.activations, states=run.positions,
                          reached_target=True, reactions=wrench)


# Speed toy for iPoWER's stop signal: x' = clip(phi(s) . w, 0, 2); stops at x >= 1 - 0.02.
_BASIS = DMP(1, 6)


def speed_fn(request: RolloutRequest) -> RolloutOutcome:
    T = request.length
    phi = _BASIS.basis_activations(_BASIS.phase(np.arange(T) * DT, (T - 1) * DT))
    eps = np.zeros((T, 1, 6)) if request.exploration is None else np.broadcast_to(request.exploration, (T, 1, 6))
    x = [0.0]
    reached = False
    for k in range(T - 1):
        x.append(x[-1] + DT * float(np.clip(phi[k] @ (request.weights[0] + eps[k, 0]), 0.0, 2.0)))
        if x[-1] >= request.target[0] - 0.02:
            reached = True
            if request.stop_at_target:
                break
    x = np.array(x)
    return RolloutOutcome(rewards=np.exp(-3.0 * np.abs(request.target[0] - x)), activations=phi[: len(x)],
                          states=x[:, None], reached_target=reached)


# gPoWER toy: a 1-D reach whose reward peaks at H = 1.5, beyond the demonstrated target 1.0.
DMP1 = DMP(1, 8).fit(MIN_JERK[:, None])
H = 1.5


def overshoot_fn(request: RolloutRequest) -> RolloutOutcome:
    run = DMP1.with_weights(request.weights).rollout(request.length, goal=request.target,
                                                      exploration=request.exploration)
    return RolloutOutcome(rewards=np.exp(-(run.positions[:, 0] - H) ** 2 / 0.05), activations=run.activations,
                          states=run.positions, reached_target=True)


def reversed_map(fn, items):
    """Runs the requests last-first (a stand-in for an unordered pool)."""
    return [fn(x) for x in reversed(items)][::-1]


def thread_map(fn, items):
    with ThreadPoolExecutor(max_workers=4) as pool:
        return list(pool.map(fn, items))


def tracking_learner(mode="per_rollout", seed=3, **kw):
    config = LearnerConfig(sigma0=0.1, patience=1000, power=PoWERConfig(exploration=mode))
    return IPoWER(tracking_fn, DMP2.weights_, DMP2.goal_, T0, seed=seed, config=config, **kw)


def speed_learner(seed=0, **kw):
    config = LearnerConfig(sigma0=0.3, sigma0_scale="absolute", rollouts_per_iteration=8)
    return IPoWER(speed_fn, np.full((1, 6), 0.9), [1.0], 60, seed=seed, config=config, **kw)


def overshoot_learner(seed=0, **kw):
    config = LearnerConfig(sigma0=0.3, rollouts_per_iteration=8)
    return GPoWER(overshoot_fn, DMP1.weights_, DMP1.goal_, T0, seed=seed, config=config, **kw)


# ---------------------------------------------------------------------------- learning works
@pytest.mark.parametrize("mode, threshold", [("per_rollout", 0.92), ("per_step", 0.9)])
def test_ipower_gets_close_to_the_known_optimum(mode, threshold):
    learner = tracking_learner(mode)
    history = learner.run(25)
    assert history[0].expected_return < 0.6
    assert history[-1].expected_return > threshold  # optimum 1 at W_STAR
    assert learner.evaluate().rewards[1:].mean() > history[0].expected_return
    assert learner.length_ == T0  # reached only at the end: T stays
    assert history[0].iteration == 0 and history[0].length == T0 and history[0].steps == T0


def test_ipower_shortens_the_length_when_the_target_is_reached_early():
    learner = speed_learner()
    history = learner.run(20)
    lengths = [m.length for m in history]
    assert all(b <= a for a, b in zip(lengths, lengths[1:]))  # iPoWER never lengthens
    assert learner.length_ <= 45 < 60
    final = learner.evaluate()
    assert final.reached_target and final.n_steps <= learner.length_
    assert history[-1].steps < history[0].steps
    assert history[-1].expected_return > history[0].expected_return


def _ratchet_fn(request: RolloutRequest) -> RolloutOutcome:
    """Stops one sample early at any T (the DMP is always near X^g just before T), but a
    rollout shorter than 30 samples misses (too fast to find the hole): the ratchet's case."""
    T = request.length
    n = T - 1 if request.stop_at_target else T
    reached = T >= 30
    rewards = np.full(n, 0.9 if reached else 1e-3)
    return RolloutOutcome(rewards=rewards, activations=np.ones((n, 6)) / 6.0, states=np.zeros((n, 1)),
                          reached_target=reached)


@pytest.mark.parametrize("recovery", [0, 3])
def test_ipower_length_recovery_pushes_back_from_a_too_short_length(recovery):
    config = LearnerConfig(sigma0=0.1, sigma0_scale="absolute", rollouts_per_iteration=1, patience=1000,
                           length_update="iteration", length_recovery=recovery)
    learner = IPoWER(_ratchet_fn, np.full((1, 6), 0.5), [1.0], 40, seed=0, config=config)
    lengths = [m.length for m in learner.run(40)]
    assert min(lengths) >= 29        # a rollout of T < 30 is never collected, so T never goes below 29
    tail = lengths[-20:]
    if recovery == 0:
        # The paper's rule: T ratchets down to the edge, then every rollout misses and it stays.
        assert all(b <= a for a, b in zip(lengths, lengths[1:])) and tail == [29] * 20
    else:
        # A miss at 29 lengthens T by 3, the next successes shorten it again: it hovers at the edge.
        assert max(tail) == 32 and 29 in tail and learner.length_ <= 40
    with pytest.raises(ValueError, match="length_recovery"):
        LearnerConfig(length_recovery=-1)


def test_ipower_hold_returns_pad_to_the_initial_length():
    # With q_normalisation "hold" every return is on the horizon T_0 = 60 (the held last reward
    # fills the rest), however short T_k has become: reaching the target sooner is worth more.
    config = LearnerConfig(sigma0=0.3, sigma0_scale="absolute", rollouts_per_iteration=4,
                           power=PoWERConfig(q_normalisation="hold"))
    learner = IPoWER(speed_fn, np.full((1, 6), 0.9), [1.0], 60, seed=0, config=config)
    learner.run(6)
    assert learner.length_ < 60
    for entry in learner.power_.pool_:
        assert entry.length < 60
    request = RolloutRequest(weights=learner.weights_, exploration=None, length=learner.length_,
                             target=np.array([1.0]), seed=0, stop_at_target=True, stop_tolerance=0.0,
                             iteration=0, index=0)
    outcome = speed_fn(request)
    r = outcome.rewards
    held = (r[1:].sum() + (60 - len(r)) * r[-1]) / 59
    assert learner._return(outcome, learner.length_) == pytest.approx(held, rel=1e-12)
    assert held > r[1:].mean()  # the last reward (at the target) is the best


def test_ipower_length_update_iteration_follows_this_iterations_stop_steps():
    # Algorithm 2 line 16, T_{k+1} = T~: with one rollout per iteration T jumps to where that
    # rollout stopped, faster than the pool's return-weighted mean over all iterations.
    def run(update):
        config = LearnerConfig(sigma0=0.3, sigma0_scale="absolute", rollouts_per_iteration=1,
                               length_update=update, patience=1000)
        learner = IPoWER(speed_fn, np.full((1, 6), 0.9), [1.0], 60, seed=0, config=config)
        history = learner.run(15)
        return learner, history

    fast, history = run("iteration")
    slow, _ = run("pool")
    lengths = [m.length for m in history]
    assert all(b <= a for a, b in zip(lengths, lengths[1:]))
    assert fast.length_ < slow.length_
    # every change of T is the stop step of that iteration's collected rollout
    for m, nxt in zip(history, history[1:]):
        if m.n_collected:
            assert nxt.length == max(5, min(m.length, int(m.rollout_steps_mean)))
        else:
            assert nxt.length == m.length


def test_evaluate_every_skips_the_noise_free_rollout_but_not_the_learning():
    calls = []

    def counting(request):
        calls.append(request.index)
        return speed_fn(request)

    config = LearnerConfig(sigma0=0.3, sigma0_scale="absolute", rollouts_per_iteration=2, evaluate_every=3,
                           patience=1000)
    learner = IPoWER(counting, np.full((1, 6), 0.9), [1.0], 60, seed=0, config=config)
    history = learner.run(7)
    assert calls.count(0) == 3  # iterations 0, 3, 6
    assert [m.expected_return is not None for m in history] == [True, False, False, True, False, False, True]
    reference = IPoWER(speed_fn, np.full((1, 6), 0.9), [1.0], 60, seed=0,
                       config=LearnerConfig(sigma0=0.3, sigma0_scale="absolute", rollouts_per_iteration=2,
                                            patience=1000))
    reference.run(7)
    np.testing.assert_array_equal(learner.weights_, reference.weights_)  # same seeds, same learning
    assert learner.length_ == reference.length_
    with pytest.raises(ValueError, match="evaluate_every"):
        LearnerConfig(evaluate_every=0)
    with pytest.raises(ValueError, match="length_update"):
        LearnerConfig(length_update="best")


def test_ipower_discards_rollouts_that_miss_the_target():
    config = LearnerConfig(sigma0=0.01, sigma0_scale="absolute")
    learner = IPoWER(speed_fn, np.full((1, 6), 0.1), [1.0], 20, seed=0, config=config)  # far too slow
    metrics = learner.iteration()
    assert metrics.n_collected == 0 and not metrics.reached_target
    np.testing.assert_array_equal(learner.weights_, np.full((1, 6), 0.1))
    kept = IPoWER(speed_fn, np.full((1, 6), 0.1), [1.0], 20, seed=0,
                  config=LearnerConfig(sigma0=0.01, sigma0_scale="absolute", failure_policy="keep"))
    assert kept.iteration().n_collected == 10


def test_iterations_that_collect_nothing_count_toward_convergence_only_after_a_first_collection():
    """Theta_{k+1} = Theta_k when no rollout is collected (the update reuses the pool), which is how
    a gPoWER run converges; a run that has collected nothing yet has not left its start."""
    def first_iteration_only(request):
        outcome = speed_fn(request)
        return replace(outcome, reached_target=outcome.reached_target and request.iteration == 0)

    config = LearnerConfig(sigma0=0.05, sigma0_scale="absolute", rollouts_per_iteration=4, patience=3,
                           power=PoWERConfig(adapt_variance=False))
    learner = IPoWER(first_iteration_only, np.full((1, 6), 0.9), [1.0], 60, seed=0, config=config)
    history = learner.run(20)
    assert history[0].n_collected > 0 and all(m.n_collected == 0 for m in history[1:])
    assert learner.converged_ and learner.iteration_ == 1 + 3  # iterations 1-3 stable, then it stops
    # Never collected (far too slow to reach the target): no iteration is stable, whatever Theta does.
    stuck = IPoWER(speed_fn, np.full((1, 6), 0.1), [1.0], 20, seed=0, config=config)
    history = stuck.run(8)
    assert all(m.n_collected == 0 and not m.stable for m in history)
    assert not stuck.converged_ and stuck.stable_count_ == 0 and stuck.iteration_ == 8


class Recorder:
    def __init__(self, fn):
        self.fn, self.seen = fn, {}

    def __call__(self, request):
        outcome = self.fn(request)
        self.seen[(request.iteration, request.index)] = (request, outcome)
        return outcome


def test_gpower_moves_the_target_to_the_best_state():
    recorder = Recorder(overshoot_fn)
    learner = overshoot_learner()
    learner.rollout_fn = recorder
    learner.iteration()
    r_max0 = recorder.seen[(0, 0)][1].rewards[-1]  # r(T_0) of the noise-free initial skill
    best = None
    for j in range(1, 9):
        request, outcome = recorder.seen[(0, j)]
        assert T0 + 1 <= request.length <= T0 + T0 // 4  # eps_T in [1, T/4]
        assert not request.stop_at_target
        t = 1 + int(np.argmax(outcome.rewards[1:]))
        if outcome.rewards[t] >= r_max0 and (best is None or outcome.rewards[t] > best[0]):
            best = (outcome.rewards[t], t, outcome.states[t])
    assert best is not None
    assert learner.r_max_ == best[0] > r_max0
    assert learner.length_ == best[1] + 1
    np.testing.assert_array_equal(learner.target_, best[2])
    # Over iterations the target walks to the reward's peak, and r_max never decreases.
    history = learner.run(25)
    assert abs(learner.target_[0] - H) < 0.05 < abs(DMP1.goal_[0] - H)
    r_max = [m.r_max for m in history]
    assert all(b >= a for a, b in zip(r_max, r_max[1:]))
    assert learner.length_ <= learner.max_length


# ---------------------------------------------------------------------------- reproducibility
def _snapshot(learner):
    return (learner.weights_.copy(), learner.power_.variance_.copy(), learner.target_.copy(), learner.length_,
            [m.to_dict() for m in learner.history_], [e.index for e in learner.power_.pool_], learner.r_max_)


def _assert_same(a, b):
    for x, y in zip(a, b):
        if isinstance(x, np.ndarray):
            assert np.array_equal(x, y)
        else:
            assert x == y


@pytest.mark.parametrize("make", [speed_learner, overshoot_learner, lambda **kw: tracking_learner("per_step", **kw)])
def test_same_seed_same_result_whatever_the_map(make):
    serial = make()
    serial.run(4)
    for map_fn in (None, reversed_map, thread_map):
        other = make(map_fn=map_fn)
        other.run(4)
        _assert_same(_snapshot(serial), _snapshot(other))
    different = make(seed=99)
    different.run(4)
    assert not np.array_equal(different.weights_, serial.weights_)


@pytest.mark.parametrize("make", [speed_learner, overshoot_learner, lambda **kw: tracking_learner("per_step", **kw)])
def test_checkpoint_and_resume_equals_an_uninterrupted_run(make, tmp_path):
    straight = make()
    straight.run(6)

    first = make()
    first.run(3)
    first.checkpoint(tmp_path / "ckpt")
    resumed = make(seed=12345)  # the checkpoint's seed wins
    resumed.restore(tmp_path / "ckpt")
    assert resumed.iteration_ == 3
    resumed.run(6)
    _assert_same(_snapshot(straight), _snapshot(resumed))
    state = json.loads((tmp_path / "ckpt" / "state.json").read_text())  # plain JSON
    assert state["iteration"] == 3 and len(list((tmp_path / "ckpt").glob("arrays-*.npz"))) == 1


def test_checkpoint_errors(tmp_path):
    learner = speed_learner()
    learner.iteration()
    learner.checkpoint(tmp_path)
    with pytest.raises(ValueError, match="gpower.*ipower|ipower.*gpower"):
        overshoot_learner().restore(tmp_path)
    npz = next(tmp_path.glob("arrays-*.npz"))
    npz.write_bytes(npz.read_bytes()[:-10])
    with pytest.raises(ValueError, match="checksum"):
        speed_learner().restore(tmp_path)
    with pytest.raises(FileNotFoundError):
        speed_learner().restore(tmp_path / "nothing")


# ---------------------------------------------------------------------------- interface checks
@pytest.mark.parametrize(
    "change, match",
    [
        (dict(rewards=np.ones((5, 1))), r"rewards must have shape \(n,\)"),
        (dict(activations=np.ones((5, 3))), r"activations must have shape \(5, 6\), got \(5, 3\)"),
        (dict(states=np.ones((5, 2))), r"states must have shape \(5, 1\), got \(5, 2\)"),
        (dict(reactions=np.ones((5, 3))), r"reactions must have shape \(n, 6\) = \(5, 6\), got \(5, 3\)"),
        (dict(rewards=np.full(5, -1.0)), "finite and >= 0"),
        (dict(rewards=np.ones(99)), "n <= length"),
    ],
)
def test_bad_outcomes_raise_value_errors(change, match):
    good = dict(rewards=np.ones(5), activations=np.full((5, 6), 1 / 6), states=np.zeros((5, 1)),
                reached_target=True, reactions=None)
    good.update(change)
    config = LearnerConfig(rollouts_per_iteration=1)
    learner = IPoWER(lambda request: RolloutOutcome(**good), np.ones((1, 6)), [1.0], 20, seed=0, config=config)
    with pytest.raises(ValueError, match=match):
        learner.iteration()


def test_constructor_and_config_validation():
    with pytest.raises(ValueError, match=r"target must be finite with shape \(n_dims,\) = \(2,\), got \(3,\)"):
        IPoWER(tracking_fn, DMP2.weights_, np.zeros(3), T0, seed=0)
    with pytest.raises(ValueError, match="seed"):
        IPoWER(tracking_fn, DMP2.weights_, DMP2.goal_, T0, seed=-1)
    with pytest.raises(ValueError, match="unknown self-learning settings"):
        LearnerConfig.from_mapping({"rollouts": 3})
    doc = load_learning_config()
    config = LearnerConfig.from_mapping(doc["self_learning"], doc["power"])
    assert config.power.n_best == 10 and config.power.variance_clamp == (0.1, 10.0)
    assert LearnerConfig.from_mapping({k: v for k, v in config.to_dict().items() if k != "power"},
                                      config.to_dict()["power"]) == config


def test_finish_retrains_the_hmm_from_reactions_of_the_final_policy():
    calls = []
    learner = tracking_learner(retrain_hmm=lambda reactions: calls.append(reactions) or "hmm")
    learner.run(1)
    assert learner.finish() == "hmm" == learner.hmm_
    assert len(calls[0]) == 11 and all(r.shape == (T0, 6) for r in calls[0])


# ---------------------------------------------------------------------------- Algorithm 1
def test_decide_improves_familiar_and_generalises_unfamiliar():
    assert decide({"b": -10.0, "a": -12.0}, -11.0) == decide({"b": -10.0, "a": -12.0}, -11.0)
    d = decide({"b": -10.0, "a": -12.0}, -11.0)
    assert (d.process, d.skill_id) == ("improve", "b")
    assert decide({"b": -10.0}, -10.0).process == "improve"  # the paper: L_TM <= L_HMMs
    d = decide({"b": -10.0, "a": -12.0}, -9.0)
    assert (d.process, d.skill_id) == ("generalise", "b")
    assert decide({"b": -10.0, "a": -10.0}, -20.0).skill_id == "a"  # ties: smallest id
    assert decide({"b": -10.0}, -10.5, delta=1.0).process == "generalise"
    with pytest.raises(ValueError, match="empty"):
        decide({}, 0.0)


def _search_fn(request):
    """3-D hole-search toy: reward peaks at a tilt of 0.05 rad on rx."""
    dmp = DMP3.with_weights(request.weights)
    run = dmp.rollout(request.length, goal=request.target, exploration=request.exploration)
    err = np.sum((run.positions - np.array([0.05, 0.0, 0.0])) ** 2, axis=1)
    return RolloutOutcome(rewards=np.exp(-err / 1e-3), activations=run.activations, states=run.positions,
                          reached_target=True, reactions=np.zeros((run.n_steps, 6)))


_s = np.linspace(0.0, 1.0, 20)
DMP3 = DMP(3, 6).fit(np.stack([0.04 * _s, 0.01 * np.sin(np.pi * _s), 0.0 * _s], axis=1))


def test_algorithm1_improves_or_adds_a_skill(tmp_path):
    from peghole_learner.library import MotorSkill, SkillLibrary

    library = SkillLibrary(tmp_path / "lib")
    library.put(MotorSkill("hs30", "hole_search", DMP3, DMP3.goal_, 20, direction_deg=30.0), "test")
    config = LearnerConfig(max_iterations=3, rollouts_per_iteration=4, sigma0=0.2)

    result = algorithm1(library, {"hs30": -5.0}, -6.0, _search_fn, seed=1, config=config)
    assert result.decision.process == "improve" and result.skill.skill_id == "hs30"
    assert library["hs30"] is result.skill and len(library) == 1
    assert result.skill.meta["self_learning"]["iterations"] == 3
    np.testing.assert_array_equal(result.skill.dmp.weights_, result.learner.weights_)

    result = algorithm1(library, {"hs30": -7.0}, -6.0, _search_fn, seed=1, config=config,
                        checkpoint_dir=tmp_path / "ckpt")
    assert result.decision.process == "generalise" and result.skill.skill_id == "hs30_g1"
    assert len(library) == 2 and result.skill.hmm is None
    assert result.skill.meta["self_learning"]["parent"] == "hs30"
    np.testing.assert_array_equal(result.skill.target, result.learner.target_)
    assert (tmp_path / "ckpt" / "state.json").exists()
    library.save()
    assert sorted(SkillLibrary.load(tmp_path / "lib").skills) == ["hs30", "hs30_g1"]

    # The classifier's own decision (floor, hysteresis) overrides the plain TM test.
    from peghole_learner.self_learning import Decision

    forced = Decision(process="generalise", skill_id="hs30", log_likelihood=-5.0, threshold_log_likelihood=-6.0)
    result = algorithm1(library, {"hs30": -5.0}, -6.0, _search_fn, seed=1, config=config, decision=forced)
    assert result.decision is forced and result.skill.skill_id == "hs30_g2"


def _missing_fn(request):
    """The toy of _search_fn whose rollouts never reach the target (a peg that never finds the hole)."""
    outcome = _search_fn(request)
    return RolloutOutcome(rewards=np.zeros_like(outcome.rewards), activations=outcome.activations,
                          states=outcome.states, reached_target=False, reactions=outcome.reactions)


@pytest.mark.parametrize("log_likelihood", [-5.0, -7.0], ids=["improve", "generalise"])
def test_algorithm1_commits_nothing_when_no_rollout_reached_the_target(tmp_path, log_likelihood):
    from peghole_learner.library import MotorSkill, SkillLibrary

    library = SkillLibrary(tmp_path / "lib")
    base = MotorSkill("hs30", "hole_search", DMP3, DMP3.goal_, 20, direction_deg=30.0)
    library.put(base, "test")
    config = LearnerConfig(max_iterations=3, rollouts_per_iteration=2, sigma0=0.2)
    retrained = []
    result = algorithm1(library, {"hs30": log_likelihood}, -6.0, _missing_fn, seed=1, config=config,
                        retrain_hmm=lambda reactions: retrained.append(reactions))
    assert not result.committed and result.skill is None and result.successes == 0
    assert "not committed" in result.refusal and "0 of the run's rollouts" in result.refusal
    assert list(library.skills) == ["hs30"] and library["hs30"] is base  # unchanged
    assert retrained == [] and result.learner.iteration_ == 3  # the run happened; no HMM retraining

    # 0: Algorithm 1 as printed, the skill is put whatever happened.
    config0 = LearnerConfig(max_iterations=3, rollouts_per_iteration=2, sigma0=0.2, min_successes_to_commit=0)
    result = algorithm1(library, {"hs30": log_likelihood}, -6.0, _missing_fn, seed=1, config=config0)
    assert result.committed and result.skill is not None and library[result.skill.skill_id] is result.skill


@pytest.mark.parametrize("bad", [-1, 1.5, True, "1"])
def test_min_successes_to_commit_is_validated(bad):
    with pytest.raises((ValueError, TypeError), match="min_successes_to_commit"):
        LearnerConfig(min_successes_to_commit=bad)


def test_a_refused_learning_run_leaves_the_library_version_and_says_how_to_learn_again(tmp_path):
    import json

    from peghole_learner.learning_run import LearningSpec, learn_skill
    from peghole_learner.library import MotorSkill, SkillLibrary

    library = SkillLibrary(tmp_path / "lib")
    library.put(MotorSkill("hs30", "hole_search", DMP3, DMP3.goal_, 20, direction_deg=30.0), "test")
    library.save()
    version = SkillLibrary.load(tmp_path / "lib").version
    spec = LearningSpec(library=str(tmp_path / "lib"), skill_id="hs30", process="generalise", shape="rect", seed=1,
                        out=str(tmp_path / "run"), iterations=2, rollouts_per_iteration=1, evaluate_every=1,
                        retrain_hmm=False)
    record = learn_skill(spec, _missing_fn)
    assert record["status"] == "done" and not record["committed"] and record["skill"] is None
    assert record["rollouts_reached"] == 0 and "not committed" in record["refusal"]
    assert any("delete it" in note for note in record["notes"])
    after = SkillLibrary.load(tmp_path / "lib")
    assert after.version == version == record["library_version"] and sorted(after.skills) == ["hs30"]
    assert json.loads((tmp_path / "run" / "run.json").read_text())["committed"] is False


def test_a_measured_target_hold_asks_the_runner_to_hold_to_the_initial_length():
    """target_hold "measured" (with q_normalisation "hold") puts T_0 into every iPoWER request;
    "padded" (the default), "mean" returns and gPoWER ask for no hold."""
    seen = []

    def record(request):
        seen.append(request.hold_until)
        return speed_fn(request)

    for target_hold, normalisation, expected in (("measured", "hold", 60), ("padded", "hold", 0),
                                                  ("measured", "mean", 0)):
        seen.clear()
        config = LearnerConfig(sigma0=0.3, sigma0_scale="absolute", rollouts_per_iteration=2, target_hold=target_hold,
                               power=PoWERConfig(q_normalisation=normalisation))
        IPoWER(record, np.full((1, 6), 0.9), [1.0], 60, seed=0, config=config).run(2)
        assert seen and set(seen) == {expected}
    with pytest.raises(ValueError, match="target_hold"):
        LearnerConfig(target_hold="held")


def _horizon_goal_fn(request: RolloutRequest) -> RolloutOutcome:
    """The goal is reached only at the horizon (an insertion arriving at depth at T), so the stop
    signal never fires early; the reward is flat per rollout and best at T = 20 (a faster push pays
    down to there, below it the peg wedges), and a rollout shorter than 10 misses."""
    T = request.length
    reward = float(np.exp(-((T - 20.0) / 15.0) ** 2))
    return RolloutOutcome(rewards=np.full(T, reward), activations=np.ones((T, 6)) / 6.0, states=np.zeros((T, 1)),
                          reached_target=T >= 10)


def test_ipower_length_exploration_moves_t_toward_the_better_return():
    def run(exploration, T0=40, update="pool"):
        config = LearnerConfig(sigma0=0.05, sigma0_scale="absolute", rollouts_per_iteration=2, patience=1000,
                               length_update=update, length_exploration=exploration,
                               power=PoWERConfig(q_normalisation="hold"))
        learner = IPoWER(_horizon_goal_fn, np.full((1, 6), 0.5), [1.0], T0, seed=3, config=config)
        return learner, learner.run(60)

    plain, history = run(0.0)
    assert {m.length for m in history} == {40}  # Algorithm 2: T~ = T, the stop signal never shortens
    explored, history = run(0.25)
    assert 18 <= explored.length_ <= 22  # at the best length, 20 (5 seeds: 20 each)
    assert max(m.length for m in history) <= 40  # never above T_0
    # From below the best length, the update lengthens T again (toward 20, never past T_0).
    config = LearnerConfig(sigma0=0.05, sigma0_scale="absolute", rollouts_per_iteration=2, patience=1000,
                           length_update="pool", length_exploration=0.25, power=PoWERConfig(q_normalisation="hold"))
    low = IPoWER(_horizon_goal_fn, np.full((1, 6), 0.5), [1.0], 40, seed=4, config=config)
    low.length_ = 11
    low.run(60)
    assert low.length_ > 11


def test_ipower_length_exploration_draws_lengths_around_t_within_the_bounds():
    config = LearnerConfig(sigma0=0.05, sigma0_scale="absolute", rollouts_per_iteration=40, length_exploration=0.25,
                           min_length=8)
    learner = IPoWER(_horizon_goal_fn, np.full((1, 6), 0.5), [1.0], 40, seed=0, config=config)
    lengths = [r.length for r in learner._requests(0, 0)[1:]]
    assert min(lengths) >= 30 and max(lengths) == 40 and len(set(lengths)) > 3  # 40 +- 10, capped at T_0
    learner.length_ = 10
    lengths = [r.length for r in learner._requests(0, 1)[1:]]
    assert min(lengths) == 8 and max(lengths) <= 12  # +- max(1, round(2.5)), floored at min_length
    # Off: every exploration rollout at T_k, and the exploration noise is the same stream as before.
    off = IPoWER(_horizon_goal_fn, np.full((1, 6), 0.5), [1.0], 40, seed=0,
                 config=LearnerConfig(sigma0=0.05, sigma0_scale="absolute", rollouts_per_iteration=3))
    assert {r.length for r in off._requests(0, 0)} == {40}


@pytest.mark.parametrize("bad", [-0.1, 0.6, float("nan")])
def test_length_exploration_must_be_a_sane_fraction(bad):
    with pytest.raises(ValueError, match="length_exploration"):
        LearnerConfig(length_exploration=bad)


def knee_fn(request: RolloutRequest) -> RolloutOutcome:
    """speed_fn, but a step faster than 1 /s pays for it: a faster (shorter) rollout can earn less."""
    outcome = speed_fn(request)
    x = outcome.states[:, 0]
    speed = np.diff(x, prepend=x[0]) / DT
    penalty = np.exp(-5.0 * np.maximum(speed - 1.0, 0.0))
    return RolloutOutcome(rewards=outcome.rewards * penalty, activations=outcome.activations, states=outcome.states,
                          reached_target=outcome.reached_target)


def test_ipower_guarded_length_update_takes_only_the_stop_steps_of_rollouts_the_update_used():
    def run(update, iterations):
        config = LearnerConfig(sigma0=0.3, sigma0_scale="absolute", rollouts_per_iteration=1, length_update=update,
                               patience=1000, power=PoWERConfig(q_normalisation="hold", n_best=3))
        learner = IPoWER(knee_fn, np.full((1, 6), 0.9), [1.0], 60, seed=0, config=config)
        return learner, learner.run(iterations)

    printed_learner, printed = run("iteration", 40)
    guarded_learner, guarded = run("guarded", 40)

    def shorter_stop_steps_refused(history):
        return sum(1 for m, nxt in zip(history, history[1:])
                   if m.n_collected and int(m.rollout_steps_mean) < m.length and nxt.length == m.length)

    # As printed, every collected rollout that stopped early shortens T; guarded, some do not
    # (those that paid less than the n_best rollouts the update used), so T stays longer and
    # the policy earns more on this toy.
    assert shorter_stop_steps_refused(printed) == 0
    assert shorter_stop_steps_refused(guarded) >= 1
    assert guarded_learner.length_ > printed_learner.length_
    assert guarded_learner.evaluate().rewards.mean() > printed_learner.evaluate().rewards.mean()
    lengths = [m.length for m in guarded]
    assert all(b <= a for a, b in zip(lengths, lengths[1:]))  # it still only shortens
    # A change of T is still a collected rollout's stop step.
    for m, nxt in zip(guarded, guarded[1:]):
        if nxt.length != m.length:
            assert m.n_collected and nxt.length == max(5, int(m.rollout_steps_mean))
    with pytest.raises(ValueError, match="length_update"):
        LearnerConfig(length_update="best")
