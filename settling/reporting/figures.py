"""Figures that belong to no task: validity against K, the benchmark's throughput and memory, and the gradient
alignment of Lemma 2. Every function returns a ``matplotlib.figure.Figure``; the caller saves or logs it."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from settling.alignment import cosine, relative_error  # noqa: E402


def _np(x):
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


MARKERS = "osD^vP*Xhp<>"


def validity_vs_k(ks, per_k: dict, labels: dict, train_ks=None) -> plt.Figure:
    """Validity per method against K, with Wilson 95% intervals as error bars; the K's the models were
    trained on shaded. A method that cannot represent a K (n/a) has no point there."""
    fig, ax = plt.subplots(figsize=(9, 4))
    if train_ks:
        ax.axvspan(min(train_ks) - 0.4, max(train_ks) + 0.4, color="0.9", zorder=0, label="trained on these K")
    names = list(per_k[str(ks[0])]["methods"])
    for i, name in enumerate(names):
        pts = [(k, per_k[str(k)]["methods"].get(name, {})) for k in ks]
        pts = [(k, r) for k, r in pts if "success" in r]
        if not pts:
            continue
        x = np.array([k for k, _ in pts], dtype=float)
        v = np.array([r["success"] for _, r in pts])
        ci = np.array([r["wilson95"] for _, r in pts])
        ax.errorbar(x + 0.03 * (i - len(names) / 2), v, yerr=np.abs(ci.T - v), marker=MARKERS[i % len(MARKERS)], ms=4,
                    capsize=2, label=labels[name][0], color=f"C{i % 10}", ls="-" if i < 10 else "--")
    ax.set_xlabel("number of obstacles K")
    ax.set_ylabel("validity (Wilson 95%)")
    ax.set_xticks(ks)
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def bench(rows: list, *, title: str | None = None) -> plt.Figure:
    """Throughput and memory of ``settle`` against the batch size: one colour per dtype, the best
    pass solid and the median dotted; ``title`` (default: the number of steps) above both panels."""
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 3.8))
    for i, dtype in enumerate(sorted({r["dtype"] for r in rows}, reverse=True)):     # float64 first
        pts = sorted((r for r in rows if r["dtype"] == dtype), key=lambda r: r["batch"])
        b = [r["batch"] for r in pts]
        c = f"C{i}"
        axes[0].plot(b, [r["context_steps_per_s"] for r in pts], "o-", color=c, label=f"{dtype}, best pass")
        axes[0].plot(b, [r["context_steps_per_s_median"] for r in pts], "x:", color=c, label=f"{dtype}, median pass")
        if all(r["settle_peak_over_inputs_mib"] is not None for r in pts):
            axes[1].plot(b, [max(r["settle_peak_over_inputs_mib"], 1e-3) for r in pts], "o-", color=c,
                         label=f"{dtype}: settle()'s own working memory")
            axes[1].plot(b, [r["peak_rss_mib"] for r in pts], "x:", color=c, label=f"{dtype}: process peak RSS")
    axes[0].axhline(1e6, color="r", ls=":", lw=0.8, label="target 1e6")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("batch size (contexts)")
        ax.legend(fontsize=8)
    axes[0].set_ylabel("context-steps / s")
    axes[1].set_ylabel("MiB")
    axes[0].set_title("settle() throughput", fontsize=10)
    axes[1].set_title("peak resident memory (fresh process per point)", fontsize=10)
    steps = sorted({r.get("steps") for r in rows if r.get("steps") is not None})
    if title is None and steps:
        title = f"settle() on the analytic energy, {', '.join(map(str, steps))} steps per pass"
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def alignment_histograms(rec: dict, report: dict) -> plt.Figure:
    """delta_raw, delta_cal and cosine over all recorded steps, split by whether the constraint is active."""
    gl, g = rec["g_learned"].flatten(0, 1), rec["g"].flatten(0, 1)
    keep = torch.linalg.vector_norm(g, dim=1) > report["tol"]
    active = rec["E_constraint"].flatten() > 0
    alpha = report["alpha"]
    series = {"delta_raw": relative_error(gl, g), "delta_cal": relative_error(gl, g, alpha) if alpha > 0 else None,
              "cosine": cosine(gl, g)}
    fig, axes = plt.subplots(2, 2, figsize=(10, 8.5))
    axes = axes.reshape(-1)
    for ax, (name, v) in zip(axes, series.items()):
        if v is None:
            ax.set_title(f"{name}: alpha <= 0, undefined", fontsize=10)
            continue
        for mask, label in ((keep & active, "constraint active"), (keep & ~active, "constraint inactive")):
            x = _np(v[mask])
            x = x[np.isfinite(x)]
            if name.startswith("delta"):
                x = np.log10(np.maximum(x, 1e-6))      # deltas span decades
            if x.size:
                ax.hist(x, bins=60, alpha=0.6, density=True, label=f"{label} (n={x.size})")
        if name.startswith("delta"):
            ax.axvline(0.0, color="r", ls=":", lw=1, label="delta = 1 (Lemma 2 limit)")
            ax.set_xlabel(f"log10 {name}")
        else:
            ax.set_xlabel("cosine(g~, g)")
        ax.set_ylabel("density")
        ax.set_title(name + (f" (alpha = {alpha:.3g})" if name == "delta_cal" else ""), fontsize=10)
        ax.legend(fontsize=7)
    ax = axes[3]
    if alpha > 0:
        d = series["delta_cal"]
        applied = rec["applied_scale"].flatten() * rec["lr"] / alpha            # the lemma's eta
        bound = 2 * (1 - d) / (rec["L"].flatten() * (1 + d) ** 2)
        ok = keep & (d < 1)
        decreased = (rec["E_analytic_next"].flatten() < rec["E_analytic"].flatten())
        for m, colour, label in ((ok & decreased, "tab:green", "analytic energy decreased"),
                                 (ok & ~decreased, "tab:red", "increased")):
            ax.scatter(_np(bound[m]), _np(applied[m]), s=4, alpha=0.5, color=colour, label=f"{label} (n={int(m.sum())})")
        below = int((ok & (applied < bound)).sum())
        if ok.any():
            lo = float(min(bound[ok].min(), applied[ok].min()))
            hi = float(max(bound[ok].max(), applied[ok].max()))
            ax.plot([lo, hi], [lo, hi], "k:", lw=1, label="applied step = bound")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlim(lo / 1.5, hi * 1.5)
            ax.set_ylim(lo / 1.5, hi * 1.5)
            ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("Lemma 2 step bound 2(1-d)/(L(1+d)^2)")
        ax.set_ylabel("applied step lr * clip / alpha")
        ax.set_title(f"{below} of {int(ok.sum())} steps with delta_cal < 1 lie below the diagonal\n"
                     "(step within the bound: the lemma applies there)", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
