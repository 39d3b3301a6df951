"""Fast DDS shared-memory files of a run's processes, and their removal after a node was killed.

Fast DDS's SHM transport keeps, per participant, a segment ``fastrtps_<16 hex>`` and per port
``fastrtps_port<N>`` (+ ``sem.fastrtps_port<N>_mutex``), each with a lock file ``<name>_el`` (or
``_sl``) that the owner holds with flock for its lifetime. A SIGKILL-ed process leaves them
behind. ``fastdds shm clean`` deletes every unlocked set machine-wide, which races with a run
that is just starting (a new segment exists before its lock is taken) and so is not used here:
the supervisor notes which files the run's own processes hold (``/proc/locks``) while they live,
and removes only those, once no process holds their lock. A port file may be shared with a
process of another run (some ports do not depend on the domain): it is then still locked and is
left alone. See docs/faults.md.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path

SHM_DIR = Path('/dev/shm')
_SHM_LOCK = ('_el', '_sl')


def lock_holders() -> dict[int, set[int]]:
    """inode -> PIDs holding a lock on it, from /proc/locks."""
    out: dict[int, set[int]] = {}
    try:
        lines = Path('/proc/locks').read_text().splitlines()
    except OSError:
        return out
    for line in lines:
        f = line.split()
        if len(f) > 1 and f[1] == '->':  # a waiter on the lock above
            f = f[1:]
        if len(f) < 6 or not f[4].isdigit():
            continue
        with contextlib.suppress(ValueError):
            out.setdefault(int(f[5].rsplit(':', 1)[1]), set()).add(int(f[4]))
    return out


def shm_files_held_by(pids: set[int], shm_dir: Path = SHM_DIR) -> set[Path]:
    """The Fast DDS files in ``shm_dir`` whose lock file one of ``pids`` holds, with the
    segment (or port) and the port's mutex they lock."""
    holders = lock_holders()
    out: set[Path] = set()
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return out
    for name in names:
        if not name.startswith('fastrtps_') or name[-3:] not in _SHM_LOCK:
            continue
        try:
            ino = os.stat(shm_dir / name).st_ino
        except OSError:
            continue
        if holders.get(ino, set()) & pids:
            base = name[:-3]
            out |= {shm_dir / name, shm_dir / base}
            if base.startswith('fastrtps_port'):
                out.add(shm_dir / f'sem.{base}_mutex')
    return out


def remove_shm_files(files: set[Path]) -> list[Path]:
    """Remove those of ``files`` that no live process holds a lock on (the run's zombies)."""
    holders = lock_holders()
    removed = []
    for f in sorted(files):
        try:
            if holders.get(os.stat(f).st_ino):
                continue
            f.unlink()
        except OSError:
            continue
        removed.append(f)
    return removed


class ShmTracker:
    """Notes, every few seconds while the run lives, the SHM files its processes hold."""

    def __init__(self, pids: Callable[[], Iterable[int]], every_s: float = 2.0) -> None:
        self.pids = pids  # the live PIDs of the run
        self.files: set[Path] = set()
        self.every_s = every_s
        self._next = time.monotonic() + 1.0

    def poll(self, force: bool = False) -> None:
        now = time.monotonic()
        if now < self._next and not force:
            return
        self._next = now + self.every_s
        self.files |= shm_files_held_by(set(self.pids()))
