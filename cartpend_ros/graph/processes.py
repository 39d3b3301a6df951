"""The node processes of a run: how each is started, watched and stopped.

Every node runs in its own process group (``start_new_session``), so a stop signal reaches it
and its children only. It is given the run's parameters as files, never as ``-p name:=value``
on the command line: rcl parses such a value as YAML, so a path with ``#``, a space, a newline,
``[`` or ``: `` in it would be cut, moved or refused. :func:`write_runtime_params` writes the
runtime parameters (bag path, experiment name, run id, ...) with every string double-quoted.
It also inherits the descriptor of the run's domain lease (``pass_fds``): the lease is held
until the last process of the run is gone.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from cartpend_ros.core import topology
from cartpend_ros.core.errors import InputError

STOPPED = ('T', 't')  # kernel process states: stopped (SIGSTOP), traced


def node_command(name: str) -> list[str]:
    """How to start executable ``name``: the venv's console script, else the ament index
    (``<prefix>/lib/cartpend_ros/<name>``, as ``ros2 run`` resolves it), else ``python -m``."""
    exe = Path(sys.executable).parent / name
    if exe.is_file() and os.access(exe, os.X_OK):
        return [str(exe)]
    try:
        from ament_index_python.packages import get_package_prefix

        exe = Path(get_package_prefix('cartpend_ros')) / 'lib' / 'cartpend_ros' / name
        if exe.is_file():
            return [str(exe)]
    except (ImportError, LookupError, ValueError, OSError):  # OSError: no AMENT_PREFIX_PATH
        pass
    return [sys.executable, '-m', f'cartpend_ros.nodes.{topology.node(name).module}']


def yaml_quoted(text: str) -> str:
    """``text`` as a YAML double-quoted scalar: always a string, whatever it contains."""
    out = ['"']
    for ch in text:
        o = ord(ch)
        if ch in '"\\':
            out.append('\\' + ch)
        elif 0x20 <= o < 0x7F or o == 0x85 or 0xA0 <= o <= 0xD7FF or 0xE000 <= o <= 0xFFFD \
                or o >= 0x10000:
            out.append(ch)
        elif 0xD800 <= o <= 0xDFFF:
            msg = f'{text!r} is not valid UTF-8 (an undecodable byte)'
            raise InputError(msg)
        elif o <= 0xFF:
            out.append(f'\\x{o:02x}')
        else:
            out.append(f'\\u{o:04x}')
    return ''.join(out) + '"'


def _yaml_value(v: object) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, int):
        return str(v)
    return yaml_quoted(str(v))


def write_runtime_params(path: Path, params: Mapping[str, Mapping[str, object]]) -> Path:
    """Write a ROS 2 parameters file: node name (or ``/**``) -> parameter -> bool, int or str.

    Its first line is :data:`~cartpend_ros.nodes.common.RUNTIME_HEADER`, which tells the nodes
    it is not an experiment file.
    """
    from cartpend_ros.nodes.common import RUNTIME_HEADER

    lines = [RUNTIME_HEADER]
    for node, values in params.items():
        lines += [f'{yaml_quoted(node)}:', '  ros__parameters:']
        lines += [f'    {yaml_quoted(k)}: {_yaml_value(v)}' for k, v in values.items()]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return path


@dataclass
class NodeProcess:
    """One node of the graph, in its own process group."""

    name: str
    popen: subprocess.Popen[bytes]
    log: Path
    killed: bool = False
    stopped_since: float | None = None  # monotonic time it was first seen stopped

    def alive(self) -> bool:
        return self.popen.poll() is None

    def signal_group(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.popen.pid, sig)

    def stop(self, timeout: float = 5.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL to this node's process group; its exit code.

        Each signal is followed by SIGCONT, so a stopped (SIGSTOP-ed, hung) node handles it.
        Bounded: at most ``timeout`` + 6 s.
        """
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0),
                          (signal.SIGKILL, 3.0)):
            if not self.alive():
                break
            if sig == signal.SIGKILL:
                self.killed = True
            self.signal_group(sig)
            self.signal_group(signal.SIGCONT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.popen.wait(wait)
        return self.popen.wait()

    def state(self) -> str:
        """The kernel's process state letter (``R``, ``S``, ``T`` stopped, ...), '' if gone."""
        try:
            stat = Path(f'/proc/{self.popen.pid}/stat').read_text()
        except OSError:
            return ''
        return stat.rsplit(')', 1)[-1].split()[0]

    def stopped_for(self, now: float) -> float:
        """Seconds this node has been seen stopped in a row (0 when it is not stopped)."""
        if self.state() not in STOPPED:
            self.stopped_since = None
            return 0.0
        if self.stopped_since is None:
            self.stopped_since = now
        return now - self.stopped_since

    def died_by_signal(self) -> bool:
        """Whether the node ended by a signal (SIGKILL, SIGSEGV, ...): it could not clean up."""
        code = self.popen.poll()
        return self.killed or (code is not None and code < 0)

    def tail(self, lines: int = 15) -> str:
        try:
            text = self.log.read_text(errors='replace').splitlines()
        except OSError:
            return ''
        return '\n'.join(text[-lines:])


def start_node(name: str, params_files: Path | Sequence[Path], logdir: Path,
               env: dict[str, str], extra: Sequence[str] = (), pass_fds: Sequence[int] = ()
               ) -> NodeProcess:
    """Start executable ``name`` with the run's parameters file(s), in a new process group;
    ``pass_fds``: descriptors it inherits (the domain lease)."""
    logdir.mkdir(parents=True, exist_ok=True)
    log = logdir / f'{name}.log'
    paths = [params_files] if isinstance(params_files, Path) else list(params_files)
    files = [a for p in paths for a in ('--params-file', str(p))]
    cmd = [*node_command(name), '--ros-args', *files, *extra]
    with open(log, 'wb') as f:
        popen = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=f,
                                 stderr=subprocess.STDOUT, start_new_session=True,
                                 pass_fds=tuple(pass_fds))
    return NodeProcess(name, popen, log)
