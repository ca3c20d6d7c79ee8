"""A run's notes describe the run that was made: a note quoting measurements keeps its text only on the
config it was measured at, and says what differs otherwise."""
from helpers import compose

from settling.config import build
from settling.tasks.geometric.learned import LearnedConfig
from settling.tasks.geometric import learned_report
from settling.reporting.notes import Note, run_notes


def _learned(*overrides):
    return build(LearnedConfig, compose("eval", ["experiment=learned", *overrides]))


def test_the_default_critic_gets_its_measured_note():
    notes = run_notes(_learned(), learned_report.NOTES)
    assert notes["critic_loss"] == learned_report.NOTES["critic_loss"].text


def test_a_changed_critic_is_told_the_note_does_not_apply():
    notes = run_notes(_learned("models.critic.model.hidden=64"), learned_report.NOTES)
    assert "models.critic.model.hidden = 64 (measured at 128)" in notes["critic_loss"]
    assert "does not apply" in notes["critic_loss"] and "100/100" not in notes["critic_loss"]


def test_a_key_the_config_lacks_counts_as_different():
    out = run_notes(_learned(), {"x": Note("text", {"no.such.key": 1})})
    assert "no.such.key = (absent)" in out["x"]


def test_slalom_notes_read_the_run():
    from settling.tasks.slalom.experiment import SlalomExperimentConfig
    from settling.tasks.slalom.report import notes
    cfg = build(SlalomExperimentConfig, compose("eval", ["experiment=slalom", "operator.lam_anchor=0.05",
                                                         "task.pairs.negatives=invalid_only", "run=[predict-mse]"]))
    n = notes(cfg)
    assert "operator.lam_anchor = 0.05" in n["operator"] and "no anchor term" not in n["operator"]
    assert "'invalid_only'" in n["critic_pairs"] and "paper's labelling" in n["critic_pairs"]
    assert "no multi-start method" in n["multi_start"]
