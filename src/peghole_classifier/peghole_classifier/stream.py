"""Timestamped wrench stream -> resampled 50 Hz samples -> online scores (what the node runs)."""
from __future__ import annotations

from typing import Sequence

from .hmm_model import SkillHMM
from .online_scorer import OnlineScorer, ScoreResult, ScorerConfig
from .resampler import Resampler
from .threshold_model import ThresholdModel


class OnlineClassifier:
    """A :class:`~.resampler.Resampler` feeding an :class:`~.online_scorer.OnlineScorer`.

    A gap in the input stamps resets the scorer's window (the samples either side are not one
    contiguous reaction); skipped inputs are counted in ``resampler.counters``.

    Parameters
    ----------
    skills : sequence of SkillHMM
    threshold_model : ThresholdModel, optional
    config : ScorerConfig, optional
    rate_hz : float
        Classification rate the models were trained at.
    max_gap_s : float
    """

    def __init__(self, skills: Sequence[SkillHMM], threshold_model: ThresholdModel | None = None,
                 config: ScorerConfig | None = None, rate_hz: float = 50.0, max_gap_s: float = 0.1):
        self.scorer = OnlineScorer(skills, threshold_model, config)
        self.resampler = Resampler(rate_hz, self.scorer.n_features, max_gap_s)

    def push(self, stamp: float, sample) -> list[ScoreResult]:
        """Add one raw sensor sample; return a result per completed classification sample."""
        results = []
        for resampled in self.resampler.push(stamp, sample):
            if resampled.after_gap and self.scorer.samples_seen > 0:
                self.scorer.reset()
            results.append(self.scorer.update(resampled.values))
        return results

    def reset(self) -> None:
        self.resampler.reset()
        self.scorer.reset()
