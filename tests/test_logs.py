"""settling.logs: package loggers reach Hydra's job log once, and stderr when nothing is configured."""
import logging
import logging.config
import os
import re

import yaml

from settling.logs import get_logger
from settling.reporting.reporter import Reporter


def _bare_root(monkeypatch):
    """The root logger as a plain script sees it: no handlers. Called inside the test body, since
    pytest adds its capture handler to the root when the test's call phase starts."""
    root = logging.getLogger()
    monkeypatch.setattr(root, "handlers", [])
    return root


def test_names_are_placed_under_settling():
    assert get_logger("settling.harness").name == "settling.harness"
    assert get_logger("__main__").name == "settling.__main__"
    assert get_logger().name == "settling"


def test_fallback_prints_when_nobody_configured_logging(monkeypatch, capsys):
    _bare_root(monkeypatch)
    get_logger("settling.test").info("hello from the fallback")
    assert capsys.readouterr().err.count("hello from the fallback") == 1


def test_fallback_is_silent_once_the_root_has_a_handler(monkeypatch, capsys):
    bare_root = _bare_root(monkeypatch)
    seen = []

    class Collect(logging.Handler):
        def emit(self, record):
            seen.append(record.getMessage())

    bare_root.addHandler(Collect())
    get_logger("settling.test").info("only once")
    assert seen == ["only once"]
    assert "only once" not in capsys.readouterr().err


def test_hydra_job_logging_captures_package_messages(tmp_path):
    """Configure logging exactly as Hydra's default job_logging does; the job's .log gets the message."""
    import hydra
    conf = os.path.join(os.path.dirname(hydra.__file__), "conf", "hydra", "job_logging", "default.yaml")
    text = open(conf).read().replace("${hydra.runtime.output_dir}/${hydra.job.name}.log", str(tmp_path / "evaluate.log"))
    root = logging.getLogger()
    saved = root.handlers[:], root.level
    try:
        logging.config.dictConfig(yaml.safe_load(text))
        Reporter(tmp_path, None).section("Table 2", ["| a |", "|---|", "| 1 |"])
        get_logger("settling.tasks.geometric.bench").info("batched harness ...")
        for h in root.handlers:
            h.flush()
        log = (tmp_path / "evaluate.log").read_text()
    finally:
        for h in root.handlers:
            h.close()
        root.handlers[:], _ = saved
        root.setLevel(saved[1])
    # the Reporter logs under the settling.reporting package (its module's logger, settling.reporting.reporter)
    assert log.count("## Table 2") == 1 and re.search(r"\[settling\.reporting(\.\w+)*\]\[INFO\] - ## Table 2", log)
    assert log.count("batched harness ...") == 1
