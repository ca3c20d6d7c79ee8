# @package _global_
# Benchmark: python eval/bench.py  (== eval/evaluate.py experiment=bench)
# Sized for about 1-3 minutes on a loaded 2-core machine (the output states its wall time and load).
# Schema: settling.tasks.geometric.bench.BenchExperimentConfig.
defaults:
  - /schema@_global_: bench
  - /task@task: geometric
  - /operator@operator: paper
  - _self_

name: bench
_target_: settling.tasks.geometric.bench.Bench
threads: 1            # one torch thread: on a shared 2-core machine two threads oversubscribe the cores
bench:
  batch_sizes: [100, 1000, 10000]   # add 100000 for the large-batch point (about 1 min more here)
  steps: 120
  repeats: 3                        # timed passes per point, after one warm-up: best and median
  loop_contexts: 10                 # Python-loop reference: contexts per point, extrapolated to contexts.n
