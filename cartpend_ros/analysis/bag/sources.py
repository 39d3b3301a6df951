"""Where each run-table column comes from in a recorder bag: topics, fields and labels.

Derived from the graph's declaration (:mod:`cartpend_ros.core.topology`): every table topic
carries ``sensor_msgs/JointState``; a column is one value of one of its fields, found by the
joint name or label in the message's ``name`` list. Which seats a run had is read from the
bag's channels (:meth:`~cartpend_ros.core.topology.Graph.from_recorded`): a run without an
attacker has no ``/attack/signal``, its ``effort_cmd`` is read from ``/effort`` and its attack
is 0 (interfaces.md).
"""

from __future__ import annotations

from cartpend_ros.core import topology
from cartpend_ros.core.topology import Graph

EXPERIMENT_TOPIC = topology.EXPERIMENT.name
"""The experiment (YAML, ``std_msgs/String``), first message of the bag."""
EXPERIMENT_TYPE = topology.EXPERIMENT.type

STATE_TOPIC = topology.JOINT_STATES.name
"""The plant state: the table has a row per step recorded here."""
STATUS = topology.PLANT_STATUS.name
"""The plant's status per step: latency, late and missing counts, done, error."""

TABLE_TOPICS: tuple[str, ...] = tuple(t.name for t in topology.TOPICS if t.columns)
"""Topics of the table, one message per step (``/clock`` carries nothing the table needs)."""
DECODED_TOPICS: tuple[str, ...] = (*TABLE_TOPICS, STATUS)
"""Topics whose JointStates the bag reader decodes."""

CART, PENDULUM = topology.JOINTS
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(topology.JOINTS)}
"""Index of a joint's value in a JointState that has no ``name`` list."""

STATUS_CELLS: dict[str, tuple[str, str]] = {
    label: ('position', label) for label in ('latency', 'late', 'done', 'error')}
"""What the bag reader takes from a ``/plant/status`` message: (field, label); latency in s
(NaN when /effort k missed its deadline), the running count of late commands, nonzero on the
plant's last status, nonzero when the plant failed."""


def column_sources(n_weights: int, graph: Graph | None = None
                   ) -> dict[str, tuple[str, str, str]]:
    """Run-table column -> (topic, JointState field, joint name or label) in ``graph``
    (default: every seat taken), for the columns some node of it publishes."""
    g = topology.FULL_GRAPH if graph is None else graph
    return {col: (t.name, c.field, c.name) for col, (t, c) in g.column_sources(n_weights).items()}


def expected_topics(graph: Graph) -> list[str]:
    """The table topics a run of ``graph`` records."""
    return [t for t in TABLE_TOPICS if graph.publishers(t)]
