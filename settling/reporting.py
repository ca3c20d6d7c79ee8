"""Everything a run writes besides metrics.json: table.md, the terminal table, figures, TensorBoard.

Figures arrive as ``matplotlib.figure.Figure`` objects from ``settling.plots``; the Reporter saves
each one as PNG and PDF and sends it to TensorBoard with ``add_figure``.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _fmt(v, spec):
    return "n/a" if v is None else format(v, spec)


class Reporter:
    def __init__(self, out_dir: Path, cfg=None, *, echo: bool = True):
        self.out_dir = Path(out_dir)
        self.fig_dir = self.out_dir / "figures"
        self.formats = list(cfg.figures.formats) if cfg is not None and "figures" in cfg else ["png"]
        self.echo = echo
        self.md: list[str] = []
        self.writer = None
        if cfg is None or cfg.get("tensorboard", True):
            from torch.utils.tensorboard import SummaryWriter
            self.writer = SummaryWriter(str(self.out_dir / "tb"))

    # --- text ---------------------------------------------------------------------------------
    def section(self, title: str, lines: list[str]) -> None:
        block = [f"## {title}", "", *lines, ""]
        self.md.extend(block)
        if self.echo:
            print("\n".join(block))
        (self.out_dir / "table.md").write_text("\n".join(self.md) + "\n")

    def table(self, title: str, rows) -> None:
        """rows: (label, ours, paper-or-None); ours has successes/n/collision_rate/smoothness/clearance."""
        lines = ["| Method | Success | Paper | Collision | Smooth. | Paper | Clearance | Paper |",
                 "|---|---|---|---|---|---|---|---|"]
        for label, ours, paper in rows:
            paper = paper or {}
            ps = paper.get("successes")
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
        if self.writer is None:
            return
        for name, values in nested.items():
            for key, v in values.items():
                if isinstance(v, (int, float)):
                    self.writer.add_scalar(f"{prefix}/{name}/{key}", v, step)

    def figure(self, name: str, fig, step: int = 0) -> None:
        self.fig_dir.mkdir(parents=True, exist_ok=True)
        for ext in self.formats:
            fig.savefig(self.fig_dir / f"{name}.{ext}", dpi=120, bbox_inches="tight")
        if self.writer is not None:
            self.writer.add_figure(f"figures/{name}", fig, step, close=False)
        plt.close(fig)

    def hparams(self, hparams: dict, metrics: dict) -> None:
        if self.writer is None:
            return
        clean = {k: (v if isinstance(v, (int, float, str, bool)) else str(v)) for k, v in hparams.items()}
        self.writer.add_hparams(clean, metrics, run_name="hparams")

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
