"""Scheduling of a node's threads in realtime mode: SCHED_FIFO, niceness, CPU wake-up latency."""

from __future__ import annotations

import contextlib
import os
import sys

__all__ = ['CpuLatencyRequest', 'process_threads', 'set_background', 'set_realtime_priority']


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
