"""The Panda on the MotionBenchMaker problems (the paper's decisive learned follow-up; in progress).

So far: the problems (``problems.py``: fetched, checked, parsed and split), the validity judge
(``judge.py``: PyBullet on the robot's real meshes) and the differentiable geometry (``kinematics.py``:
forward kinematics of the sphere model, signed distances to the scene) and the analytic path energy
(``energy.py``). The task plug-in, its learned models and its methods follow.
"""
