"""The classifier's live loop: any input rate, correct skill, reload without losing the window."""
from __future__ import annotations

import numpy as np
import pytest

from peghole_classifier.library_io import save_hmm_library
from peghole_classifier.live import LiveClassifier, load_library_models
from peghole_classifier.online_scorer import ScorerConfig
from peghole_classifier.synthetic import random_skill_hmm, sample_skill_hmm


def _stream(model, seconds: float, rng, rate_in: float = 500.0, t0: float = 0.0):
    """Raw samples at ``rate_in`` Hz whose 20 ms bins hold the model's 50 Hz samples."""
    values = sample_skill_hmm(model, int(seconds * 50), rng, start_state=0)
    per_bin = int(rate_in / 50)
    for k, v in enumerate(values):
        for j in range(per_bin):
            yield t0 + (k * per_bin + j) / rate_in, v


@pytest.fixture
def library(tmp_path):
    rng = np.random.default_rng(5)
    models = [random_skill_hmm(rng, f"skill_{k}", n_states=3) for k in range(3)]
    save_hmm_library(models, tmp_path / "hmm")
    return tmp_path / "hmm", models


def test_classifies_a_500_hz_stream_at_50_hz_and_names_the_right_skill(library):
    path, models = library
    live = LiveClassifier(path, ScorerConfig(window=25))
    rng = np.random.default_rng(0)
    results = [r for s, w in _stream(models[1], 2.0, rng) for r in live.push(s, w)]
    assert 95 <= len(results) <= 100  # 2 s at 50 Hz
    full = [r for r in results if r.window_full]
    assert full and np.mean([r.best_skill == "skill_1" for r in full]) > 0.9


def test_reload_swaps_models_and_keeps_a_full_window(library, tmp_path):
    path, models = library
    live = LiveClassifier(path, ScorerConfig(window=25))
    rng = np.random.default_rng(1)
    for s, w in _stream(models[0], 1.0, rng):
        live.push(s, w)
    save_hmm_library(models + [random_skill_hmm(np.random.default_rng(9), "skill_new", n_states=3)], path)
    import os

    index = path / "hmm_library.json"
    os.utime(index, (index.stat().st_atime, live.stamp + 5.0))  # a later save, whatever the clock resolution
    assert live.changed_on_disk()
    ids = live.reload()
    assert "skill_new" in ids and live.reloads == 1
    nxt = [r for s, w in _stream(models[0], 0.04, rng, t0=1.0) for r in live.push(s, w)]
    assert nxt and nxt[-1].window_full and "skill_new" in nxt[-1].skill_ids


def test_a_corrupt_library_on_reload_keeps_the_old_models(library):
    path, models = library
    live = LiveClassifier(path, ScorerConfig(window=25))
    (path / "hmm_library.json").write_text("{ broken")
    with pytest.raises(ValueError):
        live.reload()
    assert live.skill_ids == [m.skill_id for m in models]


def test_missing_library_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no HMM library"):
        load_library_models(tmp_path)
