"""The Panda on the MotionBenchMaker problems (the paper's decisive learned follow-up; in progress).

So far: the problems (``problems.py``: fetched, checked, parsed and split) and the validity judge
(``judge.py``: PyBullet on the robot's real meshes). The task, its energies and its methods follow.
"""
