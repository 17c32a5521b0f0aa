"""The classifier's live loop without ROS: load a library, classify a wrench stream, hot reload.

:class:`LiveClassifier` is what the classifier node runs: raw FT samples at any rate go in, one
:class:`~.online_scorer.ScoreResult` per 50 Hz classification sample comes out. The library is
either a classifier HMM library (``hmm_library.json`` + npz/json per skill, see
:mod:`.library_io`) or a peghole skill library (``library.json``, HMMs under
``skills/<id>/hmm.npz``). A reload builds the new models off the hot path, then swaps them in and
replays the last window of raw samples into them, so no sample is dropped and the window is full
again at once.
"""
from __future__ import annotations

import json
import threading
from collections import deque
from pathlib import Path

import numpy as np

from peghole_classifier.library_io import LIBRARY_INDEX, LibraryFormatError, load_hmm_library, load_skill_hmm
from peghole_classifier.online_scorer import ScorerConfig
from peghole_classifier.stream import OnlineClassifier
from peghole_classifier.threshold_model import build_threshold_model

SKILL_LIBRARY_INDEX = "library.json"


def load_library_models(path: str | Path, skill_type: str = "") -> list:
    """The HMMs of a library directory (either format), in a stable order.

    Parameters
    ----------
    skill_type : str
        With a skill library: keep only skills of this type ("hole_search", "peg_insertion");
        empty keeps all.
    """
    root = Path(path)
    if (root / LIBRARY_INDEX).exists():
        return load_hmm_library(root)
    index_path = root / SKILL_LIBRARY_INDEX
    if not index_path.exists():
        raise FileNotFoundError(f"no HMM library at {root}: neither {LIBRARY_INDEX} nor {SKILL_LIBRARY_INDEX}")
    try:
        index = json.loads(index_path.read_text())
    except json.JSONDecodeError as exc:
        raise LibraryFormatError(f"corrupt JSON in {index_path}: {exc}") from exc
    models = []
    for skill_id in sorted(index.get("skills", [])):
        skill_dir = root / "skills" / skill_id
        meta = json.loads((skill_dir / "skill.json").read_text())
        if skill_type and meta.get("skill_type") != skill_type:
            continue
        if meta.get("has_hmm"):
            models.append(load_skill_hmm(skill_dir / "hmm"))
    if not models:
        raise LibraryFormatError(f"{root}: no trained HMMs{' of type ' + skill_type if skill_type else ''}")
    return models


def library_stamp(path: str | Path) -> float:
    """Modification time of the library's index (the file every save writes last)."""
    root = Path(path)
    for name in (LIBRARY_INDEX, SKILL_LIBRARY_INDEX):
        if (root / name).exists():
            return (root / name).stat().st_mtime
    return float("nan")


class LiveClassifier:
    """Resample, score, decide; reload the library without dropping samples."""

    def __init__(self, library: str | Path, config: ScorerConfig | None = None, skill_type: str = "",
                 rate_hz: float = 50.0, max_gap_s: float = 0.1):
        self.library = Path(library)
        self.config = config or ScorerConfig()
        self.skill_type = skill_type
        self.rate_hz = rate_hz
        self.max_gap_s = max_gap_s
        self._lock = threading.Lock()
        # Enough raw samples to refill a window at any input rate up to 1 kHz.
        self._recent: deque = deque(maxlen=int(self.config.window / rate_hz * 1000) + 10)
        self.reloads = 0
        self.classifier, self.skill_ids, self.stamp = self._build()

    def _build(self):
        models = load_library_models(self.library, self.skill_type)
        tm = build_threshold_model(models, variant=self.config.tm_variant)
        classifier = OnlineClassifier(models, tm, self.config, self.rate_hz, self.max_gap_s)
        return classifier, [m.skill_id for m in models], library_stamp(self.library)

    def push(self, stamp: float, wrench) -> list:
        """One raw FT sample (stamp in s, wrench (6,)); the classification results it completes."""
        with self._lock:
            self._recent.append((stamp, np.asarray(wrench, dtype=float)))
            return self.classifier.push(stamp, wrench)

    def changed_on_disk(self) -> bool:
        stamp = library_stamp(self.library)
        return np.isfinite(stamp) and stamp != self.stamp

    def reload(self) -> list[str]:
        """Rebuild from disk and swap; on any error keep the current models and re-raise."""
        classifier, skill_ids, stamp = self._build()  # slow part, outside the lock
        with self._lock:
            for s, w in self._recent:  # re-warm: the new models see the same recent window
                classifier.push(s, w)
            self.classifier, self.skill_ids, self.stamp = classifier, skill_ids, stamp
            self.reloads += 1
        return skill_ids

    @property
    def counters(self) -> dict:
        """The resampler's counters plus the 50 Hz samples the scorer could not score."""
        return {**self.classifier.resampler.counters,
                "out_of_range": self.classifier.scorer.counters["out_of_range"]}
