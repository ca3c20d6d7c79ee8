"""settling.progress: a normal bar on a terminal, a few plain lines in a redirected log."""
import io

import pytest

from settling.progress import progress


class _Terminal(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture(autouse=True)
def _no_override(monkeypatch):
    monkeypatch.delenv("SETTLING_PROGRESS", raising=False)


def test_redirected_stream_gets_plain_lines_not_carriage_returns():
    out = io.StringIO()
    bar = progress(total=1000, desc="train critic", file=out, interval=1e9, leave=False)
    for i in range(1000):
        bar.update()
        if i % 100 == 0:
            bar.set_postfix(loss=i)            # would redraw the bar on a terminal
    bar.close()
    text = out.getvalue()
    assert "\r" not in text and "\x1b" not in text
    lines = text.splitlines()
    assert len(lines) == 2                     # the first and the last (leave=False is overridden)
    assert lines[0].startswith("train critic:") and "0/1000" in lines[0]
    assert "1000/1000" in lines[-1] and "loss=900" in lines[-1]
    assert text.isascii()


def test_redirected_iterable_yields_everything():
    out = io.StringIO()
    assert list(progress(range(7), desc="x", file=out)) == list(range(7))
    assert out.getvalue().splitlines()[-1].startswith("x: 100%")


def test_interval_bounds_the_number_of_lines():
    out = io.StringIO()
    bar = progress(total=50, file=out, interval=0.0)   # every update may print
    for _ in range(50):
        bar.update()
    bar.close()
    assert 3 <= len(out.getvalue().splitlines()) <= 52


def test_terminal_gets_the_ordinary_bar():
    out = _Terminal()
    for _ in progress(range(50), desc="t", file=out, mininterval=0):
        pass
    assert "\r" in out.getvalue()


def test_disable_and_environment_switch(monkeypatch):
    out = io.StringIO()
    list(progress(range(5), file=out, disable=True))
    assert out.getvalue() == ""
    monkeypatch.setenv("SETTLING_PROGRESS", "off")
    list(progress(range(5), file=out))
    assert out.getvalue() == ""
    monkeypatch.setenv("SETTLING_PROGRESS", "tty")
    list(progress(range(5), file=out, mininterval=0))
    assert "\r" in out.getvalue()
