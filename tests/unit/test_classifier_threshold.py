"""Threshold model: structure of both variants, a pure function of the library, validation."""
from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from peghole_classifier import synthetic
from peghole_classifier.threshold_model import (build_threshold_model, check_library, stationary_distribution,
                                                window_start_distribution)

pytestmark = pytest.mark.filterwarnings("ignore:divide by zero encountered in log:RuntimeWarning")


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    # Tiny BLAS calls crawl when OpenBLAS threads contend on a shared machine.
    with threadpool_limits(limits=1):
        yield


@pytest.fixture
def library():
    rng = np.random.default_rng(0)
    return [synthetic.random_skill_hmm(rng, "a", n_states=3, n_mix=2),
            synthetic.random_skill_hmm(rng, "b", n_states=4, n_mix=1, covariance_type="diag"),
            synthetic.random_skill_hmm(rng, "c", n_states=5, n_mix=3, topology="ergodic")]


@pytest.mark.parametrize("variant", ["uniform", "lee_kim"])
def test_tm_is_row_stochastic_and_right_size(library, variant):
    tm = build_threshold_model(library, variant)
    n = 3 + 4 + 5
    assert tm.n_states == n and tm.transmat_.shape == (n, n) and tm.startprob_.shape == (n,)
    np.testing.assert_allclose(tm.transmat_.sum(axis=1), 1.0, atol=1e-12)
    assert tm.transmat_.min() > 0  # fully connected
    np.testing.assert_allclose(tm.startprob_, 1.0 / n)
    assert tm.weights_.shape == (n, 3) and tm.means_.shape == (n, 3, 6) and tm.covars_.shape == (n, 3, 6, 6)
    np.testing.assert_allclose(tm.weights_.sum(axis=1), 1.0)
    assert list(tm.state_owner_) == [0] * 3 + [1] * 4 + [2] * 5
    assert list(tm.state_index_) == [0, 1, 2, 0, 1, 2, 3, 0, 1, 2, 3, 4]


def test_uniform_variant_is_uniform(library):
    tm = build_threshold_model(library, "uniform")
    np.testing.assert_allclose(tm.transmat_, 1.0 / 12)


def test_lee_kim_keeps_self_transitions_and_spreads_the_rest(library):
    tm = build_threshold_model(library, "lee_kim")
    self_tr = np.concatenate([np.diag(m.transmat_) for m in library])
    np.testing.assert_allclose(np.diag(tm.transmat_), self_tr, atol=1e-12)
    off = tm.transmat_[~np.eye(12, dtype=bool)].reshape(12, 11)
    np.testing.assert_allclose(off, np.repeat(((1 - self_tr) / 11)[:, None], 11, axis=1), atol=1e-12)


def test_lee_kim_never_absorbs():
    rng = np.random.default_rng(1)
    strict = synthetic.random_skill_hmm(rng, "s", n_states=3, transition_floor=0.0)  # last state absorbing
    other = synthetic.random_skill_hmm(rng, "o", n_states=2)
    tm = build_threshold_model([strict, other], "lee_kim")
    assert tm.transmat_.min() > 0 and np.diag(tm.transmat_).max() < 1.0


def test_tm_emissions_are_the_skill_emissions_in_raw_units(library):
    tm = build_threshold_model(library, "uniform")
    row = 0
    for model in library:
        weights, means, covars = model.raw_emissions()
        n, m = model.n_states, model.n_mix
        np.testing.assert_array_equal(tm.weights_[row:row + n, :m], weights)
        np.testing.assert_array_equal(tm.means_[row:row + n, :m], means)
        np.testing.assert_array_equal(tm.covars_[row:row + n, :m], covars)
        assert np.all(tm.weights_[row:row + n, m:] == 0)
        row += n


def test_tm_is_a_pure_function_of_the_library(library):
    first = build_threshold_model(library, "lee_kim")
    second = build_threshold_model(list(library), "lee_kim")
    np.testing.assert_array_equal(first.transmat_, second.transmat_)
    np.testing.assert_array_equal(first.covars_, second.covars_)
    smaller = build_threshold_model(library[:2], "lee_kim")
    assert smaller.n_states == 7 and smaller.skill_ids == ["a", "b"]


def test_tm_hmmlearn_copy_scores(library):
    tm = build_threshold_model(library, "uniform")
    X = synthetic.sample_skill_hmm(library[0], 30, np.random.default_rng(3))
    assert np.isfinite(tm.to_hmmlearn().score(X))


def test_dimension_mismatch_names_the_model(library):
    rng = np.random.default_rng(2)
    odd = synthetic.random_skill_hmm(rng, "odd_one", n_features=5)
    with pytest.raises(ValueError, match="odd_one.*n_features=5"):
        build_threshold_model(library + [odd])
    with pytest.raises(ValueError, match="duplicate skill id 'a'"):
        check_library(library + [library[0]])
    with pytest.raises(ValueError, match="no skill"):
        check_library([])
    with pytest.raises(ValueError, match="variant"):
        build_threshold_model(library, "fancy")


def test_stationary_and_window_start_distributions():
    A = np.array([[0.9, 0.1], [0.2, 0.8]])
    np.testing.assert_allclose(stationary_distribution(A), [2 / 3, 1 / 3], atol=1e-12)
    left_right = np.array([[0.9, 0.1], [0.0, 1.0]])
    np.testing.assert_allclose(stationary_distribution(left_right), [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(window_start_distribution(np.array([1.0, 0.0]), A, "uniform"), [0.5, 0.5])
    np.testing.assert_allclose(window_start_distribution(np.array([1.0, 0.0]), A, "model"), [1.0, 0.0])
    with pytest.raises(ValueError, match="start distribution"):
        window_start_distribution(np.array([1.0, 0.0]), A, "onset")
