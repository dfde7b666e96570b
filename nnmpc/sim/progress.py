"""A one-line progress bar on stderr for long loops (no dependency)."""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """Updated at most a few times per second; ``enabled=False`` (or total 0) makes it silent."""

    def __init__(self, total: int, enabled: bool = True, unit: str = "samples"):
        self.total, self.enabled, self.unit = total, enabled and total > 0, unit
        self.out = sys.stderr
        self.t0 = time.perf_counter()
        self.last = 0.0

    def update(self, done: int, note: str = "") -> None:
        now = time.perf_counter()
        if not self.enabled or (now - self.last < 0.25 and done < self.total):
            return
        self.last = now
        bar = "#" * int(30 * done / self.total)
        rate = done / max(now - self.t0, 1e-9)
        self.out.write(f"\r[{bar:<30}] {done}/{self.total} {self.unit}  {rate:5.1f}/s  {note}")
        self.out.flush()

    def close(self) -> None:
        if self.enabled:
            self.out.write("\n")
            self.out.flush()
