"""A progress bar on stderr for long commands.

On a terminal it redraws one line; elsewhere (CI logs, pipes) it prints one
line per finished task, so logs stay readable.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """Progress over ``total`` tasks, each with an optional inner fraction.

    Parameters
    ----------
    total:
        Number of tasks.
    label:
        Shown before the bar.
    stream:
        Where to draw (stderr by default).
    enabled:
        ``False`` draws nothing.
    """

    def __init__(
        self, total: int, label: str, stream: TextIO | None = None, enabled: bool = True
    ) -> None:
        self.total = max(1, int(total))
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.done = 0
        self.task = ""
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._start = time.perf_counter()
        self._last_draw = 0.0

    def start_task(self, name: str) -> None:
        """Name the task now running."""
        self.task = name
        self.update(0, 1)

    def update(self, k: int, n: int) -> None:
        """Inner progress ``k`` of ``n`` of the current task (terminal only)."""
        if not (self.enabled and self._tty):
            return
        now = time.perf_counter()
        if k < n and now - self._last_draw < 0.1:
            return
        self._last_draw = now
        frac = (self.done + (k / n if n else 1.0)) / self.total
        width = 30
        filled = int(round(width * frac))
        bar = "#" * filled + "-" * (width - filled)
        elapsed = now - self._start
        self.stream.write(
            f"\r{self.label} [{bar}] {100 * frac:5.1f}% {elapsed:6.1f} s  {self.task:<40.40}"
        )
        self.stream.flush()

    def finish_task(self, note: str = "") -> None:
        """Mark the current task done."""
        self.done += 1
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self._start
        if self._tty:
            self.update(1, 1)
            if self.done >= self.total:
                self.stream.write("\n")
        else:
            extra = f"  {note}" if note else ""
            self.stream.write(
                f"{self.label} {self.done}/{self.total} {self.task} ({elapsed:.1f} s){extra}\n"
            )
        self.stream.flush()
