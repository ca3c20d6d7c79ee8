"""A real planner for the Panda task: OMPL's RRT-Connect with path simplification, on the judge's collision
checks (``ompl`` 2.0.1, its official Python bindings). It makes the training demonstrations and the reference row.

One plan is up to ``attempts`` tries. A try is RRT-Connect for at most ``max_checks`` collision checks, then OMPL's
simplification; its path, laid on the W waypoints of the state (``resample``), goes to the judge, and a path the
judge rejects (a collision between two of the planner's checks, or a goal contact before the last segment) is
planned again, from the same random stream: a new try is a new seed. A plan fails for one of two reasons, which it
reports: no try found a path within its budget (``no_plan``), or the judge rejected every path found
(``rejected``). A simplified path with more vertices than waypoints is shortcut further, then laid on the waypoints
by arc length (the judge decides); none is thrown away.

The goal's own contacts (a grasp's fingers on its target): the planner's check allows them only within
``goal_radius`` (rad) of the goal, and a plan that needs them keeps its last edge whole as the last waypoint segment,
the one segment on which the judge allows them.

Deterministic: a try stops after a fixed number of collision checks, not a time, and ``plan_many`` plans each
problem in its own forked process, seeded once (``ompl.util.RNG.setSeed``) by the problem's position (seed + i + 1);
so the same problems and seed give the same paths, whatever the number of workers.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from typing import List, Optional, Sequence

import numpy as np

from settling.errors import ConfigError, require
from settling.processes import die_with_parent
from settling.tasks.panda.judge import Judge
from settling.tasks.panda.problems import ARM, Problem


@dataclass
class PlannerConfig:
    """RRT-Connect on the judge, then OMPL's simplification; up to ``attempts`` tries a plan."""

    max_checks: int = 100000         # collision checks one try may spend before it gives up (about 1.3 s here)
    attempts: int = 4                # tries a plan may take (a try the judge rejects, or one that found nothing)
    simplify_checks: int = 4000      # ... and a try's simplification
    resolution: float = 0.02         # joint-space step between the motion's checked configurations (rad, 2-norm)
    goal_radius: float = 0.2         # where the goal's own contacts are allowed to the planner (rad, 2-norm)
    range: float = 0.5               # RRT-Connect's longest extension (rad, 2-norm; 0: OMPL's default, 0.2 x the
    #                                  space's extent, about 2 rad here: cage 36/50 at 4 x 100k checks, against 50/50)
    workers: int = 2                 # processes planning at once

    def __post_init__(self):
        for key in ("max_checks", "attempts", "simplify_checks", "workers"):
            require(getattr(self, key) >= 1, key, ">= 1", getattr(self, key))
        require(self.resolution > 0, "resolution", "> 0", self.resolution)
        require(self.goal_radius >= 0, "goal_radius", ">= 0", self.goal_radius)
        require(self.range >= 0, "range", ">= 0 (0: OMPL's default)", self.range)


def _ompl():
    try:
        from ompl import base as ob, geometric as og, util as ou
    except ImportError:
        raise ConfigError("the Panda planner needs OMPL's bindings: pip install -e '.[panda]'") from None
    return ob, og, ou


def resample(vertices: np.ndarray, waypoints: int, whole_last: bool = False) -> np.ndarray:
    """(W, 7) waypoints along the polyline ``vertices`` (V, 7), every vertex kept: segment k gets waypoints in
    proportion to its joint-space length (at least one step each); ``whole_last``: the last segment stays one step.
    A polyline of more vertices than fit (V > W, or V > W - 1 with ``whole_last``) is laid on W points spread evenly
    by arc length instead, its last segment kept whole if asked (its corners are cut: the judge decides)."""
    v = np.asarray(vertices, dtype=np.float64)
    V = len(v)
    seg = np.linalg.norm(np.diff(v, axis=0), axis=1) + 1e-12
    if V > waypoints or (whole_last and V > waypoints - 1 and V > 2):
        if whole_last:
            return np.concatenate((_by_arc_length(v[:-1], waypoints - 1), v[-1:]))
        return _by_arc_length(v, waypoints)
    steps = np.ones(V - 1, dtype=int)
    free = slice(0, V - 2) if whole_last and V > 2 else slice(0, V - 1)
    for _ in range(waypoints - V):                       # give each extra step to the segment with the longest step
        k = int(np.argmax((seg / steps)[free]))
        steps[k] += 1
    out = [v[:1]]
    for a, b, n in zip(v[:-1], v[1:], steps):
        out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.concatenate(out)


def _by_arc_length(v: np.ndarray, n: int) -> np.ndarray:
    """(n, 7) points on the polyline ``v`` at even arc length, its ends included."""
    cum = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(v, axis=0), axis=1))))
    at = np.linspace(0.0, cum[-1], n)
    k = np.clip(np.searchsorted(cum, at, side="right") - 1, 0, len(v) - 2)
    t = ((at - cum[k]) / np.maximum(cum[k + 1] - cum[k], 1e-12))[:, None]
    return v[k] + (v[k + 1] - v[k]) * t


class Planner:
    """RRT-Connect on one judge. ``plan(problem)`` -> the simplified path's vertices (V, 7) and the checks it took,
    or (None, checks) when it found no exact solution within ``max_checks``; ``solve(problem, waypoints)`` -> the
    judged plan of up to ``attempts`` tries."""

    def __init__(self, cfg: PlannerConfig, judge: Optional[Judge] = None):
        self.cfg = cfg
        self.ob, self.og, self.ou = _ompl()
        self.ou.setLogLevel(self.ou.LOG_ERROR)
        self.judge = Judge() if judge is None else judge
        self.space = self.ob.RealVectorStateSpace(ARM)
        bounds = self.ob.RealVectorBounds(ARM)
        for j in range(ARM):
            bounds.setLow(j, float(self.judge.lower[j]))
            bounds.setHigh(j, float(self.judge.upper[j]))
        self.space.setBounds(bounds)
        self.checks = 0
        self.goal = None

    def _valid(self, state) -> bool:
        self.checks += 1
        q = [state[j] for j in range(ARM)]
        near = bool(self.judge.allowed) and sum((a - b) ** 2 for a, b in zip(q, self.goal)) <= self.radius2
        return self.judge.excess(q, allow_goal=near) <= 0

    def plan(self, problem: Problem, waypoints: Optional[int] = None):
        ob, og = self.ob, self.og
        self.judge.set_scene(problem)
        self.goal, self.radius2 = tuple(float(g) for g in problem.goal), self.cfg.goal_radius ** 2
        ss = og.SimpleSetup(self.space)
        ss.setStateValidityChecker(self._valid)
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(self.cfg.resolution / self.space.getMaximumExtent())
        ends = []
        for q in (problem.start, problem.goal):
            s = self.space.allocState()
            for j in range(ARM):
                s[j] = float(q[j])
            ends.append(s)
        self.checks = 0
        if not all(si.satisfiesBounds(e) and si.isValid(e) for e in ends):   # an end outside the limits or in
            # collision: RRT-Connect would wait for a valid goal state forever (its checks never grow)
            return None, self.checks
        ss.setStartAndGoalStates(ends[0], ends[1])
        rrt = og.RRTConnect(si)
        if self.cfg.range:
            rrt.setRange(self.cfg.range)
        ss.setPlanner(rrt)
        budget = self.cfg.max_checks
        ss.solve(ob.PlannerTerminationCondition(lambda: self.checks >= budget))
        if not ss.haveExactSolutionPath():
            return None, self.checks
        path = ss.getSolutionPath()
        limit = self.checks + self.cfg.simplify_checks
        simplifier = og.PathSimplifier(si)
        simplifier.simplify(path, ob.PlannerTerminationCondition(lambda: self.checks >= limit))
        if waypoints is not None and path.getStateCount() > waypoints - 1:    # shortcut a long path further
            simplifier.reduceVertices(path, 0, 0, 0.33)     # (ompl 2.0.1's bindings have no shortcutPath)
        vertices = np.array([[path.getState(k)[j] for j in range(ARM)] for k in range(path.getStateCount())])
        return vertices, self.checks

    def solve(self, problem: Problem, waypoints: int) -> dict:
        """Up to ``attempts`` tries: {'path' (W, 7) the judge passed, or None; 'found' (a try found a path),
        'reason' (None, 'no_plan' or 'rejected'), 'tries', 'rejected' (tries the judge refused), 'checks',
        'vertices' (of the path returned, or the last found), 'seconds'}."""
        t0 = time.perf_counter()
        checks, rejected, found, vertices_n = 0, 0, False, None
        for k in range(1, self.cfg.attempts + 1):
            vertices, used = self.plan(problem, waypoints)
            checks += used
            if vertices is None:
                continue
            found, vertices_n = True, len(vertices)
            path = resample(vertices, waypoints, whole_last=bool(self.judge.allowed))
            if self.judge.check(path).valid:
                return {"path": path, "found": True, "reason": None, "tries": k, "rejected": rejected,
                        "checks": checks, "vertices": vertices_n, "seconds": time.perf_counter() - t0}
            rejected += 1
        return {"path": None, "found": found, "reason": "rejected" if rejected else "no_plan", "tries": self.cfg.attempts,
                "rejected": rejected, "checks": checks, "vertices": vertices_n, "seconds": time.perf_counter() - t0}


def _plan_one(conn, problem: Problem, repeats: int, cfg: PlannerConfig, waypoints: int, seed: int,
              judge: Judge, parent: Optional[int] = None) -> None:
    """In a forked child: end with ``parent`` (the planning process) if given, seed OMPL (before any of its
    generators exists), plan ``problem`` ``repeats`` times on the child's copy of ``judge``, send the results, and
    leave without the interpreter's teardown (the bindings' leak report)."""
    try:
        if parent is not None:
            die_with_parent(parent)
        _, _, ou = _ompl()
        ou.RNG.setSeed(int(seed))
        planner = Planner(cfg, judge=judge)
        conn.send([planner.solve(problem, waypoints) for _ in range(repeats)])
        conn.close()
    finally:
        os._exit(0)


def plan_many(problems: Sequence[Problem], cfg: PlannerConfig, *, waypoints: int, seed: int, repeats: int = 1,
              progress=None, offsets: Optional[Sequence[int]] = None, judge: Optional[dict] = None) -> List[dict]:
    """``repeats`` plans of each problem, in order, each ``Planner.solve``'s record: {'path' (W, 7) judged valid or
    None, 'found', 'reason', 'tries', 'rejected', 'checks', 'vertices', 'seconds'}. Problem i is planned in its own forked process with OMPL seeded ``seed + i + 1``
    (``seed + offsets[i] + 1`` where ``offsets`` is given: a subset planned as in the whole),
    ``cfg.workers`` at a time, so its plans depend on nothing else; a process that dies (a crash in the bindings)
    costs its problem alone, recorded as not found with 'crashed': True. The judge's world (the robot's meshes)
    is built once here (``Judge(**judge)``: the task's judge settings), and every child plans on its own copy of it.
    Each child dies with this process (a ``kill -9``
    of the run leaves no planner behind: ``settling.processes``)."""
    from multiprocessing.connection import wait
    if offsets is not None and len(offsets) != len(problems):
        raise ValueError(f"offsets: one per problem ({len(problems)}), got {len(offsets)}")
    ctx = mp.get_context("fork")
    out: List[Optional[dict]] = [None] * len(problems)
    running, nxt, done = {}, 0, 0
    with Judge(**(judge or {})) as world:
        while nxt < len(problems) or running:
            while len(running) < cfg.workers and nxt < len(problems):
                recv, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_plan_one,
                                   args=(send, problems[nxt], repeats, cfg, waypoints,
                                         seed + (nxt if offsets is None else int(offsets[nxt])) + 1, world),
                                   kwargs={"parent": os.getpid()})
                proc.start()
                send.close()
                running[nxt] = (proc, recv)
                nxt += 1
            wait([r for _, r in running.values()])
            for i, (proc, recv) in list(running.items()):
                try:
                    if not recv.poll():
                        continue
                    out[i] = recv.recv()
                except EOFError:                     # the child died before it sent anything
                    out[i] = [{"path": None, "found": False, "reason": "crashed", "tries": 0, "rejected": 0, "checks": 0,
                               "vertices": None, "seconds": 0.0, "crashed": True}] * repeats
                proc.join()
                recv.close()
                del running[i]
                done += 1
                if progress is not None:
                    progress(done, len(problems))
    return [r for res in out for r in res]
