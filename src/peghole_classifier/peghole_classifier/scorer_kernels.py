"""Compiled inner loops of :class:`~peghole_classifier.online_scorer.OnlineScorer` (numba).

Why compiled: per sample the scorer does a few thousand flops (48 Gaussian mixtures in 6-D,
8 forward recursions over 50 window offsets), but written as numpy calls it spends ~30 calls
of ~1.5 us each on dispatch and temporaries: 60-80 us on a 2-core VM, over the 50 us budget
of a 500 Hz sensor. The same arithmetic in two compiled loops takes a few microseconds.
Signatures are explicit, so the kernels compile (or load from numba's on-disk cache) when
this module is imported, never during the first sample of a live stream.

The numerics are those the scorer's module docstring argues for: emissions relative to each
model's best component, clamped at ``e^LOG_B_FLOOR``; rows renormalised every ``period``
steps; the recycled row restarts as ``start * b`` (or scaled by its own largest term when the
start has near-zero entries). Nothing here allocates.
"""
from __future__ import annotations

import math

import numba
import numpy as np

LOG_B_FLOOR = -300.0

_f8_1d = numba.float64[::1]
_f8_2d = numba.float64[:, ::1]
_f8_3d = numba.float64[:, :, ::1]
_i8_1d = numba.int64[::1]


@numba.njit(numba.float64(_f8_1d, _f8_3d, _f8_2d, _f8_1d, _f8_2d, _f8_1d), cache=True, nogil=True)
def component_log_densities(x, whiten, centre, const, log_comp, shift):
    """Log density of every component and each model's best one; returns log sum of all densities.

    Parameters
    ----------
    x : (D,) the wrench.
    whiten : (C, D, D) ``L_c^-1 / sqrt(2)`` (lower triangular) of each component's covariance.
    centre : (C, D) ``L_c^-1 mu_c / sqrt(2)``.
    const : (C,) log weight - log normaliser; -inf for padding components.
    log_comp : (K, C / K) output, model-major (padded) layout.
    shift : (K,) output, each model's largest component log density.

    Returns
    -------
    float
        ``log sum_c exp(log_comp_c)`` over all components; NaN when some model's best
        component is not finite (a NaN or inf sample, or one so large no model gives it any
        density): then nothing may use the outputs.
    """
    n_comp, dim = centre.shape
    n_models, per_model = log_comp.shape
    top = -np.inf
    for k in range(n_models):
        best = -np.inf
        for p in range(per_model):
            c = k * per_model + p
            q = 0.0
            for i in range(dim):
                y = -centre[c, i]
                for j in range(i + 1):
                    y += whiten[c, i, j] * x[j]
                q += y * y
            value = const[c] - q
            log_comp[k, p] = value
            if value > best or math.isnan(value):
                best = value
        shift[k] = best
        if not math.isfinite(best):
            return math.nan      # a NaN sample, or one no model gives any density
        top = max(top, best)
    total = 0.0
    for k in range(n_models):
        for p in range(per_model):
            total += math.exp(log_comp[k, p] - top)
    return math.log(total) + top


@numba.njit(numba.float64(_f8_2d, numba.int64, numba.int64, numba.int64), cache=True, nogil=True)
def _state_log_emission(log_comp, k, state, n_mix):
    """Exact log b of one state of model k: log-sum-exp of its components (no clamp)."""
    peak = -np.inf
    for m in range(n_mix):
        peak = max(peak, log_comp[k, state * n_mix + m])
    if peak == -np.inf:
        return peak
    total = 0.0
    for m in range(n_mix):
        total += math.exp(log_comp[k, state * n_mix + m] - peak)
    return peak + math.log(total)


@numba.njit(numba.void(_f8_2d, _f8_1d, _i8_1d, numba.int64, _f8_3d, _f8_2d, _f8_2d, numba.boolean,
                       _f8_3d, _f8_3d, _f8_2d, _f8_1d, _f8_2d, numba.int64, numba.int64, numba.boolean, _f8_1d),
            cache=True, nogil=True)
def fast_forward_step(log_comp, shift, models, n_mix, transmat, start, log_start, start_safe,
                      alpha, alpha_next, row_scale, base, b, slot, oldest, renormalise, loglik):
    """One scaled forward step of every window offset of the fast models (in place).

    Parameters
    ----------
    log_comp, shift : from :func:`component_log_densities`.
    models : (Kf,) which models of ``log_comp`` form the fast group.
    n_mix : components per state in the padded layout.
    transmat : (Kf, N, N) transition matrices A[i, j] (padded with identity rows).
    start, log_start : (Kf, N) window start distribution and its log.
    start_safe : every real start entry >= 1e-30 (then the new row is ``start * b``).
    alpha, alpha_next : (Kf, N, W) scaled forward rows; the step writes ``alpha_next``.
    row_scale : (Kf, W) log scale of each row, minus the base when it started.
    base : (Kf,) accumulated emission shifts since the last renormalisation.
    b : (Kf, N) work array: emissions relative to each model's best component.
    slot, oldest : the ring slot that restarts and the one holding the full window.
    renormalise : scale every row to sum 1 after this step (folding the base into row_scale).
    loglik : (Kf,) output, log p(window | model).
    """
    n_fast, n_states, window = alpha.shape
    for r in range(n_fast):
        k = models[r]
        s = shift[k]
        for i in range(n_states):
            acc = 0.0
            for m in range(n_mix):
                acc += math.exp(max(log_comp[k, i * n_mix + m] - s, LOG_B_FLOOR))
            b[r, i] = acc
        for j in range(n_states):
            bj = b[r, j]
            for w in range(window):
                alpha_next[r, j, w] = 0.0
            for i in range(n_states):
                a = transmat[r, i, j] * bj
                if a == 0.0:
                    continue
                for w in range(window):
                    alpha_next[r, j, w] += a * alpha[r, i, w]
        if start_safe:
            for j in range(n_states):
                alpha_next[r, j, slot] = start[r, j] * b[r, j]
            row_scale[r, slot] = -base[r]
        else:
            # Scale the new row by its own largest term: a start with near-zero entries may
            # sit on states whose relative emission is below the clamp, so this uses the exact
            # log emissions (b is only a work array here).
            row_shift = -np.inf
            for j in range(n_states):
                b[r, j] = log_start[r, j] + _state_log_emission(log_comp, k, j, n_mix)
                row_shift = max(row_shift, b[r, j])
            for j in range(n_states):
                alpha_next[r, j, slot] = math.exp(b[r, j] - row_shift)
            row_scale[r, slot] = row_shift - s - base[r]
        base[r] += s
        if renormalise:
            for w in range(window):
                norm = 0.0
                for j in range(n_states):
                    norm += alpha_next[r, j, w]
                for j in range(n_states):
                    alpha_next[r, j, w] /= norm
                row_scale[r, w] += math.log(norm) + base[r]
            base[r] = 0.0
        total = 0.0
        for j in range(n_states):
            total += alpha_next[r, j, oldest]
        loglik[r] = math.log(total) + row_scale[r, oldest] + base[r]
