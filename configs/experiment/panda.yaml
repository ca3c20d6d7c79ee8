# @package _global_
# The decisive learned follow-up on a real robot: python eval/evaluate.py experiment=panda [key=value ...]
# The 7-DoF Franka Panda on the MotionBenchMaker problems: plans the training demonstrations, trains every model
# the methods of `run` need into <run>/models (or reuses models_dir), runs every method on the 350 test problems,
# each path judged by PyBullet on the robot's meshes, and the planner as the reference.
# Schema: settling.tasks.panda.experiment.PandaExperimentConfig (--help lists every key).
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
  - /method/panda@methods.predict-straight: predict-straight
  - /method/panda@methods.settle-straight-analytic-tol: settle-straight-analytic-tol
  - /method@methods.predict-mse: predict-mse
  - /method@methods.predict-mdn: predict-mdn
  - /method@methods.sample-mdn: sample-mdn
  - /method@methods.sample-ddpm: sample-ddpm
  - /method@methods.sample-flow: sample-flow
  - /method@methods.sample-ibc: sample-ibc
  - /method/panda@methods.settle-mse-analytic-tol: settle-mse-analytic-tol
  - /method/panda@methods.settle-mse-prim-tol: settle-mse-prim-tol
  - /method/panda@methods.settle-mdn8nearest8-prim-tol: settle-mdn8nearest8-prim-tol
  - /method/panda@methods.sample-ddpm-guided-analytic: sample-ddpm-guided-analytic
  - _self_

name: panda
_target_: settling.tasks.panda.experiment.Panda
# Every method that draws several candidates draws `candidates` (16) and is reported twice by one rule (the
# experiment's selection phase): `success`, strict, picked by learned scores alone, `select` (Settling: its own
# energy's; a sampler: best of 16 by the critic's, beside its single draw); `success_verified`, the same 16 ranked
# the same way among those the sphere model's verdict calls free. It lists only the methods it runs;
# experiment=panda_full adds the rows left out for time (docs/panda.md).
select: [max_term]   # the largest single term of the obstacle sum; chosen on validation, 107 against 97 of 140 (docs/panda.md)
score_ends: 16       # every pick reads the critic at 16 configurations in the end segments (4 inside); 116 against 107 of 140 on validation
run: [predict-straight, predict-mse, predict-mdn, sample-mdn, sample-ddpm, sample-ddpm-guided-analytic, sample-flow,
      sample-ibc, settle-mse-prim-tol, settle-mdn8nearest8-prim-tol, settle-straight-analytic-tol, settle-mse-analytic-tol]
models:          # every model reads the scene through the set encoder over its primitives, beside start and goal
  mse_set: {model: {hidden: 256, depth: 3, encoder: set}, trainer: {steps: 1500}}   # trial 3 of 3 (docs/panda.md)
  mdn_set: {model: {components: 8, hidden: 256, depth: 3, encoder: set}, trainer: {steps: 1500}}   # trial 3 of 5 (docs/panda.md)
  ddpm_set: {model: {diffusion_steps: 100, hidden: 512, depth: 3, encoder: set}, trainer: {steps: 32000}}   # trial 2 of 5 (docs/panda.md)
  flow_set: {model: {hidden: 256, depth: 3, encoder: set}, trainer: {steps: 32000}}   # trial 5 of 5 (docs/panda.md)
  ibc_set:       # trial 3 of 5, the released DFO recipe: 256 uniform counter-examples (docs/panda.md)
    model: {encoder: set, negatives: 256, langevin_fraction: 0.0, box_pad: 0.05}
    trainer: {steps: 2000, batch_size: 128}
  prim_critic:
    trainer: {steps: 1500, batch_size: 64}
    mining: {method: settle-mse-prim-tol, every: 500, contexts: 128, slot: random}
methods:         # the shared method files, on this task's models; trials: configs tried on the Panda
  predict-mse: {trials: 3}                          # trial 3 in use
  predict-mdn: {model: mdn_set, trials: 5}      # trial 3 in use
  sample-mdn: {model: mdn_set, trials: 5}    # trial 3 in use
  sample-ddpm: {trials: 5}
  sample-flow: {trials: 5}
  sample-ibc: {trials: 5, label: "IBC (set), released DFO recipe", inference: dfo, samples: 16384, dfo_iters: 3}   # trial 3 in use
  sample-ddpm-guided-analytic: {trials: 1}
  # single-start Settling draws once: its repeated draws differ only by the tie-break (the sigma sweep measures
  # that), and drawing them 4 times cost a third of the cold run; the multi-start rows' starts are their N
  settle-mse-prim-tol: {draws: 1}
  settle-straight-analytic-tol: {draws: 1}
  settle-mse-analytic-tol: {draws: 1}
sweep_per_family: 2            # the sensitivity and compute sweeps on the first 2 test problems of each family
sigmas: [0.0, 0.05, 0.2]
compute_sweep: {sample_steps: [1, 5, 25, 100], starts: [1, 2, 4, 8], settle_fractions: [0.25, 0.5, 1.0], small: []}
