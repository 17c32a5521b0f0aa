"""Synthetic reaction wrenches that mimic the peg-in-hole skills (until simulator data exists).

Each skill is a sequence of phases; each phase holds a mean wrench ``{fx, fy, fz, mx, my, mz}``
with smooth ramps between phases. The four directions (30, 120, 210, 300 deg) rotate the
lateral force; moments follow from a lever arm (m = r x f), so force and moment channels are
correlated as on the real sensor. Per-demonstration variability: phase durations, a small
amplitude gain, a small bias; sensor noise 0.15 N / 0.005 N m at 50 Hz.

Every draw comes from the ``numpy.random.Generator`` passed in.
"""
from __future__ import annotations

import numpy as np

DIRECTIONS_DEG = (30.0, 120.0, 210.0, 300.0)
RATE_HZ = 50.0
# Lever arm from the sensor to the contact point (m), sensor frame: peg tip below the sensor.
_LEVER = np.array([0.0, 0.0, -0.12])

# Phase templates: (lateral force magnitude N, vertical force N, duration s)
_SKILL_PHASES = {
    "search": [(0.5, -4.0, 0.6), (2.5, -5.0, 0.8), (3.5, -3.0, 0.7), (1.5, -6.0, 0.6)],
    "insert": [(1.0, -8.0, 0.6), (3.0, -6.0, 0.7), (2.0, -10.0, 0.8)],
}


def phase_means(kind: str, direction_deg: float, lateral_gain: float = 1.0, twist: float = 0.0) -> np.ndarray:
    """Mean wrench per phase, shape (n_phases, 6)."""
    theta = np.deg2rad(direction_deg)
    rows = []
    for i, (lateral, vertical, _) in enumerate(_SKILL_PHASES[kind]):
        # The lateral direction turns a little from phase to phase (tilting the peg).
        ang = theta + 0.15 * i
        f = np.array([lateral_gain * lateral * np.cos(ang), lateral_gain * lateral * np.sin(ang), vertical])
        m = np.cross(_LEVER, f)
        m[2] = twist + 0.02 * i
        rows.append(np.concatenate([f, m]))
    return np.array(rows)


def skill_demo(
    kind: str,
    direction_deg: float,
    rng: np.random.Generator,
    force_noise: float = 0.15,
    moment_noise: float = 0.005,
    lateral_gain: float = 1.0,
    twist: float = 0.0,
) -> np.ndarray:
    """One demonstration, shape (n_samples, 6) at 50 Hz."""
    means = phase_means(kind, direction_deg, lateral_gain * rng.uniform(0.9, 1.1), twist)
    durations = [d for (_, _, d) in _SKILL_PHASES[kind]]
    pieces = []
    prev = None
    for mean, dur in zip(means, durations):
        n = max(5, int(round(dur * RATE_HZ * rng.uniform(0.8, 1.25))))
        block = np.repeat(mean[None], n, axis=0)
        if prev is not None:
            # 5-sample ramp from the previous phase: contact transitions are not steps.
            ramp = np.linspace(0.0, 1.0, 6)[1:, None]
            k = min(5, n)
            block[:k] = prev + (mean - prev) * ramp[:k]
        pieces.append(block)
        prev = mean
    signal = np.concatenate(pieces)
    bias = np.concatenate([rng.normal(0, 0.1, 3), rng.normal(0, 0.003, 3)])
    noise = np.concatenate([rng.normal(0, force_noise, (len(signal), 3)),
                            rng.normal(0, moment_noise, (len(signal), 3))], axis=1)
    return signal + bias + noise


def skill_names() -> list[tuple[str, str, float]]:
    """The 8 skills: (skill_id, kind, direction_deg)."""
    return [(f"{kind}_{int(d)}", kind, d) for kind in ("search", "insert") for d in DIRECTIONS_DEG]


def library_demos(n_demos: int, rng: np.random.Generator) -> dict[str, list[np.ndarray]]:
    """Demonstrations of the 8 skills, ``{skill_id: [ (n_i, 6), ... ]}``."""
    return {sid: [skill_demo(kind, d, rng) for _ in range(n_demos)] for sid, kind, d in skill_names()}


def unfamiliar_demo(rng: np.random.Generator) -> np.ndarray:
    """A reaction no skill models (another peg shape): off-grid direction, bigger lateral load, twist."""
    kind = str(rng.choice(["search", "insert"]))
    direction = float(rng.choice([75.0, 165.0, 255.0, 345.0]))
    return skill_demo(kind, direction, rng, lateral_gain=1.8, twist=0.15)


def random_skill_hmm(
    rng: np.random.Generator,
    skill_id: str,
    n_states: int = 4,
    n_mix: int = 2,
    n_features: int = 6,
    covariance_type: str = "full",
    topology: str = "left-right",
    transition_floor: float = 1e-6,
):
    """A valid, untrained :class:`~.hmm_model.SkillHMM` with random parameters (for tests).

    Means spread over a few standard deviations, covariances random SPD, a random scaler.
    """
    from .hmm_model import SkillHMM, start_mask, transition_mask

    mask = transition_mask(n_states, topology)
    transmat = rng.uniform(0.05, 1.0, (n_states, n_states)) * mask
    transmat[np.arange(n_states), np.arange(n_states)] += 3.0 * mask[0, 0]  # long stays
    transmat /= transmat.sum(axis=1, keepdims=True)
    transmat = transmat * (1.0 - n_states * transition_floor) + transition_floor
    startprob = start_mask(n_states, topology) * rng.uniform(0.5, 1.0, n_states)
    startprob /= startprob.sum()
    weights = rng.dirichlet(np.full(n_mix, 2.0), size=n_states)
    means = rng.normal(0.0, 2.0, (n_states, n_mix, n_features))
    factors = rng.normal(0.0, 0.4, (n_states, n_mix, n_features, n_features))
    full = factors @ np.swapaxes(factors, -1, -2) + 0.2 * np.eye(n_features)
    covars = full if covariance_type == "full" else np.diagonal(full, axis1=2, axis2=3).copy()
    return SkillHMM(
        skill_id=skill_id, covariance_type=covariance_type, topology=topology,
        startprob_=startprob, transmat_=transmat, weights_=weights, means_=means, covars_=covars,
        scaler_mean_=rng.normal(0.0, 2.0, n_features), scaler_scale_=rng.uniform(0.01, 3.0, n_features),
    )


def sample_skill_hmm(model, n_samples: int, rng: np.random.Generator, start_state: int | None = None) -> np.ndarray:
    """Draw one raw-unit sequence (n_samples, n_features) from a SkillHMM."""
    state = int(rng.choice(model.n_states, p=model.startprob_)) if start_state is None else start_state
    out = np.empty((n_samples, model.n_features))
    for t in range(n_samples):
        mix = int(rng.choice(model.n_mix, p=model.weights_[state]))
        cov = model.covars_[state, mix]
        if model.covariance_type == "diag":
            cov = np.diag(cov)
        z = rng.multivariate_normal(model.means_[state, mix], cov)
        out[t] = model.scaler_mean_ + model.scaler_scale_ * z
        state = int(rng.choice(model.n_states, p=model.transmat_[state]))
    return out
