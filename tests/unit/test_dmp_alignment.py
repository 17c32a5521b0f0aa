"""Tests of peghole_dmp.alignment: linear time normalisation and averaging of demonstrations."""
from __future__ import annotations

import numpy as np
import pytest

from peghole_dmp.alignment import align_demonstrations, average_demonstrations, resample
from peghole_dmp.dmp import DMP


def shape(n_samples):
    u = np.linspace(0.0, 1.0, n_samples)
    return np.stack([np.sin(np.pi * u) ** 2, u**2], axis=1)


def test_resample_keeps_endpoints_and_is_exact_on_linear_motions():
    line = np.stack([np.linspace(-1.0, 2.0, 37), np.linspace(5.0, 4.0, 37)], axis=1)
    out = resample(line, 101)
    assert out.shape == (101, 2)
    np.testing.assert_allclose(out, np.stack([np.linspace(-1.0, 2.0, 101), np.linspace(5.0, 4.0, 101)], 1))
    curve = shape(80)
    resampled = resample(curve, 53)
    np.testing.assert_array_equal(resampled[[0, -1]], curve[[0, -1]])
    assert resample(np.arange(5.0), 9).shape == (9, 1)  # 1-D input is one axis


def test_average_of_time_scaled_copies_is_the_shape():
    demos = [shape(n) for n in (120, 150, 181)]
    average = average_demonstrations(demos)
    assert average.shape == (150, 2)  # rounded mean length
    np.testing.assert_allclose(average, shape(150), atol=2e-4)
    assert align_demonstrations(demos, n_samples=60).shape == (3, 60, 2)


def test_fit_on_several_demonstrations_equals_fit_on_their_average():
    rng = np.random.default_rng(4)
    demos = [shape(n) * rng.uniform(0.9, 1.1) for n in (140, 150, 165)]
    from_list = DMP(2, 20).fit(demos)
    from_average = DMP(2, 20).fit(average_demonstrations(demos))
    np.testing.assert_array_equal(from_list.weights_, from_average.weights_)
    assert from_list.n_steps_ == 152


def test_invalid_demonstrations_are_rejected_naming_them():
    with pytest.raises(ValueError, match=r"demonstrations\[1\] has shape \(50, 3\), expected n_dims=2"):
        align_demonstrations([shape(40), np.zeros((50, 3))])
    with pytest.raises(ValueError, match="empty"):
        align_demonstrations([])
    bad = shape(30)
    bad[3, 0] = np.inf
    with pytest.raises(ValueError, match=r"demonstrations\[0\] contains non-finite"):
        align_demonstrations([bad])
    with pytest.raises(ValueError, match="at least 2 samples"):
        resample(np.zeros((1, 2)), 10)
    with pytest.raises(ValueError, match="n_samples must be an integer >= 2"):
        resample(shape(10), 1)
    with pytest.raises(ValueError, match=r"must have shape \(n_samples, n_dims\)"):
        resample(np.zeros((2, 2, 2)), 5)
