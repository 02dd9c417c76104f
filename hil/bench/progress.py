"""A dependency-free progress bar on stderr (tqdm is used instead when it is installed)."""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO


class Progress:
    """``update()`` once per finished item; ``close()`` at the end.

    On a terminal it redraws one line; otherwise (logs, CI) it prints a line
    at every 10 % so logs stay short.
    """

    def __init__(self, total: int, label: str, stream: TextIO | None = None) -> None:
        self.total = max(1, total)
        self.label = label
        self.done = 0
        self.stream = stream if stream is not None else sys.stderr
        self._t0 = time.monotonic()
        self._last_decile = -1
        self._tqdm: Any = None
        if stream is None:
            try:
                from tqdm import tqdm  # optional, never a dependency

                self._tqdm = tqdm(total=total, desc=label, file=sys.stderr, unit="run")
            except ImportError:
                self._tqdm = None
        self._tty = self._tqdm is None and getattr(self.stream, "isatty", lambda: False)()

    def update(self, n: int = 1) -> None:
        self.done += n
        if self._tqdm is not None:
            self._tqdm.update(n)
            return
        elapsed = time.monotonic() - self._t0
        frac = self.done / self.total
        if self._tty:
            width = 30
            bar = "#" * round(width * frac) + "." * (width - round(width * frac))
            eta = elapsed / frac - elapsed if frac > 0 else 0.0
            self.stream.write(
                f"\r{self.label} [{bar}] {self.done}/{self.total} {elapsed:4.0f} s, eta {eta:.0f} s"
            )
            self.stream.flush()
            return
        decile = int(10 * frac)
        if decile != self._last_decile or self.done == self.total:
            self._last_decile = decile
            self.stream.write(f"{self.label}: {self.done}/{self.total} runs, {elapsed:.0f} s\n")
            self.stream.flush()

    def close(self) -> None:
        if self._tqdm is not None:
            self._tqdm.close()
        elif self._tty:
            self.stream.write("\n")
            self.stream.flush()
