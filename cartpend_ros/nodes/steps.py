"""Which steps of a per-step topic the recorder has taken: a gapless prefix, what arrived beyond
a hole, and what is not a step of the run.

A reliable DDS reader hands a live writer's messages over in order, so a message that arrives
beyond a missing step means that step is lost for good (the writer went away before it could
resend what the transport dropped). The recorder keeps one :class:`StepLedger` per per-step
topic: its progress (flow control) and its "complete" are the gapless prefix, not a count, and
the holes it found are reported, not only a short tail. No ROS here.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

__all__ = ['StepLedger', 'describe_holes']


class StepLedger:
    """The steps k (stamps k * ``dt_ns``, 0 <= k < ``n_steps``) of one topic that arrived.

    Attributes
    ----------
    prefix : steps 0 ... prefix - 1 have all arrived.
    ahead : steps that arrived beyond a missing one (empty while delivery is in order).
    extra : messages that are not a new step of the run: duplicates, stamps off the step grid
        or outside 0 ... n_steps - 1.
    """

    __slots__ = ('ahead', 'dt_ns', 'extra', 'n_steps', 'prefix')

    def __init__(self, dt_ns: int, n_steps: int) -> None:
        if dt_ns <= 0:
            msg = f'dt_ns must be > 0, got {dt_ns}'
            raise ValueError(msg)
        self.dt_ns = dt_ns
        self.n_steps = n_steps
        self.prefix = 0
        self.ahead: set[int] = set()
        self.extra = 0

    def add(self, stamp_ns: int) -> bool:
        """Note a message stamped ``stamp_ns``; whether it arrived beyond a missing step."""
        k, off = divmod(stamp_ns, self.dt_ns)
        if k == self.prefix and not off and k < self.n_steps:  # the usual case
            self.prefix = k + 1
            ahead = self.ahead
            while ahead and self.prefix in ahead:
                ahead.remove(self.prefix)
                self.prefix += 1
            return False
        if off or not 0 <= k < self.n_steps or k < self.prefix or k in self.ahead:
            self.extra += 1
            return False
        self.ahead.add(k)
        return True

    @property
    def received(self) -> int:
        """Distinct steps that arrived."""
        return self.prefix + len(self.ahead)

    @property
    def last(self) -> int:
        """The last step that arrived, -1 if none."""
        return max(self.ahead) if self.ahead else self.prefix - 1

    def complete(self) -> bool:
        """Every step 0 ... n_steps - 1 arrived."""
        return self.prefix >= self.n_steps

    def holes(self) -> list[tuple[int, int]]:
        """(first, last) of each run of missing steps before :attr:`last`: what is lost in the
        middle (the tail after ``last`` is not among them)."""
        out: list[tuple[int, int]] = []
        start = self.prefix
        for k in sorted(self.ahead):
            if k > start:
                out.append((start, k - 1))
            start = k + 1
        return out


def describe_holes(ledgers: Mapping[str, StepLedger], topics: Iterable[str],
                   limit: int = 3) -> str:
    """One line: per topic with holes, the missing steps (at most ``limit`` runs each), e.g.
    ``/joint_states: steps 552-558 (7 missing before step 1551)``; '' if none."""
    parts = []
    for t in topics:
        led = ledgers[t]
        holes = led.holes()
        if not holes:
            continue
        runs = ', '.join(f'{a}' if a == b else f'{a}-{b}' for a, b in holes[:limit])
        more = f' and {len(holes) - limit} more' if len(holes) > limit else ''
        lost = sum(b - a + 1 for a, b in holes)
        parts.append(f'{t}: steps {runs}{more} ({lost} missing before step {led.last})')
    return '; '.join(parts)
