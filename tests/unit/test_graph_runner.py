"""The graph runner's landing figure: the first contact's impact, from the FT topic's samples."""
from __future__ import annotations

import numpy as np
import pytest

from peghole_learner.graph_runner import LANDING_CONTACT_N, LANDING_WINDOW_S, landing_force


def test_the_landing_is_the_peak_just_after_the_first_contact():
    t = np.arange(0.0, 3.0, 0.002)
    f = np.full(t.shape, 0.5)  # free air: noise level
    first = np.searchsorted(t, 1.0)
    f[first:] = 10.0  # the settle's steady press ...
    f[first + 10] = 18.0  # ... the impact, 20 ms after the first contact
    f[np.searchsorted(t, 1.0 + 2 * LANDING_WINDOW_S)] = 30.0  # later (the search): not the landing's
    peak, after = landing_force(t, f)
    assert peak == 18.0 and after == pytest.approx(0.02)


def test_no_contact_gives_none_and_bad_shapes_are_named():
    t = np.arange(0.0, 1.0, 0.002)
    assert landing_force(t, np.full(t.shape, 0.9 * LANDING_CONTACT_N)) == (None, None)
    assert landing_force(np.array([]), np.array([])) == (None, None)
    with pytest.raises(ValueError, match=r"\(n,\)"):
        landing_force(t, np.zeros(3))
