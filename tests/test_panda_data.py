"""The Panda training set (``settling.tasks.panda.data``), on the committed problems:

- a copy's goal is re-solved by IK for the hand pose moved with the scene (and with the grasp target's own jitter):
  pytorch-kinematics' forward kinematics (not the PyBullet world the IK ran in) puts the hand within 1 mm and
  0.01 rad of the moved pose, within the URDF's limits, and the hand keeps its pose relative to the grasp target;
  the start is kept; the judge passes the goal (only the hand and fingers may touch there, as its rule allows); a
  zero perturbation gives back the original goal and scene exactly;
- the validation split is a fixed permutation of the originals by the data seed alone: 140 of 350 at the default
  0.4, whatever the copies, plans or chunks;
- the diversity clusters are single linkage at the stated RMS distance;
- the build is chunked and resumable: a build killed after its first chunk resumes from it, the chunks give the
  set of a build in one chunk, bit for bit, and no test problem is perturbed, planned or held out for training.
"""
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("pybullet")
pytest.importorskip("pytorch_kinematics")
pytest.importorskip("ompl")
from settling.tasks.panda import copies as C  # noqa: E402
from settling.tasks.panda import data as D  # noqa: E402
from settling.tasks.panda import problems as P  # noqa: E402
from settling.tasks.panda.config import PandaConfig  # noqa: E402
from settling.tasks.panda.judge import FINGER_OPEN, Judge, joint_limits  # noqa: E402
from settling.tasks.panda.kinematics import SphereArm  # noqa: E402
from settling.tasks.panda.planner import PlannerConfig  # noqa: E402
from settling.tasks.panda.task import PandaTask  # noqa: E402

MINI = Path(__file__).parent / "fixtures" / "panda_mini" / "panda"


@pytest.fixture(scope="module")
def mini():
    return P.load(MINI)


def _matrix(quat):
    x, y, z, w = quat
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _angle(Ra, Rb):
    return math.acos(max(-1.0, min(1.0, (np.trace(Ra.T @ Rb) - 1) / 2)))


def _hand(arm, q):
    """(position, rotation matrix) of panda_hand by pytorch-kinematics on the sphere URDF (independent of PyBullet)."""
    m = arm.chain.forward_kinematics(torch.tensor(q, dtype=torch.float64))["panda_hand"].get_matrix()[0].numpy()
    return m[:3, 3], m[:3, :3]


def test_a_copys_goal_reaches_the_moved_hand_pose_within_the_limits(mini):
    arm = SphereArm(MINI / "panda_spherized.urdf", fingers=FINGER_OPEN)
    lower, upper = joint_limits()
    cfg = D.DataConfig()
    solved = 0
    with Judge() as judge:
        ik = C.GoalIK(judge)
        for family in P.FAMILIES:
            for prob in mini[family]:
                target = C.grasp_target(judge, prob)
                assert target is not None and prob.obstacles[target].name.startswith(("Can", "Cube"))
                hand = ik.pose(prob.goal)
                rng = np.random.default_rng(prob.index)
                for _ in range(2):
                    pert = C.draw(prob, rng, cfg)
                    want = C.moved_goal_pose(hand, pert, target)
                    q, dp, da = ik.solve(prob.goal, want)
                    if dp > C.IK_POSITION_TOL or da > C.IK_ANGLE_TOL:
                        continue                       # out of reach: make_copy draws again
                    solved += 1
                    assert np.all(q >= lower) and np.all(q <= upper)
                    pos, rot = _hand(arm, q)
                    assert np.linalg.norm(pos - want[0]) <= C.IK_POSITION_TOL
                    assert _angle(rot, _matrix(want[1])) <= C.IK_ANGLE_TOL
                copy, counts = C.make_copy(prob, np.random.default_rng(7), cfg, judge, ik, 1)
                assert copy is not None and counts["draws"] == 1 + counts["ik"] + counts["ends"]
                assert copy.start == prob.start and copy.goal != prob.goal and copy.copy == 1
                assert C.ends_ok(copy, judge, cfg.max_goal_depth)
                judge.set_scene(copy)
                assert judge.excess(copy.goal) == 0                      # the judge passes the goal as a last waypoint
                for p, t in ((prob, prob.obstacles[target]), (copy, copy.obstacles[target])):
                    pos, rot = _hand(arm, p.goal)
                    Rt = _matrix(t.orientation)
                    rel = (Rt.T @ (pos - np.array(t.position)), Rt.T @ rot)
                    if p is prob:
                        before = rel
                assert np.linalg.norm(rel[0] - before[0]) <= 2 * C.IK_POSITION_TOL   # the grasp is kept
                assert _angle(rel[1], before[1]) <= 2 * C.IK_ANGLE_TOL
    assert solved >= 30                                                  # of 42 draws


def test_a_zero_perturbation_gives_back_the_original_goal_and_scene(mini):
    with Judge() as judge:
        ik = C.GoalIK(judge)
        for family in P.FAMILIES:
            prob = mini[family][0]
            zero = C.Perturbation.zero(len(prob.obstacles))
            pose = C.moved_goal_pose(ik.pose(prob.goal), zero, C.grasp_target(judge, prob))
            q, dp, da = ik.solve(prob.goal, pose)
            assert tuple(float(v) for v in q) == prob.goal and dp == 0 and da == 0
            assert C.apply(prob, zero, 1).obstacles == prob.obstacles


def test_a_goal_that_an_arm_link_touches_is_refused_whatever_its_depth(mini):
    prob = next(p for p in mini["cage"] if p.index == 1)                 # its fingers touch the cube at the goal
    with Judge() as judge:
        assert C.ends_ok(prob, judge, 0.02)
        judge.set_scene(prob)
        judge.detect(prob.goal)
        elbow = judge.p.getLinkState(judge.robot, judge.links["panda_link4"], physicsClientId=judge.cid)[4]
        post = P.Primitive("post", "box", (0.02, 0.02, 0.02), tuple(elbow), (0.0, 0.0, 0.0, 1.0))
        touched = replace(prob, obstacles=prob.obstacles + (post,))
        judge.set_scene(touched)
        assert not any(judge.detect(touched.start)) and judge.contacts(touched.goal)   # the start is still free
        assert not C.ends_ok(touched, judge, 1.0)                        # link 4 is not the hand: no depth allows it
        assert judge.excess(touched.goal) > 0                              # ... and the judge rejects that goal


def _fake_train(per_family=50):
    return {f: [P.Problem(f, i, (), (0.0,) * 7, (0.0,) * 7) for i in range(1, per_family + 1)] for f in P.FAMILIES}


def test_the_validation_split_is_a_fixed_permutation_by_the_data_seed_alone():
    train = _fake_train()
    held = D.heldout_originals(train, D.DataConfig())
    assert len(held) == 140 and held <= {(p.family, p.index) for p in C.originals(train)}
    for other in (D.DataConfig(variants=1, repeats=1, chunk=3), D.DataConfig(planner=PlannerConfig(max_checks=10)),
                  D.DataConfig(shift=0.1, jitter=0.0)):
        assert D.heldout_originals(train, other) == held
    shuffled = {f: list(reversed(ps)) for f, ps in reversed(list(train.items()))}
    assert D.heldout_originals(shuffled, D.DataConfig()) == held           # the split's order plays no part
    assert D.heldout_originals(train, D.DataConfig(seed=1)) != held


def test_the_clusters_are_single_linkage_at_the_rms_threshold():
    base = np.zeros((16, 7))
    step = D.CLUSTER_RMS * 0.9                                           # each link just inside the threshold
    chain = [base + k * step for k in range(3)]                          # 0 to 2 steps apart: one cluster by linkage
    far = base + 10.0
    assert D.clusters(np.stack(chain)) == 1
    assert D.clusters(np.stack([*chain, far])) == 2
    assert D.clusters(np.stack([base, base + D.CLUSTER_RMS * 1.1])) == 2
    assert D.clusters(np.zeros((0, 16, 7))) == 0


def test_a_killed_build_resumes_from_its_last_chunk_and_no_test_problem_is_used(tmp_path, monkeypatch):
    data = D.DataConfig(variants=1, repeats=1, heldout=0.3, chunk=3, planner=PlannerConfig(max_checks=3000, workers=2))

    def task(cache, d=data):
        return PandaTask(PandaConfig(cache_dir=str(cache), test_per_family=2, data=d),
                         problems=P.split(P.load(MINI), 2, 0), robot=MINI / "panda_spherized.urdf", progress=False)

    real, calls = D._build_chunk, []

    def dies_in_the_second(items, *a, **k):
        calls.append([p.id for _, p in items])
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(items, *a, **k)

    monkeypatch.setattr(D, "_build_chunk", dies_in_the_second)
    with pytest.raises(KeyboardInterrupt):
        task(tmp_path / "a").training_set()
    left = sorted((tmp_path / "a" / "panda").glob("panda-train-*-chunk3-*.pt"))
    assert [p.name[-6:] for p in left] == ["000.pt"]                      # the first chunk is kept
    calls.clear()
    monkeypatch.setattr(D, "_build_chunk", lambda items, *a, **k: calls.append(1) or real(items, *a, **k))
    t = task(tmp_path / "a")
    d, path = t.training_set()
    assert len(calls) == 2 and path.is_file()                              # chunks 1 and 2 of 3 (7 originals)
    assert not list((tmp_path / "a" / "panda").glob("panda-train-*-chunk*.pt"))   # removed once the set is stored
    whole, path2 = task(tmp_path / "b", replace(data, chunk=7)).training_set()
    assert path2.name == path.name and whole["problems"] == d["problems"]
    assert torch.equal(whole["paths"], d["paths"]) and torch.equal(whole["problem"], d["problem"])
    assert torch.equal(whole["heldout"], d["heldout"])
    s = d["stats"]
    assert s["chunks"] == 3 and sum(r["originals"] for r in s["per_family"].values()) == 7
    assert s["plans"] == len(d["problems"]) and s["valid"] == len(d["paths"])
    for f, r in s["per_family"].items():
        assert r["problems"] == r["originals"] + r["copies"] and r["plans"] == r["problems"]
        assert r["demonstrations"] <= r["plans"] and 0 <= r["clusters_median"] <= r["demonstrations"]
    tests = {(p.family, p.index) for p in t.problems["test"]}
    assert len(tests) == 14 and not tests & {(q["family"], q["index"]) for q in d["problems"]}
    val = t.contexts("validation")
    assert len(val) == 2 and all(t.problem(val, i).copy == 0 for i in range(len(val)))      # round(0.3 x 7)
