"""HMM reaction classification (GMM emissions, BIC), threshold model, online windowed scorer; classifier node.

Library part (no rclpy):

- :mod:`.hmm_model`: :func:`fit_skill_hmm` (Baum-Welch, K by BIC), :class:`SkillHMM`.
- :mod:`.threshold_model`: :func:`build_threshold_model` (Lee and Kim TM), :class:`ThresholdModel`.
- :mod:`.online_scorer`: :class:`OnlineScorer` (sliding-window log-likelihoods per sample).
- :mod:`.resampler`, :mod:`.stream`: timestamped sensor stream -> 50 Hz -> scores.
- :mod:`.library_io`: npz + JSON files for skill HMMs.
- :mod:`.bench`: ``bench_classifier()`` behind ``peghole bench classifier --json``.
"""
from .hmm_model import SkillHMM, TrainingConfig, count_free_parameters, fit_skill_hmm
from .library_io import LibraryFormatError, load_hmm_library, load_skill_hmm, save_hmm_library, save_skill_hmm
from .online_scorer import (FamiliarityDecision, OnlineScorer, ScoreResult, ScorerConfig,
                            calibrate_loglik_floor)
from .resampler import ResampledSample, Resampler
from .stream import OnlineClassifier
from .threshold_model import ThresholdModel, build_threshold_model

__all__ = [
    "SkillHMM", "TrainingConfig", "count_free_parameters", "fit_skill_hmm",
    "LibraryFormatError", "load_hmm_library", "load_skill_hmm", "save_hmm_library", "save_skill_hmm",
    "FamiliarityDecision", "OnlineScorer", "ScoreResult", "ScorerConfig", "calibrate_loglik_floor",
    "ResampledSample", "Resampler", "OnlineClassifier", "ThresholdModel", "build_threshold_model",
]
