"""Everything a run writes besides metrics.json: table.md, the logged table, figures, TensorBoard.

Figures arrive as ``matplotlib.figure.Figure`` objects from the tasks' plot modules; the Reporter saves
each one in every format of ``FiguresConfig`` and sends it to TensorBoard with ``add_figure``. Tables go to table.md, to
the log (``settling.logs``) and to TensorBoard as text; numbers go to TensorBoard as scalars and,
for whole distributions, histograms. ``close()`` appends to table.md an index of the figures this
run saved (``FIGURE_INDEX``): which of the paper's figures each one corresponds to, and what to
look for in it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import List

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from settling.errors import require  # noqa: E402
from settling.logs import get_logger  # noqa: E402
from settling.reporting.figure_index import FIGURE_INDEX  # noqa: E402

log = get_logger(__name__)


def figure_index_lines(names) -> list[str]:
    """The markdown table of ``FIGURE_INDEX`` entries for ``names`` (unknown names get a bare row)."""
    lines = ["| File | Paper | Shows | Look for |", "|---|---|---|---|"]
    for name in names:
        paper, shows, look = FIGURE_INDEX.get(name, (None, "", ""))
        file = "settling_animation.gif" if name == "settling_animation" else f"figures/{name}.png"
        lines.append(f"| `{file}` | {paper or 'not in the paper'} | {shows} | {look} |")
    return lines


@dataclass
class FiguresConfig:
    """Whether a run draws its figures, and in which file formats."""

    enabled: bool = True                                               # draw the figures at all
    formats: List[str] = field(default_factory=lambda: ["png", "pdf"])  # one file per format in figures/

    def __post_init__(self):
        supported = sorted(FigureCanvasAgg(Figure()).get_supported_filetypes())
        bad = [f for f in self.formats if f not in supported]
        require(not bad, "formats", f"a list of {supported}", list(self.formats))


def fmt(v, spec=".3f") -> str:
    return "n/a" if v is None else format(v, spec)


class Reporter:
    """``echo``: also log every section (INFO, logger ``settling.reporting``). ``figure_index``: on
    ``close()``, append the index of the figures saved through this Reporter to table.md."""

    def __init__(self, out_dir: Path, cfg=None, *, echo: bool = True, figure_index: bool = True):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.fig_dir = self.out_dir / "figures"
        figures = getattr(cfg, "figures", None)
        self.formats = list(figures.formats) if figures is not None else ["png"]
        self.echo = echo
        self.auto_figure_index = figure_index
        self.md: list[str] = []
        self.saved: list[str] = []           # figure names, in the order they were saved
        self._indexed = False
        self.writer = None
        if cfg is None or getattr(cfg, "tensorboard", True):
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

    def curve(self, tag: str, points, scale: float = 1.0) -> None:
        """One TensorBoard curve: ``points`` = [(x, y), ...], each y logged at step round(x * scale), so a
        sweep reads as a line over its swept value (name the scale in ``tag`` when it is not 1)."""
        if self.writer is None:
            return
        steps = [int(round(float(x) * scale)) for x, _ in points]
        require(len(set(steps)) == len(steps), "curve", f"distinct steps for {tag!r} at scale {scale:g}", steps)
        for step, (_, y) in zip(steps, points):
            if y is not None:
                self.writer.add_scalar(tag, float(y), step)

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
