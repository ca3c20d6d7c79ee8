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
from settling.tasks.geometric.plots import _describe_context, _legend_below, _np, draw_scene, scene_handles  # noqa: E402


def _grid_styles(labels) -> dict:
    """Line style per label of ``context_grid``. Labels ``"proposal+energy"`` get one colour per energy
    and one style per proposal: the first proposal thick, solid and pale underneath, later ones thin
    and dashed on top, so that two nearly equal paths (the MLP proposal is close to the mean) both
    show. Any other label gets its own colour."""
    labels = list(labels)
    parts = [lab.split("+", 1) for lab in labels]
    if not labels or any(len(p) != 2 for p in parts):
        return {lab: dict(color=f"C{i}", lw=1.2, ls="-", alpha=1.0, zorder=3) for i, lab in enumerate(labels)}
    proposals = list(dict.fromkeys(p for p, _ in parts))
    energies = list(dict.fromkeys(e for _, e in parts))
    looks = [dict(lw=3.2, ls="-", alpha=0.45), dict(lw=1.2, ls="--", alpha=1.0), dict(lw=1.0, ls=":", alpha=1.0)]
    return {lab: dict(color=f"C{energies.index(e)}", zorder=3 + proposals.index(p),
                      **looks[min(proposals.index(p), len(looks) - 1)]) for lab, (p, e) in zip(labels, parts)}


def context_grid(ctx, paths: dict, max_contexts: int = 6, *, title: str | None = None) -> plt.Figure:
    """Up to ``max_contexts`` contexts side by side, each with every labelled path overlaid. An
    invalid path (the validity rule of ``tasks.geometric``) gets an x at its waypoint closest to an
    obstacle; the axes grow to show every path whole."""
    n = min(len(ctx), max_contexts)
    styles = _grid_styles(paths)
    fig, axes = plt.subplots(1, n, figsize=(2.9 * n, 3.2), squeeze=False)
    shown = ctx[torch.arange(n, device=ctx.centres.device)]
    like = dict(dtype=ctx.centres.dtype, device=ctx.centres.device)
    valid = {label: _np(is_valid(torch.as_tensor(_np(wp[:n]), **like), shown)) for label, wp in paths.items()}
    ymax = max([1.0] + [float(np.abs(_np(wp[:n])[..., 1]).max()) + 0.08 for wp in paths.values()])
    for b, ax in enumerate(axes[0]):
        ok = sum(bool(v[b]) for v in valid.values())
        draw_scene(ax, ctx.centres[b], title=f"context seed {int(ctx.seeds[b])}: {ok}/{len(paths)} valid")
        centres = _np(ctx.centres[b]).reshape(-1, 2)
        for label, wp in paths.items():
            wp = _np(wp[b])
            st = styles[label]
            ax.plot(wp[:, 0], wp[:, 1], **st)
            if not valid[label][b]:
                k = int((np.linalg.norm(wp[:, None, :] - centres[None], axis=-1).min(1)).argmin())
                ax.plot(wp[k, 0], wp[k, 1], "x", color=st["color"], ms=9, mew=2.2, zorder=10)
        ax.set_ylim(-ymax, ymax)
        if b:
            ax.set_ylabel("")
    handles = [Line2D([], [], **{k: v for k, v in st.items() if k != "zorder"}, label=label)
               for label, st in styles.items()]
    handles += [Line2D([], [], ls="none", marker="x", color="k", ms=8, mew=2, label="invalid path (at its worst waypoint)"),
                *scene_handles()]
    _legend_below(fig, handles, ncol=min(len(handles), 6))
    rows = -(-len(handles) // min(len(handles), 6))
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.045 * rows + 0.02, 1, 1))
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
            E = _np(energy(states, rep)).reshape(n, n)
        cs = ax.contourf(_np(A), _np(B), E, levels=30, cmap="viridis")
        fig.colorbar(cs, ax=ax, label=cbar_label or "E(s, c) on the slice (own scale per panel)")
        ax.set_xlabel(f"spline height at x = {kx[0]}")
        ax.set_ylabel(f"spline height at x = {kx[1]}")
        ax.set_title(name, fontsize=10)
        ax.set_aspect("equal")
    fig.suptitle(f"Energies on a 2-D slice of the state space: the spline heights at x = {kx[0]} and x = {kx[1]} vary, "
                 f"every other height is 0 ({_describe_context(ctx)})", fontsize=9)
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
