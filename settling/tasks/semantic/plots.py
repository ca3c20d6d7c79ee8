"""Figures of Illustration II (semantic ambiguity). Every function returns a ``matplotlib.figure.Figure``;
the caller saves it or sends it to TensorBoard."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

COLOURS = {"mean": "tab:red", "settling": "tab:green", "static": "tab:red", "reference": "0.3",
           "gt": "tab:green", "hard": "tab:purple", "soft": "tab:gray"}
ILLUSTRATION = "illustration, not a measurement"


# --- Illustration III: sensor fusion -----------------------------------------------------------------

def semantic_pitchfork(panel: dict) -> plt.Figure:
    """(a1) the analytical reference branch, the settled normal form and the static margin."""
    fig, ax = plt.subplots(figsize=(6, 4))
    lam = np.asarray(panel["lambda"])
    ax.plot(lam, panel["static"], "--", color=COLOURS["static"], label="mean-seeking margin (continuous)")
    ax.plot(lam, panel["reference"], "-", color=COLOURS["reference"], lw=1, label="m0 + beta sqrt([lambda - lambda_c]+)")
    ax.plot(lam, panel["settled"], "o", color=COLOURS["settling"], ms=3.5, label="settled normal form")
    ax.axvline(panel["lambda_c"], color="0.6", ls=":", lw=1)
    ax.set_xlabel("ambiguity lambda")
    ax.set_ylabel("separation measure")
    ax.set_title(f"Analytical nonlinear-transition reference ({ILLUSTRATION})", fontsize=9)
    ax.legend(fontsize=8)
    return fig


def semantic_two_stage(panel: dict) -> plt.Figure:
    """(a2) candidate weights over both stages of the settling dynamics."""
    traj = np.asarray(panel["trajectory"])                                        # (steps + 1, K)
    fig, ax = plt.subplots(figsize=(7, 4))
    colours = [COLOURS["gt"], COLOURS["hard"], "tab:olive", "tab:brown"]
    for k in range(traj.shape[1]):
        ax.plot(np.arange(len(traj)), traj[:, k], "-", color=colours[k % len(colours)],
                label=f"{panel['labels'][k]} (s = {panel['scores'][k]:.2f})")
    n1 = panel["stage1_steps"]
    ax.axvline(n1, color="0.5", ls=":", lw=1)
    ax.text(0.5 * n1, 1.02, "stage 1: calibrated, ambiguous", ha="center", fontsize=8)
    ax.text(n1 + 0.5 * (len(traj) - n1), 1.02, f"stage 2: commitment alpha = {panel['alpha']:g}", ha="center", fontsize=8)
    ax.set_ylim(0, 1.08)
    ax.set_xlabel("settling step")
    ax.set_ylabel("weight p_k = softmax(theta)_k")
    ax.set_title(f"Two-stage semantic dynamics ({ILLUSTRATION})", fontsize=9, pad=16)
    ax.legend(fontsize=7, loc="center right")
    return fig


def semantic_risk_commitment(panel: dict) -> plt.Figure:
    """(a3) decisiveness against the rate of committing to a wrong candidate, over alpha."""
    rows = panel["curve"]
    x = [r["decisiveness"] for r in rows]
    y = [r["wrong_commit_rate"] for r in rows]
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.plot(x, y, "o-", color=COLOURS["settling"], ms=4, label="settling, over alpha")
    for r in rows:
        ax.annotate(f"{r['alpha']:g}", (r["decisiveness"], r["wrong_commit_rate"]), fontsize=7,
                    textcoords="offset points", xytext=(3, 3))
    ax.plot([panel["static"]["decisiveness"]], [panel["static"]["wrong_commit_rate"]], "s", color=COLOURS["static"],
            label="static aggregate")
    ax.set_xlabel("decisiveness (mean largest weight)")
    ax.set_ylabel("wrong commitments (largest weight > threshold, wrong)")
    ax.set_title(f"Risk vs commitment, synthetic population ({ILLUSTRATION})", fontsize=9)
    ax.legend(fontsize=8)
    return fig


def semantic_embedding(b: dict) -> plt.Figure:
    """(b) accuracy and top-2 margin across lambda, static vs settled; per-item switch points."""
    lam = np.asarray(b["lambda"])
    fig, (ax_a, ax_m, ax_i) = plt.subplots(1, 3, figsize=(15, 4))
    ax_a.plot(lam, b["static"]["accuracy"], "--", color=COLOURS["static"], label="static aggregation")
    ax_a.plot(lam, b["settled"]["accuracy"], "-", color=COLOURS["settling"], label="settling")
    ax_a.set_xlabel("ambiguity lambda (query mixed toward the hard distractor)")
    ax_a.set_ylabel("accuracy (ground truth has the largest weight)")
    ax_a.legend(fontsize=8)
    ax_a.set_title(f"{b['n_items']} items, all-MiniLM-L6-v2", fontsize=10)
    ax_m.plot(lam, b["static"]["margin"], "--", color=COLOURS["static"], label="static: top-2 weight margin")
    ax_m.plot(lam, b["settled"]["margin"], "-", color=COLOURS["settling"], label="settling: top-2 weight margin")
    ax_m.plot(lam, b["settled"]["committed"], ":", color=COLOURS["settling"], label="settling: committed fraction")
    ax_m.set_xlabel("ambiguity lambda")
    ax_m.set_ylabel("mean top-2 weight margin; fraction committed")
    ax_m.legend(fontsize=8)
    ax_m.set_title("Margin between the top two candidates", fontsize=10)
    for row in b["per_item"]["m_static"]:
        ax_i.plot(lam, row, "-", color=COLOURS["static"], lw=0.5, alpha=0.35)
    for row in b["per_item"]["m_settled"]:
        ax_i.plot(lam, row, "-", color=COLOURS["settling"], lw=0.6, alpha=0.5)
    t = b["transition"]
    if t["location_median_flip"] is not None:
        lo, hi = t["bootstrap_95"]
        ax_i.axvspan(lo, hi, color="tab:blue", alpha=0.15, label="95% bootstrap of the median switch")
        ax_i.axvline(t["location_median_flip"], color="tab:blue", lw=1.2,
                     label=f"median switch lambda* = {t['location_median_flip']:.3f}")
    ax_i.plot([], [], "-", color=COLOURS["static"], label="static, per item")
    ax_i.plot([], [], "-", color=COLOURS["settling"], label="settled, per item")
    ax_i.set_xlabel("ambiguity lambda")
    ax_i.set_ylabel("p_ground truth - p_hard distractor")
    ax_i.axhline(0.0, color="0.5", lw=0.6, ls=":")
    # below the axes: the per-item curves fill the panel, any legend inside would cover them
    ax_i.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    ax_i.set_title("Per-item branch (measured)", fontsize=10)
    fig.tight_layout()
    return fig
