"""Domain leases: one ``ROS_DOMAIN_ID`` per run on this machine.

Each ID is an ``flock``-ed file ``<N>.lock`` in a lock directory shared by every user of the
machine (domain IDs are machine-wide). The lock belongs to the open file description, which the
run's node processes inherit: the ID stays leased while the supervisor *or any node of the run*
lives, and the kernel frees it when the last of them is gone (a crashed run never keeps it).

The directory is a fixed path that anyone may have created first, so nothing in it is trusted:
the directory itself must not be a symlink and, when others may write to it, must be sticky
(as /tmp: nobody replaces an entry another user made); a lock file is opened read-only without
following a symlink, and anything that is not a plain, singly-linked regular file (a symlink, a
directory, a FIFO, a device, a hard link to something else) is skipped, never written through.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import stat
from dataclasses import dataclass
from pathlib import Path

from cartpend_ros.core.errors import GraphError

LOCK_DIR = Path(os.environ.get('CARTPEND_LOCK_DIR', '/tmp/cartpend_ros-domains'))
FIRST_DOMAIN, LAST_DOMAIN = 1, 101  # Fast DDS refuses IDs above 232 (port range)
_OPEN_LOCK = os.O_RDONLY | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC


@dataclass
class DomainLease:
    """An exclusive ROS_DOMAIN_ID for one run: held while any holder of ``fd`` lives."""

    domain_id: int
    fd: int

    def close(self) -> None:
        """Close this process's descriptor. Children that inherited it keep the lock (no
        ``LOCK_UN``, which would release it for them too); the last close frees it."""
        if self.fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = -1


def _open_lock_dir(lock_dir: Path) -> int:
    """A descriptor of ``lock_dir`` (created sticky and world-writable if missing), checked."""
    lock_dir.parent.mkdir(parents=True, exist_ok=True)
    created = False
    try:
        os.mkdir(lock_dir, 0o700)
        created = True
    except FileExistsError:
        pass
    except OSError as exc:
        msg = f'cannot create the domain lock directory {lock_dir}: {exc.strerror}'
        raise GraphError(msg) from None
    try:
        dfd = os.open(lock_dir, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as exc:
        msg = (f'the domain lock directory {lock_dir} is not a directory one can trust '
               f'({exc.strerror}; a symlink?)')
        raise GraphError(msg) from None
    if created:  # through the descriptor: nothing can swap the path in between
        with contextlib.suppress(OSError):
            os.fchmod(dfd, 0o1777)
    st = os.fstat(dfd)
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and not st.st_mode & stat.S_ISVTX:
        os.close(dfd)
        msg = (f'the domain lock directory {lock_dir} is writable by others and not sticky '
               f'(mode {stat.filemode(st.st_mode)}): anyone could replace its lock files')
        raise GraphError(msg)
    return dfd


def _try_lock(dfd: int, domain_id: int) -> int | None:
    """The locked descriptor of ``<domain_id>.lock``, or None (held, or not a plain file)."""
    name = f'{domain_id}.lock'
    try:
        fd = os.open(name, _OPEN_LOCK, 0o644, dir_fd=dfd)
    except OSError:  # a symlink (ELOOP), a directory (EISDIR), another user's 0600 file
        return None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
            raise OSError
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    if st.st_uid == os.geteuid() and stat.S_IMODE(st.st_mode) != 0o644:
        with contextlib.suppress(OSError):
            os.fchmod(fd, 0o644)  # other users must be able to open it to test the lock
    return fd


def allocate_domain(lock_dir: Path = LOCK_DIR, first: int = FIRST_DOMAIN,
                    last: int = LAST_DOMAIN) -> DomainLease:
    """Lease the first ROS_DOMAIN_ID in [first, last] that no other run on this machine holds.

    Starts at a PID-dependent offset so concurrent starts rarely contend. Raises
    :class:`GraphError` when every ID is held or the lock directory cannot be trusted.
    """
    dfd = _open_lock_dir(lock_dir)
    try:
        ids = list(range(first, last + 1))
        off = os.getpid() % len(ids)
        for d in ids[off:] + ids[:off]:
            fd = _try_lock(dfd, d)
            if fd is not None:
                return DomainLease(d, fd)
    finally:
        os.close(dfd)
    msg = f'no free ROS_DOMAIN_ID in {first}..{last} (locks in {lock_dir})'
    raise GraphError(msg)
