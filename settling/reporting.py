"""Everything a run writes besides metrics.json: table.md, the logged table, figures, TensorBoard.

Figures arrive as ``matplotlib.figure.Figure`` objects from ``settling.plots``; the Reporter saves
each one as PNG and PDF and sends it to TensorBoard with ``add_figure``. Tables go to table.md, to
the log (``settling.logs``) and to TensorBoard as text; numbers go to TensorBoard as scalars and,
for whole distributions, histograms. ``close()`` appends to table.md an index of the figures this
run saved (``FIGURE_INDEX``): which of the paper's figures each one corresponds to, and what to
look for in it.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from settling.logs import get_logger  # noqa: E402

log = get_logger(__name__)

# Figure numbers count the figure environments of the paper (Settling: inference by equilibrium
# relaxation against conditional mean collapse) in order. name: (paper figure or None, shows, look for).
FIGURE_INDEX: dict[str, tuple[str | None, str, str]] = {
    # experiment=paper (Evidence I, IV)
    "environment": ("Figure 4 (geometric environment)",
                    "the nominal context with its two designated collision-free modes",
                    "both modes clear the dotted validity ring; the start (circle) and goal (star) are shared"),
    "mean_collapse": ("Figure 2 (conditional mean collapse)",
                      "the two valid modes and their pointwise mean",
                      "the mean runs straight through both obstacles; crosses mark its invalid waypoints"),
    "operators": ("Figure 6 (four-operator comparison)",
                  "mean aggregate, stochastic denoising, direct descent and Settling on one context",
                  "only denoising and Settling clear the obstacles; Settling's path is the smooth one"),
    "dynamics": ("Figure 7 (settling dynamics)",
                 "snapshots of one settling run (lr 0.006, sigma 0.025)",
                 "the path leaves the invalid mean and commits to one side of each obstacle"),
    "robustness": ("Figure 5 (robustness sweeps)",
                   "success and clearance against obstacle jitter and tie-break sigma, 100 seeds per point",
                   "success stays high over jitter; it drops for sigma >= 0.4, where the clearance 5th "
                   "percentile reaches the 0.02 validity limit"),
    "energy_convergence": ("Figure 12 (numerical convergence diagnostic)",
                           "each iterative method's own energy over its steps, nominal context",
                           "Settling's energy falls and flattens; a diagnostic, not a proof of Lemma 1"),
    "ambiguity": ("Figure 13 (controlled ambiguity sweep)",
                  "collision outcome and the released binary commitment indicator against the offset alpha",
                  "the mean collides at every alpha; the indicator flips back and forth across alpha "
                  "(one shared rng): it is not a probability"),
    "commitment_probability": (None,
                               "the ambiguity sweep as probabilities over seeds, with Wilson 95% intervals "
                               "(our addition to Figure 13)",
                               "P(valid) stays near 1 while P(upper branch) moves with alpha"),
    "landscape": ("Figure 14 (reduced consistency landscape)",
                  "the energy of a single point in the plane (intuition only)",
                  "the barrier is zero outside the dashed 0.30 rings; the goal well pulls to the right"),
    "settling_animation": ("the supplementary settling_animation.gif",
                           "the dynamics run frame by frame", "the departure from the mean and the commitment"),
    # experiment=learned (paper sections 6 and 8)
    "grid_trajectories": (None,
                          "the {mean, MLP} proposal x {none, analytic, critic} energy grid on a few contexts",
                          "the proposal alone collides (as Theorem 1 says); settled paths go around; x marks a failure"),
    "sampler_trajectories": (None,
                             "the learned samplers (e.g. MDN, DDPM, IBC) on the same contexts as the grid",
                             "which samplers pick one side of each obstacle and which average across; x marks a failure"),
    "landscapes": (None,
                   "the analytic barrier and the learned critic on a 2-D slice of the state space",
                   "both should have four low basins (above/below each obstacle) and a high centre"),
    "alignment_histograms": (None,
                             "the gradient alignment delta of Lemma 2, split by whether the barrier is active",
                             "delta_cal < 1 almost only where the barrier is active; below the diagonal the step bound holds"),
    # experiment=sensor_fusion (Illustration III)
    "sensor_fusion": ("Figure 11 (sensor-fusion demonstration)",
                      "the two-sensor evidence energy, one settling trajectory, and the bifurcation diagram",
                      "the mean sits on a maximum once |z1 - z2| > 2 sigma; settled points follow the brentq branch"),
    # experiment=semantic (Illustration II)
    "semantic_pitchfork_reference": ("Figure 8 (analytical nonlinear-transition reference)",
                                     "the static margin against the square-root reference branch (illustration)",
                                     "the branch opens at lambda_c; not fitted to data"),
    "semantic_two_stage": ("Figure 9 (two-stage semantic illustration)",
                           "candidate weights over the calibration and the commitment stage (illustration)",
                           "weights stay mixed in stage 1 and one candidate takes over in stage 2"),
    "semantic_risk_commitment": ("Figure 10 (risk-commitment illustration)",
                                 "decisiveness against wrong commitments over alpha (illustration)",
                                 "settling reaches operating points the static aggregate cannot"),
    "semantic_embedding": (None,
                           "accuracy, top-2 margin and per-item branches with a real sentence encoder (measured)",
                           "where the settled margin switches sign, and the bootstrap interval of the median switch"),
    # experiment=slalom (section 8, many modes)
    "validity_vs_k": (None, "validity of every method against the number of obstacles K, Wilson 95% bars; "
                            "the training K's shaded",
                      "which methods keep validity beyond the K's they were trained on"),
    "validity_vs_compute": (None, "validity against network evaluations per context at K = sensitivity_k; the "
                                  "compute sweep (steps, starts, denoising steps) as curves",
                            "where each curve flattens, and which lies above which at equal compute"),
    "examples": (None, "each method's path on a few evaluation contexts of the largest K (solid: valid, dashed: invalid)",
                 "where the mean-seeking proposal cuts through obstacles and the settled paths do not"),
    # experiment=bench
    "bench": (None, "settle() throughput and peak memory against the batch size",
              "throughput against the dotted 1e6 context-steps/s target, and settle()'s own working memory"),
}


def figure_index_lines(names) -> list[str]:
    """The markdown table of ``FIGURE_INDEX`` entries for ``names`` (unknown names get a bare row)."""
    lines = ["| File | Paper | Shows | Look for |", "|---|---|---|---|"]
    for name in names:
        paper, shows, look = FIGURE_INDEX.get(name, (None, "", ""))
        file = "settling_animation.gif" if name == "settling_animation" else f"figures/{name}.png"
        lines.append(f"| `{file}` | {paper or 'not in the paper'} | {shows} | {look} |")
    return lines


def _fmt(v, spec):
    return "n/a" if v is None else format(v, spec)


class Reporter:
    """``echo``: also log every section (INFO, logger ``settling.reporting``). ``figure_index``: on
    ``close()``, append the index of the figures saved through this Reporter to table.md."""

    def __init__(self, out_dir: Path, cfg=None, *, echo: bool = True, figure_index: bool = True):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.fig_dir = self.out_dir / "figures"
        self.formats = list(cfg.figures.formats) if cfg is not None and "figures" in cfg else ["png"]
        self.echo = echo
        self.auto_figure_index = figure_index
        self.md: list[str] = []
        self.saved: list[str] = []           # figure names, in the order they were saved
        self._indexed = False
        self.writer = None
        if cfg is None or cfg.get("tensorboard", True):
            from torch.utils.tensorboard import SummaryWriter
            self.writer = SummaryWriter(str(self.out_dir / "tb"))

    # --- text ---------------------------------------------------------------------------------
    def section(self, title: str, lines: list[str]) -> None:
        block = [f"## {title}", "", *lines, ""]
        self.md.extend(block)
        if self.echo:
            log.info("\n".join(block))
        if self.writer is not None:
            self.writer.add_text(f"tables/{title}", "\n".join(lines), 0)
        (self.out_dir / "table.md").write_text("\n".join(self.md) + "\n")

    def table(self, title: str, rows) -> None:
        """rows: (label, ours, paper-or-None); ours has successes/n/collision_rate/smoothness/clearance."""
        lines = ["| Method | Success | Paper | Collision | Smooth. | Paper | Clearance | Paper |",
                 "|---|---|---|---|---|---|---|---|"]
        for label, ours, paper in rows:
            paper = paper or {}
            ps = paper.get("successes")
            diverged = ours.get("diverged") or 0
            if diverged:   # their paths hold NaN or inf, so the means below are nan: say why
                label = f"{label} ({diverged} of {ours['n']} diverged)"
            lines.append(
                f"| {label} | {ours['successes']}/{ours['n']} | {'' if ps is None else f'{ps}/100'} | "
                f"{100 * ours['collision_rate']:.0f}% | {ours['smoothness']:.5f} | "
                f"{_fmt(paper.get('smoothness'), '.5f') if paper.get('smoothness') is not None else ''} | "
                f"{ours['clearance']:.3f} | {_fmt(paper.get('clearance'), '.3f') if paper.get('clearance') is not None else ''} |")
        self.section(title, lines)

    def sweep(self, rows, paper: dict | None = None) -> None:
        lines = ["| Sweep | Jitter | Sigma | Success | Paper | Clearance median | Clearance q05 |",
                 "|---|---|---|---|---|---|---|"]
        index = {"jitter": 0, "sigma": 0}
        for r in rows:
            ref = ""
            if paper and r["sweep"] in paper and index[r["sweep"]] < len(paper[r["sweep"]]):
                ref = f"{paper[r['sweep']][index[r['sweep']]]}/100"
            index[r["sweep"]] += 1
            lines.append(f"| {r['sweep']} | {r['jitter']:.2f} | {r['sigma']:.2f} | {r['successes']}/{r['n']} | {ref} | "
                         f"{r['clearance_median']:.4f} | {r['clearance_q05']:.4f} |")
        self.section("Robustness sweep (1,200 runs)", lines)

    def ablations(self, ab: dict) -> None:
        lines = ["| Ablation | Success |", "|---|---|",
                 f"| Frozen dynamics (proposal only) | {ab['frozen']['successes']}/{ab['frozen']['n']} |",
                 f"| No tie-break, exactly symmetric context | {ab['no_tie_break']['successes']}/{ab['no_tie_break']['n']} "
                 f"(final gradient norm {ab['no_tie_break']['final_grad_norm']:.1e}) |",
                 f"| sigma = 0 on the jittered contexts | {ab['sigma0_jittered']['successes']}/{ab['sigma0_jittered']['n']} |"]
        self.section("Ablations (Evidence IV)", lines)

    # --- TensorBoard and figures ----------------------------------------------------------------
    def scalars(self, prefix: str, nested: dict, step: int = 0) -> None:
        """``nested[name][key] = number`` -> scalar ``prefix/name/key``; other values are skipped."""
        if self.writer is None:
            return
        for name, values in nested.items():
            for key, v in values.items():
                if isinstance(v, (int, float)):
                    self.writer.add_scalar(f"{prefix}/{name}/{key}", v, step)

    def scalar(self, tag: str, value, step: int = 0) -> None:
        if self.writer is not None:
            self.writer.add_scalar(tag, float(value), step)

    def histogram(self, tag: str, values, step: int = 0, bins="tensorflow") -> int:
        """The distribution of ``values`` (tensor, array or list; any shape) as a TensorBoard histogram.
        Non-finite entries are dropped; returns how many values were written (0: nothing written)."""
        if self.writer is None:
            return 0
        if hasattr(values, "detach"):
            values = values.detach().cpu().numpy()
        x = np.asarray(values, dtype=np.float64).reshape(-1)
        x = x[np.isfinite(x)]
        if x.size:
            self.writer.add_histogram(tag, x, step, bins=bins)
        return int(x.size)

    def figure(self, name: str, fig, step: int = 0) -> None:
        """Save ``fig`` in every format and to TensorBoard. A file that cannot be written (a full or
        read-only disk) is one warning line: the run goes on, so its metrics.json is still written."""
        self.fig_dir.mkdir(parents=True, exist_ok=True)
        for ext in self.formats:
            try:
                fig.savefig(self.fig_dir / f"{name}.{ext}", dpi=120, bbox_inches="tight")
            except (OSError, ValueError) as err:
                log.warning("figure %s could not be saved as %s: %s", name, ext, err)
        if self.writer is not None:
            self.writer.add_figure(f"figures/{name}", fig, step, close=False)
        plt.close(fig)
        if name not in self.saved:
            self.saved.append(name)

    def saved_file(self, name: str) -> None:
        """Record a figure file written without ``figure()`` (e.g. ``settling_animation``) for the index."""
        if name not in self.saved:
            self.saved.append(name)

    def figure_index(self, names=None, title: str = "Figure index") -> list[str]:
        """Append to table.md which paper figure each saved figure corresponds to and what to look for.
        ``names`` defaults to the figures saved so far; returns the names indexed."""
        names = list(self.saved if names is None else names)
        if names:
            self.section(title, figure_index_lines(names))
            self._indexed = True
        return names

    def hparams(self, hparams: dict, metrics: dict) -> None:
        if self.writer is None:
            return
        clean = {k: (v if isinstance(v, (int, float, str, bool)) else str(v)) for k, v in hparams.items()}
        self.writer.add_hparams(clean, metrics, run_name="hparams")

    def close(self) -> None:
        if self.auto_figure_index and self.saved and not self._indexed:
            echo, self.echo = self.echo, False          # the index belongs in table.md, not in the log
            self.figure_index()
            self.echo = echo
        if self.writer is not None:
            self.writer.close()
