"""Progress reporting of long jobs: a bar on the terminal, or nothing.

A job asks a :data:`BarFactory` for a bar by description and unit and moves it with
:meth:`Bar.update`. The terminal bar (tqdm on standard error) is created on its
first update, so work that turns out to be a cache hit shows no bar instead of one
stuck at 0 %, and a resumed job's rate counts from where it resumed.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np


class Bar(Protocol):
    """What a job drives: ``update(done, total, **postfix)`` and ``close()``."""

    def update(
        self, done: int, total: int, *, remaining: float | None = None, **postfix: str
    ) -> None:
        """Show ``done`` of ``total`` (``remaining``: predicted seconds left; name =
        value extras)."""

    def close(self) -> None:
        """Finish the bar."""


#: ``factory(description, unit)`` gives a :class:`Bar`.
BarFactory = Callable[[str, str], Bar]


class WorkClock:
    """Time left of a loop whose iterations do unequal, falling amounts of work.

    A GA generation costs its evaluations times the closed-loop steps each one runs,
    and the steps fall as the population learns to settle: early trees that never
    settle run to ``t_max``, and restarts of stagnant islands bring in bursts of
    them. A rate averaged since the start (tqdm's, as the bar drives it) therefore
    predicted a quick run's end 43 % late at 5 % of it (docs/design.md, "Progress
    and its ETA"). This clock splits a generation's time into seconds per step (the
    machine and its load, taken over the last ``window`` generations) and steps per
    evaluation; the remaining generations are priced at the recent evaluations per
    generation times the lower quartile of the recent steps per evaluation: the work
    of a population that settles, which the run tends to, above which failures are
    excursions.
    """

    def __init__(self, window: int = 10) -> None:
        self.window = window
        self._seconds: list[float] = []
        self._work: list[float] = []
        self._items: list[float] = []
        self._span: list[float] = []
        self._last: tuple[float, float, float, float] | None = None

    def add(self, seconds: float, work: float, items: float, span: float = 1) -> None:
        """Record one iteration: its wall ``seconds``, its ``work`` (steps), its
        ``items`` (evaluations) and ``span``, how far it moved the bar (1 generation;
        for a bar that counts evaluations, ``items``). One without work (nothing
        simulated, e.g. replayed from a journal) is left out."""
        if work > 0 and items > 0 and span > 0:
            self._seconds.append(seconds)
            self._work.append(work)
            self._items.append(items)
            self._span.append(span)

    def observe(self, position: float, work: float, items: float) -> None:
        """Record the running totals after an iteration (the bar's position, steps and
        evaluations so far); the clock adds the difference to the previous reading."""
        now = time.monotonic()
        if self._last is not None and position > self._last[0]:
            p, w, i, t = self._last
            self.add(now - t, work - w, items - i, position - p)
        self._last = (position, work, items, now)

    def remaining(self, left: float) -> float | None:
        """Predicted seconds for ``left`` more of the bar's units (``None`` before any
        iteration)."""
        if not self._work:
            return None
        sec = np.array(self._seconds[-self.window :])
        work = np.array(self._work[-self.window :])
        items = np.array(self._items[-self.window :])
        per_unit = items.sum() / np.sum(self._span[-self.window :])
        per_work = sec.sum() / work.sum()
        floor = float(np.percentile(work / items, 25))
        return max(0.0, left) * per_unit * per_work * floor


class TerminalBar:
    """A tqdm bar on standard error, created at the first update."""

    def __init__(self, desc: str, unit: str) -> None:
        self.desc = desc
        self.unit = unit
        self._bar: Any = None

    def update(
        self, done: int, total: int, *, remaining: float | None = None, **postfix: str
    ) -> None:
        """Show ``done`` of ``total``; the first call creates the bar starting at ``done``.

        ``remaining`` (seconds), when the job can predict it better than a rate can,
        is shown as the time left in place of tqdm's.
        """
        if self._bar is None:
            from tqdm import tqdm

            # initial=done: a resumed run's rate and time left count from here.
            self._bar = tqdm(
                total=total,
                initial=done,
                desc=self.desc,
                unit=self.unit,
                dynamic_ncols=True,
                file=sys.stderr,
            )
        self._bar.total = total
        self._bar.n = done
        if remaining is not None:
            left = self._bar.format_interval(remaining)
            self._bar.bar_format = (
                "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<" + left + ", {rate_fmt}{postfix}]"
            )
        if postfix:
            self._bar.set_postfix(refresh=False, **postfix)
        self._bar.refresh()

    def close(self) -> None:
        """Close the bar if it was ever shown."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class SilentBar:
    """A bar that shows nothing (scripts and tests)."""

    def __init__(self, desc: str = "", unit: str = "") -> None:
        self.last: tuple[int, int] | None = None
        self.remaining: float | None = None

    def update(
        self, done: int, total: int, *, remaining: float | None = None, **postfix: str
    ) -> None:
        """Remember the last position (and predicted time left) only."""
        self.last = (done, total)
        self.remaining = remaining

    def close(self) -> None:
        """Nothing to close."""


def terminal_bars(desc: str, unit: str) -> Bar:
    """The CLI's :data:`BarFactory`."""
    return TerminalBar(desc, unit)


def no_bars(desc: str, unit: str) -> Bar:
    """A :data:`BarFactory` that shows nothing."""
    return SilentBar(desc, unit)


def echo_nothing(text: str) -> None:
    """An ``echo`` for jobs run from scripts that want no output."""
