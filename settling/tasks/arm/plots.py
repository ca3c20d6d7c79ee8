"""Figures of the arm's report: example paths, the arm drawn at every waypoint among the discs."""
from __future__ import annotations

import textwrap

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from settling.tasks.arm.core import forward_kinematics, judge  # noqa: E402


def examples(ctx, paths: dict, labels: dict, g) -> plt.Figure:
    """One row per context, one column per method: the arm at each waypoint (light to dark), the discs; the title
    says whether the judge passes the path."""
    names = list(paths)
    fig, axes = plt.subplots(len(ctx), len(names), figsize=(2.2 * len(names), 2.2 * len(ctx)), squeeze=False)
    reach = sum(g.links) * 1.05
    for i in range(len(ctx)):
        one = ctx[[i]]
        for j, name in enumerate(names):
            ax = axes[i][j]
            path = one.path(paths[name][i: i + 1].to(one.start.dtype))
            valid = bool(judge(path, one, g)["valid"][0])
            joints = forward_kinematics(path[0], g.links).detach().numpy()            # (W, 4, 2)
            for w, pose in enumerate(joints):
                ax.plot(pose[:, 0], pose[:, 1], "-", color=plt.cm.viridis(w / max(1, len(joints) - 1)), lw=1)
            for c, r, m in zip(one.centres[0], one.radii[0], one.mask[0]):
                if bool(m):
                    ax.add_patch(Circle((float(c[0]), float(c[1])), float(r), color="0.4", alpha=0.6))
            ax.set_xlim(-reach, reach), ax.set_ylim(-reach, reach)
            ax.set_aspect("equal"), ax.set_xticks([]), ax.set_yticks([])
            if i == 0:
                ax.set_title(textwrap.fill(labels[name], 28), fontsize=6)
            ax.text(0.02, 0.02, "valid" if valid else "invalid", transform=ax.transAxes, fontsize=6,
                    color="C2" if valid else "C3")
    fig.tight_layout()
    return fig
