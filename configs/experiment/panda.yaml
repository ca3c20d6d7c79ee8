# @package _global_
# The decisive learned follow-up on a real robot: python eval/evaluate.py experiment=panda [key=value ...]
# The 7-DoF Franka Panda on the MotionBenchMaker problems: plans the training demonstrations, trains every model
# the methods of `run` need into <run>/models (or reuses models_dir), runs every method on the 350 test problems,
# each path judged by PyBullet on the robot's meshes, and the planner as the reference.
# Schema: settling.experiments.panda.PandaExperimentConfig (--help lists every key).
defaults:
  - /schema@_global_: panda
  - /task@task: panda
  - /operator@operator: panda
  - /model@models.mse_set.model: mlp_proposal
  - /model@models.mdn_set.model: mdn
  - /model@models.ddpm_set.model: ddpm
  - /model@models.flow_set.model: flow
  - /model@models.ibc_set.model: ibc
  - /model@models.prim_critic.model: panda_critic
  - /method/panda@methods.straight: straight
  - /method/panda@methods.settle_straight_analytic: settle_straight_analytic
  - /method@methods.mse_set: mse_set
  - /method@methods.mdn_set_best: mdn_set_best
  - /method@methods.mdn_set_sample: mdn_set_sample
  - /method@methods.ddpm_set: ddpm_set
  - /method@methods.flow_set: flow_set
  - /method@methods.ibc_set: ibc_set
  - /method/panda@methods.settle_mse_analytic: settle_mse_analytic
  - /method/panda@methods.settle_mse_critic: settle_mse_critic
  - /method/panda@methods.settle_mdn_critic_x16: settle_mdn_critic_x16
  - /method/panda@methods.ddpm_guided: ddpm_guided
  - _self_

name: panda
_target_: settling.experiments.panda.run
# Every method that draws several candidates draws `candidates` (16) and is reported twice by one rule (the
# experiment's selection phase): `success`, strict, picked by its learned score alone (Settling: its own energy; a
# sampler: best of 16 by the critic, beside its single draw); `success_verified`, the same 16 picked by the sphere
# model's verdict. It lists only the methods it runs; experiment=panda_full adds the rows left out for time
# (docs/panda.md).
run: [straight, mse_set, mdn_set_best, mdn_set_sample, ddpm_set, ddpm_guided, flow_set, ibc_set, settle_mse_critic,
      settle_mdn_critic_x16, settle_straight_analytic, settle_mse_analytic]
models:          # every model reads the scene through the set encoder over its primitives, beside start and goal
  mse_set: {model: {hidden: 256, depth: 3, encoder: set}, trainer: {steps: 1500}}   # trial 3 of 3 (docs/panda.md)
  mdn_set: {model: {components: 8, hidden: 256, depth: 3, encoder: set}, trainer: {steps: 1500}}   # trial 3 of 3 (docs/panda.md)
  ddpm_set: {model: {diffusion_steps: 100, hidden: 512, depth: 3, encoder: set}, trainer: {steps: 32000}}   # trial 2 of 3 (docs/panda.md)
  flow_set: {model: {hidden: 256, depth: 3, encoder: set}, trainer: {steps: 3000}}    # trial 3 of 3 (docs/panda.md)
  ibc_set: {model: {encoder: set}, trainer: {steps: 2000, batch_size: 128}}   # this code's recipe (slalom's ibc_set)
  prim_critic:
    trainer: {steps: 1500, batch_size: 64}
    mining: {method: settle_mse_critic, every: 500, contexts: 128, slot: random}
methods:         # the shared method files, on this task's models; trials: configs tried on the Panda
  mse_set: {trials: 3}                          # trial 3 in use
  mdn_set_best: {model: mdn_set, trials: 3}      # trial 3 in use
  mdn_set_sample: {model: mdn_set, trials: 3}    # trial 3 in use
  ddpm_set: {trials: 3}
  flow_set: {trials: 3}
  ibc_set: {trials: 1}
  ddpm_guided: {trials: 1}
  # single-start Settling draws once: its repeated draws differ only by the tie-break (the sigma sweep measures
  # that), and drawing them 4 times cost a third of the cold run; the multi-start rows' starts are their N
  settle_mse_critic: {draws: 1}
  settle_straight_analytic: {draws: 1}
  settle_mse_analytic: {draws: 1}
sweep_per_family: 2            # the sensitivity and compute sweeps on the first 2 test problems of each family
sigmas: [0.0, 0.05, 0.2]
compute_sweep: {sample_steps: [1, 5, 25, 100], starts: [1, 2, 4, 8], settle_fractions: [0.25, 0.5, 1.0], small: []}
