"""Progress of long work on a terminal: one status line on stderr, rewritten in place; silent elsewhere.

``Progress(total, what)`` is a callable taking a message (one step done); ``status(message)`` says what the
current step is doing without counting it. It draws a bar only when stderr is a terminal (not in pipes or files),
the environment is not CI (``CI`` set, as CI services do) and not ``quiet``; the line is cleared when the work
ends (``close`` or leaving the ``with`` block), so the command's own summary on stdout stays clean.
"""

from __future__ import annotations

import os
import shutil
import sys
import time


class Progress:
    def __init__(self, total: int | None, what: str, *, quiet: bool = False, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        in_ci = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")
        self.enabled = not quiet and not in_ci and bool(getattr(self.stream, "isatty", lambda: False)())
        self.total, self.what, self.done, self.t0 = total, what, 0, time.monotonic()
        self._width = 0

    def __call__(self, message: str = "") -> None:
        self.done += 1
        self._draw(message)

    def status(self, message: str) -> None:
        """Redraw with what the step under way is doing (not counted as done)."""
        self._draw(message)

    def _draw(self, message: str) -> None:
        if not self.enabled:
            return
        el = time.monotonic() - self.t0
        if self.total:
            k = min(self.done, self.total)
            bar = "#" * int(20 * k / self.total)
            head = f"{self.what} [{bar:<20}] {k}/{self.total}"
        else:
            head = f"{self.what} {self.done}"

        width = max(20, shutil.get_terminal_size((120, 24)).columns - 1)  # a longer line would wrap, not redraw
        line = f"{head} {el:5.1f} s  {message}"[:width]
        self.stream.write("\r" + line.ljust(self._width))
        self.stream.flush()
        self._width = len(line)

    def close(self) -> None:
        if self.enabled and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
        self._width = 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
