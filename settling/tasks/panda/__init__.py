"""The Panda on the MotionBenchMaker problems (the paper's decisive learned follow-up on a real robot).

- ``problems.py``: the problems (fetched, checked, parsed and split 50/50 per family);
- ``judge.py``: the validity judge (PyBullet on the robot's real meshes, the URDF's joint limits);
- ``kinematics.py``: the differentiable geometry (forward kinematics of the sphere model, signed distances);
- ``energy.py``: the batched context, the state (the path's deviation from the straight line), the analytic energy;
- ``planner.py``: OMPL's RRT-Connect (the demonstrations and the reference row);
- ``data.py``: the perturbed training problems and their demonstrations;
- ``critic.py``: the learned energy, compositional over the scene's primitives;
- ``retrieval.py``: the nearest training demonstrations as a sampler of starts;
- ``task.py``: ``PandaTask``, the plug-in the harness runs; ``plots.py``: its figures and renders;
- ``report.py``: its tables; ``aggregate.py``: runs over training seeds pooled, McNemar per seed;
- ``experiment.py``: ``experiment=panda``; ``rows.py``: its rows; ``analyses.py``: the analyses that compose it
  (``experiment=panda_data``, ``panda_refine``, ``panda_select``, ``panda_energy_trials``, ``panda_energy_bench``);
- ``modes.py``: Theorem 1 on the robot (where two valid plans have an invalid mean), ``experiment=panda_modes``.
"""
