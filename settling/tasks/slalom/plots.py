"""Figures of the slalom report: validity against K, validity against compute, example paths."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Patch  # noqa: E402

from settling.reporting.figures import MARKERS  # noqa: E402
from settling.tasks.slalom.core import is_valid  # noqa: E402


def _np(x):
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def _spread(points, factor: float = 1.12) -> list:
    """x positions for (x, y) points: those that coincide (same x within 1%, same y within 0.005) are
    spread symmetrically around their x by powers of ``factor`` (the x axis is logarithmic)."""
    xs = [x for x, _ in points]
    groups: list[list[int]] = []
    for i, (x, y) in enumerate(points):
        for g in groups:
            x0, y0 = points[g[0]]
            if abs(x - x0) <= 0.01 * max(abs(x0), 1e-12) and abs(y - y0) <= 0.005:
                g.append(i)
                break
        else:
            groups.append([i])
    for g in groups:
        for j, i in enumerate(g):
            xs[i] = points[i][0] * factor ** (j - (len(g) - 1) / 2)
    return xs




def pareto(row: dict, sweep: dict, labels: dict, k: int) -> plt.Figure:
    """Validity against network evaluations per context at K = k: each method of the table a point,
    and each method of the compute sweep a curve (over its settling steps, starts or sampling steps).
    Methods that land on the same point are drawn side by side (offset along x, each its own marker)
    and named in a note."""
    from collections import Counter
    fig, ax = plt.subplots(figsize=(9, 4.5))
    names = [n for n, r in row["methods"].items() if "success" in r]
    pts = [(max(row["methods"][n]["net_evals_per_context"], row["methods"][n]["grad_evals_per_context"], 1),
            row["methods"][n]["success"]) for n in names]
    xs = _spread(pts)
    for i, name in enumerate(names):
        if name in sweep and sweep[name]:
            # every sweep point as a dot, and the method's frontier (the best validity at or below each
            # compute) as the line: a sweep over starts and steps is not one monotone curve
            curve = sorted(sweep[name], key=lambda p: max(p["net_evals_per_context"], p["grad_evals_per_context"], 1))
            cx = [max(p["net_evals_per_context"], p["grad_evals_per_context"], 1) for p in curve]
            cy = np.maximum.accumulate([p["success"] for p in curve])
            ax.scatter(cx, [p["success"] for p in curve], color=f"C{i % 10}", s=8, alpha=0.7, zorder=2)
            ax.step(cx, cy, "--", where="post", color=f"C{i % 10}", lw=1, alpha=0.8)
        ax.scatter([xs[i]], [pts[i][1]], color=f"C{i % 10}", marker=MARKERS[i % len(MARKERS)], s=45, zorder=3,
                   edgecolors="k", linewidths=0.4, label=labels[name][0])
    shared = Counter((round(x, 6), round(y, 3)) for x, y in pts)
    notes = []
    for (x, y), c in shared.items():
        if c > 1:
            who = [labels[n][0] for n, p in zip(names, pts) if (round(p[0], 6), round(p[1], 3)) == (x, y)]
            notes.append(f"drawn side by side, same point\n({x:g} evals, validity {y:.3f}):\n  " + "\n  ".join(who))
    if notes:   # under the legend, outside the axes, so that it covers no point
        ax.text(1.02, 0.0, "\n".join(notes), transform=ax.transAxes, fontsize=6.5, va="bottom", color="0.25")
    ax.set_xscale("log")
    ax.set_xlabel("network (or energy-gradient) evaluations per context")
    ax.set_ylabel(f"validity at K = {k}")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3, which="both")
    ax.plot([], [], "--", color="0.4", lw=1, label="compute sweep: its points, and the best validity up to each compute")
    ax.legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return fig


def validity_vs_steps(rows_by_method: dict, labels: dict, k: int) -> plt.Figure:
    """Validity against the number of settling steps (log axis), each method's converged run (its stopping
    rule) as a separate marker at the right, annotated with the median steps it used."""
    fig, ax = plt.subplots(figsize=(8, 3.8))
    xs_all = [r["steps"] for rows in rows_by_method.values() for r in rows if r["steps"] != "converged"]
    right = max(xs_all) * 2.2 if xs_all else 1.0
    for i, (name, rows) in enumerate(rows_by_method.items()):
        fixed = [(r["steps"], r["success"]) for r in rows if r["steps"] != "converged"]
        conv = [r for r in rows if r["steps"] == "converged"]
        colour = f"C{i % 10}"
        if fixed:
            ax.plot(*zip(*fixed), marker=MARKERS[i % len(MARKERS)], ms=4, color=colour, label=labels[name][0])
        for r in conv:
            used = (r.get("steps_used") or {}).get("p50")
            ax.plot([right], [r["success"]], marker="*", ms=11, color=colour, ls="none")
            if used is not None:
                ax.annotate(f"{used:.0f} steps (median)", (right, r["success"]), textcoords="offset points",
                            xytext=(6, -3), fontsize=7, color=colour)
    ax.set_xscale("log")
    ax.axvline(right / 1.5, color="0.7", lw=0.8, ls=":")
    ax.set_xlabel("settling steps (star: run to convergence by the stopping rule)")
    ax.set_ylabel(f"validity at K = {k}")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return fig


def failure_split(per_k: dict, labels: dict) -> plt.Figure | None:
    """Per K, each multi-start row's failures as a stacked bar (share of the contexts): no start valid,
    settling broke it, selection. None when no row has the split."""
    ks = sorted(per_k, key=int)
    names = sorted({n for k in ks for n, r in per_k[k]["methods"].items() if "failures" in r.get("multistart", {})},
                   key=lambda n: list(per_k[ks[-1]]["methods"]).index(n) if n in per_k[ks[-1]]["methods"] else 0)
    if not names:
        return None
    fig, ax = plt.subplots(figsize=(min(12.0, 4.0 + 0.6 * len(ks) * len(names)), 4.2))
    width = 0.8 / len(names)
    parts = (("no_start", "no start valid", "0.55"), ("settling_broke", "settling broke it", "C3"),
             ("selection", "selection", "C1"))
    for j, name in enumerate(names):
        for i, k in enumerate(ks):
            f = per_k[k]["methods"].get(name, {}).get("multistart", {}).get("failures")
            if f is None:
                continue
            bottom, x = 0.0, i + (j - (len(names) - 1) / 2) * width
            for key, _, colour in parts:
                h = f[key] / f["n"]
                ax.bar(x, h, width * 0.9, bottom=bottom, color=colour, edgecolor="k", lw=0.3,
                       hatch=HATCHES[j % len(HATCHES)])
                bottom += h
    ax.set_xticks(range(len(ks)), [f"K = {k}" for k in ks])
    ax.set_ylabel("share of contexts failed")
    ax.grid(alpha=0.3, axis="y")
    first = ax.legend(handles=[Patch(facecolor=c, edgecolor="k", label=t) for _, t, c in parts], fontsize=7,
                      loc="upper left", title="where it failed", title_fontsize=7)
    ax.add_artist(first)
    ax.legend(handles=[Patch(facecolor="white", edgecolor="k", hatch=HATCHES[j % len(HATCHES)], label=labels[n][0])
                       for j, n in enumerate(names)], fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.1),
              title="bars, left to right", title_fontsize=7, ncol=1)
    fig.tight_layout()
    return fig


HATCHES = ("", "//", "..", "xx", "\\\\", "--", "++")


def draw_slalom(ax, centres, radii, mask, clearance=0.02, title=None) -> None:
    for (cx, cy), r, m in zip(_np(centres), _np(radii), _np(mask)):
        if m > 0:
            ax.add_patch(Circle((cx, cy), r, color="0.35", alpha=0.6, lw=0))
            ax.add_patch(Circle((cx, cy), r + clearance, fill=False, ls=":", color="0.2", lw=0.7))
    ax.plot(-1, 0, "ko", ms=4, zorder=5)
    ax.plot(1, 0, "k*", ms=8, zorder=5)
    ax.set_xlim(-1.1, 1.1)
    ax.set_ylim(-0.6, 0.6)
    ax.set_aspect("equal")
    if title:
        ax.set_title(title, fontsize=9)


def examples(ctx, paths: dict, labels: dict, *, k: int | None = None, clearance: float = 0.02) -> plt.Figure:
    """One row per method, one column per context: the method's path, solid when valid (every waypoint
    at least ``clearance`` from every obstacle), dashed when not; the legend says so. The title names
    K, the number of obstacles (``k``, else read from ``ctx.mask``)."""
    from matplotlib.lines import Line2D

    n, m = len(ctx), len(paths)
    if k is None:
        counts = sorted({int(c) for c in _np(ctx.mask).sum(1)})
        k_text = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
    else:
        k_text = str(k)
    ymax = max([0.6] + [float(np.abs(_np(wp[:n])[..., 1]).max()) + 0.05 for wp in paths.values()])
    row_h = 2.6 * (2 * ymax) / 2.2 + 0.25                  # an equal-aspect panel 2.6 in wide, plus a title
    fig, axes = plt.subplots(m, n, figsize=(2.6 * n, row_h * m + 0.8), squeeze=False)
    for i, (name, wp) in enumerate(paths.items()):
        ok = _np(is_valid(wp[:n], ctx, clearance))
        for b in range(n):
            ax = axes[i, b]
            draw_slalom(ax, ctx.centres[b], ctx.radii[b], ctx.mask[b], clearance=clearance,
                        title=f"seed {int(ctx.seeds[b])}" if i == 0 else None)
            p = _np(wp[b])
            ax.plot(p[:, 0], p[:, 1], "-" if ok[b] else "--", color=f"C{i}", lw=1.2)
            ax.set_ylim(-ymax, ymax)
            ax.set_xticks([])
            ax.set_yticks([])
            if b == 0:
                ax.set_ylabel(f"{labels[name][0]}\n({int(ok.sum())}/{n} valid)", fontsize=6, rotation=0,
                              ha="right", va="center")
    handles = [Line2D([], [], ls="-", color="0.2", lw=1.2, label="valid path"),
               Line2D([], [], ls="--", color="0.2", lw=1.2, label="invalid path"),
               Line2D([], [], ls="none", marker="o", color="k", ms=4, label="start (-1, 0)"),
               Line2D([], [], ls="none", marker="*", color="k", ms=8, label="goal (1, 0)"),
               Patch(color="0.35", alpha=0.6, lw=0, label="obstacle"),
               Line2D([], [], ls=":", color="0.2", lw=0.7, label=f"validity limit (radius + {clearance:g})")]
    fig.suptitle(f"Example paths, K = {k_text} obstacles (one row per method, one column per context)", fontsize=9)
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.45 / fig.get_figheight(), 1, 1))
    return fig
