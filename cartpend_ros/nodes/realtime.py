"""Scheduling of a node's threads in realtime mode: SCHED_FIFO, niceness, CPU wake-up latency."""

from __future__ import annotations

import contextlib
import os
import sys

__all__ = ['BACKGROUND_BELOW', 'BACKGROUND_NICE', 'CpuLatencyRequest', 'background_priority',
           'process_threads', 'set_background', 'set_realtime_priority', 'tune_threads']

BACKGROUND_BELOW = 10  # realtime: the background seats' SCHED_FIFO level under the loop's
BACKGROUND_NICE = 10  # realtime: their niceness where there is no SCHED_FIFO level for them


def process_threads() -> list[int]:
    """Thread ids of this process (Linux: /proc/self/task)."""
    try:
        return [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        return [0]


def set_realtime_priority(priority: int) -> str:
    """Put every thread of this process (the executor's and the DDS threads) under SCHED_FIFO
    at ``priority``; '' on success, else why not (the caller warns and runs on).

    Linux scheduling policy is per thread and threads inherit it when they are created, so the
    threads that exist are set one by one; call again after threads have been started.
    """
    if not hasattr(os, 'sched_setscheduler'):
        return 'this platform has no sched_setscheduler'
    param = os.sched_param(priority)
    for tid in process_threads():
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except OSError as exc:
            return (f'SCHED_FIFO {priority} refused ({exc.strerror}); needs root or '
                    'CAP_SYS_NICE (e.g. an rtprio limit in /etc/security/limits.conf)')
    return ''


def background_priority(rt_priority: int) -> int:
    """The SCHED_FIFO priority of the background seats (the recorder, the detector) in realtime
    mode: ``BACKGROUND_BELOW`` under the loop's ``rt_priority`` (at least 1, and always strictly
    below it, so the loop preempts them at once); 0 (normal scheduling, at
    ``BACKGROUND_NICE``) when the loop has no SCHED_FIFO (0) or none below it (1).

    They must keep up, not merely run when nothing else does: every message of the loop is
    reliable and kept for them until they take it, and a loop publisher fails once a reader is
    5,000 samples behind. At a nice level they also compete with every other process of the
    machine; under SCHED_FIFO only with the loop, which preempts them. Their work is bounded by
    the loop's message rate (they drain in batches on a timer and sleep in between).
    """
    return max(1, rt_priority - BACKGROUND_BELOW) if rt_priority >= 2 else 0


def tune_threads(background: bool, rt_priority: int) -> tuple[str, str]:
    """Set the scheduling of every thread of this process in realtime mode: a background seat
    (``background``) SCHED_FIFO at :func:`background_priority`, else at nice
    ``BACKGROUND_NICE``; any other seat SCHED_FIFO at ``rt_priority`` (none at 0). The log
    level and line that say what was set ('' and '' when nothing was)."""
    prio = background_priority(rt_priority) if background else rt_priority
    why = set_realtime_priority(prio) if prio else ''
    seat, loop = ('background, ', f' (the loop: {rt_priority})') if background else ('', '')
    if prio and not why:
        return 'info', (f'realtime: {seat}SCHED_FIFO priority {prio} on '
                        f'{len(process_threads())} threads{loop}')
    if not background:
        return ('warning', f'realtime: {why}; running with normal scheduling') if why else ('', '')
    set_background(BACKGROUND_NICE)
    if why:
        return 'warning', f'realtime: background: {why}; running at nice {BACKGROUND_NICE}'
    return 'info', f'realtime: background, nice {BACKGROUND_NICE}'


class CpuLatencyRequest:
    """A PM QoS request for at most ``us`` microseconds of CPU wake-up latency, held while the
    object is open (the kernel drops it when /dev/cpu_dma_latency is closed).

    With 0 the idle CPUs poll instead of halting. On a virtual machine a halted vCPU costs a
    trip through the hypervisor to wake up; measured here on a realtime 1 kHz run: 98.5 % of
    the periods on time without the request, 99.5 % with it. The price is idle CPUs that spin.
    """

    PATH = '/dev/cpu_dma_latency'

    def __init__(self, us: int) -> None:
        self.fd: int | None = None
        self.error = ''
        try:
            self.fd = os.open(self.PATH, os.O_WRONLY)
            os.write(self.fd, int(us).to_bytes(4, sys.byteorder, signed=True))
        except OSError as exc:
            self.error = f'{self.PATH}: {exc.strerror}'
            self.close()

    def close(self) -> None:
        if self.fd is not None:
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = None


def set_background(niceness: int) -> None:
    """Lower the priority of every thread of this process to ``niceness`` (nice is per thread
    on Linux)."""
    for tid in process_threads():
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) < niceness:
                os.setpriority(os.PRIO_PROCESS, tid, niceness)
        except OSError:
            continue
