"""Per-skill HMM training: free-parameter count, BIC selection, reproducibility, floors."""
from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits
from hmmlearn import hmm as hmmlearn_hmm

from peghole_classifier import synthetic
from peghole_classifier.hmm_model import (SkillHMM, TrainingConfig, _FlooredGMMHMM, count_free_parameters,
                                          fit_skill_hmm, floor_covariances, validate_sequences)


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    # Tiny BLAS calls crawl when OpenBLAS threads contend on a shared machine.
    with threadpool_limits(limits=1):
        yield


# ------------------------------------------------------------------ parameter count
def test_free_parameters_full_ergodic_hand_count():
    # K=3, M=2, D=6: start 2, transitions 3*2=6, weights 3*1=3, means 3*2*6=36,
    # covariances 3*2*(6*7/2)=126 -> 173.
    assert count_free_parameters(3, 2, 6, "full", "ergodic") == 2 + 6 + 3 + 36 + 126


def test_free_parameters_left_right_respects_topology():
    # Left-right: start fixed (0), rows 0..K-2 have 2 allowed entries (1 free), last row 0.
    assert count_free_parameters(3, 2, 6, "full", "left-right") == 0 + 2 + 3 + 36 + 126
    # K=4, M=3, D=6 diag: trans 3, weights 4*2=8, means 72, covars 72.
    assert count_free_parameters(4, 3, 6, "diag", "left-right") == 3 + 8 + 72 + 72


def test_free_parameters_exceed_hmmlearn_bic_count():
    # hmmlearn's GMMHMM counts mixture weights as n_mix - 1 in total, not per state.
    model = hmmlearn_hmm.GMMHMM(n_components=4, n_mix=3, covariance_type="diag")
    model.n_features = 6
    theirs = sum(model._get_n_fit_scalars_per_param().values())
    ours = count_free_parameters(4, 3, 6, "diag", "ergodic")
    assert ours - theirs == 4 * 2 - 2


def test_free_parameters_rejects_bad_arguments():
    with pytest.raises(ValueError, match="covariance_type"):
        count_free_parameters(3, 2, 6, "tied")
    with pytest.raises(ValueError, match="topology"):
        count_free_parameters(3, 2, 6, "full", "circular")


# ------------------------------------------------------------------ BIC on a known HMM
def _known_hmm_sequences(seed: int, n_states: int = 3, n_sequences: int = 10, length: int = 60):
    rng = np.random.default_rng(seed)
    truth = synthetic.random_skill_hmm(rng, "truth", n_states=n_states, n_mix=1, covariance_type="diag",
                                       topology="left-right", transition_floor=0.0)
    # Well separated states, ~20 samples each.
    truth.means_ = np.arange(n_states)[:, None, None] * 3.0 + rng.normal(0, 0.3, truth.means_.shape)
    truth.covars_ = np.full(truth.covars_.shape, 0.3)
    stay = 1.0 - n_states / length
    truth.transmat_ = np.eye(n_states) * stay + np.eye(n_states, k=1) * (1 - stay)
    truth.transmat_[-1, -1] = 1.0
    truth.startprob_ = np.eye(n_states)[0]
    return [synthetic.sample_skill_hmm(truth, length, rng) for _ in range(n_sequences)]


SMALL = TrainingConfig(n_states_candidates=(1, 2, 3, 4, 5), n_mix=1, covariance_type="diag",
                       topology="left-right", n_restarts=2, n_iter=30, seed=3)


@pytest.fixture(scope="module")
def known_fit():
    seqs = _known_hmm_sequences(0)
    return seqs, fit_skill_hmm(seqs, "known", SMALL)


def test_bic_recovers_true_number_of_states(known_fit):
    _, model = known_fit
    assert model.n_states == 3
    curve = {c["n_states"]: c["bic"] for c in model.bic_curve_}
    assert sorted(curve) == [1, 2, 3, 4, 5]
    assert min(curve, key=curve.get) == 3
    assert model.training_info_["chosen_n_states"] == 3
    assert [c["n_parameters"] for c in model.bic_curve_] == [
        count_free_parameters(k, 1, 6, "diag", "left-right") for k in range(1, 6)]


def test_bic_selection_reproduces_with_same_seed(known_fit):
    seqs, first = known_fit
    global_state = np.random.get_state()
    second = fit_skill_hmm(seqs, "known", SMALL)
    # hmmlearn may touch the global RNG: we guard it and leave it as we found it.
    assert np.array_equal(np.random.get_state()[1], global_state[1])
    assert second.n_states == first.n_states
    for name in ("startprob_", "transmat_", "weights_", "means_", "covars_", "scaler_mean_", "scaler_scale_"):
        np.testing.assert_array_equal(getattr(second, name), getattr(first, name), err_msg=name)
    assert second.bic_curve_ == first.bic_curve_


def test_reproducible_regardless_of_global_rng(known_fit):
    seqs, first = known_fit
    np.random.seed(12345)
    again = fit_skill_hmm(seqs, "known", SMALL)
    np.testing.assert_array_equal(again.means_, first.means_)


def test_transition_floor_and_stochasticity(known_fit):
    _, model = known_fit
    assert model.transmat_.min() >= SMALL.transition_floor
    np.testing.assert_allclose(model.transmat_.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(model.weights_.sum(axis=1), 1.0, atol=1e-12)


def test_covariances_floored_with_a_constant_channel():
    rng = np.random.default_rng(1)
    seqs = [synthetic.skill_demo("insert", 30.0, rng) for _ in range(4)]
    for s in seqs:
        s[:, 5] = 0.25  # a channel that never moves
    config = TrainingConfig(n_states_candidates=(3,), n_mix=2, n_restarts=1, n_iter=10, covar_floor=1e-3)
    model = fit_skill_hmm(seqs, "flat", config)
    eig = np.linalg.eigvalsh(model.covars_)
    assert eig.min() >= 1e-3 * (1 - 1e-9)
    assert model.scaler_scale_[5] == 1.0
    assert np.isfinite(model.score(seqs[0]))


def test_floor_covariances_diag_and_full():
    diag = np.array([[[1e-6, 2.0]]])
    np.testing.assert_array_equal(floor_covariances(diag, "diag", 1e-3), [[[1e-3, 2.0]]])
    full = np.array([[[[1.0, 0.999999], [0.999999, 1.0]]]])
    assert np.linalg.eigvalsh(floor_covariances(full, "full", 1e-2)).min() >= 1e-2 - 1e-12


@pytest.mark.parametrize("covariance_type", ["full", "diag"])
def test_vectorised_estep_matches_hmmlearn(covariance_type):
    rng = np.random.default_rng(2)
    model = synthetic.random_skill_hmm(rng, "m", n_states=3, n_mix=2, covariance_type=covariance_type,
                                       topology="ergodic")
    X = rng.normal(0, 2, (120, 6))
    lengths = [50, 40, 30]
    ours = _FlooredGMMHMM(n_components=3, n_mix=2, covariance_type=covariance_type, init_params="",
                          covar_floor=1e-12)
    stock = hmmlearn_hmm.GMMHMM(n_components=3, n_mix=2, covariance_type=covariance_type, init_params="")
    for m in (ours, stock):
        m.n_features = 6
        m._init_covar_priors()
        m._fix_priors_shape()
        m.startprob_, m.transmat_ = model.startprob_.copy(), model.transmat_.copy()
        m.weights_, m.means_, m.covars_ = model.weights_.copy(), model.means_.copy(), model.covars_.copy()
    stats_ours, ll_ours = ours._do_estep(X, lengths)
    stats_stock, ll_stock = stock._do_estep(X, lengths)
    assert ll_ours == pytest.approx(ll_stock, rel=1e-10)
    for key in stats_stock:
        np.testing.assert_allclose(stats_ours[key], stats_stock[key], rtol=1e-8, atol=1e-10, err_msg=key)


def test_score_in_raw_units_matches_hmmlearn_copy():
    rng = np.random.default_rng(4)
    model = synthetic.random_skill_hmm(rng, "m", covariance_type="diag")
    X = synthetic.sample_skill_hmm(model, 40, rng)
    assert model.score(X) == pytest.approx(model.to_hmmlearn("raw").score(X), rel=1e-10)


def test_fit_result_is_a_skill_hmm_with_recorded_choice(known_fit):
    _, model = known_fit
    assert isinstance(model, SkillHMM)
    info = model.training_info_
    assert info["n_sequences"] == 10 and info["n_samples"] == 600 and info["config"]["seed"] == 3
    assert all(len(c["restart_log_likelihoods"]) == 2 for c in model.bic_curve_)


def test_validate_sequences_names_the_problem():
    good = np.zeros((5, 6))
    with pytest.raises(ValueError, match="at least one"):
        validate_sequences([])
    with pytest.raises(ValueError, match=r"sequence 1 has 5 features"):
        validate_sequences([good, np.zeros((5, 5))])
    bad = good.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ValueError, match="sample 3, feature 2"):
        validate_sequences([bad])
    with pytest.raises(ValueError, match=r"shape \(n_samples, n_features\)"):
        validate_sequences([np.zeros(6)])
    with pytest.raises(ValueError, match="need >= 2"):
        validate_sequences([np.zeros((1, 6))])


def test_training_config_validation():
    with pytest.raises(ValueError, match="covariance_type"):
        fit_skill_hmm([np.zeros((10, 6))], "x", TrainingConfig(covariance_type="tied"))
    with pytest.raises(ValueError, match="topology"):
        fit_skill_hmm([np.zeros((10, 6))], "x", TrainingConfig(topology="ring"))
