# @package _global_
# Benchmark: python eval/bench.py  (== eval/evaluate.py experiment=bench)
name: bench
runner:
  _target_: settling.experiments.bench.run
  _partial_: true
bench:
  batch_sizes: [100, 1000, 10000, 100000]
  steps: 120
  repeats: 3
  loop_contexts: 100
