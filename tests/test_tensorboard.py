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
