"""The motor-skill library: Theta = {lambda (HMM), Omega (DMP), X^g (target), T (length)} (eq. 6).

A library is a directory::

    LIB/library.json                 index: format, version, skills, change history
    LIB/skills/<skill_id>/skill.json type, direction, target, length, state space, provenance
    LIB/skills/<skill_id>/dmp.json   the DMP (peghole_dmp)
    LIB/skills/<skill_id>/hmm.npz    the HMM (peghole_classifier; npz without pickle + JSON)
    LIB/skills/<skill_id>/hmm.json

Each package serialises its own model. Every file is written atomically (temporary file, then
rename) and ``library.json`` is written last: it is the commit point, so a crash mid-save leaves
the previous version readable. The threshold model is not stored: it is a pure function of
the HMMs and is rebuilt whenever the library changes.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from peghole_classifier.library_io import atomic_write_bytes
from peghole_dmp.dmp import DMP

FORMAT = "peghole-skill-library"
SKILL_TYPES = ("hole_search", "peg_insertion")
#: Table 1 of the paper: what each skill's DMP moves.
DMP_STATE_SPACE = {"hole_search": ["rx", "ry", "rz"], "peg_insertion": ["fx", "fy", "fz", "rx", "ry", "rz"]}


class LibraryError(ValueError):
    """A missing, corrupt or inconsistent skill library; the message names the file."""


def _atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def _read_json(path: Path) -> dict:
    if not path.exists():
        raise LibraryError(f"missing file: {path}")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LibraryError(f"corrupt JSON in {path}: {exc}") from exc
    if not isinstance(doc, dict):
        raise LibraryError(f"{path}: expected a JSON object")
    return doc


@dataclass
class MotorSkill:
    """One motor skill of the library.

    Attributes
    ----------
    skill_id : str
    skill_type : {"hole_search", "peg_insertion"}
    dmp : peghole_dmp.dmp.DMP
        Fitted DMP (Omega) over the skill's state space (Table 1).
    target : ndarray, shape (n_dims,)
        X^g, the DMP's goal.
    length : int
        T, the policy length in 50 Hz execution time steps.
    hmm : peghole_classifier SkillHMM or None
        The reaction classifier (lambda); None until trained.
    direction_deg : float or None
        The peg direction the skill was demonstrated from (30, 120, 210, 300), if known.
    meta : dict
        Provenance: source demonstrations, cluster, fit errors, parent skill, ...
    """

    skill_id: str
    skill_type: str
    dmp: DMP
    target: np.ndarray
    length: int
    hmm: object | None = None
    direction_deg: float | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        if not self.skill_id or "/" in self.skill_id or self.skill_id.startswith("."):
            raise ValueError(f"invalid skill id {self.skill_id!r}")
        if self.skill_type not in SKILL_TYPES:
            raise ValueError(f"skill {self.skill_id}: type must be one of {SKILL_TYPES}, got {self.skill_type!r}")
        self.target = np.asarray(self.target, dtype=float)
        n = len(DMP_STATE_SPACE[self.skill_type])
        if self.target.shape != (n,) or not np.all(np.isfinite(self.target)):
            raise ValueError(f"skill {self.skill_id}: target must be finite with shape ({n},), got {self.target.shape}")
        if self.dmp.n_dims != n:
            raise ValueError(f"skill {self.skill_id}: DMP has {self.dmp.n_dims} dims, {self.skill_type} needs {n}")
        if not (isinstance(self.length, (int, np.integer)) and self.length >= 2):
            raise ValueError(f"skill {self.skill_id}: length must be an integer >= 2, got {self.length!r}")
        self.length = int(self.length)


class SkillLibrary:
    """A versioned directory of motor skills (see the module docstring for the layout)."""

    def __init__(self, root: str | os.PathLike, skills: dict[str, MotorSkill] | None = None,
                 version: int = 0, history: list | None = None):
        self.root = Path(root)
        self.skills: dict[str, MotorSkill] = dict(skills or {})
        self.version = version
        self.history = list(history or [])

    # ------------------------------------------------------------------ queries
    def __len__(self) -> int:
        return len(self.skills)

    def __getitem__(self, skill_id: str) -> MotorSkill:
        if skill_id not in self.skills:
            raise KeyError(f"no skill {skill_id!r} in {self.root}; known: {', '.join(sorted(self.skills))}")
        return self.skills[skill_id]

    def of_type(self, skill_type: str) -> list[MotorSkill]:
        return [s for s in self.skills.values() if s.skill_type == skill_type]

    def hmms(self, skill_type: str) -> list:
        """The trained HMMs of one skill type, in a stable order (sorted by id)."""
        return [s.hmm for s in sorted(self.of_type(skill_type), key=lambda s: s.skill_id) if s.hmm is not None]

    def threshold_model(self, skill_type: str, variant: str = "uniform"):
        """The threshold model of one skill type, rebuilt from the current HMMs."""
        from peghole_classifier.threshold_model import build_threshold_model

        models = self.hmms(skill_type)
        if not models:
            raise LibraryError(f"{self.root}: no trained HMMs of type {skill_type!r}")
        return build_threshold_model(models, variant=variant)

    # ------------------------------------------------------------------ changes
    def put(self, skill: MotorSkill, change: str) -> None:
        """Add or replace a skill; written on the next :meth:`save`."""
        self.skills[skill.skill_id] = skill
        self.history.append({"change": change, "skill": skill.skill_id, "time": time.strftime("%Y-%m-%dT%H:%M:%S")})

    def save(self) -> Path:
        """Write every skill, then the index (the commit point). Returns the index path."""
        from peghole_classifier.library_io import save_skill_hmm

        self.root.mkdir(parents=True, exist_ok=True)
        for skill in self.skills.values():
            d = self.root / "skills" / skill.skill_id
            d.mkdir(parents=True, exist_ok=True)
            skill.dmp.save(d / "dmp.json")
            if skill.hmm is not None:
                save_skill_hmm(skill.hmm, d / "hmm")
            doc = {
                "skill_id": skill.skill_id, "skill_type": skill.skill_type,
                "dmp_state_space": DMP_STATE_SPACE[skill.skill_type],
                "target": skill.target.tolist(), "length": skill.length,
                "direction_deg": skill.direction_deg, "has_hmm": skill.hmm is not None, "meta": skill.meta,
            }
            _atomic_write_text(d / "skill.json", json.dumps(doc, indent=2, default=_json_default))
        self.version += 1
        index = {"format": FORMAT, "version": self.version, "skills": sorted(self.skills),
                 "history": self.history[-500:], "saved": time.strftime("%Y-%m-%dT%H:%M:%S")}
        path = self.root / "library.json"
        _atomic_write_text(path, json.dumps(index, indent=2))
        # Skills removed from the index are left on disk only until the index no longer names them.
        listed = set(self.skills)
        for d in (self.root / "skills").iterdir():
            if d.is_dir() and d.name not in listed:
                shutil.rmtree(d)
        return path

    @classmethod
    def load(cls, root: str | os.PathLike) -> "SkillLibrary":
        """Read and validate a library; raises LibraryError naming what is wrong."""
        from peghole_classifier.library_io import load_skill_hmm

        root = Path(root)
        if not root.is_dir():
            raise LibraryError(f"skill library not found: {root}")
        index = _read_json(root / "library.json")
        if index.get("format") != FORMAT:
            raise LibraryError(f"{root / 'library.json'}: not a {FORMAT} (format={index.get('format')!r})")
        skills = {}
        for skill_id in index.get("skills", []):
            d = root / "skills" / skill_id
            doc = _read_json(d / "skill.json")
            try:
                dmp = DMP.load(d / "dmp.json")
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise LibraryError(f"{d / 'dmp.json'}: {exc}") from exc
            hmm = None
            if doc.get("has_hmm"):
                try:
                    hmm = load_skill_hmm(d / "hmm")
                except (OSError, ValueError) as exc:
                    raise LibraryError(f"{d / 'hmm.npz'}: {exc}") from exc
            try:
                skills[skill_id] = MotorSkill(
                    skill_id=doc["skill_id"], skill_type=doc["skill_type"], dmp=dmp, target=doc["target"],
                    length=doc["length"], hmm=hmm, direction_deg=doc.get("direction_deg"), meta=doc.get("meta", {}))
            except (KeyError, ValueError, TypeError) as exc:
                raise LibraryError(f"{d / 'skill.json'}: {exc}") from exc
            if skills[skill_id].skill_id != skill_id:
                raise LibraryError(f"{d / 'skill.json'}: id {doc['skill_id']!r} does not match its directory")
        dims = {s.hmm.n_features for s in skills.values() if s.hmm is not None and hasattr(s.hmm, "n_features")}
        if len(dims) > 1:
            raise LibraryError(f"{root}: HMMs disagree in dimension: {sorted(dims)}")
        return cls(root, skills, int(index.get("version", 0)), index.get("history", []))


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
