# @package _global_
# The learned test: python eval/evaluate.py experiment=learned proposal_ckpt=PATH critic_ckpt=PATH
#   [mdn_ckpt=PATH ddpm_ckpt=PATH ibc_ckpt=PATH]   (the mode-preserving samplers, when trained)
# The samplers are the same method files (configs/method/) that the slalom experiment runs.
defaults:
  - /method@learned.samplers.mdn_best: mdn_best
  - /method@learned.samplers.mdn_sample: mdn_sample
  - /method@learned.samplers.ddpm: ddpm
  - /method@learned.samplers.ibc: ibc
  - /method@learned.samplers.settle_mdn_critic: settle_mdn_critic

name: learned
runner:
  _target_: settling.experiments.learned.run
  _partial_: true
proposal_ckpt: null
critic_ckpt: null
learned:
  samplers:
    settle_mdn_critic:
      operator:
        lr: ${operator.lr}    # the paper task's critic settles at the operator's own step size
