"""The Panda task's problems and validity judge, against facts independent of the code:

- the parser reads the MoveIt files as written (start, goal, primitive types, sizes and poses, checked
  against the numbers in the fixture files themselves);
- the split holds out exactly 50 of each family's problems, disjoint from the training ones;
- interpolation inserts the closed-form number of configurations, no joint step above the resolution;
- the judge (PyBullet on the Panda's meshes): an empty scene is free; a box around the hand collides;
  a path out of the URDF's joint limits is invalid; the cage goal really touches its cube, and only the
  goal rule clears it, up to the goal's own depth;
- on table_pick 58 the straight line from start to goal is free at 0.02 rad.
"""
from pathlib import Path

import numpy as np
import pytest

from settling.tasks.panda import problems as P

pytest.importorskip("pybullet")
from settling.tasks.panda.judge import Judge, interpolate, joint_limits  # noqa: E402

FIX = Path(__file__).parent / "fixtures" / "panda"


def fixture(family, index):
    return P.load_problem(FIX, family, index)


def test_parser_reads_the_files_as_written():
    cage = fixture("cage", 1)
    assert cage.start == (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
    text = (FIX / "problems" / "cage_panda" / "request0001.yaml").read_text()
    assert f"position: {cage.goal[0]!r}" in text and f"position: {cage.goal[6]!r}" in text
    cube = next(o for o in cage.obstacles if o.name == "Cube1")
    assert cube.kind == "box" and cube.dims == (0.07, 0.07, 0.07)
    assert repr(cube.position[0]) in (FIX / "problems" / "cage_panda" / "scene0001.yaml").read_text()
    kinds = {o.kind for o in fixture("table_pick", 58).obstacles}
    assert kinds <= {"box", "cylinder"} and len(cage.obstacles) == 8


def test_split_holds_out_half_of_every_family_disjointly():
    fake = {f: [P.Problem(f, i, (), (0.0,) * 7, (0.0,) * 7) for i in range(1, 101)] for f in P.FAMILIES}
    train, test = P.split(fake)
    for f in P.FAMILIES:
        assert len(test[f]) == 50 and len(train[f]) == 50
        assert not {p.index for p in test[f]} & {p.index for p in train[f]}
    assert P.split(fake)[1] == test                      # the same permutation every time


def test_interpolation_closed_form():
    w = np.array([[0.0] * 7, [0.1, 0, 0, 0, 0, 0, -0.05], [0.1, 0.1, 0, 0, 0, 0, -0.05]])
    q = interpolate(w, 0.02)
    assert len(q) == 1 + 5 + 5 and np.allclose(q[0], w[0]) and np.allclose(q[5], w[1]) and np.allclose(q[-1], w[2])
    assert np.abs(np.diff(q, axis=0)).max() <= 0.02 + 1e-12
    with pytest.raises(ValueError, match="waypoints must be"):
        interpolate(np.zeros((3, 6)), 0.02)


def test_judge_on_built_scenes_and_limits():
    home = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
    empty = P.Problem("none", 1, (), home, home)
    with Judge() as judge:
        judge.set_scene(empty)
        assert judge.check(np.array([home])).valid
        beyond = np.array([home, [*home[:3], 0.2, *home[4:]]])           # joint 4's URDF upper limit is 0
        v = judge.check(beyond)
        assert not v.in_limits and not v.valid
        import pybullet as p
        judge.contacts(home)                                                     # puts the arm at home
        hand = p.getLinkState(judge.robot, 8, computeForwardKinematics=True, physicsClientId=judge.cid)[0]
        box = P.Primitive("around_hand", "box", (0.3, 0.3, 0.3), tuple(hand), (0.0, 0.0, 0.0, 1.0))
        judge.set_scene(P.Problem("none", 2, (box,), home, (0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0)))
        assert judge.excess(home) > 0 and not judge.check(np.array([home])).valid


def test_goal_contact_rule_on_the_cage_grasp():
    cage = fixture("cage", 1)
    with Judge(goal_slack=0.0) as judge:
        judge.set_scene(cage)
        touching = judge.contacts(cage.goal)
        assert touching and {judge.bodies[b] for _, b in touching} == {"Cube1"}    # the finger on the target
        assert judge.excess(cage.goal) == 0 and judge.check(np.array([cage.goal])).valid
        pair, depth = next(iter(touching.items()))
        judge.allowed = {pair: depth - 0.002}                    # allow 2 mm less than the goal's own depth
        assert judge.excess(cage.goal) == pytest.approx(0.002)
        judge.allowed = {}
        assert not judge.check(np.array([cage.goal])).valid   # without the rule the goal is a collision


def test_a_free_straight_line():
    prob = fixture("table_pick", 58)
    with Judge(resolution=0.02) as judge:
        judge.set_scene(prob)
        v = judge.check(np.array([prob.start, prob.goal]))
    assert v.valid and v.checked > 50


def test_joint_limits_from_the_urdf_are_the_judges():
    lower, upper = joint_limits()
    with Judge() as judge:
        assert np.array_equal(lower, judge.lower) and np.array_equal(upper, judge.upper)
    assert upper[3] == 0.0 and lower[5] == -0.0873                       # the file's numbers, as written


def test_contacts_set_the_arm_as_joint_by_joint_resets_do():
    """The judge sets the 7 joints in one call; the state, and so every contact, is that of PyBullet's
    one-joint ``resetJointState`` at each joint (the reference), on random and near-goal configurations."""
    cage = fixture("cage", 1)
    rng = np.random.default_rng(0)
    with Judge() as judge:
        judge.set_scene(cage)
        p, cid = judge.p, judge.cid
        qs = np.concatenate((rng.uniform(judge.lower, judge.upper, (100, 7)),
                             np.asarray(cage.goal) + 0.05 * rng.standard_normal((100, 7))))
        touching = 0
        for q in qs:
            got = judge.contacts(q)
            assert [p.getJointState(judge.robot, j, physicsClientId=cid)[0] for j in range(7)] == q.tolist()
            for j in range(7):
                p.resetJointState(judge.robot, j, float(q[j]), physicsClientId=cid)
            p.performCollisionDetection(physicsClientId=cid)
            want = {}
            for c in p.getContactPoints(bodyA=judge.robot, physicsClientId=cid):
                if c[2] in judge.bodies and c[8] < 0:
                    want[c[3], c[2]] = max(want.get((c[3], c[2]), 0.0), -c[8])
            assert got == want
            touching += bool(got)
        assert 20 < touching < 180                                   # both kinds of configuration were checked


def test_self_collision_is_pybullets_own_check_on_the_pairs_moveit_checks():
    """The judge's self-contacts, from one collision pass with MoveIt's disabled pairs filtered out, are those that
    PyBullet's pairwise ``getClosestPoints`` (the reference) finds on every pair the SRDF does not disable; the
    starts and goals are free of them; and without ``self_collision`` the arm may pass through itself."""
    from settling.tasks.panda.judge import NEVER_COLLIDE
    rng = np.random.default_rng(1)
    home = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
    with Judge() as judge:
        p, cid, links = judge.p, judge.cid, judge.links
        judge.set_scene(P.Problem("none", 1, (), home, home))
        shaped = [i for i in links.values() if p.getCollisionShapeData(judge.robot, i, physicsClientId=cid)]
        disabled = {frozenset((links[a], links[b])) for a, b in NEVER_COLLIDE}
        checked = [(a, b) for i, a in enumerate(shaped) for b in shaped[i + 1:] if frozenset((a, b)) not in disabled]
        assert len(checked) == 21                               # 11 links with geometry, 55 pairs, 34 disabled
        colliding = 0
        for q in rng.uniform(judge.lower, judge.upper, (300, 7)):
            _, own = judge.detect(q)
            want = set()
            for a, b in checked:
                if any(c[8] < 0 for c in p.getClosestPoints(judge.robot, judge.robot, 0.0, linkIndexA=a,
                                                            linkIndexB=b, physicsClientId=cid)):
                    want.add((min(a, b), max(a, b)))
            assert set(own) == want
            colliding += bool(own)
            if own:
                v = judge.check(np.array([q]))
                assert not v.valid and v.self_collision
        assert 10 < colliding < 290                               # both kinds of configuration were checked
        for family in ("cage", "table_pick"):
            prob = fixture(family, 1 if family == "cage" else 58)
            assert not judge.detect(prob.start)[1] and not judge.detect(prob.goal)[1]
        folded = next(q for q in rng.uniform(judge.lower, judge.upper, (300, 7)) if judge.detect(q)[1])
    with Judge(self_collision=False) as judge:
        judge.set_scene(P.Problem("none", 1, (), home, home))
        assert judge.detect(folded)[1] == {} and judge.check(np.array([folded])).valid


def test_the_goal_contact_is_allowed_only_to_the_hand_on_the_last_segment():
    cage = fixture("cage", 1)
    goal = np.asarray(cage.goal)
    with Judge() as judge:
        judge.set_scene(cage)
        assert judge.allowed and all(link in judge.hand for link, _ in judge.allowed)
        assert judge.excess(goal) == 0 and judge.excess(goal, allow_goal=False) > 0
        assert judge.check(np.array([goal, goal])).valid              # the one segment is the last
        assert not judge.check(np.array([goal, goal, goal])).valid    # the first waypoint is not on it
    with Judge(goal_rule="path") as judge:                            # the rule before: anywhere on the path
        judge.set_scene(cage)
        assert judge.check(np.array([goal, goal, goal])).valid
    with pytest.raises(Exception, match="goal_rule"):
        Judge(goal_rule="anywhere")
