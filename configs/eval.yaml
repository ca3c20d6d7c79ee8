# Evaluation entry point: python eval/evaluate.py experiment=<name> [overrides]
# Every key is checked against settling.config.EvalSchema: a typo is an error.
defaults:
  - eval_schema
  - _self_
  - experiment: paper

hydra:
  run:
    dir: runs/${name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/multirun/${name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
