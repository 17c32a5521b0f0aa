"""``peghole bench classifier``: speed and exactness of the online scorer against hmmlearn.

Builds an 8-skill library (4 hole-search + 4 insertion directions) and its TM from synthetic
demonstrations (or loads a library directory), streams ``n_samples`` 50 Hz wrenches
(familiar skills and unfamiliar reactions, concatenated) through :class:`OnlineScorer` on
one BLAS thread, and reports:

- ``per_sample_us``: CPU time (``time.process_time``, so time-sharing with other jobs does
  not count) per ``update()``, best of 3 passes; ``per_sample_us_median`` and the wall-clock
  ``per_sample_wall_us`` alongside;
- ``baseline_per_sample_us``: CPU time of rescoring the window with hmmlearn ``score()`` for
  every skill and the TM, per sample (on a subset of samples; it is slow: hmmlearn validates
  the model and loops over states and mixture components in Python on every call);
- ``speedup`` = baseline / per_sample_us;
- ``baseline_numpy_per_sample_us`` / ``speedup_vs_numpy_rescoring``: a fairer non-incremental
  baseline (emissions cached, one scaled numpy forward over the window per model; it shares
  the global emission shift, so it is a timing reference, not an exactness one);
- ``max_rel_loglik_error``: max over checked windows (all first partial windows plus random
  full ones) and models of ``|ours - hmmlearn| / max(|hmmlearn|, 1)``, hmmlearn models
  being raw-unit copies with the scorer's window start distribution;
- on-stream classification figures (``familiar_rate``, ``unfamiliar_rate``,
  ``direction_accuracy``) on synthetic data, for orientation only, and the same with the
  optional likelihood gate (``*_gated``, calibrated on fresh familiar demonstrations).
"""
from __future__ import annotations

import statistics
import time

from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from . import synthetic
from .hmm_model import TrainingConfig, fit_skill_hmm
from .library_io import load_hmm_library
from .online_scorer import OnlineScorer, ScorerConfig, calibrate_loglik_floor
from .threshold_model import build_threshold_model

BENCH_TRAINING = TrainingConfig(n_states_candidates=(4, 5, 6), n_mix=2, covariance_type="full",
                                topology="left-right", n_restarts=1, n_iter=25, tol=1e-2)


def build_synthetic_library(seed: int = 0, n_demos: int = 8, config: TrainingConfig | None = None):
    """Train the 8 synthetic skills; returns (models, seconds)."""
    config = config or BENCH_TRAINING
    rng = np.random.default_rng([seed, 1])
    demos = synthetic.library_demos(n_demos, rng)
    start = time.perf_counter()
    models = [fit_skill_hmm(seqs, sid, TrainingConfig(**{**config.__dict__, "seed": seed}))
              for sid, seqs in demos.items()]
    return models, time.perf_counter() - start


def synthetic_stream(n_samples: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Concatenated familiar / unfamiliar episodes.

    Returns
    -------
    samples : ndarray, shape (n_samples, 6)
    labels : ndarray of object, shape (n_samples,)
        Skill id of each sample, or "unfamiliar".
    """
    names = synthetic.skill_names()
    parts, labels = [], []
    total = 0
    while total < n_samples:
        if rng.random() < 0.3:
            episode, label = synthetic.unfamiliar_demo(rng), "unfamiliar"
        else:
            sid, kind, direction = names[int(rng.integers(len(names)))]
            episode, label = synthetic.skill_demo(kind, direction, rng), sid
        parts.append(episode)
        labels.extend([label] * len(episode))
        total += len(episode)
    return np.concatenate(parts)[:n_samples], np.array(labels[:n_samples], dtype=object)


def _time_pass(scorer: OnlineScorer, samples: np.ndarray) -> tuple[float, float]:
    """(CPU us, wall us) per sample for one pass over ``samples``."""
    scorer.reset()
    update = scorer.update
    cpu, wall = time.process_time(), time.perf_counter()
    for x in samples:
        update(x)
    n = len(samples)
    return (time.process_time() - cpu) / n * 1e6, (time.perf_counter() - wall) / n * 1e6


def _skill_library_hmms(root) -> list:
    """The HMMs of a skill library (LIB/skills/<id>/hmm.npz), in skill-id order."""
    import json

    from .library_io import load_skill_hmm

    index = json.loads((Path(root) / "library.json").read_text())
    ids = sorted(index["skills"])
    return [load_skill_hmm(Path(root) / "skills" / sid / "hmm") for sid in ids
            if (Path(root) / "skills" / sid / "hmm.npz").exists()]


def bench_classifier(window: int = 50, n_samples: int = 2000, seed: int = 0, library: str | None = None,
                     tm_variant: str = "uniform", start: str = "uniform", n_baseline: int = 150,
                     n_check: int = 150) -> dict:
    """Benchmark the online scorer; see the module docstring for the figures.

    Parameters
    ----------
    window : int
    n_samples : int
        Samples streamed per timed pass.
    seed : int
    library : str, optional
        A library directory instead of the synthetic one: a skill library (library.json, every
        skill's HMM) or an HMM library (``load_hmm_library``).
    tm_variant : {"uniform", "lee_kim"}
    start : {"uniform", "stationary", "model"}
    n_baseline : int
        Samples rescored with hmmlearn for the baseline timing.
    n_check : int
        Full windows checked against hmmlearn in addition to the first ``window`` partial ones.

    Returns
    -------
    dict (JSON-serialisable)
    """
    rng = np.random.default_rng([seed, 2])
    with threadpool_limits(limits=1):
        if library is None:
            models, train_seconds = build_synthetic_library(seed)
        elif (Path(library) / "library.json").exists():  # a skill library: every skill's HMM
            models, train_seconds = _skill_library_hmms(library), 0.0
        else:
            models, train_seconds = load_hmm_library(library), 0.0
        tm = build_threshold_model(models, tm_variant)
        config = ScorerConfig(window=window, start=start, tm_variant=tm_variant)
        scorer = OnlineScorer(models, tm, config)
        samples, labels = synthetic_stream(n_samples, rng)

        # Untimed pass: results for the exactness check and the classification figures.
        scorer.reset()
        results = [scorer.update(x) for x in samples]
        _time_pass(scorer, samples[: min(200, n_samples)])  # warm-up
        passes = [_time_pass(scorer, samples) for _ in range(3)]

        # The same stream with the optional absolute likelihood gate, calibrated on fresh
        # familiar demonstrations (not the stream).
        calib_rng = np.random.default_rng([seed, 3])
        calibration = [synthetic.skill_demo(kind, d, calib_rng) for _, kind, d in synthetic.skill_names()]
        floor = calibrate_loglik_floor(scorer, calibration) if library is None else None
        gated_results = None
        if floor is not None:
            gated = OnlineScorer(models, tm, ScorerConfig(window=window, start=start, tm_variant=tm_variant,
                                                          min_loglik_per_sample=floor))
            gated_results = [gated.update(x) for x in samples]

        ref_skills, ref_tm = scorer.reference_models()
        check_at = sorted(set(range(min(window, n_samples))) |
                          set(rng.choice(np.arange(window, n_samples), size=min(n_check, max(n_samples - window, 0)),
                                         replace=False).tolist()))
        max_err = 0.0
        for t in check_at:
            win = samples[max(0, t - window + 1): t + 1]
            ours = np.append(results[t].skill_logliks, results[t].tm_loglik)
            ref = np.array([m.score(win) for m in ref_skills] + [ref_tm.score(win)])
            max_err = max(max_err, float(np.max(np.abs(ours - ref) / np.maximum(np.abs(ref), 1.0))))

        baseline_at = samples[window: window + n_baseline] if n_samples > window + n_baseline else samples
        offset = window if n_samples > window + n_baseline else 0
        start_cpu = time.process_time()
        for i in range(len(baseline_at)):
            t = offset + i
            win = samples[max(0, t - window + 1): t + 1]
            for m in ref_skills:
                m.score(win)
            ref_tm.score(win)
        baseline_us = (time.process_time() - start_cpu) / len(baseline_at) * 1e6

        numpy_us = _numpy_rescore_us(scorer, samples, window, offset, len(baseline_at))

    per_sample = min(cpu for cpu, _ in passes)
    gated_figures = {}
    if gated_results is not None:
        gated_figures = {f"{k}_gated": v for k, v in _classification_figures(gated_results, labels, window).items()
                         if not k.startswith("n_")}
        gated_figures["min_loglik_per_sample_gate"] = round(floor, 3)
    return dict(
        per_sample_us=round(per_sample, 2),
        per_sample_us_median=round(statistics.median(cpu for cpu, _ in passes), 2),
        per_sample_wall_us=round(min(w for _, w in passes), 2),
        baseline_per_sample_us=round(baseline_us, 1),
        speedup=round(baseline_us / per_sample, 1),
        baseline_numpy_per_sample_us=round(numpy_us, 1),
        speedup_vs_numpy_rescoring=round(numpy_us / per_sample, 1),
        max_rel_loglik_error=max_err,
        n_windows_checked=len(check_at),
        n_models=len(models),
        states_per_model=[m.n_states for m in models],
        mixtures_per_model=[m.n_mix for m in models],
        covariance_types=sorted({m.covariance_type for m in models}),
        tm_states=tm.n_states,
        tm_variant=tm_variant,
        start_distribution=start,
        window=window,
        n_samples=n_samples,
        blas_threads=1,
        train_seconds=round(train_seconds, 2),
        library="synthetic" if library is None else str(library),
        **_classification_figures(results, labels, window),
        **gated_figures,
    )


def _numpy_rescore_us(scorer: OnlineScorer, samples: np.ndarray, window: int, offset: int, count: int) -> float:
    """CPU us per sample of a fair non-incremental rescoring: emissions cached per sample, then a
    scaled forward over the whole window for every skill and the TM (W small products each)."""
    emissions = scorer._emissions
    logb_all = np.array([emissions.log_emissions(x) for x in samples])
    models = []
    offsets = np.cumsum([0] + [m.n_states for m in scorer.skills])
    for k, m in enumerate(scorer.skills):
        models.append((slice(offsets[k], offsets[k + 1]), m.transmat_, scorer.window_start_probabilities(k)))
    models.append((slice(0, offsets[-1]), scorer.tm.transmat_, scorer.window_start_probabilities(None)))
    start_cpu = time.process_time()
    for i in range(count):
        t = offset + i
        block = logb_all[max(0, t - window + 1): t + 1]
        peak = block.max(axis=1, keepdims=True)
        b_all = np.exp(block - peak)
        log_peak = float(peak.sum())
        for states, transmat, start in models:
            b = b_all[:, states]
            alpha = start * b[0]
            log_like = log_peak
            for row in b[1:]:
                total = alpha.sum()
                log_like += np.log(total)
                alpha = (alpha / total) @ transmat * row
            log_like += np.log(alpha.sum())
    return (time.process_time() - start_cpu) / count * 1e6


def _classification_figures(results, labels: np.ndarray, window: int) -> dict:
    """Familiar / unfamiliar / direction rates on windows lying wholly inside one episode."""
    n = len(results)
    pure = np.zeros(n, dtype=bool)
    for t in range(window - 1, n):
        pure[t] = bool(np.all(labels[t - window + 1: t + 1] == labels[t]))
    familiar_idx = [t for t in range(n) if pure[t] and labels[t] != "unfamiliar"]
    unfamiliar_idx = [t for t in range(n) if pure[t] and labels[t] == "unfamiliar"]
    fam = [results[t].decision == "familiar" for t in familiar_idx]
    unf = [results[t].decision == "unfamiliar" for t in unfamiliar_idx]
    direction = [results[t].best_skill == labels[t] for t in familiar_idx]
    rate = (lambda xs: round(float(np.mean(xs)), 4) if xs else None)
    return dict(familiar_rate=rate(fam), unfamiliar_rate=rate(unf), direction_accuracy=rate(direction),
                n_familiar_windows=len(fam), n_unfamiliar_windows=len(unf))
