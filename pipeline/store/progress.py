"""One progress bar for every long command (ingest, retarget, train): a tqdm bar on a terminal,
and a few plain lines where stderr is a file or a pipe, so a log holds a handful of lines
instead of one redraw per file (an ingest of 645 files wrote 659 redraws, 65 KB).

Off a terminal a line is printed at most every :data:`LOG_SECONDS`, and only when the work
moved on by :data:`LOG_FRACTION` of the total or :data:`LOG_QUIET_SECONDS` passed; the last
line comes at ``close``."""

from __future__ import annotations

import sys
import time

LOG_SECONDS = 5.0         # off a terminal: at most one line per this many seconds,
LOG_FRACTION = 0.10       # and only after this much more of the work,
LOG_QUIET_SECONDS = 60.0  # or after this long without a line


class LineProgress:
    """tqdm's ``update`` / ``set_postfix`` / ``write`` / ``close`` / ``n`` as plain log lines."""

    def __init__(self, total: int, unit: str, desc: str, initial: int = 0, file=None, clock=time.monotonic):
        self.total, self.unit, self.desc, self.n, self.initial = total, unit, desc, initial, initial
        self.file = file if file is not None else sys.stderr
        self.clock = clock
        self.started = self.last_time = clock()
        self.last_n = initial
        self.postfix: dict = {}
        self.last_postfix: dict | None = None  # the postfix of the last line printed
        self.closed = False

    def update(self, n: int = 1) -> None:
        self.n += n
        now = self.clock()
        moved = self.n - self.last_n >= LOG_FRACTION * max(self.total, 1)
        if now - self.last_time >= LOG_SECONDS and (moved or now - self.last_time >= LOG_QUIET_SECONDS):
            self._line(now)

    def set_postfix(self, refresh: bool = False, **values) -> None:
        self.postfix = {k: str(v) for k, v in values.items()}

    def write(self, text: str) -> None:
        print(text, file=self.file, flush=True)

    def _line(self, now: float) -> None:
        share = f" ({100 * self.n / self.total:.0f}%)" if self.total else ""
        extra = "".join(f", {k}={v}" for k, v in self.postfix.items())
        elapsed = now - self.started
        rate = (self.n - self.initial) / elapsed if elapsed > 0 else 0.0
        print(f"{self.desc}: {self.n}/{self.total} {self.unit}s{share}, {elapsed:.1f}s, "
              f"{rate:.1f} {self.unit}/s{extra}", file=self.file, flush=True)
        self.last_time, self.last_n, self.last_postfix = now, self.n, dict(self.postfix)

    def close(self) -> None:
        """The last line, unless the last one printed said the same already."""
        if not self.closed:
            self.closed = True
            if self.n != self.last_n or self.postfix != self.last_postfix:
                self._line(self.clock())


def progress_bar(total: int, unit: str, desc: str, initial: int = 0):
    """A tqdm bar on stderr when it is a terminal, else a :class:`LineProgress`. Its
    ``set_postfix`` never redraws by itself (the next ``update`` shows it)."""
    stream = sys.stderr
    if not (hasattr(stream, "isatty") and stream.isatty()):
        return LineProgress(total, unit, desc, initial, file=stream)
    from tqdm import tqdm

    class _Bar(tqdm):
        def set_postfix(self, ordered_dict=None, refresh=False, **kwargs):  # a redraw per call floods
            super().set_postfix(ordered_dict, refresh=refresh, **kwargs)

    return _Bar(total=total, initial=initial, unit=unit, desc=desc, file=stream, dynamic_ncols=True)
