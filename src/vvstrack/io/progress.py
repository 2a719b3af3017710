"""A one-line progress bar for long runs, with no dependency.

Redrawn in place, and only on a terminal: logs and captured output stay clean (errors stay one line).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TextIO


@dataclass
class Progress:
    """A one-line progress bar on a stream."""

    total: int
    stream: TextIO | None = None
    label: str = "vvstrack demo"
    _last: float = field(default=-1.0, init=False)

    def update(self, done: int, note: str = "") -> None:
        """Show ``done`` of ``total`` (total 0: unknown, a count only)."""
        if self.stream is None or not getattr(self.stream, "isatty", lambda: False)():
            return
        if self.total <= 0:
            if self.stream is not None and done % 30 == 0:
                self.stream.write(f"\r{self.label} {done} frames {note}")
                self.stream.flush()
            return
        self._draw(done, note)

    def _draw(self, done: int, note: str) -> None:
        """Redraw at most 10 times a second, and at the end."""
        now = time.perf_counter()
        if done < self.total and now - self._last < 0.1:
            return
        self._last = now
        width = 30
        filled = int(width * done / max(self.total, 1))
        end = "" if done < self.total else "\n"
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] {done}/{self.total} {note}{end}")
        self.stream.flush()
