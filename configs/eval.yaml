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
    subdir: ${hydra.job.override_dirname}
  job:
    config:
      override_dirname:   # multirun job folders are named after their overrides, less the paths
        exclude_keys: [data.cache_dir, slalom.cache_dir, slalom.models_dir, proposal_ckpt, critic_ckpt, mdn_ckpt,
                       ddpm_ckpt, ibc_ckpt, hydra.run.dir, hydra.sweep.dir]
    chdir: false
