"""A sweep's progress: units done / running / queued and an estimate of the time left, printed on stderr
as each unit finishes, and a tqdm bar (unless quiet).

Convention: counts are of units (a run directory's shared stages are not units, but their time counts
in the estimate). A chain's next unfinished step is running when fewer than `parallel` chains are
already running (an executor runs at most that many at once); the rest are queued. The estimate gives
every remaining step the mean duration of the finished steps of its kind (shared stages or unit) that
computed something (recorded units and reused stages take no time and are left out); the chains then
take at least their longest remaining chain and at least their total over `parallel`: the larger of the
two. Before a unit has been computed there is no estimate.
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING

from openhype.core.progress import progress_bar

if TYPE_CHECKING:
    from openhype.studies.sweep.plan import Chain
    from openhype.studies.sweep.tasks import TaskResult


def duration(seconds: float) -> str:
    """A short human duration: 42 s, 12 min, 1.5 h."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


class SweepProgress:
    """Told each finished step (`finished(chain, index, result)`), it prints one line per unit."""

    def __init__(self, chains: list[Chain], parallel: int, bar: bool = True):
        self.chains = chains
        self.parallel = max(1, parallel)
        self.next = [0] * len(chains)  # index of each chain's next unfinished step
        self.total = sum(len(chain.units) for chain in chains)
        self.done = 0
        self.times: dict[bool, list[float]] = {True: [], False: []}  # unit? -> seconds of computed steps
        self.bar = progress_bar(total=self.total, desc="sweep", unit="unit", enabled=bar)

    def _active(self) -> list[int]:
        """Chains with steps left, the first `parallel` of them taken as running."""
        return [c for c, chain in enumerate(self.chains) if self.next[c] < len(chain.tasks)][: self.parallel]

    def running_units(self) -> int:
        return sum(self.chains[c].tasks[self.next[c]].unit is not None for c in self._active())

    def seconds_left(self) -> float | None:
        if not self.times[True]:
            return None
        mean = {kind: sum(values) / len(values) if values else 0.0 for kind, values in self.times.items()}
        left = [sum(mean[task.unit is not None] for task in chain.tasks[self.next[c]:])
                for c, chain in enumerate(self.chains)]
        return max(max(left, default=0.0), sum(left) / self.parallel)

    def finished(self, chain: int, index: int, result: TaskResult) -> None:
        task = self.chains[chain].tasks[index]
        self.next[chain] = index + 1
        if not result.reused:
            self.times[task.unit is not None].append(result.seconds)
        if task.unit is None:
            return
        self.done += 1
        running = self.running_units()
        left = self.seconds_left()
        if self.done == self.total:
            estimate = "none left"
        else:
            estimate = "time left not known yet" if left is None else f"about {duration(left)} left"
        how = "recorded" if result.reused else f"{result.seconds:.1f} s"
        self.bar.update()
        self.bar.set_postfix_str(estimate, refresh=False)
        self.write(f"sweep: {self.done}/{self.total} units done, {running} running, "
                   f"{self.total - self.done - running} queued, {estimate} ({task.what}: {how})")

    def write(self, line: str) -> None:
        if self.bar.disable:
            print(line, file=sys.stderr, flush=True)
        else:
            self.bar.write(line, file=sys.stderr)

    def close(self) -> None:
        self.bar.close()
