"""classify eval's separability diagnostic: quantiles and the best threshold in hindsight."""
import numpy as np
import pytest

from peghole_learner.classify_eval import separability


def test_separated_margins_have_a_perfect_hindsight_threshold():
    out = separability([10.0, 12.0, 30.0], [-5.0, 1.0, 2.0, 3.0])
    assert out["familiar_rate_in_hindsight"] == 1.0 and out["unfamiliar_rate_in_hindsight"] == 1.0
    assert 3.0 <= out["best_delta_in_hindsight"] < 10.0
    assert out["margin_familiar_q05_q50_q95"][1] == 12.0


def test_overlapping_margins_cannot_reach_both_goals():
    rng = np.random.default_rng(0)
    fam, unf = rng.normal(0.0, 1.0, 200), rng.normal(0.5, 1.0, 200)   # unfamiliar even slightly higher
    out = separability(fam, unf)
    assert out["familiar_rate_in_hindsight"] + out["unfamiliar_rate_in_hindsight"] < 1.3


def test_infinite_margins_are_ordered_and_nan_is_refused():
    out = separability([5.0, 6.0], [-np.inf, 0.0])
    assert out["unfamiliar_rate_in_hindsight"] == 1.0 and -1e12 <= out["margin_unfamiliar_q05_q50_q95"][0] < -1e11
    assert separability([], [1.0])["best_delta_in_hindsight"] is None
    with pytest.raises(ValueError, match="NaN"):
        separability([np.nan], [1.0])
