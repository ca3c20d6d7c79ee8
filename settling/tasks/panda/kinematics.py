"""The Panda's differentiable geometry: batched forward kinematics by ``pytorch-kinematics`` on the sphere
model that ships with the problems (``panda_spherized.urdf``: the Panda's links and joints, each link's
collision geometry a few spheres, 59 in all, with the fingers fixed), and the signed distance of every
sphere to a scene's boxes and cylinders. The energies read only this; the judge reads only PyBullet.

That URDF fixes each finger 6.5 cm from the hand's axis; the judge's Panda holds them open at 4 cm
(``judge.FINGER_OPEN``), so its finger meshes reach up to 2.3 cm past the spheres, towards the grasp target.
``SphereArm(fingers=...)`` moves the two fixed finger joints to the judge's opening: the task does.
"""
from __future__ import annotations

import contextlib
import io
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Sequence

import torch

from settling.errors import ConfigError
from settling.tasks.panda.problems import ARM, ARM_JOINTS, HAND_LINKS


def _pk():
    try:
        import pytorch_kinematics
    except ImportError:
        raise ConfigError("the Panda task needs pytorch-kinematics: pip install -e '.[panda]'") from None
    return pytorch_kinematics


class SphereArm:
    """``centres(q)`` (..., S, 3): the world positions of the sphere model's S spheres at arm angles q (..., 7);
    ``radii`` (S,); ``links`` the link of each sphere."""

    def __init__(self, urdf: Path, dtype=torch.float64, fingers: float | None = None):
        """``fingers``: each finger joint's offset along its axis (m from the hand's axis); None keeps the URDF's."""
        text = Path(urdf).read_bytes()
        if fingers is not None:
            text = _place_fingers(text, float(fingers), urdf)
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            self.chain = _pk().build_chain_from_urdf(text).to(dtype=dtype)     # its parser prints unknown tags
        names = self.chain.get_joint_parameter_names()
        if names != list(ARM_JOINTS):
            raise ConfigError(f"{urdf}: expected the 7 Panda arm joints as its only moving joints, got {names}")
        links, offsets, radii = [], [], []
        for link in ET.fromstring(text).findall("link"):
            for col in link.findall("collision"):
                sphere = col.find("geometry/sphere")
                if sphere is None:
                    continue
                origin = col.find("origin")
                xyz = [float(v) for v in origin.get("xyz").split()] if origin is not None else [0.0, 0.0, 0.0]
                links.append(link.get("name"))
                offsets.append(xyz)
                radii.append(float(sphere.get("radius")))
        if not radii:
            raise ConfigError(f"{urdf} has no collision spheres")
        self.links = links
        self.link_names = sorted(set(links), key=links.index)
        self.offsets = torch.tensor(offsets, dtype=dtype)                          # (S, 3) in each link's frame
        self.radii = torch.tensor(radii, dtype=dtype)
        self.index = torch.tensor([self.link_names.index(n) for n in links])     # (S,) -> link
        self.hand_spheres = torch.tensor([n in HAND_LINKS for n in links])        # (S,) the hand's and fingers' spheres
        self.dtype = dtype
        self.frames = self.chain.get_frame_indices(*self.link_names)                    # (L,) the links' frames
        if not torch.equal(torch.sort(self.index).values, self.index):
            raise ConfigError(f"{urdf}: each link's collision spheres must be listed together, link by link")
        self.link_offsets = [self.offsets[self.index == l] for l in range(len(self.link_names))]   # (n_l, 3)
        # Each link's bounding sphere, about the mean of its spheres' centres (a rigid motion keeps both): the
        # broad phase of ``energy.near_pairs``.
        L = len(self.link_names)
        member = torch.nn.functional.one_hot(self.index, L).T.to(dtype)                 # (L, S)
        self.link_mean = member / member.sum(1, keepdim=True)                            # (L, S) averages
        centre = self.link_mean @ self.offsets                                           # (L, 3) in the link frames
        reach = (self.offsets - centre[self.index]).norm(dim=1) + self.radii
        self.link_radius = torch.stack([reach[self.index == l].max() for l in range(L)])
        size = int(member.sum(1).max())
        self.link_spheres = torch.full((L, size), -1, dtype=torch.long)                  # (L, n) sphere ids, -1 pad
        for l in range(L):
            ids = torch.nonzero(self.index == l).flatten()
            self.link_spheres[l, : len(ids)] = ids

    def centres(self, q: torch.Tensor) -> torch.Tensor:
        if q.shape[-1] != ARM:
            raise ValueError(f"q must end in {ARM} joint angles, got shape {tuple(q.shape)}")
        lead = q.shape[:-1]
        # Every frame's pose as one tensor, the links' picked by one index (the chain's dict of poses made one
        # full-size zero tensor per link in the backward pass: twice the time).
        poses = self.chain.forward_kinematics_tensor(q.reshape(-1, ARM).to(self.dtype))[self.frames]  # (L, N, 4, 4)
        if torch.is_grad_enabled() and q.requires_grad:
            m = poses.transpose(0, 1)                                                    # (N, L, 4, 4)
            rot, shift = m[..., :3, :3].index_select(1, self.index), m[..., :3, 3].index_select(1, self.index)  # (N, S, 3, 3), (N, S, 3)
            c = (rot @ self.offsets[..., None]).squeeze(-1) + shift
        else:   # no gradient: link by link, with no gather of the rotations (the same numbers, a third faster)
            c = torch.cat([_apply(poses[l, :, None], o) for l, o in enumerate(self.link_offsets)], 1)
        return c.reshape(*lead, len(self.radii), 3)


def _apply(pose: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """(N, n, 3): the points ``offsets`` (n, 3) of a link's frame in the world, at its poses (N, 1, 4, 4): R o + t,
    summed in the order of a 3 x 3 matrix product's."""
    rot, shift = pose[..., :3, :3], pose[..., :3, 3]
    return (rot[..., 0] * offsets[:, None, 0] + rot[..., 1] * offsets[:, None, 1] + rot[..., 2] * offsets[:, None, 2]
            + shift)


FINGER_LINKS = ("panda_leftfinger", "panda_rightfinger")


def _place_fingers(text: bytes, opening: float, urdf) -> bytes:
    """The URDF with each fixed finger joint's origin moved to ``opening`` along the joint's axis (its other
    components kept)."""
    if not 0 <= opening <= 0.05:
        raise ConfigError(f"fingers must be an opening in [0, 0.05] m (the Panda's range), got {opening}")
    root = ET.fromstring(text)
    moved = 0
    for joint in root.findall("joint"):
        if joint.find("child").get("link") not in FINGER_LINKS:
            continue
        origin, axis = joint.find("origin"), joint.find("axis")
        xyz = torch.tensor([float(v) for v in origin.get("xyz").split()], dtype=torch.float64)
        a = torch.tensor([float(v) for v in axis.get("xyz").split()], dtype=torch.float64)
        a = a / a.norm()
        xyz = xyz - a * (a @ xyz) + a * opening
        origin.set("xyz", " ".join(repr(round(float(v), 12)) for v in xyz))
        moved += 1
    if moved != 2:
        raise ConfigError(f"{urdf}: expected one joint for each of {list(FINGER_LINKS)}, found {moved}")
    return ET.tostring(root)


def _quat_matrix(quat: torch.Tensor) -> torch.Tensor:
    """(P, 3, 3) rotations of unit quaternions (P, 4) given as (x, y, z, w)."""
    x, y, z, w = quat.unbind(-1)
    return torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1).reshape(-1, 3, 3)


def primitive_tensors(primitives: Sequence, pad_to: int, dtype=torch.float64) -> dict:
    """One scene's primitives as tensors padded to ``pad_to``: position (P, 3), rotation (P, 3, 3), half (P, 3)
    (a box's half sides; a cylinder's (radius, radius, half height)), is_box (P,) and real (P,) (False: padding,
    a unit box far away)."""
    n = len(primitives)
    if n > pad_to:
        raise ValueError(f"{n} primitives do not fit pad_to={pad_to}")
    position = torch.full((pad_to, 3), 100.0, dtype=dtype)
    quat = torch.tensor([[0.0, 0.0, 0.0, 1.0]] * pad_to, dtype=dtype)
    half = torch.ones(pad_to, 3, dtype=dtype)
    is_box = torch.ones(pad_to, dtype=torch.bool)
    for i, p in enumerate(primitives):
        position[i] = torch.tensor(p.position, dtype=dtype)
        quat[i] = torch.tensor(p.orientation, dtype=dtype)
        half[i] = torch.tensor([d / 2 for d in p.dims] if p.kind == "box" else [p.dims[1], p.dims[1], p.dims[0] / 2],
                               dtype=dtype)
        is_box[i] = p.kind == "box"
    return {"position": position, "rotation": _quat_matrix(quat / quat.norm(dim=-1, keepdim=True)), "half": half,
            "is_box": is_box, "real": torch.arange(pad_to) < n}


def _local_distance(local: torch.Tensor, half: torch.Tensor, is_box: torch.Tensor) -> torch.Tensor:
    """The signed distance of points given in a primitive's frame (..., 3) to it (a box of half sides ``half``, or
    a cylinder of radius half[0] and half height half[2] along z), (...)."""
    return torch.where(is_box, _box_distance(local, half), _cylinder_distance(local, half))


def _box_distance(local: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    q = local.abs() - half
    return q.clamp(min=0).norm(dim=-1) + q.amax(-1).clamp(max=0)


def _cylinder_distance(local: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    radial = torch.sqrt(local[..., 0] ** 2 + local[..., 1] ** 2 + 1e-18) - half[..., 0]
    q = torch.stack((radial, local[..., 2].abs() - half[..., 2]), -1)
    return q.clamp(min=0).norm(dim=-1) + q.amax(-1).clamp(max=0)


def signed_distance(points: torch.Tensor, position, rotation, half, is_box) -> torch.Tensor:
    """(B, ..., P): the signed distance (negative inside) of points (B, ..., 3) to each of a scene's primitives,
    given per batch row as position (B, P, 3), rotation (B, P, 3, 3), half (B, P, 3), is_box (B, P)."""
    B, P = position.shape[:2]
    pts = points.reshape(B, -1, 3)                                                      # (B, N, 3)
    # local = R^T (x - c) = x R - c R, the second part once per primitive
    local = torch.einsum("bnj,bpji->bnpi", pts, rotation) - torch.einsum("bpj,bpji->bpi", position, rotation)[:, None]
    d = _local_distance(local, half[:, None], is_box[:, None])
    return d.reshape(*points.shape[:-1], P)


def real_pair_distance(points: torch.Tensor, position, rotation, half, is_box, real) -> torch.Tensor:
    """(B, N, P): ``signed_distance`` of points (B, N, 3) to each real primitive, +inf at the padding (``real``
    False), each pair computed with its own kind's distance alone: the scenes pad to 21 primitives and hold 7 to
    21, of both kinds, so this is a third of the work of every padded pair with both kinds' formulas."""
    B, N, _ = points.shape
    out = points.new_full((B, N, position.shape[1]), float("inf"))
    for box in (True, False):
        b, p = (real & (is_box == box)).nonzero(as_tuple=True)                        # (Q,) pairs of this kind
        if not len(b):
            continue
        local = torch.bmm(points[b] - position[b, p][:, None], rotation[b, p])          # (Q, N, 3) R^T (x - c)
        out[b, :, p] = (_box_distance if box else _cylinder_distance)(local, half[b, p][:, None])
    return out


def box_cylinder_distance(points: torch.Tensor, position, rotation, half, is_box) -> torch.Tensor:
    """(A,): the signed distance of each point (A, 3) to its own primitive (position (A, 3), rotation (A, 3, 3),
    half (A, 3), is_box (A,)): ``signed_distance`` pair by pair."""
    return _local_distance(_rotate(points - position, rotation), half, is_box)


def _rotate(v: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """(..., 3): v R for vectors v (..., 3) and rotations (..., 3, 3), written out: the same numbers as batched
    1 x 3 by 3 x 3 products (bmm, einsum), and faster than them for many vectors of one rotation each."""
    return v[..., 0, None] * rotation[..., 0, :] + v[..., 1, None] * rotation[..., 1, :] + \
        v[..., 2, None] * rotation[..., 2, :]


class Scene:
    """One scene's primitives; ``distance(points)`` (..., P): the signed distance of each point to each primitive."""

    def __init__(self, primitives: Sequence, dtype=torch.float64):
        if not primitives:
            raise ValueError("a Scene needs at least one primitive")
        self.t = primitive_tensors(primitives, len(primitives), dtype)

    def distance(self, points: torch.Tensor) -> torch.Tensor:
        t = self.t
        return signed_distance(points[None], t["position"][None], t["rotation"][None], t["half"][None],
                               t["is_box"][None])[0]
