"""One progress line on stderr, rewritten in place (runs, settling, exports)."""

from __future__ import annotations

import sys
import time


class Progress:
    """A one-line progress bar on stderr (no dependency)."""

    def __init__(self, total: int, label: str = "", enabled: bool = True):
        self.total, self.label, self.enabled = total, label, enabled and total > 0
        self.t0 = time.time()
        self.done = 0

    def update(self, done: int, extra: str = ""):
        """Redraw the bar at ``done`` of ``total`` steps, with an ETA and ``extra``."""
        self.done = done
        if not self.enabled:
            return
        frac = min(1.0, done / self.total)
        el = time.time() - self.t0
        eta = el / frac - el if frac > 0 else float("nan")
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        sys.stderr.write(f"\r{self.label} [{bar}] {100 * frac:5.1f}%  {el:6.1f}s  "
                         f"eta {eta:6.1f}s {extra}   ")
        sys.stderr.flush()

    def close(self):
        """End the bar's line."""
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()
