"""Figures explain themselves: legends for markers and rings, the context named, failures marked,
coincident points separated, and an index of the figures a run saved. Synthetic inputs throughout."""
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from settling.reporting import figures as report_figures  # noqa: E402
from settling.reporting.figure_index import FIGURE_INDEX  # noqa: E402
from settling.reporting.reporter import Reporter  # noqa: E402
from settling.tasks.geometric import plots, plots_learned  # noqa: E402
from settling.tasks.geometric.core import NOMINAL_CENTRES, custom_contexts, make_contexts  # noqa: E402
from settling.tasks.semantic import plots as semantic_plots  # noqa: E402
from settling.tasks.slalom import plots as slalom_plots  # noqa: E402

X = np.linspace(-1.0, 1.0, 40)


def _path(y):
    return torch.as_tensor(np.stack((X, y), 1))                                        # (40, 2)


def _around(amplitude):
    """A path over both obstacles (|y| = amplitude * sin at x = +-0.4 >> 0.27): valid."""
    return _path(amplitude * np.sin(np.pi * (X + 1) / 2))


def _legend_texts(fig):
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    return [t.get_text() for lg in legends for t in lg.get_texts()]


def _nominal():
    return custom_contexts([NOMINAL_CENTRES], dtype=torch.float64)


def test_scene_legend_explains_start_goal_and_every_ring():
    fig = plots.operator_comparison(_nominal(), {"mean": _path(0 * X), "settling": _around(0.6)},
                                    {"mean": "Mean", "settling": "Settling"})
    texts = " | ".join(_legend_texts(fig))
    for needle in ("start", "goal", "obstacle (radius 0.25)", "validity limit (radius 0.27)", "radius 0.30"):
        assert needle in texts, needle
    # the legend's radii are the ones drawn: filled disc 0.25, dashed ring 0.30, dotted ring 0.27
    ax = fig.axes[0]
    drawn = {(c.get_fill(), c.get_linestyle()): c.radius for c in ax.patches if isinstance(c, Circle)}
    assert drawn[(True, "solid")] == pytest.approx(0.25)
    assert drawn[(False, "--")] == pytest.approx(0.30)
    assert drawn[(False, ":")] == pytest.approx(0.27)
    assert all(a.get_xlabel() == "x" for a in fig.axes)
    assert fig.axes[0].get_ylabel() == "y"
    plt.close(fig)


def test_operator_comparison_says_which_context_it_shows():
    paths, labels = {"mean": _path(0 * X)}, {"mean": "Mean"}
    fig = plots.operator_comparison(_nominal(), paths, labels)
    title = fig._suptitle.get_text()
    assert "nominal context" in title and "context seed 0" in title
    plt.close(fig)
    jittered = make_contexts([5], 0.08)
    fig = plots.operator_comparison(jittered, paths, labels)
    title = fig._suptitle.get_text()
    assert "nominal" not in title and "context seed 5" in title
    cy = float(jittered.centres[0, 0, 1])
    assert f"{cy:.2f}" in title                                 # the jittered centres are named
    plt.close(fig)
    fig = plots.operator_comparison(_nominal(), paths, labels, context_seed=42)
    assert "context seed 42" in fig._suptitle.get_text()
    plt.close(fig)
    fig = plots.operator_comparison(_nominal(), paths, labels, title="my title")
    assert fig._suptitle.get_text() == "my title"
    plt.close(fig)


def test_panel_titles_say_valid_or_invalid_by_the_validity_rule():
    fig = plots.operator_comparison(_nominal(), {"mean": _path(0 * X), "settling": _around(0.6)},
                                    {"mean": "Mean", "settling": "Settling"})
    assert "(invalid)" in fig.axes[0].get_title() and "(valid)" in fig.axes[1].get_title()
    plt.close(fig)


def test_dynamics_snapshots_label_axes_and_name_the_settings():
    traj = torch.stack([_around(a) for a in np.linspace(0.0, 0.6, 11)])                # (11, 40, 2)
    fig = plots.dynamics_snapshots(_nominal(), traj, [0, 5, -1], lr=0.01, sigma=0.5)
    title = fig._suptitle.get_text()
    assert "lr 0.01" in title and "sigma 0.5" in title and "nominal context" in title
    assert [a.get_title() for a in fig.axes] == ["step 0", "step 5", "step 10"]
    assert "barrier energy acts inside (radius 0.30)" in _legend_texts(fig)
    plt.close(fig)


def test_context_grid_is_small_multiples_one_row_per_method():
    ctx = make_contexts([0, 1], 0.08)
    straight = torch.stack([_path(0 * X)] * 2)                                         # invalid on both
    high = torch.stack([_around(1.4)] * 2)                                             # valid, leaves |y| <= 1
    paths = {"MSE proposal alone": straight, "learned Settling (MSE + critic)": high}
    fig = plots_learned.context_grid(ctx, paths)
    axes = np.asarray(fig.axes).reshape(2, 2)                                          # rows: methods; columns: contexts
    assert [axes[r, 0].get_ylabel().split("\n")[0] for r in range(2)] == list(paths)
    assert "0/2 valid" in axes[0, 0].get_ylabel() and "2/2 valid" in axes[1, 0].get_ylabel()
    assert [a.get_title() for a in axes[0]] == ["context seed 0", "context seed 1"]
    for r, (label, wp) in enumerate(paths.items()):
        for b in range(2):
            ax = axes[r, b]
            lo, hi = ax.get_ylim()
            assert hi > 1.4 and lo < -1.4                        # the high path (max y 1.4) is not clipped
            crosses = [ln for ln in ax.get_lines() if ln.get_marker() == "x"]
            texts = [t.get_text() for t in ax.texts]
            if r == 0:                                           # the straight path: an x at its worst waypoint
                (ln,) = crosses
                px, py = ln.get_xdata()[0], ln.get_ydata()[0]
                d = np.linalg.norm(np.asarray(ctx.centres[b]) - [px, py], axis=1).min()
                d_all = np.linalg.norm(np.asarray(ctx.centres[b])[None] - np.stack((X, 0 * X), 1)[:, None],
                                       axis=-1).min()
                assert d == pytest.approx(d_all, abs=2e-4)
                assert texts == ["invalid"]
            else:
                assert not crosses and texts == ["valid"]
    assert any("invalid path" in t for t in _legend_texts(fig))
    plt.close(fig)


def test_context_grid_with_one_method():
    ctx = make_contexts([0], 0.08)
    fig = plots_learned.context_grid(ctx, {"mlp proposal": torch.stack([_around(0.6)])})
    assert "1/1 valid" in fig.axes[0].get_ylabel()
    plt.close(fig)


def _colourbar_labels(fig):
    return [a.get_ylabel() for a in fig.axes if a.get_label() == "<colorbar>"]


def test_landscape_colour_bars_are_labelled():
    from settling.states import SplineHeights
    space = SplineHeights()
    energies = {"a": lambda s, c: s.pow(2).sum(1), "b": lambda s, c: s.sum(1)}
    fig = plots_learned.landscape_slices(energies, _nominal(), space, n=11)
    labels = _colourbar_labels(fig)
    assert len(labels) == 2 and all(labels)
    # the axes name the knots actually sliced
    assert fig.axes[0].get_xlabel().endswith(f"{space.knots[2]:+.2f}")
    plt.close(fig)
    fig = plots.reduced_landscape(n=21)
    assert all(_colourbar_labels(fig)) and fig.axes[0].get_xlabel()
    plt.close(fig)


def _semantic_b():
    lam = np.linspace(0, 1, 11)
    per_item = np.tile(0.5 - lam, (5, 1))
    return {"lambda": lam.tolist(), "n_items": 5,
            "static": {"accuracy": (lam < 0.5).astype(float).tolist(), "margin": (1 - lam).tolist()},
            "settled": {"accuracy": (lam < 0.5).astype(float).tolist(), "margin": (0 * lam + 0.8).tolist(),
                        "committed": (0 * lam + 1).tolist()},
            "per_item": {"m_static": per_item.tolist(), "m_settled": np.sign(per_item).tolist()},
            "transition": {"location_median_flip": 0.5, "bootstrap_95": [0.45, 0.55]}}


def test_semantic_embedding_middle_label_and_right_legend_off_the_curves():
    fig = semantic_plots.semantic_embedding(_semantic_b())
    ax_a, ax_m, ax_i = fig.axes[:3]
    assert ax_m.get_ylabel()
    fig.canvas.draw()
    legend = ax_i.get_legend().get_window_extent()
    axes_box = ax_i.get_window_extent()
    assert legend.y1 <= axes_box.y0 + 1                      # entirely below the panel
    plt.close(fig)


def _slalom_ctx():
    from settling.tasks.slalom.core import SlalomContext
    centres = torch.tensor([[[-0.5, 0.0], [0.0, 0.0], [0.5, 0.0], [0.0, 100.0]]] * 2, dtype=torch.float64)
    radii = torch.tensor([[0.1, 0.1, 0.1, 0.0]] * 2, dtype=torch.float64)
    mask = torch.tensor([[1.0, 1.0, 1.0, 0.0]] * 2, dtype=torch.float64)
    return SlalomContext(centres, radii, mask, torch.arange(2))


def test_slalom_examples_legend_says_solid_valid_dashed_invalid_and_states_k():
    ctx = _slalom_ctx()
    straight = torch.stack([_path(0 * X)] * 2)                                         # through all three
    over = torch.stack([_path(0.45 * np.sin(np.pi * (X + 1) / 2))] * 2)                # above all three
    fig = slalom_plots.examples(ctx, {"a": straight, "b": over}, {"a": ("straight",), "b": ("over",)})
    texts = _legend_texts(fig)
    assert "valid path" in texts and "invalid path" in texts
    assert "K = 3" in fig._suptitle.get_text()
    styles = {}
    for ax in fig.axes:
        for ln in ax.get_lines():
            if len(ln.get_xdata()) == 40:
                styles.setdefault(ax.get_ylabel().split("\n")[0] if ax.get_ylabel() else None, set()).add(ln.get_linestyle())
    assert styles["straight"] == {"--"} and styles["over"] == {"-"}
    plt.close(fig)
    fig = slalom_plots.examples(ctx, {"a": straight}, {"a": ("straight",)}, k=7)
    assert "K = 7" in fig._suptitle.get_text()
    plt.close(fig)


def test_validity_vs_compute_separates_methods_on_the_same_point():
    same = {"net_evals_per_context": 1, "grad_evals_per_context": 0, "success": 0.5}
    row = {"methods": {"a": dict(same), "b": dict(same), "c": dict(same),
                       "d": {"net_evals_per_context": 30, "grad_evals_per_context": 30, "success": 0.9}}}
    labels = {k: (f"method {k}",) for k in "abcd"}
    fig = slalom_plots.pareto(row, {}, labels, 3)
    ax = fig.axes[0]
    offsets = [c.get_offsets()[0] for c in ax.collections]
    xs = [float(o[0]) for o in offsets[:3]]
    assert len(set(np.round(xs, 6))) == 3                    # three visible markers, not one
    assert all(0.8 < x < 1.25 for x in xs)                   # still at about one evaluation
    assert all(float(o[1]) == 0.5 for o in offsets[:3])      # validity is not moved
    assert float(offsets[3][0]) == 30
    note = " ".join(t.get_text() for t in ax.texts)
    assert all(f"method {k}" in note for k in "abc") and "method d" not in note
    plt.close(fig)


def test_bench_figure_one_colour_per_dtype():
    rows = [{"dtype": d, "batch": b, "steps": 120, "context_steps_per_s": 1e6, "context_steps_per_s_median": 9e5,
             "settle_peak_over_inputs_mib": 1.0, "peak_rss_mib": 300.0} for d in ("float64", "float32") for b in (100, 1000)]
    fig = report_figures.bench(rows)
    lines = {ln.get_label(): ln.get_color() for ln in fig.axes[0].get_lines()}
    assert lines["float64, best pass"] == lines["float64, median pass"] != lines["float32, best pass"]
    assert "120 steps" in fig._suptitle.get_text()
    plt.close(fig)


# --- the figure index ---------------------------------------------------------------------------------
def test_reporter_appends_an_index_of_the_figures_it_saved(tmp_path):
    rep = Reporter(tmp_path, None)
    rep.section("Numbers", ["| a |", "|---|", "| 1 |"])
    rep.figure("operators", plt.figure())
    rep.figure("something_new", plt.figure())
    rep.close()
    md = (tmp_path / "table.md").read_text()
    assert md.index("## Numbers") < md.index("## Figure index")
    index = md[md.index("## Figure index"):]
    assert "`figures/operators.png`" in index and FIGURE_INDEX["operators"][0] in index
    assert "`figures/something_new.png` | not in the paper" in index
    assert "mean_collapse" not in index                      # only the figures actually saved
    assert (tmp_path / "figures" / "operators.png").exists()


def test_reporter_without_figures_writes_no_index(tmp_path):
    rep = Reporter(tmp_path, None)
    rep.section("Numbers", ["x"])
    rep.close()
    assert "Figure index" not in (tmp_path / "table.md").read_text()


def test_every_figure_an_experiment_saves_is_in_the_index():
    """Read the experiments' source (each in its task's folder), and the report modules they save figures
    through, for the names they save; each must have an index entry."""
    root = Path(__file__).resolve().parents[1] / "settling"
    names = set()
    for src in [*(root / "tasks").rglob("*.py"), *(root / "reporting").glob("*.py")]:
        text = src.read_text()
        names |= set(re.findall(r"""\.figure\(\s*["'](\w+)["']""", text))
        names |= set(re.findall(r"""["'](\w+)["']\s*:\s*plots\w*\.""", text))
    assert {"operators", "grid_trajectories", "examples", "bench"} <= names
    missing = sorted(n for n in names if n not in FIGURE_INDEX)
    assert not missing, missing


def test_alignment_figure_counts_the_steps_below_the_diagonal():
    """The lemma panel's title says how many of the delta_cal < 1 steps have their applied step within the
    bound (below the diagonal), counted independently here."""
    from settling.reporting.figures import alignment_histograms
    g = torch.tensor([[[1.0, 0.0]], [[1.0, 0.0]], [[1.0, 0.0]], [[0.0, 1.0]]], dtype=torch.float64)   # (T=4, B=1, D)
    gl = torch.tensor([[[1.1, 0.0]], [[1.0, 0.1]], [[0.9, 0.0]], [[0.0, -1.0]]], dtype=torch.float64)  # last: delta 2
    L = torch.tensor([[1.0], [100.0], [1.0], [1.0]], dtype=torch.float64)
    rec = {"g": g, "g_learned": gl, "E_constraint": torch.ones(4, 1, dtype=torch.float64), "lr": 0.1,
           "applied_scale": torch.ones(4, 1, dtype=torch.float64), "L": L,
           "E_analytic": torch.ones(4, 1, dtype=torch.float64), "E_analytic_next": torch.zeros(4, 1, dtype=torch.float64)}
    fig = alignment_histograms(rec, {"tol": 1e-9, "alpha": 1.0})
    # steps 0-2 have delta < 1; their bounds 2(1-d)/(L(1+d)^2) are ~1.4, ~0.016 and ~1.7 against the applied 0.1
    assert fig.axes[3].get_title().startswith("2 of 3 steps with delta_cal < 1 lie below the diagonal")
    plt.close(fig)


def test_validity_against_steps_marks_the_converged_run():
    from settling.tasks.slalom import plots as slalom_plots
    rows = {"a": [{"steps": 12, "success": 0.9}, {"steps": 100, "success": 0.92},
                  {"steps": "converged", "success": 0.93, "steps_used": {"p50": 150.0, "max": 2000}}],
            "b": [{"steps": 12, "success": 0.5}, {"steps": 100, "success": 0.4}]}
    fig = slalom_plots.validity_vs_steps(rows, {"a": ("method A",), "b": ("method B",)}, 6)
    ax = fig.axes[0]
    stars = [ln for ln in ax.get_lines() if ln.get_marker() == "*"]
    assert len(stars) == 1 and stars[0].get_ydata()[0] == 0.93 and stars[0].get_xdata()[0] > 100
    assert [t.get_text() for t in ax.texts] == ["150 steps (median)"]
    assert ax.get_ylabel() == "validity at K = 6"
    plt.close(fig)
