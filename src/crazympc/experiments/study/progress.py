"""The study's progress: off a terminal one line per finished experiment with an ETA, on one a bar.

The ETA scales the experiments' rough cost estimates (:meth:`Unit.cost`) by how long the finished ones
really took against their estimates (the median of those ratios, so that one experiment far off its
estimate does not swing it), so it adapts to the machine and its load as the study goes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from crazympc.experiments.study.plan import Unit


def clock(seconds: float) -> str:
    """``seconds`` as ``m:ss`` (or ``h:mm:ss``)."""
    s = max(0, round(seconds))
    h, rest = divmod(s, 3600)
    m, sec = divmod(rest, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


class EtaLines:
    """``on_start`` / ``on_done`` callbacks of :func:`~crazympc.experiments.study.run.run_study` that
    write ``[k/n] label: 3.2 s (elapsed 1:05, ETA ~2:40)`` after each experiment through ``write``."""

    def __init__(self, units: Sequence[Unit], write: Callable[[str], None], now: Callable[[], float] = time.monotonic):
        self.n = len(units)
        self.total_cost = sum(u.cost() for u in units)
        self.write = write
        self.now = now
        self.t0 = now()
        self.done = 0
        self.done_cost = 0.0
        self.ratios: list[float] = []  # seconds taken per estimated second, per experiment run
        self._started = self.t0

    def on_start(self, unit: Unit, cost: float) -> None:
        self._started = self.now()

    def eta(self) -> float:
        """Seconds left: the remaining estimated cost times the median measured/estimated ratio so far."""
        rate = float(np.median(self.ratios)) if self.ratios else 1.0
        return (self.total_cost - self.done_cost) * rate

    def on_done(self, unit: Unit, cost: float, skipped: bool) -> None:
        t = self.now()
        self.done += 1
        self.done_cost += cost
        if skipped:
            took = "resumed"
        else:
            if cost > 0:
                self.ratios.append((t - self._started) / cost)
            took = f"{t - self._started:.1f} s"
        self.write(
            f"[{self.done}/{self.n}] {unit.label}: {took} (elapsed {clock(t - self.t0)}, ETA ~{clock(self.eta())})"
        )


class RichBar:
    """The same callbacks on a terminal: a rich progress bar weighted by the cost estimates."""

    def __init__(self, progress: Progress, units: Sequence[Unit]):
        self.progress = progress
        self.n = len(units)
        self.done = 0
        self.bar = progress.add_task("study", total=sum(u.cost() for u in units), n=0)

    def on_start(self, unit: Unit, cost: float) -> None:
        self.progress.update(self.bar, description=unit.label)

    def on_done(self, unit: Unit, cost: float, skipped: bool) -> None:
        self.done += 1
        self.progress.update(self.bar, advance=cost, n=self.done)


def rich_progress(console: Console, n: int) -> Progress:
    """The terminal's progress display of a study of ``n`` experiments (transient)."""
    cols = (
        TextColumn("{task.description:<52}"),
        BarColumn(),
        TextColumn(f"{{task.fields[n]}}/{n} experiments"),
        TimeElapsedColumn(),
        TextColumn("left ~"),
        TimeRemainingColumn(),
    )
    return Progress(*cols, console=console, transient=True)
