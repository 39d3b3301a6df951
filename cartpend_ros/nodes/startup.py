"""Starting a node: rclpy's init without rcl's doubled error lines, and interruptible building."""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from typing import Any

import rclpy
from rclpy.signals import SignalHandlerOptions, install_signal_handlers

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
    """SIGINT and SIGTERM raise KeyboardInterrupt while the node is built (rclpy's handlers,
    installed after, would only shut the context down and let a first-start compilation of the
    core run on for seconds); an interruption is remembered, and what it breaks (numba's
    half-done compilation) is not reported."""

    SIGNALS = ('SIGINT', 'SIGTERM')

    def __init__(self) -> None:
        import signal

        self.signum = 0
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

        for s, h in self.old.items():
            signal.signal(s, h)
        install_signal_handlers(SignalHandlerOptions.ALL)
