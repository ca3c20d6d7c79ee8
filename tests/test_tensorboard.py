"""TensorBoard holds the data: scalars, histograms, figures and tables written by a Reporter, read
back from the event files with TensorBoard's own EventAccumulator."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")

from settling.reporting.reporter import Reporter  # noqa: E402


def _read(log_dir):
    acc = event_accumulator.EventAccumulator(str(log_dir), size_guidance={"scalars": 0, "histograms": 0, "images": 0,
                                                                          "tensors": 0})
    acc.Reload()
    return acc


def test_scalars_histograms_images_and_tables_are_in_the_event_files(tmp_path):
    rep = Reporter(tmp_path, None)
    rep.scalars("table", {"settling": {"success_rate": 0.99, "label": "not a number"}, "mean": {"success_rate": 0.0}})
    rep.scalar("sweep/success", 97, step=4)
    values = torch.randn(1000, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    values[:10] = float("nan")                                          # dropped, not an error
    assert rep.histogram("alignment/delta_cal", values) == 990
    rep.histogram("alignment/cosine", np.linspace(-1, 1, 11), step=3)
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    rep.figure("operators", fig)
    rep.section("Table 2", ["| a |", "|---|", "| 1 |"])
    rep.close()

    acc = _read(tmp_path / "tb")
    tags = acc.Tags()
    assert {"table/settling/success_rate", "table/mean/success_rate", "sweep/success"} <= set(tags["scalars"])
    assert not any("label" in t for t in tags["scalars"])
    assert acc.Scalars("table/settling/success_rate")[0].value == pytest.approx(0.99)
    (ev,) = acc.Scalars("sweep/success")
    assert (ev.step, ev.value) == (4, 97)

    assert {"alignment/delta_cal", "alignment/cosine"} <= set(tags["histograms"])
    h = acc.Histograms("alignment/delta_cal")[0].histogram_value
    finite = values[torch.isfinite(values)]
    assert h.num == 990
    assert h.min == pytest.approx(float(finite.min())) and h.max == pytest.approx(float(finite.max()))
    assert h.sum == pytest.approx(float(finite.sum()))
    (hc,) = acc.Histograms("alignment/cosine")
    assert hc.step == 3 and hc.histogram_value.num == 11

    assert "figures/operators" in tags["images"]
    img = acc.Images("figures/operators")[0]
    assert img.width > 100 and img.height > 100
    assert any(t.startswith("tables/Table 2") for t in tags["tensors"])


def test_no_tensorboard_no_event_files(tmp_path):
    rep = Reporter(tmp_path, OmegaConf.create({"tensorboard": False}))
    assert rep.histogram("x", [1.0, 2.0]) == 0
    rep.scalar("y", 1.0)
    rep.close()
    assert not (tmp_path / "tb").exists()


def test_all_non_finite_histogram_is_skipped(tmp_path):
    rep = Reporter(tmp_path, None)
    assert rep.histogram("empty", [float("nan"), float("inf")]) == 0
    rep.scalar("keep", 1.0)
    rep.close()
    assert "empty" not in _read(tmp_path / "tb").Tags()["histograms"]


def test_a_sweep_is_one_curve_over_its_swept_value(tmp_path):
    rep = Reporter(tmp_path, None)
    rep.curve("sweep/success_vs_sigma_x100", [(0.0, 1.0), (0.1, 0.99), (0.45, 0.94)], scale=100)
    with pytest.raises(Exception, match="distinct steps"):
        rep.curve("bad", [(0.101, 1.0), (0.104, 0.5)], scale=100)            # two values round to one step
    rep.close()
    events = _read(tmp_path / "tb").Scalars("sweep/success_vs_sigma_x100")
    assert [(e.step, round(e.value, 6)) for e in events] == [(0, 1.0), (10, 0.99), (45, 0.94)]


def test_slalom_sweeps_are_curves_per_method_labelled_once(tmp_path):
    from settling.tasks.slalom.report import curves
    row = lambda v: {"success": v}                                         # noqa: E731
    metrics = {"per_k": {2: {"methods": {"a": row(1.0), "b": {"n/a": "flat"}}},
                         6: {"methods": {"a": row(0.9), "b": row(0.5)}}},
               "sensitivity": {"a": [{"sigma": 0.0, "success": 0.9}, {"sigma": 0.2, "success": 0.8}]},
               "success_vs_steps": {"a": [{"steps": 12, "success": 0.95}, {"steps": 400, "success": 0.9},
                                         {"steps": "converged", "steps_used": {"p50": 100, "max": 2000}, "success": 0.97}]},
               "compute_sweep": {"a": [{"starts": 1, "steps": 12, "success": 0.3}, {"starts": 8, "steps": 12, "success": 0.9},
                                       {"starts": 16, "steps": 25, "success": 0.95}]}}
    rep = Reporter(tmp_path, None)
    curves(rep, metrics, {"a": "method A", "b": "method B"})
    rep.close()
    acc = _read(tmp_path / "tb")
    steps = lambda tag: [e.step for e in acc.Scalars(tag)]                  # noqa: E731
    assert steps("success_vs_K/method A") == [2, 6] and steps("success_vs_K/method B") == [6]
    assert steps("success_vs_sigma_x100/method A") == [0, 20]
    assert steps("success_vs_settling_steps/method A") == [12, 400]
    assert steps("success_converged/method A") == [100]                     # at its median steps used
    assert steps("compute_sweep/success_vs_starts/method A (steps 12)") == [1, 8]
    assert not any("(steps 25)" in t for t in acc.Tags()["scalars"])       # one point is not a curve
