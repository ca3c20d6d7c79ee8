"""The Panda's differentiable geometry against independent references:

- forward kinematics (pytorch-kinematics on the sphere model's URDF) puts the hand, link 7, link 4 and,
  with the fingers placed at the judge's opening, both fingers where PyBullet puts them on its own Panda
  URDF, to 1e-6 m; the finger spheres then cover PyBullet's finger meshes to 3 mm (the URDF's own
  placement leaves 2.3 cm uncovered);
- the sphere centres are each link's pose applied to its spheres' offsets, the same with and without a
  gradient, and that gradient passes finite differences;
- the signed distance to a rotated box and a rotated cylinder equals the distance to a dense sampling of
  their surfaces (negative inside), to the sampling's spacing; on the real pairs alone it is the same;
- the sphere model is not exactly conservative (the meshes stick out of a few spheres by up to about
  2 cm): on random configurations in the two fixture scenes, every configuration whose spheres clear
  every primitive by 2 cm is free for the judge.
"""
import math
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("pytorch_kinematics")
pytest.importorskip("pybullet")
from settling.errors import ConfigError  # noqa: E402
from settling.tasks.panda import problems as P  # noqa: E402
from settling.tasks.panda.judge import FINGER_OPEN, Judge  # noqa: E402
from settling.tasks.panda.kinematics import (Scene, SphereArm, primitive_tensors, real_pair_distance,  # noqa: E402
                                            signed_distance)

FIX = Path(__file__).parent / "fixtures" / "panda"


def fixture(family, index):
    return P.load_problem(FIX, family, index)


@pytest.fixture(scope="module")
def arm():
    return SphereArm(FIX / "panda_spherized.urdf", fingers=FINGER_OPEN)


def test_forward_kinematics_matches_pybullet(arm):
    import pybullet as p
    rng = np.random.default_rng(1)
    home = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
    with Judge() as judge:
        judge.set_scene(P.Problem("none", 1, (), home, home))
        qs = judge.lower + (judge.upper - judge.lower) * rng.random((20, 7))
        poses = arm.chain.forward_kinematics(torch.tensor(qs))
        for i, q in enumerate(qs):
            judge.contacts(q)
            for name, link in (("panda_hand", 8), ("panda_link7", 6), ("panda_link4", 3), ("panda_leftfinger", 9),
                               ("panda_rightfinger", 10)):
                ours = poses[name].get_matrix()[i, :3, 3].numpy()
                theirs = p.getLinkState(judge.robot, link, computeForwardKinematics=True, physicsClientId=judge.cid)[4]
                assert np.allclose(ours, theirs, atol=1e-6)
    assert arm.centres(torch.tensor(qs)).shape == (20, len(arm.radii), 3) and len(arm.radii) == 59



def test_sphere_centres_are_each_links_pose_applied_to_its_offsets_with_a_true_gradient(arm):
    """``centres`` against each sphere's link pose from the chain's dict of poses, sphere by sphere, with and
    without a gradient (two code paths, the same numbers), and its gradient against finite differences."""
    rng = np.random.default_rng(2)
    qs = torch.tensor(rng.uniform(-1.5, 1.5, (6, 7)))
    poses = arm.chain.forward_kinematics(qs)
    want = torch.stack([poses[link].transform_points(arm.offsets[s][None, None].expand(len(qs), 1, 3))[:, 0]
                        for s, link in enumerate(arm.links)], 1)
    assert torch.allclose(arm.centres(qs), want, atol=1e-12)
    assert torch.equal(arm.centres(qs), arm.centres(qs.clone().requires_grad_()).detach())   # both paths, same bits
    assert arm.centres(qs.reshape(2, 3, 7)).shape == (2, 3, 59, 3)
    weights = torch.tensor(rng.normal(size=(2, 59, 3)))
    assert torch.autograd.gradcheck(lambda q: (arm.centres(q) * weights).sum(), (qs[:2].clone().requires_grad_(),))

def _mesh_gap(arm, link, qs):
    """The largest distance (m) of a vertex of PyBullet's collision mesh of ``link`` outside ``arm``'s spheres."""
    import pybullet as p
    gap = 0.0
    with Judge() as judge:
        (shape,) = p.getCollisionShapeData(judge.robot, link, physicsClientId=judge.cid)
        lines = Path(shape[4].decode()).read_text().splitlines()
        local = np.array([[float(v) for v in ln.split()[1:4]] for ln in lines if ln.startswith("v ")]) * shape[3]
        rot = lambda quat: np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)  # noqa: E731
        local = local @ rot(shape[6]).T + shape[5]             # in the link's inertial frame, where PyBullet puts it
        for q in qs:
            judge.contacts(q)
            pos, orn = p.getLinkState(judge.robot, link, computeForwardKinematics=True, physicsClientId=judge.cid)[:2]
            world = local @ rot(orn).T + pos
            centres = arm.centres(torch.tensor(q)).numpy()
            out = np.linalg.norm(world[:, None] - centres[None], axis=-1) - arm.radii.numpy()[None]
            gap = max(gap, out.min(1).max())
    return gap


def test_the_finger_spheres_cover_the_judges_finger_meshes(arm):
    rng = np.random.default_rng(2)
    with Judge() as judge:
        qs = judge.lower + (judge.upper - judge.lower) * rng.random((5, 7))
    for link in (9, 10):
        assert _mesh_gap(arm, link, qs) < 0.003
    assert _mesh_gap(SphereArm(FIX / "panda_spherized.urdf"), 9, qs[:1]) > 0.015    # the URDF's own 6.5 cm


def test_finger_placement_errors_name_the_problem(tmp_path):
    with pytest.raises(ConfigError, match="fingers must be an opening"):
        SphereArm(FIX / "panda_spherized.urdf", fingers=0.2)
    text = (FIX / "panda_spherized.urdf").read_text().replace("panda_rightfinger", "panda_other")
    (tmp_path / "one.urdf").write_text(text)
    with pytest.raises(ConfigError, match="found 1"):
        SphereArm(tmp_path / "one.urdf", fingers=FINGER_OPEN)


def surface_points(kind, dims, n=120):
    """Dense points on a primitive's surface in its own frame."""
    u = np.linspace(-1, 1, n)
    a, b = np.meshgrid(u, u)
    if kind == "box":
        h = np.array(dims) / 2
        faces = []
        for axis in range(3):
            for sign in (-1, 1):
                pts = np.zeros((n * n, 3))
                others = [k for k in range(3) if k != axis]
                pts[:, axis] = sign * h[axis]
                pts[:, others[0]] = a.ravel() * h[others[0]]
                pts[:, others[1]] = b.ravel() * h[others[1]]
                faces.append(pts)
        return np.concatenate(faces)
    height, radius = dims
    t = np.linspace(0, 2 * math.pi, 4 * n, endpoint=False)
    z = np.linspace(-height / 2, height / 2, n)
    tt, zz = np.meshgrid(t, z)
    side = np.stack((radius * np.cos(tt).ravel(), radius * np.sin(tt).ravel(), zz.ravel()), 1)
    rr, t2 = np.meshgrid(np.linspace(0, radius, n), t)
    caps = [np.stack((rr.ravel() * np.cos(t2).ravel(), rr.ravel() * np.sin(t2).ravel(), np.full(rr.size, s * height / 2)), 1)
            for s in (-1, 1)]
    return np.concatenate([side, *caps])


@pytest.mark.parametrize("kind,dims", [("box", (0.3, 0.1, 0.2)), ("cylinder", (0.25, 0.06))])
def test_signed_distance_equals_the_distance_to_the_surface(kind, dims):
    quat = np.array([0.2, -0.4, 0.1, 0.85]); quat /= np.linalg.norm(quat)
    prim = P.Primitive("x", kind, dims, (0.4, -0.2, 0.5), tuple(quat))
    scene = Scene([prim])
    rng = np.random.default_rng(0)
    pts = np.array(prim.position) + rng.uniform(-0.3, 0.3, (200, 3))
    d = scene.distance(torch.tensor(pts))[:, 0].numpy()
    x, y, z, w = quat
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    surface = surface_points(kind, dims) @ R.T + np.array(prim.position)
    brute = np.sqrt(((pts[:, None] - surface[None]) ** 2).sum(-1)).min(1)
    local = (pts - prim.position) @ R
    if kind == "box":
        inside = np.all(np.abs(local) < np.array(dims) / 2, 1)
    else:
        inside = (np.hypot(local[:, 0], local[:, 1]) < dims[1]) & (np.abs(local[:, 2]) < dims[0] / 2)
    assert inside.any() and (~inside).any()
    assert np.allclose(np.abs(d), brute, atol=4e-3) and np.all((d < 0) == inside)



def test_the_real_pairs_distance_is_the_padded_one_on_real_pairs_and_inf_on_the_padding():
    """Two scenes of 2 and 3 primitives of both kinds, padded to 4: ``real_pair_distance`` (each pair with its
    own kind's formula) equals ``signed_distance`` (every padded pair, both formulas) on the real pairs."""
    rng = np.random.default_rng(3)

    def prim(kind):
        quat = rng.normal(size=4)
        dims = (0.3, 0.1, 0.2) if kind == "box" else (0.25, 0.06)
        return P.Primitive("x", kind, dims, tuple(rng.uniform(-0.3, 0.3, 3)), tuple(quat / np.linalg.norm(quat)))

    scenes = [[prim("box"), prim("cylinder")], [prim("cylinder"), prim("box"), prim("box")]]
    t = [primitive_tensors(sc, 4) for sc in scenes]
    t = {k: torch.stack([x[k] for x in t]) for k in t[0]}
    pts = torch.tensor(rng.uniform(-0.5, 0.5, (2, 50, 3)))
    want = signed_distance(pts, t["position"], t["rotation"], t["half"], t["is_box"])
    got = real_pair_distance(pts, t["position"], t["rotation"], t["half"], t["is_box"], t["real"])
    real = t["real"][:, None].expand_as(got)
    assert torch.allclose(got[real], want[real], atol=1e-12) and torch.isinf(got[~real]).all()
    assert int(real[0, 0].sum()) == 2 and int(real[1, 0].sum()) == 3

def test_two_centimetres_of_sphere_clearance_is_free_for_the_judge(arm):
    rng = np.random.default_rng(0)
    checked = 0
    with Judge(self_collision=False) as judge:        # the scene's contacts: the sphere model covers no self-collision
        for prob in (fixture("cage", 1), fixture("table_pick", 58)):
            judge.set_scene(prob)
            judge.allowed = {}
            qs = judge.lower + (judge.upper - judge.lower) * rng.random((300, 7))
            clear = (Scene(prob.obstacles).distance(arm.centres(torch.tensor(qs))) - arm.radii[:, None]).amin((-1, -2))
            for q in qs[(clear > 0.02).numpy()]:
                assert judge.excess(q) == 0
                checked += 1
    assert checked > 100
