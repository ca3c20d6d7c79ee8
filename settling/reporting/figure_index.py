"""Which of the paper's figures each saved figure is, what it shows and what to look for in it: the index
every run appends to its ``table.md`` (and docs/figures.md describes)."""
from __future__ import annotations

# Figure numbers count the figure environments of the paper (Settling: inference by equilibrium
# relaxation against conditional mean collapse) in order. name: (paper figure or None, shows, look for).
FIGURE_INDEX: dict[str, tuple[str | None, str, str]] = {
    # experiment=paper (Evidence I, IV)
    "environment": ("Figure 4 (geometric environment)",
                    "the nominal context with its two designated collision-free modes",
                    "both modes clear the dotted validity ring; the start (circle) and goal (star) are shared"),
    "mean_collapse": ("Figure 2 (conditional mean collapse)",
                      "the two valid modes and their pointwise mean",
                      "the mean runs straight through both obstacles; crosses mark its invalid waypoints"),
    "operators": ("Figure 6 (four-operator comparison)",
                  "mean aggregate, stochastic denoising, direct descent and Settling on one context",
                  "only denoising and Settling clear the obstacles; Settling's path is the smooth one"),
    "dynamics": ("Figure 7 (settling dynamics)",
                 "snapshots of one settling run (lr 0.006, sigma 0.025)",
                 "the path leaves the invalid mean and commits to one side of each obstacle"),
    "robustness": ("Figure 5 (robustness sweeps)",
                   "success and clearance against obstacle jitter and tie-break sigma, 100 seeds per point",
                   "success stays high over jitter; it drops for sigma >= 0.4, where the clearance 5th "
                   "percentile reaches the 0.02 validity limit"),
    "energy_convergence": ("Figure 12 (numerical convergence diagnostic)",
                           "each iterative method's own energy over its steps, nominal context",
                           "Settling's energy falls and flattens; a diagnostic, not a proof of Lemma 1"),
    "ambiguity": ("Figure 13 (controlled ambiguity sweep)",
                  "collision outcome and the released binary commitment indicator against the offset alpha",
                  "the mean collides at every alpha; the indicator flips back and forth across alpha "
                  "(one shared rng): it is not a probability"),
    "commitment_probability": (None,
                               "the ambiguity sweep as probabilities over seeds, with Wilson 95% intervals "
                               "(our addition to Figure 13)",
                               "P(valid) stays near 1 while P(upper branch) moves with alpha"),
    "landscape": ("Figure 14 (reduced consistency landscape)",
                  "the energy of a single point in the plane (intuition only)",
                  "the barrier is zero outside the dashed 0.30 rings; the goal well pulls to the right"),
    "settling_animation": ("the supplementary settling_animation.gif",
                           "the dynamics run frame by frame", "the departure from the mean and the commitment"),
    # experiment=learned (paper sections 6 and 8)
    "grid_trajectories": (None,
                          "the {mean, MLP} proposal x {none, analytic, critic} energy grid on a few contexts",
                          "the proposal alone collides (as Theorem 1 says); settled paths go around; x marks a failure"),
    "sampler_trajectories": (None,
                             "the learned samplers (e.g. MDN, DDPM, IBC) on the same contexts as the grid",
                             "which samplers pick one side of each obstacle and which average across; x marks a failure"),
    "landscapes": (None,
                   "the analytic barrier and the learned critic on a 2-D slice of the state space",
                   "both should have four low basins (above/below each obstacle) and a high centre"),
    "alignment_histograms": (None,
                             "the gradient alignment delta of Lemma 2, split by whether the barrier is active",
                             "delta_cal < 1 almost only where the barrier is active; below the diagonal the step bound holds"),
    # experiment=sensor_fusion (Illustration III)
    "sensor_fusion": ("Figure 11 (sensor-fusion demonstration)",
                      "the two-sensor evidence energy, one settling trajectory, and the bifurcation diagram",
                      "the mean sits on a maximum once |z1 - z2| > 2 sigma; settled points follow the brentq branch"),
    # experiment=semantic (Illustration II)
    "semantic_pitchfork_reference": ("Figure 8 (analytical nonlinear-transition reference)",
                                     "the static margin against the square-root reference branch (illustration)",
                                     "the branch opens at lambda_c; not fitted to data"),
    "semantic_two_stage": ("Figure 9 (two-stage semantic illustration)",
                           "candidate weights over the calibration and the commitment stage (illustration)",
                           "weights stay mixed in stage 1 and one candidate takes over in stage 2"),
    "semantic_risk_commitment": ("Figure 10 (risk-commitment illustration)",
                                 "decisiveness against wrong commitments over alpha (illustration)",
                                 "settling reaches operating points the static aggregate cannot"),
    "semantic_embedding": (None,
                           "accuracy, top-2 margin and per-item branches with a real sentence encoder (measured)",
                           "where the settled margin switches sign, and the bootstrap interval of the median switch"),
    # experiment=slalom (section 8, many modes)
    "validity_vs_k": (None, "validity of every method against the number of obstacles K, Wilson 95% bars; "
                            "the training K's shaded",
                      "which methods keep validity beyond the K's they were trained on"),
    "validity_vs_compute": (None, "validity against network evaluations per context at K = sensitivity_k; the "
                                  "compute sweep (steps, starts, denoising steps) as curves",
                            "where each curve flattens, and which lies above which at equal compute"),
    "validity_vs_steps": (None, "validity against the number of settling steps at K = sensitivity_k, and each "
                                "method run to convergence by its stopping rule (star)",
                          "whether validity holds or falls as the path settles further: the critic's equilibria"),
    "failure_split": (None, "per K, each multi-start row's failures as a stacked bar: no start valid before settling "
                            "or after; some start valid before, none after (settling broke it); some start valid "
                            "after settling, another picked (selection)",
                      "which part of the pipeline the failures come from, and how that changes with K"),
    "examples": (None, "each method's path on a few evaluation contexts of the largest K (solid: valid, dashed: invalid)",
                 "where the mean-seeking proposal cuts through obstacles and the settled paths do not"),
    # experiment=panda
    "success_per_family": (None, "strict success on the 350 test problems, per MotionBenchMaker family and overall, "
                                 "every method and the planner",
                           "which families the learned rows solve and where only the planner does"),
    "success_vs_compute": (None, "strict success against network + gradient evaluations per problem, per family, "
                                 "on the sweep's test problems (steps, starts, denoising steps)",
                           "whether more starts or steps buy success, family by family"),
    # experiment=panda_modes (Theorem 1 on the robot)
    "modes_per_family": (None, "per family: the test problems where two valid demonstrator plans have an "
                               "invalid mean (split), and the method's success overall, there and elsewhere",
                         "how often the valid paths are not a convex set, and whether the method fails where they split"),
    # experiment=bench
    "bench": (None, "settle() throughput and peak memory against the batch size",
              "throughput against the dotted 1e6 context-steps/s target, and settle()'s own working memory"),
}
