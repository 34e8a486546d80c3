"""Progress of long work: a reporter for loops (count, rate and ETA on stderr), and the library's
logger, the default ``say`` of every function that reports progress (callers pass ``print`` or
their own callback)."""

import logging
import sys
import time

LOG = logging.getLogger("tkheur")
"""Where library progress goes unless a ``say`` callback is passed."""


class Progress:
    """Report ``done/total`` with rate and ETA, at most every ``every_s`` seconds.

    Writes one line per report to ``stream`` (stderr by default); ``enabled=False`` silences it.
    """

    def __init__(self, total: int, label: str, every_s: float = 2.0, stream=None, enabled: bool = True):
        self.total, self.label, self.every_s = total, label, every_s
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.t0 = self.last = time.perf_counter()
        self.done = 0

    def update(self, n: int = 1, extra: str = "") -> None:
        self.done += n
        now = time.perf_counter()
        if self.enabled and (now - self.last >= self.every_s or self.done == self.total):
            self.last = now
            rate = self.done / max(now - self.t0, 1e-9)
            eta = (self.total - self.done) / rate if rate > 0 else float("inf")
            msg = f"[{self.label}] {self.done}/{self.total} ({rate:.1f}/s, ETA {format_seconds(eta)})"
            print(msg + (f" {extra}" if extra else ""), file=self.stream, flush=True)


def format_seconds(s: float) -> str:
    """Seconds as "1h02m", "3m05s" or "12s"."""
    if s != s or s == float("inf"):
        return "?"
    s = int(round(s))
    if s >= 3600:
        return f"{s // 3600}h{(s % 3600) // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"
