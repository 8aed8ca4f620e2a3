"""Progress reporting of long jobs: a bar on the terminal, or nothing.

A job asks a :data:`BarFactory` for a bar by description and unit and moves it with
:meth:`Bar.update`. The terminal bar (tqdm on standard error) is created on its
first update, so work that turns out to be a cache hit shows no bar instead of one
stuck at 0 %, and a resumed job's rate counts from where it resumed.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any, Protocol


class Bar(Protocol):
    """What a job drives: ``update(done, total, **postfix)`` and ``close()``."""

    def update(self, done: int, total: int, **postfix: str) -> None:
        """Show ``done`` of ``total`` (and name = value extras)."""

    def close(self) -> None:
        """Finish the bar."""


#: ``factory(description, unit)`` gives a :class:`Bar`.
BarFactory = Callable[[str, str], Bar]


class TerminalBar:
    """A tqdm bar on standard error, created at the first update."""

    def __init__(self, desc: str, unit: str) -> None:
        self.desc = desc
        self.unit = unit
        self._bar: Any = None

    def update(self, done: int, total: int, **postfix: str) -> None:
        """Show ``done`` of ``total``; the first call creates the bar starting at ``done``."""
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

    def update(self, done: int, total: int, **postfix: str) -> None:
        """Remember the last position only."""
        self.last = (done, total)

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
