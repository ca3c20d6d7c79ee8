"""The Panda's perturbed training copies, made as MotionBenchMaker's generator makes them (``data`` builds the set
from them): the whole scene turned about the robot's base axis and shifted, each object moved on its own, the goal
re-solved by IK for the moved grasp target, and the ends re-validated; the training originals in a fixed order,
each with its own random stream.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, List, Optional, Tuple

import numpy as np

from settling.errors import require
from settling.tasks.base import TRAIN_SPAWN_KEY
from settling.tasks.panda.judge import Judge
from settling.tasks.panda.problems import ARM, FAMILIES, Problem

if TYPE_CHECKING:
    from settling.tasks.panda.config import DataConfig

HAND = "panda_hand"                # the link whose pose a copy's goal keeps relative to the moved scene
TARGET_REACH = 0.02                # the grasp target: the primitive nearest the hand at the goal, if this near (m)
IK_POSITION_TOL = 1e-3             # a re-solved goal's hand within this of the moved pose (m) ...
IK_ANGLE_TOL = 0.01                # ... and this (rad)
IK_STEPS = 100                     # damped least-squares steps at most
DRAWS = 20                         # perturbations drawn for one copy at most


# --- the perturbation ---------------------------------------------------------------------------------------------
def _quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


@dataclass(frozen=True)
class Perturbation:
    """The scene turned by ``yaw`` about the base's z axis, then shifted by ``shift`` (x, y); primitive k moved
    by ``jitter[k]`` besides."""

    yaw: float
    shift: Tuple[float, float]
    jitter: Tuple[Tuple[float, float, float], ...]

    @classmethod
    def zero(cls, n: int) -> "Perturbation":
        return cls(0.0, (0.0, 0.0), ((0.0, 0.0, 0.0),) * n)

    def point(self, xyz, k: Optional[int] = None) -> np.ndarray:
        """A point of the scene moved with it (and with primitive ``k``'s own jitter where given)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        x, y, z = (float(v) for v in xyz)
        out = np.array([c * x - s * y + self.shift[0], s * x + c * y + self.shift[1], z])
        return out if k is None else out + np.asarray(self.jitter[k])

    def rotation(self, quat) -> tuple:
        """An orientation (x, y, z, w) turned with the scene."""
        return _quat_mul((0.0, 0.0, math.sin(self.yaw / 2), math.cos(self.yaw / 2)), tuple(quat))


def draw(problem: Problem, rng: np.random.Generator, cfg: DataConfig) -> Perturbation:
    yaw = float(rng.normal(0, cfg.yaw))
    shift = tuple(float(v) for v in rng.normal(0, cfg.shift, 2))
    jitter = tuple(tuple(float(v) for v in rng.normal(0, cfg.jitter, 3)) for _ in problem.obstacles)
    return Perturbation(yaw, shift, jitter)


def apply(problem: Problem, pert: Perturbation, copy: int) -> Problem:
    """``problem``'s scene moved by ``pert`` (start and goal kept; ``copy`` >= 1 marks it)."""
    prims = tuple(replace(p, position=tuple(float(v) for v in pert.point(p.position, k)),
                          orientation=pert.rotation(p.orientation)) for k, p in enumerate(problem.obstacles))
    return replace(problem, obstacles=prims, copy=copy)


# --- the goal's IK ------------------------------------------------------------------------------------------------
def _rotvec(target, current) -> np.ndarray:
    """The rotation vector (world frame) that turns orientation ``current`` into ``target`` (quaternions x, y, z, w)."""
    x, y, z, w = _quat_mul(target, (-current[0], -current[1], -current[2], current[3]))
    v = np.array([x, y, z]) * (1.0 if w >= 0 else -1.0)
    n = float(np.linalg.norm(v))
    return np.zeros(3) if n < 1e-15 else 2.0 * math.atan2(n, abs(w)) * v / n


class GoalIK:
    """Forward and inverse kinematics of the hand (``HAND``) of the judge's Panda, in the judge's PyBullet world
    (its fingers where the judge holds them)."""

    def __init__(self, judge: Judge):
        self.judge, self.p, self.cid, self.robot = judge, judge.p, judge.cid, judge.robot
        self.link = judge.links[HAND]
        p = self.p
        movable = [j for j in range(p.getNumJoints(self.robot, physicsClientId=self.cid))
                   if p.getJointInfo(self.robot, j, physicsClientId=self.cid)[2] != p.JOINT_FIXED]
        require(movable[:ARM] == list(range(ARM)), "robot", "the 7 arm joints first", movable)
        self.others = [p.getJointState(self.robot, j, physicsClientId=self.cid)[0] for j in movable[ARM:]]
        self.lower, self.upper = judge.lower, judge.upper

    def _state(self, q):
        self.p.resetJointStatesMultiDof(self.robot, list(range(ARM)), [[float(v)] for v in q],
                                        physicsClientId=self.cid)
        return self.p.getLinkState(self.robot, self.link, computeForwardKinematics=True, physicsClientId=self.cid)

    def pose(self, q) -> Tuple[np.ndarray, tuple]:
        """(position (3,), quaternion x, y, z, w) of the hand's link frame at arm angles ``q``."""
        s = self._state(q)
        return np.array(s[4]), tuple(s[5])

    def _error(self, q, target):
        s = self._state(q)
        return np.concatenate((np.asarray(target[0]) - np.array(s[4]), _rotvec(target[1], s[5]))), s

    def solve(self, seed, target, steps: int = IK_STEPS, cap: float = 0.2) -> Tuple[np.ndarray, float, float]:
        """(q (7,) within the limits, position error (m), angle error (rad)) of the hand at ``target`` (position,
        quaternion): Levenberg-Marquardt damped least squares from ``seed``, each joint clamped to its limits and held
        there while the step pushes it out, steps capped at ``cap`` rad, until 1e-6 m and 1e-5 rad or ``steps``."""
        p = self.p
        q = np.clip(np.asarray(seed, dtype=np.float64), self.lower, self.upper)
        e, s = self._error(q, target)
        cost, lam = float(e @ e), 1e-2
        for _ in range(steps):
            if np.linalg.norm(e[:3]) < 1e-6 and np.linalg.norm(e[3:]) < 1e-5:
                break
            local = p.invertTransform(s[2], s[3])[0]          # the link frame's origin in the link's inertial frame
            lin, ang = p.calculateJacobian(self.robot, self.link, local, [float(v) for v in q] + self.others,
                                           [0.0] * (ARM + len(self.others)), [0.0] * (ARM + len(self.others)),
                                           physicsClientId=self.cid)
            J = np.concatenate((np.asarray(lin)[:, :ARM], np.asarray(ang)[:, :ARM]))
            free = np.ones(ARM, dtype=bool)
            for _ in range(ARM):
                Jf = J * free
                dq = Jf.T @ np.linalg.solve(Jf @ Jf.T + lam ** 2 * np.eye(6), e)
                block = free & (((q <= self.lower) & (dq < 0)) | ((q >= self.upper) & (dq > 0)))
                if not block.any():
                    break
                free &= ~block
            big = float(np.abs(dq).max())
            if big > cap:
                dq *= cap / big
            qn = np.clip(q + dq, self.lower, self.upper)
            en, sn = self._error(qn, target)
            if float(en @ en) < cost:
                q, e, s, cost, lam = qn, en, sn, float(en @ en), max(lam / 2, 1e-4)
            else:
                lam *= 4
                if lam > 1e3:
                    break
        return q, float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))


def grasp_target(judge: Judge, problem: Problem) -> Optional[int]:
    """The index of ``problem``'s primitive nearest the hand and fingers at its goal, if within ``TARGET_REACH``."""
    judge.set_scene(problem)
    judge.detect(problem.goal)
    p, best = judge.p, (TARGET_REACH, None)
    for k, body in enumerate(judge.bodies):                 # the bodies, in the order of the obstacles
        for link in sorted(judge.hand):
            for c in p.getClosestPoints(judge.robot, body, TARGET_REACH, linkIndexA=link, physicsClientId=judge.cid):
                if c[8] < best[0] or (c[8] == best[0] and best[1] is None):
                    best = (c[8], k)
    return best[1]


def moved_goal_pose(hand, pert: Perturbation, target: Optional[int]):
    """The hand's pose ``hand`` (position, quaternion) moved with the scene and with the target's own jitter."""
    return pert.point(hand[0], target), pert.rotation(hand[1])


def ends_ok(problem: Problem, judge: Judge, max_goal_depth: float) -> bool:
    """The start touches nothing; the goal touches only with the links the judge's goal rule exempts (the hand and
    fingers under ``last_segment``), nothing deeper than ``max_goal_depth``; neither touches the arm itself; both
    within the limits. (A goal another link touches has no valid path: the judge rejects its last waypoint.)"""
    for q in (problem.start, problem.goal):
        if np.any(np.asarray(q) < judge.lower - 1e-9) or np.any(np.asarray(q) > judge.upper + 1e-9):
            return False
    judge.set_scene(problem)                  # its ``allowed``: the goal's contacts the judge's rule exempts
    (start, start_self), (goal, goal_self) = judge.detect(problem.start), judge.detect(problem.goal)
    return not (start or start_self or goal_self) and all(pair in judge.allowed and d <= max_goal_depth
                                                          for pair, d in goal.items())


def make_copy(problem: Problem, rng: np.random.Generator, cfg: DataConfig, judge: Judge, ik: GoalIK, copy: int,
              hand=None, target: Optional[int] = -1):
    """(the copy, or None after ``DRAWS`` draws; {'draws', 'ik' (draws the IK refused), 'ends' (draws ``ends_ok``
    refused)}): ``problem``'s scene perturbed, its goal re-solved for the moved hand pose, its start kept.
    ``hand`` (the hand's pose at the goal) and ``target`` (``grasp_target``) are computed when not given."""
    hand = ik.pose(problem.goal) if hand is None else hand
    target = grasp_target(judge, problem) if target == -1 else target
    counts = {"draws": 0, "ik": 0, "ends": 0}
    for _ in range(DRAWS):
        counts["draws"] += 1
        pert = draw(problem, rng, cfg)
        q, dp, da = ik.solve(problem.goal, moved_goal_pose(hand, pert, target))
        if not (dp <= IK_POSITION_TOL and da <= IK_ANGLE_TOL):
            counts["ik"] += 1
            continue
        cand = replace(apply(problem, pert, copy), goal=tuple(float(v) for v in q))
        if ends_ok(cand, judge, cfg.max_goal_depth):
            return cand, counts
        counts["ends"] += 1
    return None, counts


def original_rng(seed: int, position: int) -> np.random.Generator:
    """The stream of the original at ``position`` (its copies' perturbations): the training stream's child
    ``position``, ``SeedSequence(seed, spawn_key=(TRAIN_SPAWN_KEY, position))``."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(TRAIN_SPAWN_KEY, int(position))))


def originals(train: dict) -> List[Problem]:
    """The training originals in the set's order (family, then the split's order)."""
    return [p for family in FAMILIES for p in train.get(family, [])]


def training_problems(train: dict, cfg: DataConfig, judge: dict | None = None) -> List[Problem]:
    """The training problems: every original of ``train`` ({family: problems}) and its valid perturbed copies, in a
    fixed order (family, original, copy)."""
    out = []
    with Judge(**(judge or {})) as world:
        ik = GoalIK(world)
        for pos, prob in enumerate(originals(train)):
            rng = original_rng(cfg.seed, pos)
            out.append(prob)
            hand, target = ik.pose(prob.goal), grasp_target(world, prob)
            for copy in range(1, cfg.variants + 1):
                cand, _ = make_copy(prob, rng, cfg, world, ik, copy, hand, target)
                if cand is not None:
                    out.append(cand)
    return out
