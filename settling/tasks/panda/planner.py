"""A real planner for the Panda task: OMPL's RRT-Connect with path simplification, on the judge's collision
checks (``ompl`` 2.0.1, its official Python bindings). It makes the training demonstrations and the reference row.

Deterministic: a plan stops after a fixed number of collision checks (``max_checks``), not a time, and ``plan_many``
plans each problem in its own forked process, seeded once (``ompl.util.RNG.setSeed``) by the problem's position (seed + i + 1);
so the same problems and seed give the same paths, whatever the number of workers.

A plan's simplified path has a few vertices; ``resample`` spreads the W waypoints of the state over it with every
vertex kept (its segments get waypoints in proportion to their length), so the waypoint path is the planner's path.
The judge checks it again before it is used.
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
    """RRT-Connect on the judge, then OMPL's simplification."""

    max_checks: int = 40000          # collision checks one plan may spend before it gives up (about 4 s here)
    simplify_checks: int = 4000      # ... and its simplification
    resolution: float = 0.02         # joint-space step between the motion's checked configurations (rad, 2-norm)
    workers: int = 2                 # processes planning at once

    def __post_init__(self):
        for key in ("max_checks", "simplify_checks", "workers"):
            require(getattr(self, key) >= 1, key, ">= 1", getattr(self, key))
        require(self.resolution > 0, "resolution", "> 0", self.resolution)


def _ompl():
    try:
        from ompl import base as ob, geometric as og, util as ou
    except ImportError:
        raise ConfigError("the Panda planner needs OMPL's bindings: pip install -e '.[panda]'") from None
    return ob, og, ou


def resample(vertices: np.ndarray, waypoints: int) -> np.ndarray:
    """(W, 7) waypoints along the polyline ``vertices`` (V, 7), V <= W, every vertex kept: segment k gets waypoints
    in proportion to its joint-space length (at least one step each)."""
    v = np.asarray(vertices, dtype=np.float64)
    V = len(v)
    if V > waypoints:
        raise ValueError(f"a path of {V} vertices does not fit {waypoints} waypoints")
    seg = np.linalg.norm(np.diff(v, axis=0), axis=1) + 1e-12
    steps = np.ones(V - 1, dtype=int)
    for _ in range(waypoints - V):                       # give each extra step to the segment with the longest step
        steps[np.argmax(seg / steps)] += 1
    out = [v[:1]]
    for a, b, n in zip(v[:-1], v[1:], steps):
        out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.concatenate(out)


class Planner:
    """RRT-Connect on one judge. ``plan(problem)`` -> the simplified path's vertices (V, 7) and the checks it took,
    or (None, checks) when it found no exact solution within ``max_checks``."""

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

    def _valid(self, state) -> bool:
        self.checks += 1
        return self.judge.excess([state[j] for j in range(ARM)]) <= 0

    def plan(self, problem: Problem):
        ob, og = self.ob, self.og
        self.judge.set_scene(problem)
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
        ss.setPlanner(og.RRTConnect(si))
        budget = self.cfg.max_checks
        ss.solve(ob.PlannerTerminationCondition(lambda: self.checks >= budget))
        if not ss.haveExactSolutionPath():
            return None, self.checks
        path = ss.getSolutionPath()
        used = self.checks
        limit = used + self.cfg.simplify_checks
        og.PathSimplifier(si).simplify(path, ob.PlannerTerminationCondition(lambda: self.checks >= limit))
        vertices = np.array([[path.getState(k)[j] for j in range(ARM)] for k in range(path.getStateCount())])
        return vertices, self.checks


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
        out = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            vertices, checks = planner.plan(problem)
            path, valid = None, False
            if vertices is not None and len(vertices) <= waypoints:
                path = resample(vertices, waypoints)
                valid = planner.judge.check(path).valid
            out.append({"path": path if valid else None, "found": vertices is not None, "checks": checks,
                        "vertices": None if vertices is None else len(vertices), "seconds": time.perf_counter() - t0})
        conn.send(out)
        conn.close()
    finally:
        os._exit(0)


def plan_many(problems: Sequence[Problem], cfg: PlannerConfig, *, waypoints: int, seed: int, repeats: int = 1,
              progress=None, offsets: Optional[Sequence[int]] = None) -> List[dict]:
    """``repeats`` plans of each problem, in order: {'path' (W, 7) judged valid or None, 'found', 'checks',
    'vertices', 'seconds'}. Problem i is planned in its own forked process with OMPL seeded ``seed + i + 1``
    (``seed + offsets[i] + 1`` where ``offsets`` is given: a subset planned as in the whole),
    ``cfg.workers`` at a time, so its plans depend on nothing else; a process that dies (a crash in the bindings)
    costs its problem alone, recorded as not found with 'crashed': True. The judge's world (the robot's meshes)
    is built once here, and every child plans on its own copy of it. Each child dies with this process (a ``kill -9``
    of the run leaves no planner behind: ``settling.processes``)."""
    from multiprocessing.connection import wait
    if offsets is not None and len(offsets) != len(problems):
        raise ValueError(f"offsets: one per problem ({len(problems)}), got {len(offsets)}")
    ctx = mp.get_context("fork")
    out: List[Optional[dict]] = [None] * len(problems)
    running, nxt, done = {}, 0, 0
    with Judge() as judge:
        while nxt < len(problems) or running:
            while len(running) < cfg.workers and nxt < len(problems):
                recv, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_plan_one,
                                   args=(send, problems[nxt], repeats, cfg, waypoints,
                                         seed + (nxt if offsets is None else int(offsets[nxt])) + 1, judge),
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
                    out[i] = [{"path": None, "found": False, "checks": 0, "vertices": None, "seconds": 0.0,
                               "crashed": True}] * repeats
                proc.join()
                recv.close()
                del running[i]
                done += 1
                if progress is not None:
                    progress(done, len(problems))
    return [r for res in out for r in res]
