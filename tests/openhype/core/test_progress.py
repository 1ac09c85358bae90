"""Progress bars redraw often on a terminal and rarely into a file or a pipe."""

import io
import sys

from openhype.core import progress


def _drawn(monkeypatch, terminal: bool) -> str:
    stream = io.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    monkeypatch.setattr(progress, "on_terminal", lambda: terminal)
    clock = iter(range(0, 10_000, 1))  # each update 0.25 s after the last: 500 updates over 125 s
    monkeypatch.setattr("tqdm.std.time", lambda: next(clock) * 0.25)
    bar = progress.progress_bar(range(500), desc="work", unit="step")
    for step in bar:
        bar.set_postfix(loss=f"{step:.3f}", refresh=False)  # as the training loops set theirs
    return stream.getvalue()


def test_a_bar_written_to_a_file_draws_a_line_every_half_minute_at_most(monkeypatch):
    to_file = _drawn(monkeypatch, terminal=False).count("\r")
    on_terminal = _drawn(monkeypatch, terminal=True).count("\r")
    assert to_file <= 2 + 125 / progress.LOG_INTERVAL_S  # the first, one per half minute, the last
    assert on_terminal >= 100  # a terminal redraws at every update that is 0.1 s later


def test_a_disabled_bar_draws_nothing(monkeypatch):
    stream = io.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    for _ in progress.progress_bar(range(10), desc="work", unit="step", enabled=False):
        pass
    assert stream.getvalue() == ""
