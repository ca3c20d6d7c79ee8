"""The Panda experiment's figures: success per family, success against compute per family, and the arm's path
in the scene rendered headless by PyBullet's TinyRenderer (a PNG strip of configurations along the path, and a GIF)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from settling.tasks.panda.judge import FINGER_OPEN, pybullet_modules, interpolate, robot_urdf  # noqa: E402
from settling.tasks.panda.problems import ARM, FAMILIES  # noqa: E402

GRASP_LINK = 11                  # panda_grasptarget in pybullet_data's Panda URDF


def success_per_family(metrics: dict, labels: dict, title: str | None = None) -> Figure:
    """Bars of each row's strict success per family and overall, from a run's metrics (or anything of their shape:
    ``overall[row]['success']``, ``per_family[family][row]['success']``); a family a row lacks is left empty."""
    names = list(metrics["overall"])
    fig = Figure(figsize=(12, 6))
    ax = fig.add_subplot(111)
    width = 0.8 / len(names)
    groups = [*FAMILIES, "overall"]
    colours = matplotlib.colormaps["tab20"]
    for k, n in enumerate(names):
        vals = [metrics["per_family"].get(f, {}).get(n, {}).get("success", np.nan) for f in FAMILIES]
        vals.append(metrics["overall"][n]["success"])
        ax.bar(np.arange(len(groups)) + (k - (len(names) - 1) / 2) * width, vals, width, label=labels.get(n, n),
               color=colours(k % 20))
    ax.set_xticks(np.arange(len(groups)), groups, rotation=20)
    ax.set_ylabel("strict success (the returned path passes the judge)")
    ax.set_ylim(0, 1)
    if title:
        ax.set_title(title)
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.2))
    fig.tight_layout()
    return fig


def success_vs_compute(curves: dict, labels: dict) -> Figure:
    fig = Figure(figsize=(14, 7))
    panels = [*FAMILIES, "overall"]
    axes = [fig.add_subplot(2, 4, i + 1) for i in range(len(panels))]
    colours = matplotlib.colormaps["tab20"]
    for k, (n, rows) in enumerate(curves.items()):
        x = [max(1.0, r["net_evals_per_context"] + r["grad_evals_per_context"]) for r in rows]
        for ax, f in zip(axes, panels):
            y = [r["success"] if f == "overall" else r["per_family"].get(f, np.nan) for r in rows]
            ax.plot(x, y, "o-", ms=3, label=labels.get(n, n), color=colours(k % 20))
    for ax, f in zip(axes, panels):
        ax.set_xscale("log")
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(f, fontsize=9)
        ax.set_xlabel("network + gradient evaluations / problem", fontsize=7)
    axes[0].set_ylabel("strict success")
    axes[-1].legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    return fig


class Renderer:
    """A second PyBullet world with the Panda's visual meshes and a scene's primitives, drawn by TinyRenderer."""

    def __init__(self, width: int = 320, height: int = 240):
        self.p, _ = pybullet_modules()
        self.cid = self.p.connect(self.p.DIRECT)
        self.robot = self.p.loadURDF(robot_urdf(), useFixedBase=True, physicsClientId=self.cid)
        for j in (9, 10):
            self.p.resetJointState(self.robot, j, FINGER_OPEN, physicsClientId=self.cid)
        self.size = (width, height)
        self.bodies = []

    def set_scene(self, problem) -> None:
        p, cid = self.p, self.cid
        for b in self.bodies:
            p.removeBody(b, physicsClientId=cid)
        self.bodies = []
        for prim in problem.obstacles:
            if prim.kind == "box":
                vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[d / 2 for d in prim.dims], rgbaColor=[0.6, 0.5, 0.4, 1],
                                          physicsClientId=cid)
            else:
                vis = p.createVisualShape(p.GEOM_CYLINDER, radius=prim.dims[1], length=prim.dims[0],
                                          rgbaColor=[0.3, 0.5, 0.7, 1], physicsClientId=cid)
            self.bodies.append(p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, basePosition=prim.position,
                                                 baseOrientation=prim.orientation, physicsClientId=cid))

    def pose(self, q) -> None:
        for j in range(ARM):
            self.p.resetJointState(self.robot, j, float(q[j]), physicsClientId=self.cid)

    def hand(self, q) -> np.ndarray:
        """The grasp target's world position (m) at the arm configuration ``q``."""
        self.pose(q)
        return np.array(self.p.getLinkState(self.robot, GRASP_LINK, computeForwardKinematics=True,
                                            physicsClientId=self.cid)[4])

    def frame(self, q) -> np.ndarray:
        p, cid = self.p, self.cid
        self.pose(q)
        w, h = self.size
        view = p.computeViewMatrix([0.5, -1.9, 1.6], [0.45, 0.0, 0.45], [0, 0, 1], physicsClientId=cid)   # from the side
        proj = p.computeProjectionMatrixFOV(50, w / h, 0.1, 10, physicsClientId=cid)
        img = p.getCameraImage(w, h, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=cid)[2]
        return np.asarray(img, dtype=np.uint8).reshape(h, w, 4)[..., :3]

    def close(self):
        if self.p.isConnected(self.cid):
            self.p.disconnect(self.cid)


def render_examples(task, ctx, examples: dict, metrics: dict, out_dir: Path, n: int) -> list:
    """For the first test problem of ``n`` families: each of the first, the best and the planner's paths as a PNG
    strip (5 configurations along it) and a GIF. Returns the files written."""
    from PIL import Image
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = [m for m in metrics["overall"] if m != "reference"]
    best = max(names, key=lambda m: metrics["overall"][m]["success"])
    show = list(dict.fromkeys([names[0], best, *(["reference"] if "reference" in examples else [])]))
    fams = ["bookshelf_tall", "cage", "table_pick", "box", "bookshelf_small", "bookshelf_thin", "table_under_pick"][:n]
    r = Renderer()
    written = []
    try:
        for fam in fams:
            rows = np.nonzero((ctx.family == FAMILIES.index(fam)).numpy())[0]
            if not len(rows):
                continue
            i = int(rows[0])
            prob = task.problem(ctx, i)
            r.set_scene(prob)
            for m in show:
                path = examples[m][i].numpy()
                qs = interpolate(path, 0.05)
                picks = np.linspace(0, len(qs) - 1, 5).round().astype(int)
                strip = np.concatenate([r.frame(qs[k]) for k in picks], 1)
                stem = f"path_{fam}_{prob.index:04d}_{m}"
                Image.fromarray(strip).save(out_dir / f"{stem}.png")
                frames = [Image.fromarray(r.frame(q)) for q in qs[np.linspace(0, len(qs) - 1, min(len(qs), 40)).round().astype(int)]]
                frames[0].save(out_dir / f"{stem}.gif", save_all=True, append_images=frames[1:], duration=80, loop=0)
                written += [out_dir / f"{stem}.png", out_dir / f"{stem}.gif"]
    finally:
        r.close()
    return written
