"""Progress bars: the one way a long loop shows its progress (tqdm), quiet when written to a file.

Convention: on a terminal the bar redraws up to ten times a second; when stderr is a file or a pipe (a
log, CI) it writes one line every `LOG_INTERVAL_S` seconds at most, plus the last, so a log of a whole
demo stays a few kilobytes (callers set their postfix with `refresh=False`, which waits for the next
redraw instead of forcing one). `enabled` False (the verbs' --quiet) draws nothing.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import Any

from tqdm.auto import tqdm

LOG_INTERVAL_S = 30.0  # between two lines of a bar written to a file or a pipe
TERMINAL_INTERVAL_S = 0.1  # tqdm's own default


def on_terminal() -> bool:
    """Whether stderr (where bars draw) is a terminal."""
    return bool(getattr(sys.stderr, "isatty", lambda: False)())


def progress_bar(iterable: Iterable | None = None, *, desc: str, unit: str, total: int | None = None,
                 enabled: bool = True, **options: Any) -> tqdm:
    """A tqdm bar over `iterable` (or of `total` steps, updated by hand), redrawn as the module says."""
    interval = TERMINAL_INTERVAL_S if on_terminal() else LOG_INTERVAL_S
    return tqdm(iterable, desc=desc, unit=unit, total=total, disable=not enabled, mininterval=interval,
                file=sys.stderr, **options)
