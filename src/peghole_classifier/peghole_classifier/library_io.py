"""Skill HMMs on disk: plain arrays in ``.npz`` (no pickle) plus a JSON sidecar of metadata.

One skill is a pair ``<stem>.npz`` + ``<stem>.json``:

- npz arrays: ``startprob (K,)``, ``transmat (K, K)``, ``weights (K, M)``,
  ``means (K, M, D)``, ``covars (K, M, D, D)`` (full) or ``(K, M, D)`` (diag); standardised units.
- JSON: ``format``, ``version``, ``skill_id``, ``n_states``, ``n_mix``, ``n_features``,
  ``covariance_type``, ``topology``, ``scaler {mean, scale}`` (raw units), ``bic_curve``,
  ``training_info``, ``npz_sha256`` (binds the pair: a JSON from one save and an npz from
  another are refused).

A library directory adds ``hmm_library.json`` listing the skills in order. Every write goes to a
temporary file in the same directory and is moved into place with ``os.replace`` (atomic on
POSIX): a crash leaves the old file or the new one, never half of one. Loading validates
shapes, finiteness, stochasticity (start, transitions, mixture weights), positive-definite
covariances and positive scales, and raises :class:`LibraryFormatError` (a ``ValueError``)
naming the file and what is wrong.
"""
from __future__ import annotations

import hashlib
import io
import json
import math
import os
import re
import tempfile
import zipfile
from pathlib import Path
from typing import Sequence

import numpy as np

from .hmm_model import COVARIANCE_TYPES, TOPOLOGIES, SkillHMM
from .threshold_model import check_library

FORMAT_NAME = "peghole.skill_hmm"
FORMAT_VERSION = 1
LIBRARY_INDEX = "hmm_library.json"
_ARRAYS = ("startprob", "transmat", "weights", "means", "covars")
_SKILL_ID = re.compile(r"^[A-Za-z0-9_.-]+$")
_STOCHASTIC_ATOL = 1e-6


class LibraryFormatError(ValueError):
    """A skill-HMM file is missing, truncated, inconsistent or numerically invalid."""


# ------------------------------------------------------------------------------------ writing
def atomic_write_bytes(path: Path, payload: bytes) -> None:
    """Write ``payload`` to ``path`` atomically: a temporary file in the same directory, fsync,
    then rename, so a reader sees the old file or the new one, never a torn one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(payload)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with _suppress_oserror():
            os.unlink(tmp)
        raise


class _suppress_oserror:
    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        return exc_type is not None and issubclass(exc_type, OSError)


def _json_safe(value):
    """Replace non-finite floats (e.g. the BIC of a diverged candidate) by None for strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    return value


def _stem_paths(stem: os.PathLike | str) -> tuple[Path, Path]:
    stem = Path(stem)
    if stem.suffix in (".npz", ".json"):
        stem = stem.with_suffix("")
    return stem.with_suffix(".npz"), stem.with_suffix(".json")


def save_skill_hmm(model: SkillHMM, stem: os.PathLike | str) -> tuple[Path, Path]:
    """Write ``model`` to ``<stem>.npz`` and ``<stem>.json`` atomically; return both paths.

    The model is validated first, so an invalid model is never written.
    """
    _validate_model(model, where=f"model {model.skill_id!r}")
    npz_path, json_path = _stem_paths(stem)
    buffer = io.BytesIO()
    np.savez(buffer, startprob=model.startprob_, transmat=model.transmat_, weights=model.weights_,
             means=model.means_, covars=model.covars_)
    payload = buffer.getvalue()
    meta = dict(
        format=FORMAT_NAME,
        version=FORMAT_VERSION,
        skill_id=model.skill_id,
        n_states=model.n_states,
        n_mix=model.n_mix,
        n_features=model.n_features,
        covariance_type=model.covariance_type,
        topology=model.topology,
        scaler=dict(mean=model.scaler_mean_.tolist(), scale=model.scaler_scale_.tolist()),
        bic_curve=_json_safe(model.bic_curve_),
        training_info=_json_safe(model.training_info_),
        npz_sha256=hashlib.sha256(payload).hexdigest(),
    )
    # npz first: a JSON is only ever published next to the npz whose hash it names.
    atomic_write_bytes(npz_path, payload)
    atomic_write_bytes(json_path, json.dumps(meta, indent=1, allow_nan=False).encode())
    return npz_path, json_path


def save_hmm_library(models: Sequence[SkillHMM], directory: os.PathLike | str) -> Path:
    """Write every model as ``<directory>/<skill_id>.npz/.json`` plus the index; return the index path."""
    check_library(models)
    directory = Path(directory)
    for model in models:
        if not _SKILL_ID.match(model.skill_id):
            raise ValueError(f"skill id {model.skill_id!r} is not a safe file name ([A-Za-z0-9_.-]+)")
    for model in models:
        save_skill_hmm(model, directory / model.skill_id)
    index = dict(format="peghole.hmm_library", version=FORMAT_VERSION, skills=[m.skill_id for m in models])
    index_path = directory / LIBRARY_INDEX
    atomic_write_bytes(index_path, json.dumps(index, indent=1).encode())
    return index_path


# ------------------------------------------------------------------------------------ reading
def load_skill_hmm(stem: os.PathLike | str) -> SkillHMM:
    """Read and validate one skill HMM written by :func:`save_skill_hmm`.

    Raises
    ------
    LibraryFormatError
        Naming the file and the problem.
    """
    npz_path, json_path = _stem_paths(stem)
    meta = _read_json(json_path)
    where = str(json_path)
    for key in ("format", "version", "skill_id", "n_states", "n_mix", "n_features", "covariance_type",
                "topology", "scaler", "npz_sha256"):
        if key not in meta:
            raise LibraryFormatError(f"{where}: metadata key {key!r} is missing")
    if meta["format"] != FORMAT_NAME:
        raise LibraryFormatError(f"{where}: format is {meta['format']!r}, expected {FORMAT_NAME!r}")
    if meta["version"] != FORMAT_VERSION:
        raise LibraryFormatError(f"{where}: version {meta['version']!r} is not supported (expected {FORMAT_VERSION})")
    if meta["covariance_type"] not in COVARIANCE_TYPES:
        raise LibraryFormatError(f"{where}: covariance_type {meta['covariance_type']!r} not in {COVARIANCE_TYPES}")
    if meta["topology"] not in TOPOLOGIES:
        raise LibraryFormatError(f"{where}: topology {meta['topology']!r} not in {TOPOLOGIES}")
    for key in ("n_states", "n_mix", "n_features"):
        if not isinstance(meta[key], int) or isinstance(meta[key], bool) or meta[key] < 1:
            raise LibraryFormatError(f"{where}: {key} must be a positive integer, got {meta[key]!r}")

    try:
        payload = npz_path.read_bytes()
    except OSError as exc:
        raise LibraryFormatError(f"{npz_path}: cannot read ({exc})") from exc
    if hashlib.sha256(payload).hexdigest() != meta["npz_sha256"]:
        raise LibraryFormatError(f"{npz_path}: contents do not match npz_sha256 in {json_path.name} "
                                 "(truncated, modified, or from another save)")
    arrays = _read_npz(npz_path, payload)

    try:
        scaler_mean = np.asarray(meta["scaler"]["mean"], dtype=np.float64)
        scaler_scale = np.asarray(meta["scaler"]["scale"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise LibraryFormatError(f"{where}: scaler must be {{'mean': [...], 'scale': [...]}} of numbers") from exc
    model = SkillHMM(
        skill_id=str(meta["skill_id"]),
        covariance_type=meta["covariance_type"],
        topology=meta["topology"],
        startprob_=arrays["startprob"],
        transmat_=arrays["transmat"],
        weights_=arrays["weights"],
        means_=arrays["means"],
        covars_=arrays["covars"],
        scaler_mean_=scaler_mean,
        scaler_scale_=scaler_scale,
        bic_curve_=list(meta.get("bic_curve") or []),
        training_info_=dict(meta.get("training_info") or {}),
    )
    _validate_model(model, where=str(npz_path),
                    expected=(meta["n_states"], meta["n_mix"], meta["n_features"]))
    return model


def load_hmm_library(directory: os.PathLike | str) -> list[SkillHMM]:
    """Read the index and every skill of a library directory, in index order, validated together."""
    directory = Path(directory)
    index = _read_json(directory / LIBRARY_INDEX)
    skills = index.get("skills")
    if not isinstance(skills, list) or not all(isinstance(s, str) and _SKILL_ID.match(s) for s in skills):
        raise LibraryFormatError(f"{directory / LIBRARY_INDEX}: 'skills' must be a list of skill ids")
    models = [load_skill_hmm(directory / skill_id) for skill_id in skills]
    for skill_id, model in zip(skills, models):
        if model.skill_id != skill_id:
            raise LibraryFormatError(f"{directory / skill_id}.json: skill_id {model.skill_id!r} does not match "
                                     f"the index entry {skill_id!r}")
    check_library(models)
    return models


def _read_json(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as exc:
        raise LibraryFormatError(f"{path}: cannot read ({exc})") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LibraryFormatError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise LibraryFormatError(f"{path}: top level must be a JSON object")
    return data


def _read_npz(path: Path, payload: bytes) -> dict:
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as npz:
            missing = [name for name in _ARRAYS if name not in npz.files]
            if missing:
                raise LibraryFormatError(f"{path}: arrays {missing} are missing (has {sorted(npz.files)})")
            arrays = {name: np.asarray(npz[name]) for name in _ARRAYS}
    except LibraryFormatError:
        raise
    except (zipfile.BadZipFile, ValueError, EOFError, OSError) as exc:
        raise LibraryFormatError(f"{path}: not a readable npz archive ({type(exc).__name__}: {exc})") from exc
    for name, arr in arrays.items():
        if arr.dtype.kind not in "fiu":
            raise LibraryFormatError(f"{path}: array {name!r} has dtype {arr.dtype}, expected floating point")
        arrays[name] = arr.astype(np.float64)
    return arrays


# ------------------------------------------------------------------------------------ validation
def _validate_model(model: SkillHMM, where: str, expected: tuple[int, int, int] | None = None) -> None:
    """Shapes, finiteness, stochasticity and positive-definiteness, or LibraryFormatError naming the issue."""
    means = np.asarray(model.means_)
    if means.ndim != 3:
        raise LibraryFormatError(f"{where}: means must have shape (n_states, n_mix, n_features), got {means.shape}")
    n_states, n_mix, n_features = means.shape
    if expected is not None and (n_states, n_mix, n_features) != tuple(expected):
        raise LibraryFormatError(f"{where}: means shape {means.shape} does not match metadata "
                                 f"(n_states, n_mix, n_features) = {tuple(expected)}")
    cov_shape = (n_states, n_mix, n_features, n_features) if model.covariance_type == "full" \
        else (n_states, n_mix, n_features)
    shapes = dict(startprob_=(n_states,), transmat_=(n_states, n_states), weights_=(n_states, n_mix),
                  covars_=cov_shape, scaler_mean_=(n_features,), scaler_scale_=(n_features,))
    for name, shape in shapes.items():
        arr = np.asarray(getattr(model, name))
        if arr.shape != shape:
            raise LibraryFormatError(f"{where}: {name.rstrip('_')} must have shape {shape}, got {arr.shape}")
    for name in ("startprob_", "transmat_", "weights_", "means_", "covars_", "scaler_mean_", "scaler_scale_"):
        arr = np.asarray(getattr(model, name))
        if not np.all(np.isfinite(arr)):
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
            raise LibraryFormatError(f"{where}: {name.rstrip('_')} has a non-finite value at index {bad}")
    for name in ("startprob_", "transmat_", "weights_"):
        arr = np.asarray(getattr(model, name))
        if np.any(arr < 0):
            raise LibraryFormatError(f"{where}: {name.rstrip('_')} has negative probabilities")
        sums = arr.sum(axis=-1)
        if not np.allclose(sums, 1.0, rtol=0, atol=_STOCHASTIC_ATOL):
            raise LibraryFormatError(f"{where}: {name.rstrip('_')} rows must sum to 1, got sums {np.round(sums, 8)}")
    if np.any(np.asarray(model.scaler_scale_) <= 0):
        raise LibraryFormatError(f"{where}: scaler scale must be > 0, got {model.scaler_scale_}")
    covars = np.asarray(model.covars_)
    if model.covariance_type == "diag":
        if np.any(covars <= 0):
            bad = tuple(int(i) for i in np.argwhere(covars <= 0)[0])
            raise LibraryFormatError(f"{where}: diagonal covariance entry {bad} is not positive")
    else:
        if not np.allclose(covars, np.swapaxes(covars, -1, -2), rtol=1e-9, atol=1e-12):
            raise LibraryFormatError(f"{where}: covariances are not symmetric")
        for i in range(n_states):
            for j in range(n_mix):
                try:
                    np.linalg.cholesky(covars[i, j])
                except np.linalg.LinAlgError:
                    raise LibraryFormatError(f"{where}: covariance of state {i}, mixture {j} is not "
                                             "positive definite") from None
