"""The progress line of long commands (``cartpend sweep``, the graph supervisor), on stderr.

On a terminal the line is redrawn in place (``\\r``) at most every 0.2 s; anywhere else (a log
file, a pipe, a test's capture) a new line is printed at most every 5 s, so logs stay short.
The caller gives the text of the line; this class decides when to draw it.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import TextIO

TTY_INTERVAL_S = 0.2
"""Least time between two redraws on a terminal."""

LOG_INTERVAL_S = 5.0
"""Least time between two lines elsewhere."""


class Progress:
    """A throttled progress line: ``done`` of ``total`` units (samples, steps).

    Parameters
    ----------
    total : the count at completion; nothing is drawn when it is 0 or less.
    render : ``render(done, total, elapsed_s)``, the text of the line (elapsed since creation).
    stream : where to draw (default: ``sys.stderr`` at creation).
    tty : redraw in place; default: whether ``stream`` is a terminal.
    enabled : draw at all (``--quiet`` turns it off; the count is kept either way).
    end_line : when ``done`` reaches ``total``, draw whatever the throttle and end the line.
        Without it the caller ends a terminal's line itself (the graph, whose run may stop
        before its last step).
    """

    def __init__(self, total: int, render: Callable[[int, int, float], str], *,
                 stream: TextIO | None = None, tty: bool | None = None, enabled: bool = True,
                 end_line: bool = False) -> None:
        self.total = total
        self.done = 0
        self.render = render
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        if tty is None:
            tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.tty = enabled and tty
        self.end_line = end_line
        self.t0 = time.monotonic()
        self._last = -math.inf

    def show(self, done: int) -> None:
        """``done`` units are done (a negative count, not started yet, draws nothing)."""
        self.done = done
        if not self.enabled or self.total <= 0 or done < 0:
            return
        now = time.monotonic()
        final = self.end_line and done >= self.total
        if now - self._last < (TTY_INTERVAL_S if self.tty else LOG_INTERVAL_S) and not final:
            return
        self._last = now
        msg = self.render(done, self.total, now - self.t0)
        if self.tty:
            print('\r' + msg, end='\n' if final else '', file=self.stream, flush=True)
        else:
            print(msg, file=self.stream, flush=True)

    def advance(self, n: int) -> None:
        """``n`` more units are done."""
        self.show(self.done + n)
