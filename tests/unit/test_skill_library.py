"""Skill library: round trip, versioning, atomic commit point, clear errors on bad input."""
from __future__ import annotations

import json

import numpy as np
import pytest

from peghole_classifier.synthetic import random_skill_hmm
from peghole_dmp.dmp import DMP
from peghole_learner.library import LibraryError, MotorSkill, SkillLibrary


def _skill(skill_id: str, skill_type: str = "hole_search", seed: int = 0, hmm: bool = True) -> MotorSkill:
    rng = np.random.default_rng(seed)
    n = 3 if skill_type == "hole_search" else 6
    t = np.linspace(0, 1, 60)[:, None]
    demo = np.sin(np.pi * t) * rng.uniform(0.05, 0.2, n) + t * rng.uniform(-0.1, 0.1, n)
    dmp = DMP(n_dims=n, n_weights=15).fit(demo)
    return MotorSkill(skill_id, skill_type, dmp, dmp.goal_, dmp.n_steps_,
                      hmm=random_skill_hmm(rng, skill_id) if hmm else None, direction_deg=30.0,
                      meta={"source": "test"})


def test_round_trip_keeps_every_part_of_the_skill(tmp_path):
    lib = SkillLibrary(tmp_path / "lib")
    lib.put(_skill("hole_search_30"), "initial")
    lib.put(_skill("peg_insertion_30", "peg_insertion", seed=1), "initial")
    lib.save()
    back = SkillLibrary.load(tmp_path / "lib")
    assert set(back.skills) == {"hole_search_30", "peg_insertion_30"}
    for sid, s in lib.skills.items():
        b = back[sid]
        assert b.skill_type == s.skill_type and b.length == s.length and b.direction_deg == 30.0
        assert np.allclose(b.target, s.target)
        assert np.allclose(b.dmp.weights_, s.dmp.weights_)
        assert np.allclose(b.hmm.transmat_, s.hmm.transmat_)
        assert np.allclose(b.dmp.rollout().positions, s.dmp.rollout().positions)
    assert back.version == 1


def test_versions_increase_and_threshold_model_is_rebuilt(tmp_path):
    lib = SkillLibrary(tmp_path)
    lib.put(_skill("a", seed=1), "initial")
    lib.save()
    tm1 = lib.threshold_model("hole_search")
    lib.put(_skill("b", seed=2), "generalised")
    lib.save()
    tm2 = lib.threshold_model("hole_search")
    assert SkillLibrary.load(tmp_path).version == 2
    assert tm2.n_states > tm1.n_states  # rebuilt from both HMMs


def test_a_crash_before_the_index_is_written_leaves_the_previous_version(tmp_path, monkeypatch):
    lib = SkillLibrary(tmp_path)
    lib.put(_skill("a"), "initial")
    lib.save()
    lib.put(_skill("b", seed=3), "added")
    import peghole_learner.library as mod

    real = mod._atomic_write_text

    def crash_on_index(path, text):
        if path.name == "library.json":
            raise KeyboardInterrupt("simulated crash")
        real(path, text)

    monkeypatch.setattr(mod, "_atomic_write_text", crash_on_index)
    with pytest.raises(KeyboardInterrupt):
        lib.save()
    back = SkillLibrary.load(tmp_path)
    assert set(back.skills) == {"a"} and back.version == 1


def test_missing_and_corrupt_libraries_are_named(tmp_path):
    with pytest.raises(LibraryError, match="not found"):
        SkillLibrary.load(tmp_path / "nope")
    lib = SkillLibrary(tmp_path)
    lib.put(_skill("a", hmm=False), "initial")
    lib.save()
    (tmp_path / "skills" / "a" / "dmp.json").write_text("{ not json")
    with pytest.raises(LibraryError, match="dmp.json"):
        SkillLibrary.load(tmp_path)
    (tmp_path / "library.json").write_text("garbage")
    with pytest.raises(LibraryError, match="corrupt JSON.*library.json"):
        SkillLibrary.load(tmp_path)


def test_inconsistent_skill_is_refused(tmp_path):
    lib = SkillLibrary(tmp_path)
    lib.put(_skill("a", hmm=False), "initial")
    lib.save()
    doc = json.loads((tmp_path / "skills" / "a" / "skill.json").read_text())
    doc["target"] = [0.0, 0.0]  # hole search needs 3
    (tmp_path / "skills" / "a" / "skill.json").write_text(json.dumps(doc))
    with pytest.raises(LibraryError, match="target"):
        SkillLibrary.load(tmp_path)


@pytest.mark.parametrize("kwargs,msg", [
    ({"skill_type": "wiggle"}, "type"), ({"length": 1}, "length"), ({"skill_id": "a/b"}, "invalid skill id"),
])
def test_impossible_skill_parameters_raise(kwargs, msg):
    s = _skill("ok", hmm=False)
    base = dict(skill_id="ok", skill_type="hole_search", dmp=s.dmp, target=s.target, length=s.length)
    base.update(kwargs)
    with pytest.raises(ValueError, match=msg):
        MotorSkill(**base)
