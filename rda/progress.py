"""A progress bar for the long commands (``rda campaign``, ``rda design``): rich's on a
terminal, and where stderr is not one (CI logs, a pipe) a plain line after the first step and
then at most one a second, so that a log is not flooded."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import Any

__all__ = ["Progress", "Update"]

#: what a long job calls as it goes: (done, total)
Update = Callable[[int, int], None]


class Progress:
    """``with Progress(show, "campaign", "vehicles") as update:`` gives ``update(done,
    total)``, or None when ``show`` is false (``--no-progress``, ``--json``)."""

    def __init__(self, show: bool, name: str, unit: str) -> None:
        self.show = show
        self.name = name
        self.unit = unit
        self._bar: Any = None
        self._task: Any = None
        self._last = -math.inf

    def _line(self, done: int, total: int) -> None:
        now = time.monotonic()
        if now - self._last >= 1.0 or done == total:
            self._last = now
            print(f"{self.name}: {done}/{total} {self.unit}", file=sys.stderr, flush=True)

    def __enter__(self) -> Update | None:
        if not self.show:
            return None
        if not sys.stderr.isatty():
            return self._line
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, TimeRemainingColumn
        from rich.progress import Progress as Bar

        self._bar = Bar(
            "[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
            TimeRemainingColumn(), console=Console(stderr=True),
        )  # fmt: skip
        self._bar.start()
        self._task = self._bar.add_task(self.unit, total=None)

        def update(done: int, total: int) -> None:
            self._bar.update(self._task, completed=done, total=total)

        return update

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()
