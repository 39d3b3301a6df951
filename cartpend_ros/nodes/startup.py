"""Starting a node: rclpy's init without rcl's doubled error lines, interruptible building, and
SIGINT / SIGTERM as a request to stop once it is built."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rclpy.signals import SignalHandlerOptions

__all__ = ['Interruptible', 'init_quietly', 'rcl_reason']


def rcl_reason(exc: Exception) -> str:
    """The readable head of an rcl error: without rcl's source locations and lexer detail."""
    text = ' '.join(str(exc).split())
    text = text.removeprefix('failed to initialize rcl: ')
    for cut in ('. Error:', ', at /'):
        text = text.split(cut, 1)[0]
    return text


def init_quietly(argv: Sequence[str]) -> None:
    """``rclpy.init(args=argv)`` with rcl's own stderr output held back while it parses.

    On malformed ``--ros-args`` rcl logs its own error line before rclpy raises, which would
    make two lines of one error; the caller prints the one. On success whatever rcl wrote is
    passed on unchanged. A file, not a pipe, holds it: nothing can block on a full buffer.
    """
    import tempfile

    sys.stderr.flush()
    with tempfile.TemporaryFile() as held:
        saved = os.dup(2)
        os.dup2(held.fileno(), 2)
        try:
            # rclpy's signal handlers once the node is built (see Interruptible)
            rclpy.init(args=list(argv), signal_handler_options=SignalHandlerOptions.NO)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        held.seek(0)
        if text := held.read():
            os.write(2, text)


class Interruptible:
    """SIGINT and SIGTERM raise KeyboardInterrupt while the node is built (rclpy's handlers
    would only shut the context down and let a first-start compilation of the core run on for
    seconds); an interruption is remembered, and what it breaks (numba's half-done compilation)
    is not reported.

    Once the node is built (:attr:`then` set before the block ends), the two signals call
    ``then(signum)`` instead: the node ends its spin by itself with its context still valid,
    so it can wait for its last messages to be delivered before it goes. rclpy's own handlers
    are never installed: they shut the context down at once, and a publisher of a shut-down
    context can no longer tell whether the recorder has what it published.
    """

    SIGNALS = ('SIGINT', 'SIGTERM')

    def __init__(self) -> None:
        import signal

        self.signum = 0
        self.then: Callable[[int], None] | None = None
        self.old = {getattr(signal, s): signal.getsignal(getattr(signal, s)) for s in self.SIGNALS}

    def __enter__(self) -> Interruptible:
        import signal

        for s in self.old:
            signal.signal(s, self._on_signal)
        return self

    def _on_signal(self, signum: int, frame: Any) -> None:
        if not self.signum:
            self.signum = signum
            sys.unraisablehook = lambda _: None  # "Exception ignored in ctypes callback"
        raise KeyboardInterrupt

    def __exit__(self, *exc: object) -> None:
        import signal

        then = self.then
        if then is None:
            for s, h in self.old.items():
                signal.signal(s, h)
            return

        def request_stop(signum: int, frame: Any) -> None:  # main thread, between bytecodes
            then(signum)

        for s in self.old:
            signal.signal(s, request_stop)
