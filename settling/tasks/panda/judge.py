"""The validity judge of the Panda task: PyBullet's collision detection on the robot's real meshes (the
Franka Panda URDF that ``pybullet_data`` ships) against a scene's boxes and cylinders, plus the URDF's
joint limits. It is independent of every differentiable model the energies use.

A path (W, 7) is valid when every configuration on it, checked at ``resolution`` (the largest joint
step, rad) between consecutive waypoints, is within the joint limits and has no arm link penetrating a
scene primitive. The fingers are held open at the URDF's 0.04 m.

The goal's own contacts. Some goals are grasps whose fingers already touch the object (in the ``cage``
family). The rule: a (link, primitive) pair that is in contact at the goal configuration may touch along
the path as deeply as it does at the goal, plus ``goal_slack`` (m); any deeper contact, and every other
contact, is a collision. A goal is then never judged in collision with itself, and no path may use the
exemption to pass through the object.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Dict, Sequence, Tuple

import numpy as np

from settling.errors import ConfigError, require
from settling.tasks.panda.problems import ARM, Problem

FINGER_OPEN = 0.04
ARM_JOINTS = list(range(ARM))


def _pybullet():
    try:
        import pybullet
        import pybullet_data
    except ImportError:
        raise ConfigError("the Panda task needs pybullet: pip install -e '.[panda]'") from None
    return pybullet, pybullet_data


def robot_urdf() -> str:
    """The path of the Franka Panda URDF that ``pybullet_data`` ships: the robot the judge checks."""
    _, data = _pybullet()
    return os.path.join(data.getDataPath(), "franka_panda", "panda.urdf")


def joint_limits(urdf: str = None) -> tuple:
    """(lower, upper) (7,) of the arm's joints, read from the URDF's XML (the same numbers ``Judge`` reads through
    PyBullet, tested), without a physics world."""
    import xml.etree.ElementTree as ET
    joints = {j.get("name"): j for j in ET.parse(urdf or robot_urdf()).getroot().iter("joint")}
    lims = [joints[f"panda_joint{k}"].find("limit") for k in range(1, ARM + 1)]
    return (np.array([float(x.get("lower")) for x in lims]), np.array([float(x.get("upper")) for x in lims]))


def interpolate(waypoints: np.ndarray, resolution: float) -> np.ndarray:
    """(M, 7): the waypoints with configurations inserted so no joint moves more than ``resolution``
    between two consecutive ones (the waypoints themselves kept, in order)."""
    w = np.asarray(waypoints, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != ARM or len(w) < 1:
        raise ValueError(f"waypoints must be (W, {ARM}) with W >= 1, got shape {w.shape}")
    out = [w[:1]]
    for a, b in zip(w[:-1], w[1:]):
        n = max(1, int(np.ceil(np.abs(b - a).max() / resolution)))
        out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.concatenate(out)


@dataclass
class Verdict:
    valid: bool
    in_limits: bool
    colliding: np.ndarray            # (W,) bool: which of the path's own waypoints are in collision
    checked: int                     # configurations checked (waypoints and the ones between, up to the first collision)
    worst: float                     # deepest penetration beyond what is allowed among those checked (m; 0 when none)


class Judge:
    """One PyBullet world (``p.DIRECT``) with the Panda; ``set_scene`` loads a problem's primitives."""

    def __init__(self, resolution: float = 0.02, goal_slack: float = 1e-3):
        require(resolution > 0, "resolution", "> 0 (rad)", resolution)
        require(goal_slack >= 0, "goal_slack", ">= 0 (m)", goal_slack)
        self.p, data = _pybullet()
        self.resolution, self.goal_slack = float(resolution), float(goal_slack)
        self.cid = self.p.connect(self.p.DIRECT)
        self.robot = self.p.loadURDF(robot_urdf(), useFixedBase=True, physicsClientId=self.cid)
        info = [self.p.getJointInfo(self.robot, j, physicsClientId=self.cid) for j in range(ARM)]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        for j in (9, 10):
            self.p.resetJointState(self.robot, j, FINGER_OPEN, physicsClientId=self.cid)
        self.bodies: Dict[int, str] = {}
        self.allowed: Dict[Tuple[int, int], float] = {}
        self.problem = None

    def close(self):
        if self.p.isConnected(self.cid):
            self.p.disconnect(self.cid)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def set_scene(self, problem: Problem) -> None:
        p, cid = self.p, self.cid
        for body in self.bodies:
            p.removeBody(body, physicsClientId=cid)
        self.bodies = {}
        for prim in problem.obstacles:
            if prim.kind == "box":
                shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[d / 2 for d in prim.dims], physicsClientId=cid)
            else:
                height, radius = prim.dims
                shape = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=cid)
            body = p.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, basePosition=prim.position,
                                     baseOrientation=prim.orientation, physicsClientId=cid)
            self.bodies[body] = prim.name
        self.problem = problem
        self.allowed = {pair: depth + self.goal_slack for pair, depth in self.contacts(problem.goal).items()}

    def contacts(self, q: Sequence[float]) -> Dict[Tuple[int, int], float]:
        """{(robot link, scene body): penetration depth (m, > 0)} at the arm configuration ``q``."""
        p, cid = self.p, self.cid
        # one call for the 7 joints (the same state as 7 resetJointState calls, in a third of the time)
        p.resetJointStatesMultiDof(self.robot, ARM_JOINTS, [[float(q[j])] for j in range(ARM)], physicsClientId=cid)
        p.performCollisionDetection(physicsClientId=cid)
        out: Dict[Tuple[int, int], float] = {}
        for c in p.getContactPoints(bodyA=self.robot, physicsClientId=cid):
            if c[2] in self.bodies and c[8] < 0:
                key = (c[3], c[2])
                out[key] = max(out.get(key, 0.0), -c[8])
        return out

    def excess(self, q: Sequence[float]) -> float:
        """The deepest penetration at ``q`` beyond what the goal rule allows (0: no collision)."""
        worst = 0.0
        for pair, depth in self.contacts(q).items():
            worst = max(worst, depth - self.allowed.get(pair, 0.0))
        return worst

    def check(self, waypoints) -> Verdict:
        """The verdict on one path (W, 7) in the current scene: its waypoints first (collision intensity reads
        them), then, when they are all free and every configuration is within the limits, the configurations
        between them, up to the first collision."""
        if self.problem is None:
            raise RuntimeError("Judge.check before set_scene")
        w = np.asarray(waypoints, dtype=np.float64)
        qs = interpolate(w, self.resolution)
        in_limits = bool(np.all((qs >= self.lower - 1e-9) & (qs <= self.upper + 1e-9)))
        at_waypoints = np.array([self.excess(q) for q in w])
        colliding = at_waypoints > 0
        worst, checked = float(at_waypoints.max()), len(w)
        if in_limits and not colliding.any():
            for q in qs:
                checked += 1
                worst = max(worst, self.excess(q))
                if worst > 0:
                    break
        return Verdict(valid=in_limits and worst <= 0, in_limits=in_limits, colliding=colliding, checked=checked,
                       worst=worst)
