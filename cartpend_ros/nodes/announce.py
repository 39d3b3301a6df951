"""What each node runs, announced: the record is the run.

A node's readiness message on ``/graph/ready`` is its token (``name`` or ``name run_id``) on the
first line and, on the second, the experiment section it actually runs as JSON: the shared
values and its own, after its parameters files, its ``-p`` values and the runtime file
(:func:`~cartpend_ros.experiment.node_parameters`). The plant (before step 0) and the recorder
(before it opens the bag) compare every node's shared values with their own and stop on a
disagreement, naming the nodes and the values; the recorder writes into the bag's
``/experiment`` the experiment the nodes announced — each node's section as that node runs it,
``attack.type: none`` when no attacker is in the graph and ``attack_detector.enabled: false``
when no detector is — so that the bag, the run directory's ``config.yaml`` and ``cartpend sim
<run>/config.yaml`` describe what ran.

A node that finds a disagreement announces its own values once more, its token marked ``!``
(a refusal, not readiness), before it exits 2: so every node of the run learns of it and stops,
not only the first to find it.

A seat taken by a node that announces nothing (an outside node) keeps the recorder's own
reading of the parameters files for that section.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from cartpend_ros.core import topology
from cartpend_ros.core.params import Experiment
from cartpend_ros.core.topology import Graph

__all__ = ['REFUSAL', 'Announcement', 'announcement', 'disagreement_error', 'disagreements',
           'missing_nodes', 'parse_announcement', 'recorded_experiment', 'waiting_text']

Announcement = dict[str, object]  # a node's parameter (no node prefix) -> value
MAX_ANNOUNCEMENT = 1 << 20  # characters: a longer message is no announcement
REFUSAL = '!'  # the token's mark in the message of a node that refuses to start


def announcement(token: str, node: str, exp: Experiment, *, refusal: bool = False) -> str:
    """The readiness message of ``node``: its token, then the values it runs (JSON); with
    ``refusal``, the message of a node that refuses to start (it disagrees with another),
    which no one takes for readiness (its token starts with ``!``)."""
    from cartpend_ros.experiment import node_parameters

    mark = REFUSAL if refusal else ''
    return f'{mark}{token}\n{json.dumps(node_parameters(exp, node), sort_keys=True)}'


def parse_announcement(text: str) -> tuple[str, Announcement | None]:
    """(token, values) of a readiness message; values None if it carries none (an older or
    outside node) or if they are not a JSON object."""
    token, sep, payload = text.partition('\n')
    if not sep or len(payload) > MAX_ANNOUNCEMENT:
        return token, None
    try:
        values = json.loads(payload)
    except (ValueError, RecursionError):
        return token, None
    return token, values if isinstance(values, dict) else None


def _shared_names() -> list[str]:
    from cartpend_ros.experiment import SHARED, parameter_specs

    return [s.local for s in parameter_specs() if s.section == SHARED]


def _same(a: object, b: object) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return (type(a) is type(b) and a == b) or (
        isinstance(a, (int, float)) and isinstance(b, (int, float))
        and not isinstance(a, bool) and not isinstance(b, bool) and float(a) == float(b))


def _show(v: object) -> str:
    return json.dumps(v) if not isinstance(v, str) else repr(v)


def disagreements(node: str, exp: Experiment, announced: Mapping[str, Announcement]
                  ) -> list[str]:
    """The shared values on which a node of ``announced`` and ``node`` (running ``exp``)
    disagree: ``["duration: plant 2.0, ismc_controller 60.0"]``; empty when they all agree."""
    from cartpend_ros.experiment import node_parameters

    own = node_parameters(exp, node)
    out = []
    for name in _shared_names():
        values = {node: own[name]}
        for peer in sorted(announced):
            if name in announced[peer]:
                values[peer] = announced[peer][name]
        if any(not _same(v, own[name]) for v in values.values()):
            out.append(f'{name}: ' + ', '.join(f'{n} {_show(v)}' for n, v in values.items()))
    return out


def disagreement_error(node: str, exp: Experiment, announced: Mapping[str, Announcement]
                       ) -> str:
    """The one-line error for :func:`disagreements`, or '' when the nodes agree."""
    found = disagreements(node, exp, announced)
    if not found:
        return ''
    return ('the nodes were given different shared values, refusing to start: '
            + '; '.join(found) + ' (give every node the same parameters files and the same '
            'shared -p values)')


def recorded_experiment(exp: Experiment, announced: Mapping[str, Announcement],
                        graph: Graph) -> Experiment:
    """The experiment that ran: ``exp`` (the recorder's reading) with each announcing node's
    section as it announced it, no attack when the graph has no attacker, and the detector
    disabled when it has none."""
    from cartpend_ros.experiment import SHARED, experiment_from_dict, parameter_specs, to_flat

    flat = to_flat(exp)
    by_local = {(s.section, s.local): s.name for s in parameter_specs()}
    for node, values in announced.items():
        for local, value in values.items():
            name = by_local.get((node, local)) or by_local.get((SHARED, local))
            if name is not None:
                flat[name] = value
    if not graph.has(topology.ATTACKER.name):
        flat['fdi_attacker.attack.type'] = 'none'
        flat['fdi_attacker.sensor_attack.type'] = 'none'
    if not graph.has(topology.DETECTOR.name):
        flat['attack_detector.enabled'] = False
    return experiment_from_dict(flat, name=exp.name)


# -- waiting for peers: what is missing, and the likely fix ---------------------------------------
def missing_nodes(node: Any, graph: Graph,
                  checks: Sequence[tuple[str, Callable[[], int], int]]) -> list[str]:
    """The nodes ``graph`` expects on the topics whose readiness checks (``'/topic
    subscribers'``, count, needed) do not hold yet, and that the DDS graph does not show
    there (by node name, as rclpy ``node`` sees it)."""
    missing: list[str] = []
    for what, count, needed in checks:
        if count() >= needed:
            continue
        topic, _, kind = what.rpartition(' ')
        if kind == 'subscribers':
            expected = graph.subscribers(topic)
            infos = node.get_subscriptions_info_by_topic(topic)
        else:
            expected = graph.publishers(topic)
            infos = node.get_publishers_info_by_topic(topic)
        seen = {i.node_name for i in infos}  # the recorder's data endpoints: recorder_sink
        missing += [e for e in expected if e not in missing
                    and not any(n == e or n.startswith(f'{e}_') for n in seen)]
    return missing


def waiting_hint(missing: Sequence[str]) -> str:
    """What to do about the nodes that are not there yet."""
    fixes = []
    for name in missing:
        if name == topology.ATTACKER.name:
            fixes.append(f'start {name}, or run without it: -p graph.attacker:=false on every '
                         'node and -r effort_cmd:=effort on the controller')
        elif name == topology.DETECTOR.name:
            fixes.append(f'start {name}, or run without it: -p graph.detector:=false on every '
                         'node')
        elif name == topology.RECORDER.name:
            fixes.append(f'start {name}, or run without it: -p graph.recorder:=false on every '
                         'node')
        elif topology.node(name).executable is None:
            fixes.append(f'{name} is expected because this node was started with '
                         '-p graph.supervised:=true (cartpend run does that)')
        else:
            fixes.append(f'start {name}')
    return '; '.join(fixes)


def waiting_text(missing: Sequence[str], nodes: Sequence[str]) -> str:
    """The waiting message: the checks that do not hold (``missing``) and the nodes not seen,
    or, once the endpoints have matched, the peers whose readiness has not come."""
    if missing:
        text = ', '.join(missing)
        if nodes:
            text += f' — not seen: {", ".join(nodes)} ({waiting_hint(nodes)})'
        return text
    return (f'readiness ({topology.READY.name}) of {", ".join(nodes) or "a peer"}: still '
            f'starting, or not started ({waiting_hint(nodes)})')
