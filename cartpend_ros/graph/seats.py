"""Seats for outside nodes: what ``cartpend run --external NODE`` tells the user and watches.

An outside node speaks no handshake: it is seen from the DDS graph only, by its endpoints on
the topics of its seat's contract (:attr:`~cartpend_ros.core.topology.Node.contract`). The
seat counts as taken once every topic it must subscribe to has one subscription more, and every
topic it must publish one publisher more, than the nodes of ours that have one there (counts,
not names: an outside node may well be called ``ismc_controller``).
"""

from __future__ import annotations

import json
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cartpend_ros.core import topology
from cartpend_ros.core.topology import Graph

RUN_INFO = 'run.json'  # in the run directory: its domain, identity and outside seats
ENV_SCRIPT = 'ros_env.sh'  # in the run directory: `source` it to join the run's domain
# the endpoints of our own processes that are not named after their seat
_OUR_NODE_NAMES = frozenset({*(n.name for n in topology.NODES), 'recorder_sink',
                             f'{topology.DETECTOR.name}_sink'})


_UNKNOWN = '_NODE_NAME_UNKNOWN_'
"""The node name rmw reports for an endpoint whose participant's node names have not yet
been discovered."""


@dataclass
class Seat:
    """One seat taken from outside: its contract in this graph and what the DDS graph shows."""

    name: str
    subscribes: list[str]
    publishes: list[str]
    ours_sub: dict[str, int]  # topic -> subscriptions of our nodes on it
    ours_pub: dict[str, int]  # topic -> publishers of our nodes on it
    taken: bool = False
    seen_as: list[str] = field(default_factory=list)  # names of the outside nodes seen

    @classmethod
    def of(cls, graph: Graph, name: str) -> Seat:
        subs, pubs = graph.contract(name)

        def ours(nodes: Sequence[str]) -> int:
            return sum(1 for n in nodes if graph.ours(n))

        return cls(name, subs, pubs, {t: ours(graph.subscribers(t)) for t in subs},
                   {t: ours(graph.publishers(t)) for t in pubs})

    def check(self, node: Any) -> bool:
        """Look at the DDS graph through rclpy ``node``; whether the seat is taken (now)."""
        taken = all(node.count_subscribers(t) > self.ours_sub[t] for t in self.subscribes) and \
            all(node.count_publishers(t) > self.ours_pub[t] for t in self.publishes)
        if taken and not self.taken:
            names: list[str] = []
            for t in self.subscribes:
                names += [i.node_name for i in node.get_subscriptions_info_by_topic(t)]
            for t in self.publishes:
                names += [i.node_name for i in node.get_publishers_info_by_topic(t)]
            outside = sorted({n for n in names if n not in _OUR_NODE_NAMES})
            named = [n for n in outside if n != _UNKNOWN]
            # rmw's placeholder: the endpoint was discovered before its node's name was
            self.seen_as = named or (['unnamed yet'] if outside else [self.name])
        self.taken = taken
        return taken

    def describe(self) -> str:
        """The contract, in one line."""
        parts = []
        if self.subscribes:
            parts.append('subscribe ' + ', '.join(self.subscribes))
        if self.publishes:
            parts.append('publish ' + ', '.join(self.publishes))
        return ' and '.join(parts)


def seats(graph: Graph) -> list[Seat]:
    """The seats of ``graph`` taken by outside nodes, in start order."""
    return [Seat.of(graph, n.name) for n in topology.NODES if n.name in graph.external]


def write_run_info(rundir: Path, domain_id: int, run_id: int, external: Sequence[str],
                   variables: Mapping[str, str]) -> Path:
    """``run.json`` (domain, run identity, outside seats, the DDS environment) and
    ``ros_env.sh`` (the same environment as ``export`` lines) in ``rundir``."""
    info = {'domain_id': domain_id, 'run_id': run_id, 'external': list(external),
            'environment': dict(variables)}
    path = rundir / RUN_INFO
    path.write_text(json.dumps(info, indent=2) + '\n', encoding='utf-8')
    (rundir / ENV_SCRIPT).write_text(
        '# cartpend run: the environment of this run\'s ROS domain (source it)\n'
        + ''.join(f'export {k}={shlex.quote(v)}\n' for k, v in variables.items()),
        encoding='utf-8')
    return path


def read_run_info(rundir: Path) -> dict[str, Any]:
    """What :func:`write_run_info` wrote."""
    data: dict[str, Any] = json.loads((rundir / RUN_INFO).read_text(encoding='utf-8'))
    return data


def instructions(rundir: Path, config: Path, domain_id: int, variables: Mapping[str, str],
                 waiting: Sequence[Seat], lockstep: bool) -> str:
    """What ``cartpend run`` prints before it waits for the outside seats."""
    lines = [f'ROS domain: ROS_DOMAIN_ID={domain_id} (in {rundir / RUN_INFO})']
    if not waiting:
        return lines[0]
    stamp = ('stamp what it publishes with the stamp of the sample it answers (lockstep)'
             if lockstep else 'any stamp (realtime)')
    lines.append('waiting for outside nodes; in their shell (or: source '
                 f'{shlex.quote(str(rundir / ENV_SCRIPT))}):')
    lines += [f'  export {k}={shlex.quote(v)}' for k, v in variables.items()]
    for s in waiting:
        lines.append(f'  seat {s.name}: {s.describe()} (sensor_msgs/JointState, reliable); '
                     f'{stamp}')
    lines.append(f'  the experiment they run: {shlex.quote(str(config))}')
    return '\n'.join(lines)
