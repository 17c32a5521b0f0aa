"""Online scorer: exact agreement with hmmlearn, decisions, hysteresis, bad input, resampling."""
from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from peghole_classifier import synthetic
from peghole_classifier.hmm_model import TrainingConfig, fit_skill_hmm
from peghole_classifier.online_scorer import (FamiliarityDecision, OnlineScorer, ScorerConfig,
                                              calibrate_loglik_floor)
from peghole_classifier.resampler import Resampler
from peghole_classifier.stream import OnlineClassifier
from peghole_classifier.threshold_model import build_threshold_model

# hmmlearn logs the zero weights of the TM's padding mixture components.
pytestmark = pytest.mark.filterwarnings("ignore:divide by zero encountered in log:RuntimeWarning")


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    # Tiny BLAS calls (hmmlearn's per-component solves) crawl when OpenBLAS threads contend.
    with threadpool_limits(limits=1):
        yield


def _rel_err(ours, ref):
    ours, ref = np.atleast_1d(ours), np.atleast_1d(ref)
    return float(np.max(np.abs(ours - ref) / np.maximum(np.abs(ref), 1.0)))


def _random_library(seed: int, strict_left_right: bool = False):
    rng = np.random.default_rng(seed)
    models = [synthetic.random_skill_hmm(rng, "lr_full", n_states=4, n_mix=2),
              synthetic.random_skill_hmm(rng, "lr_diag", n_states=5, n_mix=3, covariance_type="diag"),
              synthetic.random_skill_hmm(rng, "ergodic", n_states=3, n_mix=1, topology="ergodic"),
              synthetic.random_skill_hmm(rng, "strict", n_states=4, n_mix=2,
                                         transition_floor=0.0 if strict_left_right else 1e-6)]
    return models, rng


def _check_against_hmmlearn(scorer: OnlineScorer, stream: np.ndarray, check_at) -> float:
    ref_skills, ref_tm = scorer.reference_models()
    window = scorer.config.window
    worst = 0.0
    results = scorer.score_sequence(stream)
    for t in check_at:
        win = stream[max(0, t - window + 1): t + 1]
        r = results[t]
        assert r.n_window == len(win) and r.window_full == (len(win) == window)
        with np.errstate(divide="ignore"):
            ref = np.array([m.score(win) for m in ref_skills])
        assert np.all(np.isfinite(ref)), "reference must be finite for this comparison"
        worst = max(worst, _rel_err(r.skill_logliks, ref), _rel_err(r.tm_loglik, ref_tm.score(win)))
    return worst


@pytest.mark.parametrize("start", ["uniform", "stationary", "model"])
@pytest.mark.parametrize("variant", ["uniform", "lee_kim"])
@pytest.mark.parametrize("strict", [False, True])
def test_scorer_matches_hmmlearn_on_random_windows(start, variant, strict):
    models, rng = _random_library(7, strict_left_right=strict)
    window = 20
    scorer = OnlineScorer(models, config=ScorerConfig(window=window, start=start, tm_variant=variant))
    assert bool(scorer._slow) == strict  # strict zeros take the exact log-space path
    # Data from each model in turn plus far-off samples (extreme dynamic range).
    stream = np.concatenate([synthetic.sample_skill_hmm(m, 25, rng) for m in models]
                            + [rng.normal(0, 30, (15, 6))])
    check_at = list(range(window)) + sorted(rng.choice(np.arange(window, len(stream)), 25, replace=False))
    assert _check_against_hmmlearn(scorer, stream, check_at) <= 1e-6


def test_scorer_matches_hmmlearn_with_long_stream_and_w50():
    models, rng = _random_library(3)
    scorer = OnlineScorer(models, config=ScorerConfig(window=50))
    stream = np.concatenate([synthetic.sample_skill_hmm(models[i % 4], 40, rng) for i in range(12)])
    check_at = [0, 1, 2, 48, 49, 50, 51] + list(range(100, len(stream), 37)) + [len(stream) - 1]
    assert _check_against_hmmlearn(scorer, stream, check_at) <= 1e-6


def test_window_start_probabilities_are_used_by_reference():
    models, _ = _random_library(1)
    scorer = OnlineScorer(models, config=ScorerConfig(window=10, start="uniform"))
    refs, tm_ref = scorer.reference_models()
    np.testing.assert_allclose(refs[0].startprob_, 0.25)
    np.testing.assert_allclose(tm_ref.startprob_, 1.0 / scorer.tm.n_states)


# ------------------------------------------------------------------ familiar / unfamiliar
@pytest.fixture(scope="module")
def search_library():
    rng = np.random.default_rng(10)
    config = TrainingConfig(n_states_candidates=(4,), n_mix=2, n_restarts=1, n_iter=15)
    models = [fit_skill_hmm([synthetic.skill_demo("search", d, rng) for _ in range(6)], f"search_{int(d)}", config)
              for d in synthetic.DIRECTIONS_DEG]
    return models, rng


def _rates(scorer, labelled):
    familiar, correct = [], []
    for label, seq in labelled:
        scorer.reset()
        for r in scorer.score_sequence(seq):
            if r.window_full:
                familiar.append(r.decision == "familiar")
                correct.append(r.best_skill == label)
    return float(np.mean(familiar)), float(np.mean(correct))


def _spliced(rng, chunk=8, n=120):
    """Alternate 8-sample chunks of opposite-direction skills: each chunk is plausible, the
    sequence is no skill's. This is what the TM is for."""
    a = synthetic.skill_demo("search", 30.0, rng)
    b = synthetic.skill_demo("search", 210.0, rng)
    n = min(n, len(a), len(b))
    out = a[:n].copy()
    for start in range(chunk, n, 2 * chunk):
        out[start:start + chunk] = b[start:start + chunk]
    return out


@pytest.mark.parametrize("variant", ["uniform", "lee_kim"])
def test_familiar_in_distribution_and_tm_rejects_spliced_reactions(search_library, variant):
    models, rng = search_library
    scorer = OnlineScorer(models, config=ScorerConfig(tm_variant=variant, hysteresis=0.0))
    held_out = [(f"search_{int(d)}", synthetic.skill_demo("search", d, rng))
                for d in synthetic.DIRECTIONS_DEG for _ in range(2)]
    familiar_rate, direction_accuracy = _rates(scorer, held_out)
    assert familiar_rate >= 0.95 and direction_accuracy >= 0.95
    spliced_familiar, _ = _rates(scorer, [("none", _spliced(rng)) for _ in range(4)])
    assert 1.0 - spliced_familiar >= 0.9


def test_loglik_floor_rejects_far_reactions(search_library):
    models, rng = search_library
    plain = OnlineScorer(models)
    floor = calibrate_loglik_floor(plain, [synthetic.skill_demo("search", d, rng) for d in synthetic.DIRECTIONS_DEG])
    gated = OnlineScorer(models, config=ScorerConfig(min_loglik_per_sample=floor))
    held_out = [(f"search_{int(d)}", synthetic.skill_demo("search", d, rng)) for d in synthetic.DIRECTIONS_DEG]
    familiar_rate, _ = _rates(gated, held_out)
    unfamiliar = [("none", synthetic.unfamiliar_demo(rng)) for _ in range(6)]
    unfamiliar_rate = 1.0 - _rates(gated, unfamiliar)[0]
    assert familiar_rate >= 0.9 and unfamiliar_rate >= 0.9


def test_pending_until_window_full_then_decided(search_library):
    models, rng = search_library
    scorer = OnlineScorer(models, config=ScorerConfig(window=30))
    results = scorer.score_sequence(synthetic.skill_demo("search", 120.0, rng)[:40])
    assert all(r.decision == "pending" and r.familiar is None for r in results[:29])
    assert all(r.decision != "pending" and r.window_full for r in results[29:])
    early = OnlineScorer(models, config=ScorerConfig(window=30, min_decision_samples=10)).score_sequence(
        synthetic.skill_demo("search", 120.0, rng)[:12])
    assert [r.decision == "pending" for r in early] == [True] * 9 + [False] * 3


# ------------------------------------------------------------------ hysteresis (pure logic)
def _decider(**kw):
    return FamiliarityDecision(ScorerConfig(window=5, **kw))


def test_hysteresis_holds_state_inside_the_band():
    d = _decider(delta=0.0, hysteresis=2.0)
    assert d.update(1.0, 5, 0.0) == "familiar"            # first decision: margin > delta
    assert d.update(-1.5, 5, 0.0) == "familiar"           # inside the band: keep
    assert d.update(-2.5, 5, 0.0) == "unfamiliar"         # below delta - h: flip
    assert d.update(1.5, 5, 0.0) == "unfamiliar"          # inside the band: keep
    assert d.update(2.5, 5, 0.0) == "familiar"            # above delta + h: flip


def test_dwell_requires_consecutive_samples():
    d = _decider(delta=0.0, hysteresis=0.0, dwell_samples=3)
    assert d.update(1.0, 5, 0.0) == "familiar"
    assert [d.update(-1.0, 5, 0.0) for _ in range(2)] == ["familiar", "familiar"]
    assert d.update(1.0, 5, 0.0) == "familiar"            # streak broken
    assert [d.update(-1.0, 5, 0.0) for _ in range(3)] == ["familiar", "familiar", "unfamiliar"]


def test_pending_and_gate():
    d = _decider(min_loglik_per_sample=-10.0)
    assert d.update(100.0, 4, 0.0) == "pending"
    assert d.update(100.0, 5, -100.0) == "unfamiliar"     # -20 per sample < -10: gate closed
    assert d.update(100.0, 5, -10.0) == "familiar"        # -2 per sample: open, margin > delta + h


@pytest.mark.parametrize("bad", [dict(window=0), dict(start="onset"), dict(hysteresis=-1.0),
                                 dict(dwell_samples=0), dict(min_decision_samples=99),
                                 dict(delta=float("nan")), dict(min_loglik_per_sample=float("inf"))])
def test_config_validation(bad):
    models, _ = _random_library(0)
    with pytest.raises(ValueError):
        OnlineScorer(models, config=ScorerConfig(**bad))


# ------------------------------------------------------------------ bad input
def test_non_finite_samples_are_skipped_and_counted():
    models, rng = _random_library(5)
    stream = synthetic.sample_skill_hmm(models[0], 30, rng)
    clean = OnlineScorer(models, config=ScorerConfig(window=10)).score_sequence(stream)
    scorer = OnlineScorer(models, config=ScorerConfig(window=10))
    first = scorer.update(np.full(6, np.nan))
    assert not first.accepted and first.skipped_reason == "non_finite" and first.decision == "pending"
    dirty = []
    for i, x in enumerate(stream):
        dirty.append(scorer.update(x))
        if i in (3, 17):
            bad = x.copy()
            bad[2] = np.inf
            skipped = scorer.update(bad)
            assert not skipped.accepted and skipped.skipped_reason == "non_finite"
            np.testing.assert_array_equal(skipped.skill_logliks, dirty[-1].skill_logliks)
        if i == 9:
            # Finite but absurd: its squared distance overflows, no model has any density of it.
            skipped = scorer.update(np.full(6, 1e200))
            assert not skipped.accepted and skipped.skipped_reason == "out_of_range"
    assert scorer.counters["non_finite"] == 3 and scorer.counters["accepted"] == 30
    assert scorer.counters["out_of_range"] == 1
    for a, b in zip(clean, dirty):
        np.testing.assert_array_equal(a.skill_logliks, b.skill_logliks)


def test_wrong_shape_is_a_clear_error():
    models, _ = _random_library(5)
    scorer = OnlineScorer(models)
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        scorer.update(np.zeros(5))
    with pytest.raises(ValueError, match=r"\(n_samples, 6\)"):
        scorer.score_sequence(np.zeros((3, 4)))


def test_library_dimension_mismatch_names_model():
    models, rng = _random_library(5)
    odd = synthetic.random_skill_hmm(rng, "five_d", n_features=5)
    with pytest.raises(ValueError, match="five_d"):
        OnlineScorer(models + [odd])


def test_tm_from_other_library_is_rejected():
    models, _ = _random_library(5)
    with pytest.raises(ValueError, match="not built from these skills"):
        OnlineScorer(models, threshold_model=build_threshold_model(models[:2]))


# ------------------------------------------------------------------ resampling
def test_resampler_averages_500hz_into_50hz_bins():
    rs = Resampler(rate_hz=50.0, n_features=6)
    out = []
    for i in range(101):                                   # 0 .. 0.2 s at 500 Hz
        out.extend(rs.push(i * 0.002, np.full(6, float(i))))
    assert len(out) == 10
    np.testing.assert_allclose(out[0].values, np.mean(range(10)))
    np.testing.assert_allclose(out[3].values, np.mean(range(30, 40)))
    assert out[0].after_gap and not out[1].after_gap
    np.testing.assert_allclose([o.stamp for o in out], 0.01 + 0.02 * np.arange(10))
    assert all(o.n_inputs == 10 for o in out)


def test_resampler_flags_and_skips_bad_stamps_and_values():
    rs = Resampler(n_features=6)
    rs.push(0.000, np.zeros(6))
    rs.push(0.010, np.zeros(6))
    assert rs.push(0.005, np.ones(6)) == []                # out of order
    assert rs.push(0.010, np.ones(6)) == []                # duplicate stamp
    assert rs.push(0.012, np.array([0, 0, np.nan, 0, 0, 0])) == []
    assert rs.push(float("nan"), np.zeros(6)) == []
    assert rs.push("soon", np.zeros(6)) == []
    c = rs.counters
    assert (c["out_of_order"], c["duplicate_stamp"], c["non_finite"], c["accepted"]) == (1, 1, 3, 2)
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        rs.push(0.02, np.zeros(3))


def test_resampler_gap_restarts_grid_and_slow_input_is_interpolated():
    rs = Resampler(rate_hz=50.0, n_features=1, max_gap_s=0.1)
    out = []
    for k in range(5):                                     # 25 Hz input: every other bin empty
        out.extend(rs.push(k * 0.04, np.array([float(k)])))
    # The sample at 0.16 s opens bin 8, which completes bin 6 and fills bin 7.
    assert [o.n_inputs for o in out] == [1, 0, 1, 0, 1, 0, 1, 0]
    np.testing.assert_allclose([o.values[0] for o in out], [0, 0.5, 1, 1.5, 2, 2.5, 3, 3.5])
    gap_out = rs.push(1.0, np.array([9.0]))                # 0.84 s jump: a gap
    assert rs.counters["gaps"] == 1 and len(gap_out) == 1 and not gap_out[0].after_gap
    after = rs.push(1.03, np.array([9.0]))
    assert len(after) == 1 and after[0].after_gap and after[0].stamp == pytest.approx(1.01)


def test_online_classifier_resets_on_gap():
    models, rng = _random_library(2)
    clf = OnlineClassifier(models, config=ScorerConfig(window=10), max_gap_s=0.1)
    data = synthetic.sample_skill_hmm(models[0], 40, rng)
    results = []
    for i, x in enumerate(data[:20]):
        results.extend(clf.push(i * 0.02, x))
    assert results[-1].n_window == 10
    results = []
    for i, x in enumerate(data[20:]):
        results.extend(clf.push(5.0 + i * 0.02, x))
    # The first result is the last pre-gap bin (flushed by the gap), then the window restarts.
    assert clf.scorer.counters["resets"] == 1 and clf.resampler.counters["gaps"] == 1
    assert results[0].n_window == 10
    assert results[1].n_window == 1 and results[1].decision == "pending"


# ------------------------------------------------------------------ property: any small library, any window
import os  # noqa: E402

from hypothesis import given, settings, strategies as st  # noqa: E402

# A dozen examples in the suite; PEGHOLE_HYPOTHESIS_EXAMPLES=500 for a longer hunt.
_EXAMPLES = int(os.environ.get("PEGHOLE_HYPOTHESIS_EXAMPLES", "12"))


@settings(max_examples=_EXAMPLES, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), window=st.integers(1, 12), floor=st.sampled_from([0.0, 1e-6, 1e-3]),
       start=st.sampled_from(["uniform", "stationary", "model"]))
def test_property_scorer_equals_hmmlearn(seed, window, floor, start):
    rng = np.random.default_rng(seed)
    models = [synthetic.random_skill_hmm(rng, f"m{i}", n_states=int(rng.integers(1, 5)),
                                         n_mix=int(rng.integers(1, 3)),
                                         topology=str(rng.choice(["left-right", "ergodic"])),
                                         covariance_type=str(rng.choice(["full", "diag"])),
                                         transition_floor=floor)
              for i in range(int(rng.integers(1, 4)))]
    if sum(m.n_states for m in models) < 2:
        models.append(synthetic.random_skill_hmm(rng, "extra", n_states=2))
    scorer = OnlineScorer(models, config=ScorerConfig(window=window, start=start,
                                                      tm_variant=str(rng.choice(["uniform", "lee_kim"]))))
    stream = np.concatenate([synthetic.sample_skill_hmm(models[0], 10, rng), rng.normal(0, 10, (6, 6))])
    ref_skills, ref_tm = scorer.reference_models()
    for t, r in enumerate(scorer.score_sequence(stream)):
        win = stream[max(0, t - window + 1): t + 1]
        with np.errstate(divide="ignore"):
            ref = np.array([m.score(win) for m in ref_skills])
        finite = np.isfinite(ref)
        np.testing.assert_array_equal(np.isfinite(r.skill_logliks), finite)  # -inf exactly where hmmlearn says
        if finite.any():
            assert _rel_err(r.skill_logliks[finite], ref[finite]) <= 1e-6
        assert _rel_err(r.tm_loglik, ref_tm.score(win)) <= 1e-6
