"""Figures of the slalom report: validity against K, validity against compute, example paths."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402


def _np(x):
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def validity_vs_k(ks, per_k: dict, labels: dict) -> plt.Figure:
    """Validity per method against K, with Wilson 95% intervals as error bars."""
    fig, ax = plt.subplots(figsize=(9, 4))
    names = list(per_k[str(ks[0])]["methods"])
    for i, name in enumerate(names):
        v = np.array([per_k[str(k)]["methods"][name]["validity"] for k in ks])
        ci = np.array([per_k[str(k)]["methods"][name]["wilson95"] for k in ks])
        ax.errorbar(np.array(ks) + 0.03 * (i - len(names) / 2), v, yerr=np.abs(ci.T - v), marker="o", ms=4,
                    capsize=2, label=labels[name][0], color=f"C{i}")
    ax.set_xlabel("number of obstacles K")
    ax.set_ylabel("validity (Wilson 95%)")
    ax.set_xticks(ks)
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def pareto(row: dict, sweep: dict, labels: dict, k: int) -> plt.Figure:
    """Validity against network evaluations per context at K = k: each method a point, each settling
    method also a curve over its number of steps. Marker size grows with the median length ratio."""
    fig, ax = plt.subplots(figsize=(9, 4))
    for i, (name, r) in enumerate(row["methods"].items()):
        x = max(r["net_evals_per_context"], r["grad_evals_per_context"], 1)
        ax.scatter([x], [r["validity"]], color=f"C{i}", s=40, zorder=3, label=labels[name][0])
        if name in sweep:
            pts = sweep[name]
            ax.plot([max(p["net_evals_per_context"], p["steps"], 1) for p in pts], [p["validity"] for p in pts],
                    "--", color=f"C{i}", lw=1, alpha=0.7)
    ax.set_xscale("log")
    ax.set_xlabel("network (or energy-gradient) evaluations per context")
    ax.set_ylabel(f"validity at K = {k}")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return fig


def draw_slalom(ax, centres, radii, mask, clearance=0.02, title=None) -> None:
    for (cx, cy), r, m in zip(_np(centres), _np(radii), _np(mask)):
        if m > 0:
            ax.add_patch(Circle((cx, cy), r, color="0.35", alpha=0.6, lw=0))
            ax.add_patch(Circle((cx, cy), r + clearance, fill=False, ls=":", color="0.2", lw=0.7))
    ax.plot(-1, 0, "ko", ms=4)
    ax.plot(1, 0, "k*", ms=8)
    ax.set_xlim(-1.1, 1.1)
    ax.set_ylim(-0.6, 0.6)
    ax.set_aspect("equal")
    if title:
        ax.set_title(title, fontsize=9)


def examples(ctx, paths: dict, labels: dict) -> plt.Figure:
    """One row per method, one column per context: the method's path (solid: valid, dashed: not)."""
    from settling.envs.slalom import is_valid
    n, m = len(ctx), len(paths)
    fig, axes = plt.subplots(m, n, figsize=(2.6 * n, 1.7 * m), squeeze=False)
    for i, (name, wp) in enumerate(paths.items()):
        ok = _np(is_valid(wp[:n], ctx))
        for b in range(n):
            ax = axes[i, b]
            draw_slalom(ax, ctx.centres[b], ctx.radii[b], ctx.mask[b], title=f"seed {int(ctx.seeds[b])}" if i == 0 else None)
            p = _np(wp[b])
            ax.plot(p[:, 0], p[:, 1], "-" if ok[b] else "--", color=f"C{i}", lw=1.2)
            ax.set_xticks([])
            ax.set_yticks([])
            if b == 0:
                ax.set_ylabel(labels[name][0], fontsize=6, rotation=0, ha="right", va="center")
    fig.tight_layout()
    return fig
