r"""How a skill's return depends on its length T alone: the lever iPoWER's stop signal pulls.

iPoWER (Algorithm 2) can raise a skill's return two ways: a better path (the DMP weights) and a
shorter execution (T, through the stop signal). This measures the second on its own. The skill's
initial DMP, its weights unchanged, is time-scaled to each length T = round(f T_0) for the
fractions f of :data:`FRACTIONS`, run noise-free from a few random starts with iPoWER's stop
signal, and scored as the learner scores a rollout: the reward to go at the first sample of the
eq. 8 / eq. 9 rewards over the horizon T_0 (``q_normalisation`` of config/learning.yaml; with
``hold`` a rollout that stops early keeps its last reward to T_0). If the return at T_0 is
(within its spread) the largest, iPoWER cannot trade length for return, and a Table 2 whose
return rises while its steps fall needs the path to improve the rewards themselves.

Also reported per length: the execution steps (50 Hz rows), whether the skill reached its goal
(the search verified, the insertion at depth), the reward of the last sample, and for the hole
search the largest lag of the measured tilt behind the commanded one (rad): the compliant peg
in contact follows a fast tilt late, which is what lowers a short search's last reward.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from peghole_learner.power import reward_to_go
from peghole_learner.self_learning import RolloutRequest

__all__ = ["FRACTIONS", "length_requests", "landscape_rows", "summarise", "plot"]

#: Fractions of the initial length T_0 that are measured.
FRACTIONS = (1.0, 2.0 / 3.0, 0.5, 1.0 / 3.0, 0.2)


def length_requests(skill, seeds: Sequence[int], *, fractions: Sequence[float] = FRACTIONS, min_length: int = 5,
                    stop_tolerance: float = 1e-3, hold_until: bool = False) -> list[tuple[float, int, RolloutRequest]]:
    """(f, T, request) for every length and start: the skill's own weights and target, noise-free.

    Parameters
    ----------
    skill : SkillEntry-like
        With ``dmp.weights_``, ``target`` and ``length`` (T_0).
    seeds : sequence of int
        Start seeds (one rollout per seed and length).
    fractions : sequence of float
        Each in (0, 1]: T = max(``min_length``, round(f T_0)); repeated lengths are measured once.
    hold_until : bool
        iPoWER's measured hold (``target_hold: measured``): a search stopped early holds its target
        to T_0 samples.
    """
    if not seeds:
        raise ValueError("seeds must not be empty")
    bad = [f for f in fractions if not (0.0 < float(f) <= 1.0)]
    if bad or not fractions:
        raise ValueError(f"fractions must be non-empty and in (0, 1], got {list(fractions)}")
    T0 = int(skill.length)
    lengths: dict[int, float] = {}  # T -> the largest fraction that gives it
    for f in sorted((float(f) for f in fractions), reverse=True):
        lengths.setdefault(max(int(min_length), int(round(f * T0))), f)
    return [(f, T, RolloutRequest(weights=np.asarray(skill.dmp.weights_), exploration=None, length=T,
                                  target=np.asarray(skill.target), seed=int(s), stop_at_target=True,
                                  stop_tolerance=float(stop_tolerance), iteration=0, index=0,
                                  hold_until=T0 if hold_until else 0))
            for T, f in lengths.items() for s in seeds]


def landscape_rows(skill, requests: list[tuple[float, int, RolloutRequest]], outcomes: list,
                   normalisation: str) -> list[dict]:
    """One row per length: the return (mean, sd, per start) and the diagnostics above.

    ``outcomes`` are the :class:`~peghole_learner.self_learning.RolloutOutcome` of ``requests``
    in order; the return of each is ``reward_to_go(rewards, normalisation, max(T_0, n))[0]``, as
    :class:`~peghole_learner.self_learning.IPoWER` computes it.
    """
    if len(outcomes) != len(requests):
        raise ValueError(f"{len(outcomes)} outcomes for {len(requests)} requests")
    T0 = int(skill.length)
    by_length: dict[tuple[float, int], list] = {}
    for (f, T, _request), outcome in zip(requests, outcomes):
        by_length.setdefault((f, T), []).append(outcome)
    rows = []
    for (f, T), group in by_length.items():
        returns = [float(reward_to_go(o.rewards, normalisation, max(T0, o.n_steps))[0]) if o.n_steps >= 2 else 0.0
                   for o in group]
        lags = [o.info.get("max_setpoint_lag") for o in group if o.info.get("max_setpoint_lag") is not None]
        rows.append({
            "skill_id": skill.skill_id, "skill_type": skill.skill_type, "T0": T0, "T": int(T),
            "fraction": round(f, 3), "T_over_T0": round(T / T0, 3), "starts": len(group),
            "return_mean": round(float(np.mean(returns)), 4), "return_sd": round(float(np.std(returns)), 4),
            "returns": [round(r, 4) for r in returns],
            "last_reward_mean": round(float(np.mean([o.rewards[-1] for o in group])), 4),
            "steps_mean": round(float(np.mean([o.info.get("steps", 0) for o in group])), 1),
            "dmp_samples_mean": round(float(np.mean([o.n_steps for o in group])), 1),
            "reached": int(sum(bool(o.reached_target) for o in group)),
            "max_setpoint_lag_rad": round(float(max(lags)), 4) if lags else None,
        })
    return rows


def summarise(rows: list[dict]) -> dict:
    """Per skill type: the mean return over skills at each fraction, and the best gain from length alone.

    ``best_gain`` = max over fractions of (mean return at f) - (mean return at f = 1), with the
    fraction where it is reached: <= 0 means that shortening alone never paid. ``steps_by_fraction``:
    the mean execution steps likewise (the paper's "execution time steps").
    """
    out: dict[str, dict] = {}
    for skill_type in sorted({r["skill_type"] for r in rows}):
        mine = [r for r in rows if r["skill_type"] == skill_type]
        fractions = sorted({r["fraction"] for r in mine}, reverse=True)
        mean_at: dict[float, float] = {}
        steps_at: dict[float, float] = {}
        for f in fractions:
            mean_at[f] = float(np.mean([r["return_mean"] for r in mine if r["fraction"] == f]))
            steps_at[f] = float(np.mean([r["steps_mean"] for r in mine if r["fraction"] == f]))
        full = mean_at.get(1.0, mean_at[fractions[0]])
        best_f = max(fractions, key=lambda f: mean_at[f])
        out[skill_type] = {
            "return_by_fraction": {f"{f:.3f}": round(v, 4) for f, v in mean_at.items()},
            "steps_by_fraction": {f"{f:.3f}": round(v, 1) for f, v in steps_at.items()},
            "return_at_T0": round(full, 4),
            "best_fraction": best_f,
            "best_gain": round(mean_at[best_f] - full, 4),
            "skills": sorted({r["skill_id"] for r in mine}),
        }
    return out


def plot(rows: list[dict], path, plt) -> None:
    """Return against T / T_0, one line per skill, one panel per skill type (PNG at ``path``; ``plt``: pyplot)."""
    types = sorted({r["skill_type"] for r in rows})
    fig, axes = plt.subplots(1, len(types), figsize=(5 * len(types), 3.6), squeeze=False)
    for ax, skill_type in zip(axes[0], types):
        for skill_id in sorted({r["skill_id"] for r in rows if r["skill_type"] == skill_type}):
            mine = sorted((r for r in rows if r["skill_id"] == skill_id), key=lambda r: r["fraction"])
            ax.errorbar([r["T_over_T0"] for r in mine], [r["return_mean"] for r in mine],
                        yerr=[r["return_sd"] for r in mine], marker="o", capsize=3, label=skill_id)
        ax.set_title(f"{skill_type.replace('_', ' ')}: initial policy, only T changed", fontsize=9)
        ax.set_xlabel("T / T_0")
        ax.set_ylabel("return (the learner's, horizon T_0)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
