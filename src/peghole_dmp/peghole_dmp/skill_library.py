"""Read-only view of a peghole skill library for executing skills (no HMMs, no learner import).

The library format belongs to peghole_learner (``peghole_learner.library``)::

    LIB/library.json                 {"format": "peghole-skill-library", "version": n, "skills": [ids]}
    LIB/skills/<skill_id>/skill.json skill_type, target, length, direction_deg, ...
    LIB/skills/<skill_id>/dmp.json   the DMP (this package's format, :meth:`DMP.load`)

peghole_dmp must not depend on peghole_learner (the learner depends on this package), so the
skill-execution node reads the few fields it needs here. ``library.json`` is written last by the
learner (the commit point), so its modification time and version say when to reload.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from peghole_dmp.dmp import DMP
from peghole_dmp.execution import SKILL_DIMS, SKILL_TYPES

__all__ = ["FORMAT", "LibraryReadError", "SkillEntry", "SkillLibraryView", "load_skill_library", "index_stamp"]

FORMAT = "peghole-skill-library"


class LibraryReadError(ValueError):
    """A missing, corrupt or inconsistent skill library; the message names the file."""


@dataclass(frozen=True)
class SkillEntry:
    """What executing one skill needs: its type, DMP, target X^g and length T (50 Hz samples)."""

    skill_id: str
    skill_type: str
    dmp: DMP
    target: np.ndarray
    length: int
    direction_deg: float | None = None

    @property
    def tag(self) -> str:
        """The part after ``<skill_type>_`` (the direction tag, e.g. "d030"); the id otherwise."""
        prefix = self.skill_type + "_"
        return self.skill_id[len(prefix):] if self.skill_id.startswith(prefix) else self.skill_id


@dataclass(frozen=True)
class SkillLibraryView:
    """The skills of one library version."""

    root: Path
    version: int
    stamp: float
    skills: dict

    def __contains__(self, skill_id: str) -> bool:
        return skill_id in self.skills

    def __getitem__(self, skill_id: str) -> SkillEntry:
        return self.skills[skill_id]

    def ids_of_type(self, skill_type: str) -> list[str]:
        return sorted(k for k, s in self.skills.items() if s.skill_type == skill_type)

    def partner(self, skill_id: str) -> str | None:
        """The skill of the other type with the same direction tag (hole_search_d030 <->
        peg_insertion_d030); None when the library has none."""
        skill = self.skills[skill_id]
        other = "peg_insertion" if skill.skill_type == "hole_search" else "hole_search"
        candidate = f"{other}_{skill.tag}"
        if candidate in self.skills and self.skills[candidate].skill_type == other:
            return candidate
        return None


def _read_json(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise LibraryReadError(f"missing file: {path}") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LibraryReadError(f"corrupt JSON in {path}: {exc}") from exc
    if not isinstance(doc, dict):
        raise LibraryReadError(f"{path}: expected a JSON object")
    return doc


def index_stamp(root: str | os.PathLike) -> float:
    """Modification time of ``library.json`` (NaN when missing): changes on every save."""
    try:
        return (Path(root) / "library.json").stat().st_mtime
    except OSError:
        return float("nan")


def load_skill_library(root: str | os.PathLike) -> SkillLibraryView:
    """Read the skills of a library directory; raises :class:`LibraryReadError` naming the file."""
    root = Path(root)
    if not root.is_dir():
        raise LibraryReadError(f"skill library not found: {root}")
    stamp = index_stamp(root)
    index = _read_json(root / "library.json")
    if index.get("format") != FORMAT:
        raise LibraryReadError(f"{root / 'library.json'}: not a {FORMAT} (format={index.get('format')!r})")
    skills = {}
    for skill_id in index.get("skills", []):
        d = root / "skills" / str(skill_id)
        doc = _read_json(d / "skill.json")
        try:
            dmp = DMP.load(d / "dmp.json")
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise LibraryReadError(f"{d / 'dmp.json'}: {exc}") from exc
        try:
            skill_type = doc["skill_type"]
            if skill_type not in SKILL_TYPES:
                raise ValueError(f"skill_type must be one of {SKILL_TYPES}, got {skill_type!r}")
            target = np.asarray(doc["target"], dtype=float)
            n = SKILL_DIMS[skill_type]
            if target.shape != (n,) or not np.all(np.isfinite(target)):
                raise ValueError(f"target must be {n} finite numbers, got {doc['target']!r}")
            if dmp.n_dims != n:
                raise ValueError(f"a {skill_type} DMP has {n} dims, dmp.json has {dmp.n_dims}")
            length = doc["length"]
            if isinstance(length, bool) or not isinstance(length, int) or length < 2:
                raise ValueError(f"length must be an integer >= 2, got {length!r}")
            direction = doc.get("direction_deg")
            direction = None if direction is None or not math.isfinite(float(direction)) else float(direction)
            if doc.get("skill_id", skill_id) != skill_id:
                raise ValueError(f"id {doc.get('skill_id')!r} does not match its directory {skill_id!r}")
        except (KeyError, ValueError, TypeError) as exc:
            raise LibraryReadError(f"{d / 'skill.json'}: {exc}") from exc
        skills[str(skill_id)] = SkillEntry(str(skill_id), skill_type, dmp, target, int(length), direction)
    return SkillLibraryView(root, int(index.get("version", 0)), stamp, skills)
