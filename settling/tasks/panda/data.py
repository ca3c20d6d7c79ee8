"""The Panda task's training problems and their demonstrations, with no leakage from the test problems.

Per family, ``problems.split`` holds out 50 of the 100 problems as the test set: evaluated only, never perturbed,
never planned on for training. The training problems are the other 50 of each family (350 originals), each used as
it is and in ``variants`` perturbed copies (10 by default), made the way MotionBenchMaker's generator makes its
problems:

- the scene: the whole scene turned about the robot's base axis (z) by N(0, ``yaw``) and shifted by N(0, ``shift``)
  in x and y, and every object moved by N(0, ``jitter``) on its own (``draw``, ``apply``);
- the goal, re-solved by IK for the moved grasp: the hand's pose at the original goal (``panda_hand``, forward
  kinematics on the judge's PyBullet Panda) is moved by the same rigid motion as the scene and, where the original
  has a grasp target, by that object's own jitter (the target: the primitive nearest the hand and fingers at the
  goal, if within ``TARGET_REACH`` = 2 cm; on the 700 problems it is always the family's can or cube, never a
  shelf or a table); then damped least squares on the judge's Jacobian (``GoalIK``: seeded at the original goal,
  joints clamped to the URDF's limits, a joint held at a limit it pushes against, steps capped at 0.2 rad, iterated
  until 1e-6 m and 1e-5 rad or 100 steps) gives the copy's goal, accepted only if its hand is within
  ``IK_POSITION_TOL`` = 1 mm and ``IK_ANGLE_TOL`` = 0.01 rad of the moved pose. A zero perturbation gives back the
  original goal exactly (the seed already reaches the pose: no step is taken);
- the start stays the problem's (as in MotionBenchMaker);
- a copy is kept when its IK is accepted and its ends pass ``ends_ok`` (the start touches nothing; the goal touches
  only with the hand and fingers, the links the judge's goal rule exempts, and nothing deeper than
  ``max_goal_depth``, the originals' grasps touching their target by up to 19 mm; neither the arm itself),
  re-drawn up to ``DRAWS`` = 20 times (an original with no copy after 20 draws has fewer copies).

The copies are made in ``copies`` (the perturbation, the goal's IK, the ends' check).

Each training problem (original and copies) is planned ``repeats`` times by RRT-Connect (``planner.plan_many``); a
plan whose waypoint path the judge passes is a demonstration. The seeds depend on the problem's slot alone
(original position x (1 + variants) + copy), so a set is the same however it is chunked.

The validation split: ``heldout`` of the training originals (0.4: 140 of 350), by a fixed permutation of the sorted
(family, index) pairs by ``seed`` (``heldout_originals``: it depends on nothing else), are held out with their
copies; their demonstrations give the models' held-out scores, the originals the validation contexts.

Diversity (``clusters``): the demonstrations of one original and its copies (each already laid on the W waypoints),
clustered by single linkage at an RMS joint distance of ``CLUSTER_RMS`` = 0.25 rad (two paths are in one cluster
when a chain of paths links them, each step at most that far: sqrt(mean over the W x 7 numbers of the squared
difference)); the set's ``stats`` give the number of clusters per original, their median and mean per family
(``per_family``).

Building: the originals are taken ``chunk`` at a time (16: about 176 problems, 350 plans a chunk); each chunk's
problems and plans are cached (``settling.cache.cached``: checksummed, written atomically) under
``<cache_dir>/panda/panda-train-<set hash>-chunk<size>-<k>.pt``, so a killed build resumes from the last finished
chunk; the whole set then goes to ``panda-train-<set hash>.pt`` (the hash of everything that made it but the chunk
size and the planner's workers, which change no number) and the chunk files are removed.
``python eval/evaluate.py experiment=panda_data`` builds it alone (``settling.tasks.panda.analyses.Data``).
"""
from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path
from typing import Dict, List, Sequence, Tuple

import numpy as np
import torch

from settling.cache import cached, spec_digest
from settling.logs import get_logger
from settling.tasks.panda.config import DataConfig
from settling.tasks.panda.copies import GoalIK, grasp_target, make_copy, original_rng, originals
from settling.tasks.panda.judge import Judge
from settling.tasks.panda.planner import plan_many
from settling.tasks.panda.problems import ARM, FAMILIES, Primitive, Problem

log = get_logger(__name__)
FORMAT_VERSION = 6                 # 3: copies' goals re-solved by IK, chunked build, clusters and per-family stats;
#                                    5: a plan longer than the waypoints no longer crashes its process (planner);
#                                    6: a copy's goal touches only with the links the judge's goal rule exempts
CLUSTER_RMS = 0.25                 # single-linkage threshold of the diversity clusters (rad, RMS over W x 7)
REASONS = (None, "no_plan", "rejected", "crashed")


def heldout_originals(train: dict, cfg: DataConfig) -> set:
    """{(family, index)}: ``heldout`` of the training originals (at least one), the first of a permutation of the
    sorted (family, index) pairs by ``default_rng(seed)``; nothing else moves it."""
    ids = sorted((p.family, p.index) for p in originals(train))
    order = np.random.default_rng(cfg.seed).permutation(len(ids))
    return {ids[i] for i in order[: max(1, round(cfg.heldout * len(ids)))].tolist()}


# --- diversity ----------------------------------------------------------------------------------------------------
def clusters(paths, threshold: float = CLUSTER_RMS) -> int:
    """The number of single-linkage clusters of ``paths`` (n, W, 7) at an RMS joint distance of ``threshold``."""
    if len(paths) == 0:
        return 0
    x = np.asarray(paths, dtype=np.float64).reshape(len(paths), -1)
    d = np.sqrt(np.maximum(((x[:, None] - x[None]) ** 2).mean(-1), 0.0))
    label = np.full(len(x), -1)
    n = 0
    for i in range(len(x)):                                   # connected components of the graph d <= threshold
        if label[i] >= 0:
            continue
        label[i], stack = n, [i]
        while stack:
            k = stack.pop()
            for j in np.nonzero((d[k] <= threshold) & (label < 0))[0]:
                label[j] = n
                stack.append(int(j))
        n += 1
    return n


# --- records ------------------------------------------------------------------------------------------------------
def problem_record(p: Problem) -> dict:
    return {"family": p.family, "index": p.index, "copy": p.copy, "start": list(p.start), "goal": list(p.goal),
            "obstacles": [[o.name, o.kind, list(o.dims), list(o.position), list(o.orientation)] for o in p.obstacles]}


def problem_from(d: dict) -> Problem:
    return Problem(d["family"], int(d["index"]), tuple(Primitive(n, k, tuple(di), tuple(po), tuple(qu))
                                                       for n, k, di, po, qu in d["obstacles"]),
                   tuple(d["start"]), tuple(d["goal"]), copy=int(d["copy"]))


# --- the build ----------------------------------------------------------------------------------------------------
def _build_chunk(items: Sequence[Tuple[int, Problem]], cfg: DataConfig, waypoints: int, judge: dict,
                 progress=None) -> dict:
    """The problems (each original, then its copies) and plans of the originals ``items`` ((position, original))."""
    t0 = time.perf_counter()
    probs, slots, targets = [], [], []
    counts = {k: [] for k in ("draws", "ik", "ends", "made")}
    with Judge(**judge) as world:
        ik = GoalIK(world)
        for pos, orig in items:
            rng = original_rng(cfg.seed, pos)
            probs.append(orig)
            slots.append(pos * (1 + cfg.variants))
            hand, target = ik.pose(orig.goal), grasp_target(world, orig)
            targets.append(-1 if target is None else target)
            for copy in range(1, cfg.variants + 1):
                cand, c = make_copy(orig, rng, cfg, world, ik, copy, hand, target)
                for k in ("draws", "ik", "ends"):
                    counts[k].append(c[k])
                counts["made"].append(cand is not None)
                if cand is not None:
                    probs.append(cand)
                    slots.append(pos * (1 + cfg.variants) + copy)
    plans = plan_many(probs, cfg.planner, waypoints=waypoints, seed=cfg.seed, repeats=cfg.repeats,
                      progress=progress, offsets=slots, judge=judge)
    keep = [(i // cfg.repeats, r["path"]) for i, r in enumerate(plans) if r["path"] is not None]
    paths = np.stack([k[1] for k in keep]) if keep else np.zeros((0, waypoints, ARM))
    return {"problems": [problem_record(p) for p in probs],
            "paths": torch.tensor(paths, dtype=torch.float64),
            "problem": torch.tensor([k[0] for k in keep], dtype=torch.int64),
            "target": torch.tensor(targets, dtype=torch.int64),
            "found": torch.tensor([bool(r["found"]) for r in plans]),
            "reason": torch.tensor([REASONS.index(r["reason"]) for r in plans], dtype=torch.int64),
            "seconds": torch.tensor([float(r["seconds"]) for r in plans], dtype=torch.float64),
            "checks": torch.tensor([int(r["checks"]) for r in plans], dtype=torch.int64),
            **{k: torch.tensor(v, dtype=torch.bool if k == "made" else torch.int64).reshape(len(items), cfg.variants)
               for k, v in counts.items()},
            "wall": time.perf_counter() - t0}


def spec_of(train: dict, cfg: DataConfig, waypoints: int, judge: dict | None) -> dict:
    """What a training set is made of: everything but the chunk size and the planner's workers."""
    data = asdict(cfg)
    data.pop("chunk")
    data["planner"].pop("workers")
    return {"kind": "panda-train", "format_version": FORMAT_VERSION, "data": data, "waypoints": waypoints,
            "train": {f: [p.index for p in ps] for f, ps in train.items()}, "judge": judge or {}}


def _stats(chunks: List[dict], probs: List[dict], problem: torch.Tensor, paths: torch.Tensor, held: set,
           cfg: DataConfig) -> dict:
    cat = {k: torch.cat([c[k] for c in chunks]) for k in ("found", "reason", "seconds", "checks", "draws", "ik",
                                                          "ends", "made", "target")}
    P = len(cat["found"])
    of_plan = torch.arange(P) // cfg.repeats                                  # plan -> problem
    key = [(d["family"], d["index"]) for d in probs]
    orig_keys = [k for k, d in zip(key, probs) if d["copy"] == 0]
    demo_key = [key[i] for i in problem.tolist()]
    by_orig: Dict[tuple, list] = {}
    for m, k in enumerate(demo_key):
        by_orig.setdefault(k, []).append(m)
    n_clusters = {k: clusters(paths[by_orig.get(k, [])].numpy()) for k in orig_keys}
    per_family = {}
    for f in FAMILIES:
        oi = [i for i, k in enumerate(orig_keys) if k[0] == f]                # originals, in the chunks' order
        if not oi:
            continue
        rows = [i for i, k in enumerate(key) if k[0] == f]
        plans = torch.isin(of_plan, torch.tensor(rows, dtype=torch.int64))
        c = np.array([n_clusters[orig_keys[i]] for i in oi])
        per_family[f] = {"originals": len(oi), "heldout_originals": sum(orig_keys[i] in held for i in oi),
                         "copies": len(rows) - len(oi), "problems": len(rows), "plans": int(plans.sum()),
                         "found": int(cat["found"][plans].sum()), "demonstrations": sum(k[0] == f for k in demo_key),
                         "seconds": float(cat["seconds"][plans].sum()),
                         "no_plan": int((cat["reason"][plans] == 1).sum()),
                         "rejected": int((cat["reason"][plans] == 2).sum()),
                         "copies_missing": int((~cat["made"][oi]).sum()),
                         "grasp_targets": int((cat["target"][oi] >= 0).sum()),
                         "clusters_median": float(np.median(c)), "clusters_mean": float(c.mean()),
                         "clusters_min": int(c.min()), "clusters_max": int(c.max())}
    c = np.array(list(n_clusters.values()))
    return {"plans": P, "found": int(cat["found"].sum()), "valid": int(len(paths)),
            "seconds": float(cat["seconds"].sum()),
            "checks_median": float(cat["checks"].double().median()) if P else 0.0,
            "no_plan": int((cat["reason"] == 1).sum()), "rejected": int((cat["reason"] == 2).sum()),
            "crashed": int((cat["reason"] == 3).sum()),
            "copies": sum(d["copy"] > 0 for d in probs), "copies_missing": int((~cat["made"]).sum()),
            "draws": int(cat["draws"].sum()), "ik_refused": int(cat["ik"].sum()),
            "ends_refused": int(cat["ends"].sum()),
            "heldout_originals": len(held), "chunks": len(chunks),
            "build_seconds": float(sum(c_["wall"] for c_ in chunks)),
            "clusters": {"rule": f"single linkage at an RMS joint distance of {CLUSTER_RMS} rad over the W x 7 "
                                 f"waypoints, the demonstrations of one original and its copies",
                         "rms": CLUSTER_RMS, "median": float(np.median(c)) if len(c) else 0.0,
                         "mean": float(c.mean()) if len(c) else 0.0},
            "per_family": per_family}


def training_set(train: dict, cfg: DataConfig, *, waypoints: int, cache_dir: str, progress=None,
                 judge: dict | None = None):
    """(data, path): {'problems': [record], 'paths' (M, W, 7) float64, 'problem' (M,) int64 index, 'heldout' (N,)
    bool per problem, 'stats'}; cached, built in cached chunks (see the module's notes). ``judge``: the judge's
    settings (``PandaTask.judge_settings``). ``progress(done, total)``: problems planned, while it is built."""
    judge = dict(judge or {})
    spec = spec_of(train, cfg, waypoints, judge)
    digest = spec_digest(spec)
    folder = Path(cache_dir).expanduser() / "panda"
    path = folder / f"panda-train-{digest}.pt"
    chunk_glob = f"panda-train-{digest}-chunk*.pt"

    def build():
        items = list(enumerate(originals(train)))
        groups = [items[k: k + cfg.chunk] for k in range(0, len(items), cfg.chunk)]
        per, total = 1 + cfg.variants, len(items) * (1 + cfg.variants)
        log.info("panda: building the training set: %d originals x (1 + %d copies) x %d plans, in %d chunks",
                 len(items), cfg.variants, cfg.repeats, len(groups))
        chunks, done = [], 0
        for k, group in enumerate(groups):
            cpath = folder / f"panda-train-{digest}-chunk{cfg.chunk}-{k:03d}.pt"
            cspec = {**spec, "chunk": k, "chunk_originals": [[p.family, p.index] for _, p in group]}
            tick = None if progress is None else (lambda d, t, base=done: progress(base + d, total))
            chunks.append(cached(cpath, cspec, lambda: _build_chunk(group, cfg, waypoints, judge, tick),
                                 key="task.cache_dir"))
            done += len(group) * per
            if progress is not None:
                progress(done, total)
        probs, paths, problem = [], [], []
        for c in chunks:
            problem.append(c["problem"] + len(probs))
            probs.extend(c["problems"])
            paths.append(c["paths"])
        paths = torch.cat(paths) if paths else torch.zeros(0, waypoints, ARM, dtype=torch.float64)
        problem = torch.cat(problem) if problem else torch.zeros(0, dtype=torch.int64)
        held = heldout_originals(train, cfg)
        stats = _stats(chunks, probs, problem, paths, held, cfg)
        log.info("panda: %d training problems (%d originals + %d copies), %d demonstrations from %d plans",
                 len(probs), len(items), stats["copies"], stats["valid"], stats["plans"])
        return {"problems": probs, "paths": paths, "problem": problem,
                "heldout": torch.tensor([(d["family"], d["index"]) in held for d in probs], dtype=torch.bool),
                "stats": stats}

    data = cached(path, spec, build, key="task.cache_dir")
    for stale in folder.glob(chunk_glob):           # the whole set is stored: its chunks are no longer needed
        stale.unlink(missing_ok=True)
    return data, path

