"""Figures of the paper's task (Evidence I and IV). Every function returns a ``matplotlib.figure.Figure``
(the animation writes a GIF); the caller saves or logs it."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from settling.tasks.geometric.core import CLEARANCE, ENERGY_RADIUS, NOMINAL_CENTRES, RADIUS, is_valid  # noqa: E402
from settling.tasks.paths import GOAL, START  # noqa: E402

COLOURS = {"mean": "tab:red", "denoise": "tab:orange", "descent": "tab:purple", "settling": "tab:green",
           "upper": "tab:blue", "lower": "tab:cyan"}


def as_numpy(x):
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def scene_handles(*, modes: bool = False) -> list:
    """Legend entries for what ``draw_scene`` draws (proxy artists, nothing is added to an axis)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    return [Line2D([], [], ls="none", marker="o", color="k", ms=5, label=f"start A {START}"),
            Line2D([], [], ls="none", marker="*", color="k", ms=9, label=f"goal B {GOAL}"),
            Patch(color="0.35", alpha=0.6, lw=0, label=f"obstacle (radius {RADIUS:.2f})"),
            Line2D([], [], ls=":", color="0.2", lw=0.8, label=f"validity limit (radius {RADIUS + CLEARANCE:.2f})"),
            Line2D([], [], ls="--", color="0.5", lw=0.8, label=f"barrier energy acts inside (radius {ENERGY_RADIUS:.2f})")]


def draw_scene(ax, centres, *, title: str | None = None, labels: bool = True) -> None:
    """Obstacles (filled, radius 0.25), the validity limit (dotted, 0.27: a valid path keeps every
    waypoint outside it) and the barrier radius (dashed, 0.30: the energy is zero outside it); the
    start A (circle) and goal B (star) on top of any path. ``scene_handles()`` explains them in a legend."""
    for cx, cy in as_numpy(centres).reshape(-1, 2):
        ax.add_patch(Circle((cx, cy), RADIUS, color="0.35", alpha=0.6, lw=0))
        ax.add_patch(Circle((cx, cy), RADIUS + CLEARANCE, fill=False, ls=":", color="0.2", lw=0.8))
        ax.add_patch(Circle((cx, cy), ENERGY_RADIUS, fill=False, ls="--", color="0.5", lw=0.8))
    ax.plot(*START, "ko", ms=5, zorder=5)
    ax.plot(*GOAL, "k*", ms=9, zorder=5)
    ax.set_xlim(-1.15, 1.15)
    ax.set_ylim(-1.0, 1.0)
    ax.set_aspect("equal")
    if labels:
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    if title:
        ax.set_title(title, fontsize=10)


def _legend_right(ax, handles, **kw) -> None:
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False, **kw)


def legend_below(fig, handles, ncol: int | None = None) -> None:
    """One legend for a row of panels, under them (the caller leaves room with tight_layout(rect=...))."""
    fig.legend(handles=handles, loc="lower center", ncol=ncol or min(len(handles), 5), fontsize=8, frameon=False)


def environment(ctx, modes) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(7.5, 4))
    draw_scene(ax, ctx.centres[0], title="Geometric environment (nominal context)")
    upper, lower = modes
    h_up, = ax.plot(upper[:, 0], upper[:, 1], "-", color=COLOURS["upper"], label="designated mode (upper)")
    h_lo, = ax.plot(lower[:, 0], lower[:, 1], "-", color=COLOURS["lower"], label="designated mode (lower)")
    _legend_right(ax, [h_up, h_lo, *scene_handles()])
    return fig


def mean_collapse(ctx, modes, mean_path) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(7.5, 4))
    draw_scene(ax, ctx.centres[0], title="Conditional mean collapse: the mean of two valid modes is invalid")
    upper, lower = modes
    h_up, = ax.plot(upper[:, 0], upper[:, 1], "-", color=COLOURS["upper"], alpha=0.7, label="valid mode (upper)")
    h_lo, = ax.plot(lower[:, 0], lower[:, 1], "-", color=COLOURS["lower"], alpha=0.7, label="valid mode (lower)")
    valid = bool(is_valid(torch.as_tensor(mean_path)[None], ctx[:1])[0])
    h_mean, = ax.plot(mean_path[:, 0], mean_path[:, 1], "o-", color=COLOURS["mean"], ms=3,
                      label=f"conditional mean ({'valid' if valid else 'invalid'})")
    d = np.linalg.norm(mean_path[:, None, :] - as_numpy(ctx.centres[0])[None], axis=-1).min(1) - RADIUS
    bad = d < CLEARANCE
    h_bad, = ax.plot(mean_path[bad, 0], mean_path[bad, 1], "x", color="k", ms=6, zorder=4,
                     label=f"invalid waypoints ({int(bad.sum())} of {len(bad)})")
    _legend_right(ax, [h_up, h_lo, h_mean, h_bad, *scene_handles()])
    return fig


def describe_context(ctx, b: int = 0, seed: int | None = None) -> str:
    """Which context panel ``b`` shows: 'nominal context' when the obstacles sit at the nominal
    centres, else their centres; and the context seed (``seed``, else read from ``ctx.seeds``)."""
    centres = as_numpy(ctx.centres[b])
    if seed is None and getattr(ctx, "seeds", None) is not None:
        seed = int(ctx.seeds[b])
    if centres.shape == np.shape(NOMINAL_CENTRES) and np.allclose(centres, NOMINAL_CENTRES):
        where = "nominal context, obstacles at (-0.4, 0) and (0.4, 0)"
    else:
        where = "obstacles at " + " and ".join(f"({cx:.2f}, {cy:.2f})" for cx, cy in centres)
    return where + ("" if seed is None else f"; context seed {seed}")


def operator_comparison(ctx, paths: dict, labels: dict, *, title: str | None = None,
                        context_seed: int | None = None) -> plt.Figure:
    """One panel per method on context 0 of ``ctx``. The title above the panels says which context
    that is (read from ``ctx``; ``context_seed`` overrides the seed read from ``ctx.seeds``), unless
    ``title`` replaces it."""
    from matplotlib.lines import Line2D
    fig, axes = plt.subplots(1, len(paths), figsize=(3.6 * len(paths), 3.9), squeeze=False)
    for i, (ax, (name, wp)) in enumerate(zip(axes[0], paths.items())):
        wp = as_numpy(wp)
        d = np.linalg.norm(wp[:, None, :] - as_numpy(ctx.centres[0])[None], axis=-1).min() - RADIUS
        verdict = "valid" if d >= CLEARANCE else "invalid"
        draw_scene(ax, ctx.centres[0], title=f"{labels[name]}\nmin clearance {d:.3f} ({verdict})")
        ax.plot(wp[:, 0], wp[:, 1], "o-", color=COLOURS.get(name, "k"), ms=2.5)
        if i:
            ax.set_ylabel("")
    if title is None:
        what = "Four-operator comparison" if len(paths) == 4 else "Operator comparison"
        title = f"{what} ({describe_context(ctx, seed=context_seed)})"
    fig.suptitle(title, fontsize=10)
    n_wp = len(as_numpy(next(iter(paths.values()))))
    path_h = Line2D([], [], marker="o", ms=2.5, color="0.3", label=f"method's path ({n_wp} waypoints)")
    legend_below(fig, [path_h, *scene_handles()], ncol=6)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return fig


def dynamics_snapshots(ctx, traj, snapshots, *, lr: float | None = 0.006, sigma: float | None = 0.025,
                       title: str | None = None) -> plt.Figure:
    """The path at the steps in ``snapshots`` (negative: counted from the end). ``lr`` and ``sigma``
    name the run's settings in the title (defaults: the paper's dynamics figure)."""
    traj = as_numpy(traj)
    snaps = [k if k >= 0 else len(traj) - 1 for k in snapshots]
    snaps = [min(k, len(traj) - 1) for k in snaps]
    fig, axes = plt.subplots(1, len(snaps), figsize=(3.0 * len(snaps), 3.3), squeeze=False)
    for i, (ax, k) in enumerate(zip(axes[0], snaps)):
        draw_scene(ax, ctx.centres[0], title=f"step {k}")
        ax.plot(traj[k, :, 0], traj[k, :, 1], "o-", color=COLOURS["settling"], ms=2)
        if i:
            ax.set_ylabel("")
    if title is None:
        settings = ", ".join(s for s in (None if lr is None else f"lr {lr:g}",
                                          None if sigma is None else f"tie-break sigma {sigma:g}") if s)
        title = f"Settling dynamics ({describe_context(ctx)}" + (f"; {settings})" if settings else ")")
    fig.suptitle(title, fontsize=10)
    from matplotlib.lines import Line2D
    path_h = Line2D([], [], marker="o", ms=2, color=COLOURS["settling"], label="settling state at that step")
    legend_below(fig, [path_h, *scene_handles()], ncol=6)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    return fig


def robustness_sweeps(rows) -> plt.Figure:
    fig, axes = plt.subplots(2, 2, figsize=(9, 6), sharex="col")
    for col, kind in enumerate(("jitter", "sigma")):
        pts = [r for r in rows if r["sweep"] == kind]
        x = [r[kind] for r in pts]
        axes[0, col].plot(x, [100 * r["valid"] / r["n"] for r in pts], "o-", color=COLOURS["settling"])
        axes[0, col].set_ylim(80, 101)
        axes[0, col].set_ylabel("collision-free success (%)")
        axes[0, col].set_title(f"{kind} sweep ({'sigma 0.30' if kind == 'jitter' else 'jitter 0.08'}), "
                               f"{pts[0]['n']} seeds/point", fontsize=10)
        axes[1, col].plot(x, [r["clearance_median"] for r in pts], "o-", label="median")
        axes[1, col].plot(x, [r["clearance_q05"] for r in pts], "s--", label="5th percentile")
        axes[1, col].axhline(CLEARANCE, color="r", lw=0.8, ls=":", label="validity threshold 0.02")
        axes[1, col].set_ylabel("min clearance")
        axes[1, col].set_xlabel("obstacle jitter" if kind == "jitter" else "tie-break sigma")
        axes[1, col].legend(fontsize=8)
    fig.tight_layout()
    return fig


def energy_convergence(histories: dict) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, e in histories.items():
        if e is None:
            continue
        e = as_numpy(e)[0]
        ax.plot(np.arange(len(e)), np.maximum(e, 1e-12), label=label)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("method's own energy (log)")
    ax.set_title("Numerical convergence diagnostic (nominal context)\nnot a certificate of Lemma 1", fontsize=10)
    ax.legend(fontsize=8)
    return fig


def ambiguity_paper(single: dict) -> plt.Figure:
    a = np.asarray(single["alpha"])
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    axes[0].step(a, 1 - np.asarray(single["mean_valid"], float), where="mid", label="mean aggregate", color=COLOURS["mean"])
    axes[0].step(a, 1 - np.asarray(single["settling_valid"], float), where="mid", label="settling", color=COLOURS["settling"])
    axes[0].set_ylabel("collision (1) / valid (0)")
    axes[0].set_xlabel("ambiguity offset alpha")
    axes[0].legend(fontsize=8)
    axes[0].set_title("Collision outcome", fontsize=10)
    axes[1].step(a, np.asarray(single["committed"], float), where="mid", color=COLOURS["settling"])
    axes[1].set_xlabel("ambiguity offset alpha")
    axes[1].set_ylabel("committed (|y[20]| > 0.15)")
    axes[1].set_title("Binary single-run commitment (one shared rng)", fontsize=10)
    fig.tight_layout()
    return fig


def commitment_probability(prob: list) -> plt.Figure:
    a = np.array([p["alpha"] for p in prob])
    p = np.array([p_["p"] for p_ in prob])
    lo = np.array([p_["wilson_lo"] for p_ in prob])
    hi = np.array([p_["wilson_hi"] for p_ in prob])
    up = np.array([p_["upper"] / p_["n"] for p_ in prob])
    val = np.array([p_["valid"] / p_["n"] for p_ in prob])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.fill_between(a, lo, hi, alpha=0.25, color=COLOURS["settling"], label="Wilson 95% interval")
    ax.plot(a, p, "o-", color=COLOURS["settling"], ms=3, label="P(committed)")
    ax.plot(a, up, "^--", color=COLOURS["upper"], ms=3, label="P(upper branch)")
    ax.plot(a, val, "s:", color="k", ms=3, label="P(valid)")
    ax.set_xlabel("ambiguity offset alpha")
    ax.set_ylabel("fraction of seeds")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"Commitment probability over {prob[0]['n']} seeds per alpha", fontsize=10)
    ax.legend(fontsize=8)
    return fig


def reduced_landscape(centres=((-0.4, 0.0), (0.4, 0.0)), lam_obs=80.0, lam_goal=2.0, n=241) -> plt.Figure:
    """A single point's energy: 80 sum relu(0.30 - d)^2 + 2 |p - goal|^2 (for intuition only)."""
    xs = np.linspace(-1.25, 1.25, n)
    ys = np.linspace(-1.05, 1.05, n)
    X, Y = np.meshgrid(xs, ys)
    E = lam_goal * ((X - GOAL[0]) ** 2 + (Y - GOAL[1]) ** 2)
    for cx, cy in centres:
        d = np.sqrt((X - cx) ** 2 + (Y - cy) ** 2 + 1e-8)
        E += lam_obs * np.maximum(ENERGY_RADIUS - d, 0.0) ** 2
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    cs = ax.contourf(X, Y, E, levels=40, cmap="viridis")
    fig.colorbar(cs, ax=ax, label=f"E(p) = {lam_obs:g} sum relu({ENERGY_RADIUS:.2f} - d)^2 + {lam_goal:g} |p - B|^2")
    for cx, cy in centres:
        ax.add_patch(Circle((cx, cy), RADIUS, fill=False, color="w", lw=1))
        ax.add_patch(Circle((cx, cy), ENERGY_RADIUS, fill=False, color="w", ls="--", lw=0.8))
    ax.plot(*GOAL, "w*", ms=10)
    ax.set_xlabel("x of the point p")
    ax.set_ylabel("y of the point p")
    ax.set_aspect("equal")
    ax.set_title("Reduced 2-D landscape of one point p (intuition only)\n"
                 "white: obstacle (solid) and barrier radius 0.30 (dashed); star: goal B", fontsize=9)
    return fig


def settling_animation(ctx, traj, path: Path, every: int = 2, fps: int = 20) -> Path:
    """GIF of the settling trajectory, one frame per ``every`` steps."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    traj = as_numpy(traj)
    fig, ax = plt.subplots(figsize=(6, 4))
    draw_scene(ax, ctx.centres[0])
    (line,) = ax.plot([], [], "o-", color=COLOURS["settling"], ms=3)
    text = ax.text(-1.1, 0.88, "", fontsize=9)
    frames = list(range(0, len(traj), every)) + [len(traj) - 1]

    def update(k):
        line.set_data(traj[k, :, 0], traj[k, :, 1])
        text.set_text(f"step {k}")
        return line, text

    FuncAnimation(fig, update, frames=frames, blit=True).save(str(path), writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path
