"""A background thread that runs only the newest job of each kind.

Convention: GUI callbacks and camera messages `submit(kind, job)`; a job of a kind still waiting is
replaced (a slider dragged across ten values costs one update, not ten). Kinds run in the order given at
construction (the first one first when several wait). A handler's exception is passed to `on_error` and
the thread goes on. `settled(kind, seconds)` lets a handler wait for a burst of submissions (a camera
being dragged, a prompt being typed) to end: False as soon as a newer job of that kind arrives.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any


class LatestWorker:
    """One daemon thread over `handlers` (kind -> handler(job)), newest job per kind."""

    def __init__(self, name: str, handlers: dict[str, Callable[[Any], None]],
                 on_error: Callable[[str, BaseException], None]):
        self._handlers = dict(handlers)
        self._on_error = on_error
        self._pending: dict[str, Any] = {}
        self._condition = threading.Condition()
        self._busy = False
        self._stopped = False
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, kind: str, job: Any) -> None:
        if kind not in self._handlers:
            raise KeyError(f"no handler for {kind!r}")
        with self._condition:
            self._pending[kind] = job
            self._condition.notify_all()

    def pending(self, kind: str) -> bool:
        with self._condition:
            return kind in self._pending

    def settled(self, kind: str, seconds: float) -> bool:
        """Wait up to `seconds` for a newer job of `kind`: False as soon as one arrives (so it runs at once,
        not after the wait), True when none came."""
        deadline = time.monotonic() + seconds
        with self._condition:
            while kind not in self._pending and not self._stopped:
                left = deadline - time.monotonic()
                if left <= 0:
                    return True
                self._condition.wait(left)
        return False

    def wait_idle(self, timeout: float) -> bool:
        """Block until nothing waits or runs (or `timeout` seconds); whether it is idle."""
        deadline = time.monotonic() + timeout
        with self._condition:
            while self._pending or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._condition.wait(left)
        return True

    def stop(self, timeout: float = 5.0) -> None:
        with self._condition:
            self._stopped = True
            self._pending.clear()
            self._condition.notify_all()
        self._thread.join(timeout)

    def _loop(self) -> None:
        while True:
            with self._condition:
                while not self._pending and not self._stopped:
                    self._condition.wait()
                if self._stopped:
                    return
                kind = next(k for k in self._handlers if k in self._pending)
                job = self._pending.pop(kind)
                self._busy = True
            try:
                self._handlers[kind](job)
            except Exception as error:  # a failed update must not end the viewer
                self._on_error(kind, error)
            finally:
                with self._condition:
                    self._busy = False
                    self._condition.notify_all()
