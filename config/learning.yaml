# Self-learning settings: rewards (paper eq. 7-9), PoWER, iPoWER/gPoWER (Algorithms 1-3).
# Read by peghole_learner.self_learning.load_learning_config / LearnerConfig.from_yaml and
# peghole_learner.rewards.{HoleSearchReward,InsertionReward}.from_config.
# Note for editors: PyYAML reads 1e-3 as a string; write floats with a dot (1.0e-3).
#
# The paper gives the form of the rewards but not alpha, beta, gamma. The values below put each
# term's contribution to the exponent at O(0.1-1) for typical sim magnitudes (forces ~10 N,
# moments ~1 N m, tilts ~0.05 rad, insertion depth ~0.02 m); tune them on the sim from the
# recorded demonstrations. The paper gives the largest weight to the force/moment terms for hole
# search and to the z term for insertion. A weight may be a scalar or one value per axis x, y, z.
# The references F^g, M^g, R^s, P^g (the paper: all 0) are passed in by the caller from the
# demonstrations / the measured start, not set here.

rewards:
  hole_search:                  # eq. 8: r = exp(-alpha.|F^g-F| - beta.|M^g-M| - gamma.1/(|R^s-R|+delta))
    alpha: 0.05                 # 1/N, on each |F^g_a - F_a(t)|
    beta: 0.5                   # 1/(N m), on each |M^g_a - M_a(t)|
    gamma: 0.002                # rad, on each bounded 1/(|R^s_a - R_a(t)| + rotation_floor)
    rotation_floor: 0.01        # delta (rad): bounds each inverse term by 1/delta = 100. 1/|R^s - R|
                                # is infinite at the start (R(0) = R^s) and on an axis that does not
                                # move; ~0.6 deg, above the rotation noise of the sim
    max_exponent: 50.0          # rewards are clipped to >= exp(-50) ~ 2e-22: strictly positive
  peg_insertion:                # eq. 9: r = exp(-alpha.|F^g-F| - beta.|M^g-M| - gamma |P^g - P_z|)
    alpha: [0.05, 0.05, 0.0]    # 1/N; eq. 9 prints F_{x,y}: the commanded push F_z is not penalised
    beta: 0.5                   # 1/(N m)
    gamma: 20.0                 # 1/m, on |P^g - P_z(t)| (0.02 m from the bottom -> 0.4)
    max_exponent: 50.0

power:                          # Kober and Peters' PoWER (peghole_learner.power)
  n_best: 10                    # importance sampling: the 10 best rollouts of all so far (paper)
  n_best_variance: 10           # rollouts in the variance update (Kober's code: 100, slower decay)
  exploration: per_rollout      # per_rollout: one eps per rollout (Kober's original); per_step: eps_t
                                # each step (paper Alg. 2), learns markedly slower on DMPs (see power.py)
  update: full                  # full: [sum W Q]^-1 sum W eps Q; diagonal: Kober's Matlab diag(W)
  q_normalisation: hold         # "hold": iPoWER pads each rollout with its last reward to the initial
                                # length T_0 (the robot holds the target), so reaching it sooner pays;
                                # "mean": Q_t / (n - 1), the mean reward per executed step, which is
                                # indifferent to speed (reproduce table2, hole search, 60 iterations:
                                # hold, seed 0: J 0.29 -> 0.46, T 80 -> 38; mean, seeds 3 and 4:
                                # J 0.42 -> 0.41 and 0.43 -> 0.42, T 85 -> 46 and 80 -> 33)
  adapt_variance: true          # sigma^2 = sum eps^2 Q / sum Q over the best rollouts ...
  variance_min_rollouts: 1      # ... adapted only from a pool of at least this many rollouts (1: Kober's
                                # code). gPoWER's pool stays at 1-6 (Algorithm 3 keeps only rollouts that
                                # beat the best so far), and sigma then fell to 0.32-0.47 sigma0 by
                                # iteration 10 in the gPoWER runs of `reproduce all`; 10 (never, for
                                # gPoWER) measured no better there: 13 vs 12 of 40 trials (see power.py)
  variance_clamp: [0.1, 10.0]   # ... clamped to [0.1, 10] sigma0^2
  rcond: 1.0e-10                # full update: singular values below rcond * max are cut (no change
                                # to weights whose bases were never active)

self_learning:                  # iPoWER / gPoWER (peghole_learner.self_learning)
  # The `reproduce table2` figures quoted below verify every hole-search rollout by the partner
  # insertion (`--verification insertion`; the default, `staged`, which skips the insertion after a
  # search that left the peg on the plate, gave the same Table 2 on 5 seeds). With `--verification corner` (the search's
  # own corner in the hole, ~3x faster search runs) the stop ratchet runs on (2 seeds x 60
  # iterations: T 62 -> 12, 71 -> 10; J 0.609 -> 0.474, 0.434 -> 0.255): the insertion stops it at
  # ~25 by failing some short searches.
  rollouts_per_iteration: 10    # K exploration rollouts per iteration (+1 noise-free evaluation)
  max_iterations: 300           # the paper stops unconverged runs at 300 iterations
  sigma0: 0.05                  # initial exploration std ...
  sigma0_scale: weights_rms     # ... times the RMS of each DMP dimension's initial weights
                                # ("absolute": sigma0 in weight units)
  # Converged ("Theta_{k+1} ~ Theta_k") when, for `patience` consecutive iterations:
  #   ||Omega_{k+1} - Omega_k||_F / ||Omega_k||_F <= weight_tolerance,
  #   |T_{k+1} - T_k| <= length_tolerance, and (gPoWER) ||X^g_{k+1} - X^g_k||_inf <= target_tolerance.
  weight_tolerance: 1.0e-3
  length_tolerance: 0           # samples
  target_tolerance: 1.0e-3      # state units of the DMP (rad for hole search)
  patience: 5
  stop_tolerance: 1.0e-3        # iPoWER stop signal: |X^g - X| <= 0.001 (the paper's X^g +- 0.001)
  failure_policy: discard       # iPoWER: rollouts that miss the target are discarded (Alg. 2 line 9)
  min_length: 5                 # T never below 5 samples (0.1 s at 50 Hz)
  length_recovery: 4            # iPoWER: +4 samples (<= T_0) after an iteration whose rollouts all missed
                                # the target (the paper: T only shortens). Collected rollouts each stop a
                                # sample early, misses never push back: T ratchets down until most fail.
                                # reproduce table2, 60 iterations, hole search seed 0: without it T 61 -> 11,
                                # J 0.54 -> 0.11, 1/4 found; with 4: T 61 -> 16, J 0.54 -> 0.32, 3/4
  max_length_factor: 4.0        # gPoWER grows T by eps_T in [1, T/4]: cap at 4 T_0
  length_exploration: 0.0       # iPoWER: explore T_k +- this fraction (the T update may then lengthen, <= T_0);
                                # 0: Algorithm 2 as printed. An insertion reaches depth only at its horizon, so
                                # its stop signal never shortens it (`peghole reproduce landscape`)
  evaluate_every: 1             # the noise-free evaluation rollout every n iterations (and at k = 0)
  length_update: pool           # iPoWER T_{k+1}: "iteration" = this iteration's T~ (Algorithm 2 line 16
                                # as printed; with K = 1 the rollout's own stop step), "pool" = the
                                # return-weighted T~ of the best rollouts of all iterations (smoother),
                                # "guarded" = "iteration", but only the T~ of a rollout among those best
  hmm_rollouts: 0               # rollouts of the learned policy whose reactions retrain the HMM (0: K)
  min_successes_to_commit: 1    # Algorithm 1 adds/changes a skill only if this many rollouts of the run
                                # reached the target (0: always, as printed)
  target_hold: padded           # iPoWER, q_normalisation hold: a search stopped early is held to T_0 by
                                # padding with its last reward ("padded"), or by holding the target on
                                # the cell and rewarding what is measured ("measured", in process only).
                                # reproduce table2, 2 seeds x 60 iterations: padded T 62 -> 25 and 71 -> 25,
                                # measured T 62 -> 61 and 71 -> 70: held, the eq. 8 reward falls (0.71
                                # against 0.77 at arrival, d030), so stopping early no longer pays
