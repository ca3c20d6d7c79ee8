"""The validity judge of the Panda task: PyBullet's collision detection on the robot's real meshes (the
Franka Panda URDF that ``pybullet_data`` ships) against a scene's boxes and cylinders and against the arm
itself, plus the URDF's joint limits. It is independent of every differentiable model the energies use.

A path (W, 7) is valid when every configuration on it, checked at ``resolution`` (the largest joint
step, rad) between consecutive waypoints, is within the joint limits, has no arm link penetrating a
scene primitive, and no two links of the arm penetrating each other. The fingers are held open at the
URDF's 0.04 m.

Self-collision. Every pair of the arm's links is checked but those that MoveIt's Panda configuration
(``panda.srdf`` of ``moveit_resources``' ``panda_moveit_config``) disables: adjacent links, and pairs its
setup assistant found can never touch (``NEVER_COLLIDE``). PyBullet checks each link's convex hull, which
covers a little more than the mesh, so this check is if anything stricter than MoveIt's. No start or goal of
the 700 problems collides with itself (checked when the set was adopted).

The goal's own contacts. Some goals are grasps whose fingers already touch the object (73 of the ``cage``
family's 100, only with a finger). The rule: a (hand or finger link, primitive) pair that is in contact at
the goal configuration may touch on the path's last segment, into the goal, as deeply as it does at the goal
plus ``goal_slack`` (m); any deeper contact, any such contact before the last segment, and every other
contact, is a collision. A goal is then never judged in collision with itself, and no path may use the
exemption to pass through the object. (``goal_rule='path'`` is the rule before: any link, the whole path.)
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Dict, Sequence, Tuple

import numpy as np

from settling.errors import ConfigError, require
from settling.tasks.panda.problems import ARM, HAND_LINKS, Problem

FINGER_OPEN = 0.04
ARM_JOINTS = list(range(ARM))
GOAL_RULES = ("last_segment", "path")
# The link pairs MoveIt's Panda SRDF disables (reason Adjacent, Never or Default); every other pair is checked.
NEVER_COLLIDE = (
    ("panda_link0", "panda_link1"), ("panda_link0", "panda_link2"), ("panda_link0", "panda_link3"),
    ("panda_link0", "panda_link4"), ("panda_link1", "panda_link2"), ("panda_link1", "panda_link3"),
    ("panda_link1", "panda_link4"), ("panda_link2", "panda_link3"), ("panda_link2", "panda_link4"),
    ("panda_link2", "panda_link6"), ("panda_link3", "panda_link4"), ("panda_link3", "panda_link5"),
    ("panda_link3", "panda_link6"), ("panda_link3", "panda_link7"), ("panda_link4", "panda_link5"),
    ("panda_link4", "panda_link6"), ("panda_link4", "panda_link7"), ("panda_link5", "panda_link6"),
    ("panda_link6", "panda_link7"),
    ("panda_hand", "panda_leftfinger"), ("panda_hand", "panda_rightfinger"), ("panda_leftfinger", "panda_rightfinger"),
    ("panda_hand", "panda_link3"), ("panda_hand", "panda_link4"), ("panda_hand", "panda_link6"),
    ("panda_hand", "panda_link7"), ("panda_leftfinger", "panda_link3"), ("panda_leftfinger", "panda_link4"),
    ("panda_leftfinger", "panda_link6"), ("panda_leftfinger", "panda_link7"), ("panda_rightfinger", "panda_link3"),
    ("panda_rightfinger", "panda_link4"), ("panda_rightfinger", "panda_link6"), ("panda_rightfinger", "panda_link7"),
)


def pybullet_modules():
    try:
        import pybullet
        import pybullet_data
    except ImportError:
        raise ConfigError("the Panda task needs pybullet: pip install -e '.[panda]'") from None
    return pybullet, pybullet_data


def robot_urdf() -> str:
    """The path of the Franka Panda URDF that ``pybullet_data`` ships: the robot the judge checks."""
    _, data = pybullet_modules()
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
    self_collision: bool = False     # the deepest of those is between two links of the arm


class Judge:
    """One PyBullet world (``p.DIRECT``) with the Panda; ``set_scene`` loads a problem's primitives."""

    def __init__(self, resolution: float = 0.02, goal_slack: float = 1e-3, *, self_collision: bool = True,
                 goal_rule: str = "last_segment"):
        require(resolution > 0, "resolution", "> 0 (rad)", resolution)
        require(goal_slack >= 0, "goal_slack", ">= 0 (m)", goal_slack)
        require(goal_rule in GOAL_RULES, "goal_rule", f"one of {GOAL_RULES}", goal_rule)
        self.p, data = pybullet_modules()
        self.resolution, self.goal_slack = float(resolution), float(goal_slack)
        self.self_collision, self.goal_rule = bool(self_collision), goal_rule
        self.cid = self.p.connect(self.p.DIRECT)
        flags = self.p.URDF_USE_SELF_COLLISION if self.self_collision else 0
        self.robot = self.p.loadURDF(robot_urdf(), useFixedBase=True, flags=flags, physicsClientId=self.cid)
        info = [self.p.getJointInfo(self.robot, j, physicsClientId=self.cid) for j in range(ARM)]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        for j in (9, 10):
            self.p.resetJointState(self.robot, j, FINGER_OPEN, physicsClientId=self.cid)
        self.links = self._link_indices()
        self.hand = frozenset(self.links[n] for n in HAND_LINKS)
        if self.self_collision:
            for a, b in NEVER_COLLIDE:     # PyBullet then reports only the pairs MoveIt checks
                self.p.setCollisionFilterPair(self.robot, self.robot, self.links[a], self.links[b], 0,
                                              physicsClientId=self.cid)
        self.bodies: Dict[int, str] = {}
        self.allowed: Dict[Tuple[int, int], float] = {}
        self.problem = None

    def _link_indices(self) -> Dict[str, int]:
        """{link name: PyBullet link index} (the base, panda_link0, is -1)."""
        p, cid = self.p, self.cid
        out = {p.getBodyInfo(self.robot, physicsClientId=cid)[0].decode(): -1}
        for j in range(p.getNumJoints(self.robot, physicsClientId=cid)):
            out[p.getJointInfo(self.robot, j, physicsClientId=cid)[12].decode()] = j
        return out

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
        at_goal = self.contacts(problem.goal).items()
        self.allowed = {pair: depth + self.goal_slack for pair, depth in at_goal
                        if self.goal_rule == "path" or pair[0] in self.hand}

    def detect(self, q: Sequence[float]):
        """({(robot link, scene body): depth}, {(link, link): depth}) at the arm configuration ``q``: its contacts
        with the scene, and with itself (the pairs MoveIt checks; empty without ``self_collision``); depths in m,
        > 0."""
        p, cid = self.p, self.cid
        # one call for the 7 joints (the same state as 7 resetJointState calls, in a third of the time)
        p.resetJointStatesMultiDof(self.robot, ARM_JOINTS, [[float(q[j])] for j in range(ARM)], physicsClientId=cid)
        p.performCollisionDetection(physicsClientId=cid)
        scene: Dict[Tuple[int, int], float] = {}
        own: Dict[Tuple[int, int], float] = {}
        for c in p.getContactPoints(bodyA=self.robot, physicsClientId=cid):
            if c[8] >= 0:
                continue
            if c[2] in self.bodies:
                key, out = (c[3], c[2]), scene
            elif c[2] == self.robot and self.self_collision:
                key, out = (min(c[3], c[4]), max(c[3], c[4])), own
            else:
                continue
            out[key] = max(out.get(key, 0.0), -c[8])
        return scene, own

    def contacts(self, q: Sequence[float]) -> Dict[Tuple[int, int], float]:
        """{(robot link, scene body): penetration depth (m, > 0)} at the arm configuration ``q``."""
        return self.detect(q)[0]

    def excess(self, q: Sequence[float], allow_goal: bool = True) -> float:
        """The deepest penetration at ``q`` beyond what the goal rule allows (0: no collision): a self-collision
        counts in full; ``allow_goal=False`` (a configuration before the path's last segment, under the
        ``last_segment`` rule) allows nothing."""
        return self._excess(q, allow_goal)[0]

    def _excess(self, q, allow_goal: bool):
        scene, own = self.detect(q)
        allowed = self.allowed if allow_goal or self.goal_rule == "path" else {}
        worst = max((depth - allowed.get(pair, 0.0) for pair, depth in scene.items()), default=0.0)
        selfd = max(own.values(), default=0.0)
        return max(worst, selfd, 0.0), selfd > max(worst, 0.0)

    def check(self, waypoints) -> Verdict:
        """The verdict on one path (W, 7) in the current scene: its waypoints first (collision intensity reads
        them), then, when they are all free and every configuration is within the limits, the configurations
        between them, up to the first collision. Only the last segment, into the goal, may use the goal's own
        contacts (``goal_rule='last_segment'``)."""
        if self.problem is None:
            raise RuntimeError("Judge.check before set_scene")
        w = np.asarray(waypoints, dtype=np.float64)
        qs = interpolate(w, self.resolution)
        last = len(interpolate(w[-2:], self.resolution)) if len(w) > 1 else 1   # configurations on the last segment
        in_limits = bool(np.all((qs >= self.lower - 1e-9) & (qs <= self.upper + 1e-9)))
        at = [self._excess(q, k >= len(w) - 2) for k, q in enumerate(w)]
        at_waypoints = np.array([e for e, _ in at])
        colliding = at_waypoints > 0
        k = int(at_waypoints.argmax())
        worst, own, checked = float(at_waypoints[k]), at[k][1], len(w)
        if in_limits and not colliding.any():
            for i, q in enumerate(qs):
                checked += 1
                worst, own = self._excess(q, i >= len(qs) - last)
                if worst > 0:
                    break
        return Verdict(valid=in_limits and worst <= 0, in_limits=in_limits, colliding=colliding, checked=checked,
                       worst=worst, self_collision=bool(own and worst > 0))
