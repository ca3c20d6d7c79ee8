"""Figures of the learned models on the paper's task: paths on a few contexts, energy landscapes, and
what a model draws in TensorBoard while it trains (``training_figures``)."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from settling.energies.base import Energy  # noqa: E402
from settling.methods.settling import Settling  # noqa: E402
from settling.models.base import Proposal  # noqa: E402
from settling.operator import OperatorConfig  # noqa: E402
from settling.tasks.geometric.core import NOMINAL_CENTRES, custom_contexts, is_valid  # noqa: E402
from settling.tasks.geometric.data import training_contexts  # noqa: E402
from settling.tasks.geometric.plots import describe_context, legend_below, as_numpy, draw_scene, scene_handles  # noqa: E402


def context_grid(ctx, paths: dict, max_contexts: int = 6, *, title: str | None = None) -> plt.Figure:
    """Small multiples: one row per labelled method, one column per context (up to ``max_contexts``).
    Each panel shows one path on its scene; an invalid path (the validity rule of ``tasks.geometric``)
    gets an x at its waypoint closest to an obstacle and the panel says "invalid". All panels share
    axes that show every path whole."""
    n = min(len(ctx), max_contexts)
    labels = list(paths)
    rows = len(labels)
    fig, axes = plt.subplots(rows, n, figsize=(2.3 * n + 1.2, 2.0 * rows + 0.9), squeeze=False,
                             sharex=True, sharey=True)
    shown = ctx[torch.arange(n, device=ctx.centres.device)]
    like = dict(dtype=ctx.centres.dtype, device=ctx.centres.device)
    ymax = max([1.0] + [float(np.abs(as_numpy(wp[:n])[..., 1]).max()) + 0.08 for wp in paths.values()])
    for r, label in enumerate(labels):
        wps = as_numpy(paths[label][:n])
        valid = as_numpy(is_valid(torch.as_tensor(wps, **like), shown))
        colour = f"C{r % 10}"
        for b in range(n):
            ax = axes[r, b]
            draw_scene(ax, ctx.centres[b], title=f"context seed {int(ctx.seeds[b])}" if r == 0 else None)
            wp = wps[b]
            ax.plot(wp[:, 0], wp[:, 1], color=colour, lw=1.4, zorder=3)
            if not valid[b]:
                centres = as_numpy(ctx.centres[b]).reshape(-1, 2)
                k = int((np.linalg.norm(wp[:, None, :] - centres[None], axis=-1).min(1)).argmin())
                ax.plot(wp[k, 0], wp[k, 1], "x", color="k", ms=8, mew=2.0, zorder=10)
            ax.text(0.03, 0.04, "valid" if valid[b] else "invalid", transform=ax.transAxes, fontsize=7,
                    color="tab:green" if valid[b] else "tab:red")
            ax.set_ylim(-ymax, ymax)
            ax.set_xlabel("")
            ax.set_ylabel("")
            ax.tick_params(labelsize=6)
        axes[r, 0].set_ylabel(f"{label}\n({int(valid.sum())}/{n} valid)", fontsize=8)
    handles = [Line2D([], [], ls="none", marker="x", color="k", ms=8, mew=2, label="invalid path (at its worst waypoint)"),
               *scene_handles()]
    legend_below(fig, handles, ncol=3)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.8 / (2.0 * rows + 0.9) + 0.03, 1, 1))
    return fig


def landscape_slices(energies: dict, ctx, space, knots=(2, 4), extent=1.2, n=61, *,
                     cbar_label: str | None = None) -> plt.Figure:
    """Each energy on a 2-D slice of state space: the heights at knots x = -0.4 and x = +0.4
    (the two obstacles), all other heights 0. Four basins = above/below each obstacle. Each panel has
    its own colour scale (a critic's units are arbitrary), labelled ``cbar_label``."""
    g = torch.linspace(-extent, extent, n, dtype=torch.float64)
    A, B = torch.meshgrid(g, g, indexing="xy")
    states = torch.zeros(n * n, space.dim, dtype=torch.float64)
    states[:, knots[0]], states[:, knots[1]] = A.reshape(-1), B.reshape(-1)
    rep = ctx[torch.zeros(n * n, dtype=torch.long)]
    knot_x = getattr(space, "knots", None)
    kx = [f"{knot_x[k]:+.2f}" if knot_x is not None else f"knot {k}" for k in knots]
    fig, axes = plt.subplots(1, len(energies), figsize=(4.2 * len(energies), 3.6))
    for ax, (name, energy) in zip(np.atleast_1d(axes), energies.items()):
        with torch.no_grad():
            E = as_numpy(energy(states, rep)).reshape(n, n)
        cs = ax.contourf(as_numpy(A), as_numpy(B), E, levels=30, cmap="viridis")
        fig.colorbar(cs, ax=ax, label=cbar_label or "E(s, c) on the slice (own scale per panel)")
        ax.set_xlabel(f"spline height at x = {kx[0]}")
        ax.set_ylabel(f"spline height at x = {kx[1]}")
        ax.set_title(name, fontsize=10)
        ax.set_aspect("equal")
    fig.suptitle(f"Energies on a 2-D slice of the state space: the spline heights at x = {kx[0]} and x = {kx[1]} vary, "
                 f"every other height is 0 ({describe_context(ctx)})", fontsize=9)
    fig.tight_layout()
    return fig




def training_figures(task, model) -> dict:
    """What a model makes of a few training contexts, drawn every ``trainer.figure_every`` steps: a critic's
    landscape and the paths settled on it (tie-break from a fixed generator), or a proposal's paths."""
    ctx = training_contexts(task.cfg.data, 6)
    if isinstance(model, Energy):
        op = OperatorConfig(tie_break="generator")
        wp = Settling(task.space, task.mean_proposal(), model, op)(ctx, torch.Generator().manual_seed(0)).paths
        return {"landscape": landscape_slices({"critic": model}, custom_contexts([NOMINAL_CENTRES]), task.space),
                "settled_under_critic": context_grid(ctx, {"settled (critic)": wp.detach()})}
    if isinstance(model, Proposal):
        with torch.no_grad():
            paths = task.space.decode(model(ctx.features().float()).double())
        return {"proposal_paths": context_grid(ctx, {"mlp proposal": paths})}
    return {}
