"""Where each run-table column comes from in a recorder bag: topics, fields and labels.

The one place in :mod:`cartpend_ros.analysis.bag` that names the graph's topics. Every table
topic carries ``sensor_msgs/JointState``; a column is one value of one of its fields, found by
the joint name or label in the message's ``name`` list.
"""

from __future__ import annotations

from collections.abc import Collection

EXPERIMENT_TOPIC = '/experiment'
"""The experiment (YAML, ``std_msgs/String``), first message of the bag."""
EXPERIMENT_TYPE = 'std_msgs/msg/String'

STATE_TOPIC = '/joint_states'
"""The plant state: the table has a row per step recorded here."""
STATUS = '/plant/status'
"""The plant's status per step: latency, late and missing counts, done, error."""

TABLE_TOPICS: tuple[str, ...] = (STATE_TOPIC, '/reference', '/effort_cmd', '/effort',
                                 '/attack/signal', '/ismc/state')
"""Topics of the table, one message per step (``/clock`` carries nothing the table needs)."""
DECODED_TOPICS: tuple[str, ...] = (*TABLE_TOPICS, STATUS)
"""Topics whose JointStates the bag reader decodes."""

ATTACKER_TOPICS: tuple[str, ...] = ('/effort_cmd', '/attack/signal')
"""The attacker's channels; a bag without ``/effort_cmd`` is a run without an attacker."""

CART, PENDULUM = 'cart_slider', 'pendulum_joint'
JOINT_INDEX: dict[str, int] = {CART: 0, PENDULUM: 1}
"""Index of a joint's value in a JointState that has no ``name`` list."""

SOURCES: dict[str, tuple[str, str, str]] = {
    'x': (STATE_TOPIC, 'position', CART),
    'theta': (STATE_TOPIC, 'position', PENDULUM),
    'x_dot': (STATE_TOPIC, 'velocity', CART),
    'theta_dot': (STATE_TOPIC, 'velocity', PENDULUM),
    'x_ref': ('/reference', 'position', CART),
    'theta_ref': ('/reference', 'position', PENDULUM),
    'x_dot_ref': ('/reference', 'velocity', CART),
    'theta_dot_ref': ('/reference', 'velocity', PENDULUM),
    'reference_input': ('/reference', 'effort', CART),
    'effort_cmd': ('/effort_cmd', 'effort', CART),
    'effort': ('/effort', 'effort', CART),
    'attack': ('/attack/signal', 'position', 'sigma'),
    'attack_active': ('/attack/signal', 'position', 'active'),
    'sliding_surface': ('/ismc/state', 'position', 'S'),
    'delta_r_hat': ('/ismc/state', 'position', 'delta_r_hat'),
    'lambda_min_M': ('/ismc/state', 'position', 'lambda_min_M'),
    'tau_1': ('/ismc/state', 'position', 'tau_1'),
    'tau_2': ('/ismc/state', 'position', 'tau_2'),
    'tau_3': ('/ismc/state', 'position', 'tau_3'),
}
"""Run-table column -> (topic, JointState field, joint name or label), but the weights."""

STATUS_CELLS: dict[str, tuple[str, str]] = {
    'latency': ('position', 'latency'),  # s, NaN when /effort k missed its deadline
    'late': ('position', 'late'),  # running count of late commands
    'done': ('position', 'done'),  # nonzero on the plant's last status
    'error': ('position', 'error'),  # nonzero when the plant failed
}
"""What the bag reader takes from a ``/plant/status`` message: (field, label)."""


def column_sources(n_weights: int) -> dict[str, tuple[str, str, str]]:
    """:data:`SOURCES` with the weight columns ``w_hat_1 ... w_hat_n`` (``/ismc/state``)."""
    sources = dict(SOURCES)
    for i in range(1, n_weights + 1):
        sources[f'w_hat_{i}'] = ('/ismc/state', 'position', f'w_hat_{i}')
    return sources


def has_attacker(topics: Collection[str]) -> bool:
    """Whether a bag with channels on ``topics`` recorded an attacker."""
    return '/effort_cmd' in topics


def expected_topics(attacker: bool) -> list[str]:
    """The table topics a run records, with or without an attacker."""
    return [t for t in TABLE_TOPICS if attacker or t not in ATTACKER_TOPICS]


WITHOUT_ATTACKER: dict[str, str | float] = {'effort_cmd': 'effort', 'attack': 0.0,
                                            'attack_active': 0.0}
"""interfaces.md: without an attacker, effort_cmd = effort and the attack is 0. Column ->
the column it copies, or its constant value."""
