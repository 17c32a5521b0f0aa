"""Skill-HMM files: npz + JSON round trip, atomic writes, corrupt files give clear errors."""
from __future__ import annotations

import hashlib
import io
import json

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from peghole_classifier import synthetic
from peghole_classifier.bench import bench_classifier
from peghole_classifier.hmm_model import TrainingConfig, fit_skill_hmm
from peghole_classifier.library_io import (LibraryFormatError, load_hmm_library, load_skill_hmm, save_hmm_library,
                                           save_skill_hmm)


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    with threadpool_limits(limits=1):
        yield


@pytest.fixture(scope="module")
def trained():
    rng = np.random.default_rng(0)
    config = TrainingConfig(n_states_candidates=(2, 3), n_mix=2, n_restarts=1, n_iter=8)
    return fit_skill_hmm([synthetic.skill_demo("insert", 120.0, rng) for _ in range(3)], "insert_120", config)


ARRAYS = ("startprob_", "transmat_", "weights_", "means_", "covars_", "scaler_mean_", "scaler_scale_")


def _assert_same(a, b):
    assert (a.skill_id, a.covariance_type, a.topology) == (b.skill_id, b.covariance_type, b.topology)
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_round_trip_is_exact(trained, tmp_path):
    npz_path, json_path = save_skill_hmm(trained, tmp_path / "skill")
    loaded = load_skill_hmm(tmp_path / "skill")
    _assert_same(trained, loaded)
    meta = json.loads(json_path.read_text())
    assert meta["version"] == 1 and meta["n_states"] == trained.n_states and meta["covariance_type"] == "full"
    assert [c["n_states"] for c in meta["bic_curve"]] == [2, 3]
    assert meta["training_info"]["config"]["seed"] == 0
    assert meta["scaler"]["scale"] == trained.scaler_scale_.tolist()
    with np.load(npz_path, allow_pickle=False) as npz:
        assert sorted(npz.files) == ["covars", "means", "startprob", "transmat", "weights"]
    # Atomic writes leave no temporaries behind, and overwriting works.
    save_skill_hmm(trained, tmp_path / "skill.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["skill.json", "skill.npz"]


def test_diag_model_and_library_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    models = [synthetic.random_skill_hmm(rng, "a", covariance_type="diag"),
              synthetic.random_skill_hmm(rng, "b", n_states=3, n_mix=1)]
    save_hmm_library(models, tmp_path / "lib")
    loaded = load_hmm_library(tmp_path / "lib")
    assert [m.skill_id for m in loaded] == ["a", "b"]
    for a, b in zip(models, loaded):
        _assert_same(a, b)


def test_library_with_mixed_dimensions_is_refused(tmp_path):
    rng = np.random.default_rng(1)
    models = [synthetic.random_skill_hmm(rng, "six"), synthetic.random_skill_hmm(rng, "three_d", n_features=3)]
    with pytest.raises(ValueError, match="three_d"):
        save_hmm_library(models, tmp_path / "lib")
    save_skill_hmm(models[0], tmp_path / "lib" / "six")
    save_skill_hmm(models[1], tmp_path / "lib" / "three_d")
    (tmp_path / "lib" / "hmm_library.json").write_text(json.dumps({"skills": ["six", "three_d"]}))
    with pytest.raises(ValueError, match="three_d"):
        load_hmm_library(tmp_path / "lib")


def test_unsafe_skill_id_is_refused(tmp_path):
    model = synthetic.random_skill_hmm(np.random.default_rng(0), "../escape")
    with pytest.raises(ValueError, match="safe file name"):
        save_hmm_library([model], tmp_path)


# ------------------------------------------------------------------ corrupt files
def _rewrite_npz(tmp_path, stem, **changes):
    """Replace arrays in the npz and re-sign the JSON, so only the array contents are wrong."""
    npz_path, json_path = tmp_path / f"{stem}.npz", tmp_path / f"{stem}.json"
    with np.load(npz_path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays.update(changes)
    for key in [k for k, v in arrays.items() if v is None]:
        del arrays[key]
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    npz_path.write_bytes(buffer.getvalue())
    meta = json.loads(json_path.read_text())
    meta["npz_sha256"] = hashlib.sha256(buffer.getvalue()).hexdigest()
    json_path.write_text(json.dumps(meta))


@pytest.fixture
def saved(trained, tmp_path):
    save_skill_hmm(trained, tmp_path / "s")
    return trained, tmp_path


def test_truncated_npz(saved):
    _, path = saved
    data = (path / "s.npz").read_bytes()
    (path / "s.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(LibraryFormatError, match="s.npz.*do not match npz_sha256"):
        load_skill_hmm(path / "s")
    meta = json.loads((path / "s.json").read_text())
    meta["npz_sha256"] = hashlib.sha256(data[: len(data) // 2]).hexdigest()
    (path / "s.json").write_text(json.dumps(meta))
    with pytest.raises(LibraryFormatError, match="not a readable npz"):
        load_skill_hmm(path / "s")


def test_nan_in_means(saved):
    model, path = saved
    means = model.means_.copy()
    means[1, 0, 4] = np.nan
    _rewrite_npz(path, "s", means=means)
    with pytest.raises(LibraryFormatError, match=r"means has a non-finite value at index \(1, 0, 4\)"):
        load_skill_hmm(path / "s")


def test_wrong_shapes(saved):
    model, path = saved
    _rewrite_npz(path, "s", transmat=model.transmat_[:, :-1])
    with pytest.raises(LibraryFormatError, match=r"transmat must have shape \(\d, \d\), got"):
        load_skill_hmm(path / "s")
    _rewrite_npz(path, "s", means=model.means_[:-1], transmat=model.transmat_)
    with pytest.raises(LibraryFormatError, match="does not match metadata"):
        load_skill_hmm(path / "s")


def test_not_stochastic_and_not_positive_definite(saved):
    model, path = saved
    transmat = model.transmat_.copy()
    transmat[0, 0] += 0.1
    _rewrite_npz(path, "s", transmat=transmat)
    with pytest.raises(LibraryFormatError, match="transmat rows must sum to 1"):
        load_skill_hmm(path / "s")
    covars = model.covars_.copy()
    covars[0, 1] = -np.eye(model.n_features)
    _rewrite_npz(path, "s", transmat=model.transmat_, covars=covars)
    with pytest.raises(LibraryFormatError, match="state 0, mixture 1 is not positive definite"):
        load_skill_hmm(path / "s")


def test_missing_array_and_object_array(saved):
    _, path = saved
    _rewrite_npz(path, "s", weights=None)
    with pytest.raises(LibraryFormatError, match=r"arrays \['weights'\] are missing"):
        load_skill_hmm(path / "s")
    _rewrite_npz(path, "s", weights=np.array([{"x": 1}], dtype=object))
    with pytest.raises(LibraryFormatError, match="s.npz"):
        load_skill_hmm(path / "s")


def test_bad_metadata(saved):
    _, path = saved
    good = (path / "s.json").read_text()
    (path / "s.json").write_text(good[:40])
    with pytest.raises(LibraryFormatError, match="not valid JSON"):
        load_skill_hmm(path / "s")
    meta = json.loads(good)
    for key, value, message in [("version", 99, "version 99"), ("covariance_type", "tied", "covariance_type"),
                                ("n_states", -1, "positive integer")]:
        broken = dict(meta, **{key: value})
        (path / "s.json").write_text(json.dumps(broken))
        with pytest.raises(LibraryFormatError, match=message):
            load_skill_hmm(path / "s")
    del meta["scaler"]
    (path / "s.json").write_text(json.dumps(meta))
    with pytest.raises(LibraryFormatError, match="'scaler' is missing"):
        load_skill_hmm(path / "s")


def test_missing_files(tmp_path):
    with pytest.raises(LibraryFormatError, match="cannot read"):
        load_skill_hmm(tmp_path / "nothing")
    with pytest.raises(LibraryFormatError, match="hmm_library.json"):
        load_hmm_library(tmp_path)


# ------------------------------------------------------------------ bench on a small saved library
def test_bench_classifier_on_a_saved_library(tmp_path):
    rng = np.random.default_rng(3)
    models = [synthetic.random_skill_hmm(rng, f"skill_{i}", n_states=4 + i % 2) for i in range(3)]
    save_hmm_library(models, tmp_path / "lib")
    figures = bench_classifier(window=20, n_samples=150, seed=1, library=str(tmp_path / "lib"),
                               n_baseline=5, n_check=10)
    for key in ("per_sample_us", "baseline_per_sample_us", "speedup", "max_rel_loglik_error", "n_models",
                "states_per_model", "window"):
        assert key in figures
    assert figures["n_models"] == 3 and figures["states_per_model"] == [4, 5, 4] and figures["window"] == 20
    assert figures["max_rel_loglik_error"] <= 1e-6
    json.dumps(figures)  # JSON-serialisable
