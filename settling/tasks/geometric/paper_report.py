"""The paper experiment's report: Table 2 next to the paper's printed numbers, the 1,200-run sweep,
the ablations, and the notes on where our numbers differ from the paper's and why.

The paper's printed numbers live here and are only ever shown beside ours, never used to compute.
"""
from __future__ import annotations

from settling.reporting.notes import Note
from settling.reporting.reporter import Reporter, fmt

# The paper's printed numbers (Table 2, section 7.1.3), shown next to ours; never used to compute.
PAPER_TABLE = {
    "mean": {"valid": 0, "smoothness": 0.00000, "clearance": -0.235, "label": "Mean-seeking aggregate"},
    "denoise": {"valid": 100, "smoothness": 0.02631, "clearance": 0.045, "label": "Stochastic denoising"},
    "descent": {"valid": 0, "smoothness": 0.03022, "clearance": -0.178, "label": "Direct energy descent"},
    "descent_exact": {"valid": None, "smoothness": None, "clearance": None,
                      "label": "Direct descent, exact gradient"},
    "settling": {"valid": 99, "smoothness": 0.00092, "clearance": 0.027, "label": "Settling"},
}
PAPER_SWEEP = {"jitter": [100, 100, 99, 99, 97, 98], "sigma": [100, 100, 100, 99, 94, 94]}

# The config the notes' numbers were measured at (the defaults of experiment=paper).
PAPER_DEFAULTS = {"contexts.first_seed": 0, "contexts.n": 100, "contexts.jitter": 0.08, "operator.clip": 2.0,
                  "operator.anchor_to": "init", "operator.tie_break_where": "all", "operator.lr": 0.025,
                  "operator.steps": 120, "operator.sigma": 0.3, "operator.lam_anchor": 0.05}

NOTES = {
    "clearance": Note((
        "The paper's clearance column is reproduced when each method's path is measured against the "
        "NOMINAL obstacle centres (-0.4, 0) and (0.4, 0) instead of the jittered ones it was evaluated on: "
        "that gives -0.2346, 0.0452, -0.1778 and 0.0277 against the printed -0.235, 0.045, -0.178 and 0.027 "
        "(the last rounds to 0.028, not 0.027). The success counts, which use the jittered centres, match "
        "exactly, so the released metric code most likely reads the nominal centres. We report clearance "
        "against the contexts' own (jittered) centres, the quantity the paper defines, as `clearance`, and "
        "the nominal-centre variant as `clearance_nominal_centres`."), PAPER_DEFAULTS),
    "clearance_q05": Note((
        "The paper says the 5th-percentile clearance of the jitter sweep stays above 0.0347. We measure "
        "0.0400, 0.0389, 0.0364, 0.0370, 0.0350 and 0.0342 for jitter 0 .. 0.20: the claim holds up to jitter "
        "0.16 and fails at 0.20 by 0.0005, with every numpy percentile method (0.0339 .. 0.0342). "
        "The median (about 0.0495) matches."), PAPER_DEFAULTS),
    "descent_exact": Note((
        "Direct descent with the exact smoothness gradient instead of the released shifted stencil; "
        "the released protocol (docs/protocol.md) states 5/100 and roughness 0.0007 for it."), PAPER_DEFAULTS),
    "clip": Note((
        "The operator clips each context's gradient to global norm 2.0 (the released protocol); the paper's "
        "Algorithm 1 has no clip. operator.clip=null restores it: Settling 99/100 (the failure is seed 0, not 25), "
        "smoothness 0.00317 (vs 0.00092), clearance 0.049; jitter sweep 100/100/99/100/100/99 (paper "
        "100/100/99/99/97/98), sigma sweep 99/100/100/99/100/100 (paper 100/100/100/99/94/94); the jitter "
        "sweep's 5th-percentile clearance falls to 0.030-0.035 (0.034-0.040 with the clip)."), PAPER_DEFAULTS),
    "anchor_to": Note((
        "The anchor pulls toward the tie-broken start pi(c) + eps (released code, operator.anchor_to=init); "
        "the paper's E_total anchors to pi(c). operator.anchor_to=proposal: Settling 99/100 (seed 25), "
        "smoothness 0.00084, clearance 0.048; jitter sweep unchanged (100/100/99/99/97/98); sigma sweep "
        "100/100/100/99/93/90 against the paper's 100/100/100/99/94/94 (in addition to the default's "
        "failures, seed 23 fails at sigma 0.4, and seeds 20, 23, 37 and 42 at sigma 0.5)."), PAPER_DEFAULTS),
    "tie_break_where": Note((
        "The released code adds the tie-break eps to every context; the paper adds it only where the initial "
        "state sits at an exactly symmetric saddle. operator.tie_break_where=symmetric applies eps only to "
        "contexts whose proposal is a stationary point of the constraint energy, |grad E(pi(c))| < "
        "operator.tie_break_tol (1e-6; pinned coordinates excluded). On the paper's task that is exactly the "
        "contexts with both obstacles at y = 0 (every context at jitter 0); at jitter >= 0.04 the smallest "
        "|grad E(pi(c))| over the 100 seeds is 17 to 69, so any tolerance below that gives the same result. "
        "Effect: Settling 100/100, smoothness 0.000035, clearance 0.0496; jitter sweep 100 at every point; the "
        "sigma sweep is 100 at every point, since at jitter 0.08 no context gets eps and sigma has no effect. "
        "The paper's sigma sweep (94/100 at sigma 0.4 and 0.5) therefore only exists under the released "
        "every-context rule. With all three paper forms together (clip=null, anchor_to=proposal, "
        "tie_break_where=symmetric): 100/100, smoothness 0.00447; jitter sweep 99 (seed 73)/100/100/100/100/100, "
        "sigma sweep 100 everywhere."), PAPER_DEFAULTS),
}


def table(rep, title: str, rows) -> None:
    """rows: (label, ours, paper-or-None); ours has valid/n/collision_rate/smoothness/clearance."""
    lines = ["| Method | Success | Paper | Collision | Smooth. | Paper | Clearance | Paper |",
             "|---|---|---|---|---|---|---|---|"]
    for label, ours, paper in rows:
        paper = paper or {}
        ps = paper.get("valid")
        diverged = ours.get("diverged") or 0
        if diverged:   # their paths hold NaN or inf, so the means below are nan: say why
            label = f"{label} ({diverged} of {ours['n']} diverged)"
        lines.append(
            f"| {label} | {ours['valid']}/{ours['n']} | {'' if ps is None else f'{ps}/100'} | "
            f"{100 * ours['collision_rate']:.0f}% | {ours['smoothness']:.5f} | "
            f"{fmt(paper.get('smoothness'), '.5f') if paper.get('smoothness') is not None else ''} | "
            f"{ours['clearance']:.3f} | {fmt(paper.get('clearance'), '.3f') if paper.get('clearance') is not None else ''} |")
    rep.section(title, lines)

def sweep(rep, rows, paper: dict | None = None, title: str = "Robustness sweep (1,200 runs)") -> None:
    lines = ["| Sweep | Jitter | Sigma | Success | Paper | Clearance median | Clearance q05 |",
             "|---|---|---|---|---|---|---|"]
    index = {"jitter": 0, "sigma": 0}
    for r in rows:
        ref = ""
        if paper and r["sweep"] in paper and index[r["sweep"]] < len(paper[r["sweep"]]):
            ref = f"{paper[r['sweep']][index[r['sweep']]]}/100"
        index[r["sweep"]] += 1
        lines.append(f"| {r['sweep']} | {r['jitter']:.2f} | {r['sigma']:.2f} | {r['valid']}/{r['n']} | {ref} | "
                     f"{r['clearance_median']:.4f} | {r['clearance_q05']:.4f} |")
    rep.section(title, lines)

def sweep_curves(rep, rows, prefix: str) -> None:
    """The robustness sweep as two TensorBoard curves, the swept value (x 100) on the step axis:
    ``<prefix>/success_vs_jitter_x100`` and ``<prefix>/success_vs_sigma_x100``."""
    for name in ("jitter", "sigma"):
        pts = [(r[name], r["valid"] / r["n"]) for r in rows if r["sweep"] == name]
        rep.curve(f"{prefix}/success_vs_{name}_x100", pts, scale=100)


def ablations(rep, ab: dict) -> None:
    lines = ["| Ablation | Success |", "|---|---|",
             f"| Frozen dynamics (proposal only) | {ab['frozen']['valid']}/{ab['frozen']['n']} |",
             f"| No tie-break, exactly symmetric context | {ab['no_tie_break']['valid']}/{ab['no_tie_break']['n']} "
             f"(final gradient norm {ab['no_tie_break']['final_grad_norm']:.1e}) |",
             f"| sigma = 0 on the jittered contexts | {ab['sigma0_jittered']['valid']}/{ab['sigma0_jittered']['n']} |"]
    rep.section("Ablations (Evidence IV)", lines)


def report(rep: Reporter, metrics: dict) -> None:
    """Every table of ``experiment=paper`` from its metrics."""
    t = metrics["table"]
    table(rep, "Table 2 (Evidence I)", [(PAPER_TABLE[k]["label"], t[k], PAPER_TABLE[k]) for k in PAPER_TABLE])
    if "sweep" in metrics:
        sweep(rep, metrics["sweep"], PAPER_SWEEP)
    if "ablations" in metrics:
        ablations(rep, metrics["ablations"])
    if "sweep" in metrics:
        sweep_curves(rep, metrics["sweep"], f"sweep/{PAPER_TABLE['settling']['label']}")


def headline(metrics: dict) -> str:
    t = metrics["table"]
    return ", ".join(f"{PAPER_TABLE[k]['label']} {t[k]['valid']}/{t[k]['n']}" for k in PAPER_TABLE)
