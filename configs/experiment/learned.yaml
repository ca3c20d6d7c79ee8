# @package _global_
# The learned test: python eval/evaluate.py experiment=learned proposal_ckpt=PATH critic_ckpt=PATH
name: learned
runner:
  _target_: settling.experiments.learned.run
  _partial_: true
proposal_ckpt: null
critic_ckpt: null
