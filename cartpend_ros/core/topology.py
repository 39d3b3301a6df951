"""The graph's shape, declared once: its nodes, its topics and what every seat requires.

Everything that depends on the shape of the graph derives from this module instead of repeating
it: each node's publishers, subscriptions and readiness counts (for whichever nodes are present),
the recorder's topic list, the bag reader's column sources, the supervisor's status decoding,
the remappings that leave a node out, and the README's topic table (core/topic_docs.py). It
imports nothing of ROS, so the analysis side reads it without rclpy.

Topics (``kind``):

- ``step``: exactly one message per control step k, stamped t_k = k dt_ns; recorded.
- ``status``: the plant's ``/plant/status`` (progress, ``done``, realtime counters); recorded.
- ``control``: the handshake and the flow control between the nodes; not recorded.
- ``bag``: written into the bag by the recorder itself, never published.

A *labelled vector* is a ``sensor_msgs/JointState`` whose ``name`` holds labels and ``position``
the values; the label ``w_hat_*`` stands for ``w_hat_1 ... w_hat_n`` (n weights).

Leaving a node out: a node with a ``bypass`` (the attacker) can be absent; its upstream
publisher is then remapped from the bypass's first topic to its second (``effort_cmd:=effort``),
its other subscribers listen there (the attack detector), and the run-table columns of the
first topic are read from the second. The attack detector and the recorder, which only
observe, can be absent too (the detector's columns are then NaN).

The sensor hop: a topic with a ``hop`` (``/joint_states_attacked``) exists only in a graph with
``sensing`` (``fdi_attacker.sensor_attack`` set, an attacker present): its publisher (the
attacker) republishes the topic it stands on (``/joint_states``) as the controller is to
receive it, and the subscribers it takes over (the controller, the attack detector) have their
subscription remapped onto it (``joint_states:=joint_states_attacked``). Without the hop it
does not exist, and its run-table columns are read from the topic it stands on.

Seats for outside nodes: a node with a ``contract`` (the controller, the attacker) can be
*external*, its seat taken by a process that is not ours and speaks no handshake. Its presence is
seen from the DDS graph only: it counts as a subscriber or publisher of the topics of its
contract, and of nothing else. Its other publications are either published by a ``standin`` of
ours (``/reference``: the plant) or optional (``/ismc/state``, ``/attack/signal``: recorded if
they come, their columns NaN otherwise).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import cached_property

from cartpend_ros.core.columns import weight_columns

CART_JOINT = 'cart_slider'  # prismatic: the cart, x in m
PENDULUM_JOINT = 'pendulum_joint'  # revolute: the pendulum, theta in rad
JOINTS = (CART_JOINT, PENDULUM_JOINT)
W_HAT = 'w_hat_*'  # placeholder label: w_hat_1 ... w_hat_n

JOINT_STATE = 'sensor_msgs/msg/JointState'
CLOCK = 'rosgraph_msgs/msg/Clock'
STRING = 'std_msgs/msg/String'
INT64_ARRAY = 'std_msgs/msg/Int64MultiArray'

FIELDS = ('position', 'velocity', 'effort')

COMMAND_INTERFACES: dict[str, str] = {
    'joint_state': JOINT_STATE,  # the graph's own: effort[0], stamped, joined by stamp
    'float64_multi_array': 'std_msgs/msg/Float64MultiArray',  # ros2_control's commands
    'float64': 'std_msgs/msg/Float64',
}
"""The command message types the attacker can intercept on ``/effort_cmd`` and forward on
``/effort`` (``fdi_attacker.interface``); the last two carry no stamp."""


@dataclass(frozen=True)
class Qos:
    """A QoS profile, as data (the nodes turn it into rclpy's ``QoSProfile``)."""

    history: str  # 'keep_all' | 'keep_last'
    depth: int = 0  # keep_last only
    durability: str = 'volatile'  # 'volatile' | 'transient_local'
    reliable: bool = True

    def describe(self) -> str:
        """E.g. ``reliable, keep-all`` or ``reliable, keep-last 16, transient-local``."""
        hist = 'keep-all' if self.history == 'keep_all' else f'keep-last {self.depth}'
        parts = ['reliable' if self.reliable else 'best-effort', hist]
        if self.durability == 'transient_local':
            parts.append('transient-local')
        return ', '.join(parts)


# Reliable and keep-all: a slow subscriber (the recorder) slows the loop instead of losing data.
DATA_QOS = Qos('keep_all')
# Late joiners still hear it (readiness, recorder progress).
LATCHED_QOS = Qos('keep_last', 16, 'transient_local')
# /plant/status: latched, and deep enough for a status every step at 1 kHz when a reader lags.
STATUS_QOS = Qos('keep_last', 5000, 'transient_local')


@dataclass(frozen=True)
class Layout:
    """A JointState of fixed names and array lengths (``labelled``: names label positions)."""

    names: tuple[str, ...]
    position: int
    velocity: int = 0
    effort: int = 0
    labelled: bool = False

    def expand(self, n_weights: int) -> Layout:
        """The layout with ``w_hat_*`` replaced by ``w_hat_1 ... w_hat_n``."""
        if W_HAT not in self.names:
            return self
        i = self.names.index(W_HAT)
        names = (*self.names[:i], *weight_columns(n_weights), *self.names[i + 1:])
        return Layout(names, len(names) if self.labelled else self.position, self.velocity,
                      self.effort, self.labelled)

    def index(self, label: str) -> int:
        """Position of ``label`` in ``names`` (a labelled vector's value index)."""
        return self.names.index(label)


@dataclass(frozen=True)
class Column:
    """A run-table column and where its value is in a message: ``field`` (position, velocity,
    effort) at the entry called ``name`` (a joint name or a label)."""

    column: str
    field: str
    name: str


@dataclass(frozen=True)
class Topic:
    """One topic of the graph.

    ``publishers`` and ``subscribers`` are node names as declared (before any bypass); the
    ``columns`` are the run-table columns it carries; ``absent`` is the value of those columns
    when no node publishes it (NaN unless the run table defines one, e.g. no attack = 0);
    ``standin``: the node of ours that publishes it when its publisher's seat is external (else
    a topic outside that seat's contract is optional: see :meth:`Graph.optional`).
    """

    name: str
    type: str
    qos: Qos | None
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]
    kind: str  # 'step' | 'status' | 'control' | 'bag'
    doc: str
    layout: Layout | None = None
    columns: tuple[Column, ...] = ()
    absent: float = math.nan
    standin: str | None = None
    hop: tuple[str, tuple[str, ...]] | None = None  # (topic it stands on, subscribers it takes)

    @property
    def recorded(self) -> bool:
        """Whether the recorder subscribes to it."""
        return self.kind in ('step', 'status')

    def columns_for(self, n_weights: int) -> tuple[Column, ...]:
        """``columns`` with ``w_hat_*`` expanded."""
        out: list[Column] = []
        for c in self.columns:
            if c.column == W_HAT:
                out += [Column(w, c.field, w) for w in weight_columns(n_weights)]
            else:
                out.append(c)
        return tuple(out)


@dataclass(frozen=True)
class Node:
    """A seat in the graph: a node name, its executable and its role.

    ``realtime``: 'critical' nodes (on the plant -> controller -> attacker -> plant path) run
    under SCHED_FIFO in realtime mode, 'background' ones at a lower priority. ``bypass``: the
    node may be left out, and then its input topic is remapped onto its output topic.
    ``contract``: the topics an outside node taking this seat must subscribe to or publish (the
    README's contract); empty: the seat cannot be taken from outside.
    """

    name: str
    label: str  # short name in docs and messages
    executable: str | None  # None: not a process of its own (the supervisor)
    module: str | None  # cartpend_ros.nodes.<module>, for ``python -m``
    realtime: str  # 'critical' | 'background' | 'none'
    doc: str
    optional: bool = False
    bypass: tuple[str, str] | None = None
    contract: tuple[str, ...] = ()


# -- the topics ------------------------------------------------------------------------------
GRAPH_NODES = ('recorder', 'attack_detector', 'fdi_attacker', 'ismc_controller',
                'plant')  # every process
_JS = Layout(JOINTS, 2, 2, 2)
_CMD = Layout((CART_JOINT,), 0, 0, 1)

JOINT_STATES = Topic(
    '/joint_states', JOINT_STATE, DATA_QOS, ('plant',),
    ('ismc_controller', 'fdi_attacker', 'attack_detector', 'recorder'), 'step',
    'the measured state y_k (plant.sensor_noise, sensor_resolution; the true x_k by default): '
    'position [x, θ], velocity [ẋ, θ̇], effort [force applied over the previous step, 0]',
    _JS, (Column('x_meas', 'position', CART_JOINT),
          Column('theta_meas', 'position', PENDULUM_JOINT),
          Column('x_dot_meas', 'velocity', CART_JOINT),
          Column('theta_dot_meas', 'velocity', PENDULUM_JOINT)))
JOINT_STATES_ATTACKED = Topic(
    '/joint_states_attacked', JOINT_STATE, DATA_QOS, ('fdi_attacker',),
    ('ismc_controller', 'attack_detector', 'recorder'), 'step',
    'only with fdi_attacker.sensor_attack: the state the controller receives, y_c,k (the '
    f'attacker\'s {JOINT_STATES.name} k; the joint_states of the controller and the detector '
    'remapped here), same fields',
    _JS, (Column('x_ctrl', 'position', CART_JOINT),
          Column('theta_ctrl', 'position', PENDULUM_JOINT),
          Column('x_dot_ctrl', 'velocity', CART_JOINT),
          Column('theta_dot_ctrl', 'velocity', PENDULUM_JOINT)),
    hop=(JOINT_STATES.name, ('ismc_controller', 'attack_detector')))
CLOCK_TOPIC = Topic('/clock', CLOCK, DATA_QOS, ('plant',), ('recorder',), 'step',
                    'simulation time t_k')
REFERENCE = Topic(
    '/reference', JOINT_STATE, DATA_QOS, ('ismc_controller',),
    ('fdi_attacker', 'attack_detector', 'recorder'), 'step',
    'position [x_d, θ_d], velocity [ẋ_d, θ̇_d], effort [T(t_k), 0]', _JS,
    (Column('x_ref', 'position', CART_JOINT), Column('theta_ref', 'position', PENDULUM_JOINT),
     Column('x_dot_ref', 'velocity', CART_JOINT),
     Column('theta_dot_ref', 'velocity', PENDULUM_JOINT),
     Column('reference_input', 'effort', CART_JOINT)), standin='plant')
EFFORT_CMD = Topic('/effort_cmd', JOINT_STATE, DATA_QOS, ('ismc_controller',),
                   ('fdi_attacker', 'attack_detector', 'recorder'), 'step',
                   'effort [τ_cmd,k], N', _CMD,
                   (Column('effort_cmd', 'effort', CART_JOINT),))
EFFORT = Topic('/effort', JOINT_STATE, DATA_QOS, ('fdi_attacker',), ('plant', 'recorder'),
               'step', 'effort [τ̃_k = τ_cmd,k + σ_k], N', _CMD,
               (Column('effort', 'effort', CART_JOINT),))
PLANT_STATE = Topic(
    '/plant/state', JOINT_STATE, DATA_QOS, ('plant',), ('recorder',), 'step',
    'the true state x_k: position [x, θ], velocity [ẋ, θ̇], effort [force the actuator applied '
    'over [t_k, t_k + dt] (N), 1 if its force limit clipped it]; after '
    f'{EFFORT.name} k', _JS,
    (Column('x', 'position', CART_JOINT), Column('theta', 'position', PENDULUM_JOINT),
     Column('x_dot', 'velocity', CART_JOINT), Column('theta_dot', 'velocity', PENDULUM_JOINT),
     Column('effort_applied', 'effort', CART_JOINT),
     Column('saturated', 'effort', PENDULUM_JOINT)))
ATTACK_SIGNAL = Topic(
    '/attack/signal', JOINT_STATE, DATA_QOS, ('fdi_attacker',), ('recorder',), 'step',
    'the attack σ_k (N) and whether its window is open', Layout(('sigma', 'active'), 2,
                                                                labelled=True),
    (Column('attack', 'position', 'sigma'), Column('attack_active', 'position', 'active')),
    absent=0.0)
ISMC_STATE = Topic(
    '/ismc/state', JOINT_STATE, DATA_QOS, ('ismc_controller',),
    ('attack_detector', 'recorder'), 'step',
    'S_k, Ŵ_k, δ̂_r, λ_min(M_k) and the three terms of u_k (25)',
    Layout(('S', W_HAT, 'delta_r_hat', 'lambda_min_M', 'tau_1', 'tau_2', 'tau_3'), 7,
           labelled=True),
    (Column('sliding_surface', 'position', 'S'), Column(W_HAT, 'position', W_HAT),
     Column('delta_r_hat', 'position', 'delta_r_hat'),
     Column('lambda_min_M', 'position', 'lambda_min_M'),
     Column('tau_1', 'position', 'tau_1'), Column('tau_2', 'position', 'tau_2'),
     Column('tau_3', 'position', 'tau_3')))
DETECTOR_RESIDUAL = Topic(
    '/detector/residual', JOINT_STATE, DATA_QOS, ('attack_detector',), ('recorder',), 'step',
    'from what the controller saw and sent: the residual r_k = y_k − (Φ y_(k−1) + Γ '
    'τ_cmd,(k−1)), z_k = r_kᵀ Σ⁻¹ r_k, the χ² window sum, the CUSUM g_k, σ̂_k = Ψ(e_k) Ŵ_k (N)',
    Layout(('r_x', 'r_theta', 'r_x_dot', 'r_theta_dot', 'z', 'chi2', 'cusum', 'sigma_hat'), 8,
           labelled=True),
    (Column('residual_x', 'position', 'r_x'), Column('residual_theta', 'position', 'r_theta'),
     Column('residual_x_dot', 'position', 'r_x_dot'),
     Column('residual_theta_dot', 'position', 'r_theta_dot'),
     Column('detector_z', 'position', 'z'), Column('detector_chi2', 'position', 'chi2'),
     Column('detector_cusum', 'position', 'cusum'),
     Column('sigma_hat', 'position', 'sigma_hat')))
DETECTOR_ALARM = Topic(
    '/detector/alarm', JOINT_STATE, DATA_QOS, ('attack_detector',), ('recorder',), 'step',
    'each test\'s alarm at step k: 1 (alarm) or 0', Layout(('chi2', 'cusum', 'sigma_hat'), 3,
                                                          labelled=True),
    (Column('alarm_chi2', 'position', 'chi2'), Column('alarm_cusum', 'position', 'cusum'),
     Column('alarm_sigma_hat', 'position', 'sigma_hat')))
PLANT_STATUS = Topic(
    '/plant/status', JOINT_STATE, STATUS_QOS, ('plant',), ('recorder', 'cartpend_supervisor'),
    'status', 'every 1000 steps in lockstep and at least every second while the plant '
    'advances, every step in realtime (latency in s); run: the run\'s identity',
    Layout(('step', 'n_steps', 'done', 'late', 'missing', 'safe_action', 'latency', 'error',
            'run'), 9, labelled=True))
EXPERIMENT = Topic('/experiment', STRING, None, ('recorder',), (), 'bag',
                   'the resolved experiment (YAML), the bag\'s first message')
READY = Topic('/graph/ready', STRING, LATCHED_QOS, GRAPH_NODES, GRAPH_NODES, 'control',
              'readiness handshake: a node\'s name once its endpoints have matched, and the '
              'values it runs (JSON)')
PROGRESS = Topic('/recorder/progress', INT64_ARRAY, LATCHED_QOS, ('recorder',), ('plant',),
                 'control', '[steps fully recorded, run] (lockstep flow control; run: the '
                 'run\'s identity)')

TOPICS: tuple[Topic, ...] = (JOINT_STATES, JOINT_STATES_ATTACKED, CLOCK_TOPIC, REFERENCE,
                             EFFORT_CMD, EFFORT, PLANT_STATE, ATTACK_SIGNAL, ISMC_STATE,
                             DETECTOR_RESIDUAL, DETECTOR_ALARM, PLANT_STATUS, EXPERIMENT, READY,
                             PROGRESS)
"""Every topic, in the order of the README's table and of a batch's ties in the bag."""
# -- the seats -------------------------------------------------------------------------------
PLANT = Node('plant', 'plant', 'plant', 'plant', 'critical',
             'cart-pendulum simulator (linear or nonlinear), time master')
CONTROLLER = Node('ismc_controller', 'controller', 'ismc_controller', 'controller', 'critical',
                  'reference model + adaptive integral sliding-mode controller + weight '
                  'estimator', contract=(JOINT_STATES.name, EFFORT_CMD.name))
ATTACKER = Node('fdi_attacker', 'attacker', 'fdi_attacker', 'attacker', 'critical',
                'man in the middle on the effort path', optional=True,
                bypass=(EFFORT_CMD.name, EFFORT.name),
                contract=(EFFORT_CMD.name, EFFORT.name, JOINT_STATES_ATTACKED.name))
DETECTOR = Node('attack_detector', 'detector', 'attack_detector', 'detector', 'background',
                'residual tests on what the controller sees and sends (χ², CUSUM, |σ̂|); '
                'observes only', optional=True)
RECORDER = Node('recorder', 'recorder', 'recorder', 'recorder', 'background',
                'records every topic of the graph to an MCAP rosbag2 bag', optional=True)
SUPERVISOR = Node('cartpend_supervisor', 'supervisor', None, None, 'none',
                  "`cartpend run`'s status listener", optional=True)

NODES: tuple[Node, ...] = (RECORDER, DETECTOR, ATTACKER, CONTROLLER, PLANT, SUPERVISOR)
"""Every seat, in start order (the time master last: it waits for the others)."""
PROCESS_NODES = tuple(n for n in NODES if n.executable is not None)
"""The seats that are processes of their own (the executables), in start order."""

TIME_MASTER = PLANT.name


_TOPICS_BY_NAME = {t.name: t for t in TOPICS}


def topic(name: str) -> Topic:
    """The declared topic called ``name``."""
    t = _find(name)
    if t is None:
        msg = f'no topic {name!r} in the graph'
        raise KeyError(msg)
    return t


def node(name: str) -> Node:
    """The declared seat called ``name``."""
    for n in NODES:
        if n.name == name:
            return n
    msg = f'no node {name!r} in the graph'
    raise KeyError(msg)


# -- a graph: the seats that are taken ---------------------------------------------------------
@dataclass(frozen=True)
class Graph:
    """The graph with some of the optional seats left empty and some taken by outside nodes
    (``external``, a subset of ``present``); every derived count and list."""

    present: frozenset[str] = field(default_factory=lambda: frozenset(n.name for n in NODES))
    external: frozenset[str] = frozenset()
    sensing: bool = False  # the sensor hop (see the module docstring)

    def __post_init__(self) -> None:
        for name in self.present:
            node(name)
        for n in NODES:
            if not n.optional and n.name not in self.present:
                msg = f'node {n.name} cannot be left out of the graph'
                raise ValueError(msg)
        for name in self.external:
            if not node(name).contract:
                msg = f'the seat of {name} cannot be taken by an outside node'
                raise ValueError(msg)
            if name not in self.present:
                msg = f'node {name} is left out: its seat cannot be external'
                raise ValueError(msg)
        for t in TOPICS:
            if self.sensing and t.hop is not None and not all(p in self.present
                                                              for p in t.publishers):
                msg = f'{t.name} needs {", ".join(t.publishers)} in the graph'
                raise ValueError(msg)

    @classmethod
    def of(cls, *, attacker: bool = True, recorder: bool = True,
           supervised: bool = True, external: Iterable[str] = (),
           detector: bool | None = None, sensing: bool = False) -> Graph:
        """The graph with or without the attacker, the recorder, the supervisor and the attack
        detector (default: with it unless a seat is external: an outside controller need not
        publish the state it reads); the seats named in ``external`` taken by outside nodes;
        with the sensor hop if ``sensing`` (and an attacker)."""
        external = frozenset(external)
        if detector is None:
            detector = not external
        left_out = {ATTACKER.name: attacker, RECORDER.name: recorder,
                    SUPERVISOR.name: supervised, DETECTOR.name: detector}
        return cls(frozenset(n.name for n in NODES if left_out.get(n.name, True)), external,
                   sensing and attacker)

    @classmethod
    def from_recorded(cls, topics: Iterable[str]) -> Graph:
        """The graph a bag recorded: a left-out node's own step topics are not in it."""
        got = set(topics)
        targets = {n.bypass[1] for n in NODES if n.bypass is not None}
        present = set()
        for n in NODES:
            own = [t.name for t in TOPICS if n.name in t.publishers and t.kind == 'step'
                   and t.name not in targets]
            if not n.optional or any(t in got for t in own):
                present.add(n.name)
        present.add(RECORDER.name)
        hops = any(t.hop is not None and t.name in got for t in TOPICS)
        return cls(frozenset(present), sensing=hops and ATTACKER.name in present)

    def has(self, name: str) -> bool:
        """Whether seat ``name`` is taken."""
        return name in self.present

    def ours(self, name: str) -> bool:
        """Whether seat ``name`` is taken by a node of ours (a process the graph starts)."""
        return name in self.present and name not in self.external

    def _in_seat(self, name: str, topic_name: str) -> bool:
        """Whether seat ``name`` has its endpoint on ``topic_name`` here: it is ours, or the
        topic is in the contract of the outside node that took it."""
        return self.ours(name) or (name in self.external and topic_name in node(name).contract)

    def exists(self, t: Topic) -> bool:
        """Whether topic ``t`` is in this graph (a hop only with ``sensing``)."""
        return t.hop is None or self.sensing

    def subscribes_to(self, name: str, t: Topic) -> str | None:
        """The topic node ``name``'s subscription declared on ``t`` reads in this graph
        (another with the sensor hop), or None if it has none there."""
        if name not in t.subscribers or not self.exists(t):
            return None
        if self.sensing:
            for h in TOPICS:
                if h.hop is not None and h.hop[0] == t.name and name in h.hop[1]:
                    return h.name
        return t.name

    def _publishers_of(self, t: Topic) -> list[str]:
        if not self.exists(t):
            return []
        out = [p for p in t.publishers if self._in_seat(p, t.name)]
        if t.standin is not None and not out and any(p in self.external for p in t.publishers):
            out.append(t.standin)
        return out

    def optional(self, t: Topic) -> bool:
        """Whether ``t`` may or may not come: an outside node's publication outside its contract
        that no node of ours stands in for (recorded if it comes, its columns NaN if not)."""
        return (self.exists(t) and t.standin is None and not self._publishers_of(t)
                and any(p in self.external for p in t.publishers))

    def stands_in(self, name: str) -> tuple[Topic, ...]:
        """The topics node ``name`` publishes in place of an outside node."""
        return tuple(t for t in TOPICS if t.standin == name and name in self._publishers_of(t))

    def contract(self, name: str) -> tuple[list[str], list[str]]:
        """(subscribes, publishes): the topic names an outside node in seat ``name`` must
        subscribe to and publish in this graph (after the bypasses)."""
        n = node(name)
        subs = [to for t in TOPICS if t.name in n.contract
                for to in [self.subscribes_to(name, t)] if to is not None]
        pubs = [self.resolve(t.name) for t in TOPICS
                if t.name in n.contract and name in t.publishers and self.exists(t)]
        return subs, pubs

    @cached_property
    def remaps(self) -> Mapping[str, str]:
        """Topic name -> the name its publishers use instead (the bypasses of absent nodes)."""
        out: dict[str, str] = {}
        for n in NODES:
            if n.bypass is not None and n.name not in self.present:
                out[n.bypass[0]] = n.bypass[1]
        return out

    def resolve(self, name: str) -> str:
        """Where a publisher declared on ``name`` publishes in this graph."""
        return self.remaps.get(name, name)

    def subscribes_on(self, name: str) -> str:
        """Where a subscriber of declared topic ``name`` listens in this graph: the topic its
        publishers use (the attack detector hears the controller's command on ``/effort``
        when the attacker is left out; the recorder records it there once)."""
        return self.resolve(name)

    def remap_args(self, node_name: str) -> list[str]:
        """ROS arguments (``-r from:=to``) that node ``node_name`` needs in this graph: its
        publishers onto a bypass, its subscriptions onto the sensor hop."""
        out: list[str] = []
        for t in TOPICS:
            if node_name in t.publishers and t.name in self.remaps:
                out += ['-r', f'{t.name.lstrip("/")}:={self.remaps[t.name].lstrip("/")}']
            to = self.subscribes_to(node_name, t)
            if to is not None and to != t.name:
                out += ['-r', f'{t.name.lstrip("/")}:={to.lstrip("/")}']
        return out

    def publishers(self, name: str) -> list[str]:
        """Present nodes that publish on topic ``name`` (after the bypasses)."""
        return [p for t in TOPICS for p in self._publishers_of(t)
                if self.resolve(t.name) == name]

    def subscribers(self, name: str) -> list[str]:
        """Present nodes that subscribe to topic ``name`` (an outside one: by contract),
        including those of a declared topic remapped onto it (:meth:`subscribes_on`, the
        sensor hop: :meth:`subscribes_to`)."""
        out: list[str] = []
        for t in TOPICS:
            for s in t.subscribers:
                to = self.subscribes_to(s, t)
                if to == t.name:
                    to = self.subscribes_on(t.name)
                if to == name and s not in out and (self._in_seat(s, name)
                                                    or self._in_seat(s, t.name)):
                    out.append(s)
        return out

    def expected_subscribers(self, name: str) -> int:
        """Subscriptions a publisher on ``name`` must see before step 0 (0: no check)."""
        declared = [t for t in TOPICS if self.resolve(t.name) == name]
        if not any(t.kind in ('step', 'status') for t in declared):
            return 0
        return len(self.subscribers(name))

    def expected_publishers(self, name: str) -> int:
        """Publishers a subscription to ``name`` must see before step 0 (0: no check)."""
        t = _find(name)
        if t is None or t.kind != 'step':
            return 0
        return len(self.publishers(name))

    def recorded(self) -> tuple[Topic, ...]:
        """The topics the recorder subscribes to: recorded kinds with a publisher here, and the
        :meth:`optional` ones."""
        return tuple(t for t in TOPICS if t.recorded
                     and (self.publishers(t.name) or self.optional(t)))

    def per_step(self, realtime: bool = False) -> tuple[Topic, ...]:
        """The recorded topics with one message per step (what a complete bag holds); in
        ``realtime`` not those an outside node paces (:meth:`paced_outside`)."""
        paced = self.paced_outside() if realtime else frozenset()
        return tuple(t for t in self.recorded() if t.kind == 'step' and not self.optional(t)
                     and t.name not in paced)

    def paced_outside(self) -> frozenset[str]:
        """The step topics whose messages an outside node paces: what it publishes, and what a
        node of ours (not the time master) publishes on what it brings. In realtime they hold
        as many messages as it sent (lockstep: one per step, the plant waits for them)."""
        paced = {p for name in self.external for p in self.contract(name)[1]}
        grown = True
        while grown:
            grown = False
            for t in TOPICS:
                name = self.resolve(t.name)
                if t.kind != 'step' or name in paced:
                    continue
                if any(p != TIME_MASTER and p in self._publishers_of(t)
                       and any(p in u.subscribers and self.ours(p) for u in TOPICS
                               if u.name in paced) for p in t.publishers):
                    paced.add(name)
                    grown = True
        return frozenset(paced)

    def peers(self) -> frozenset[str]:
        """The nodes whose readiness the time master waits for (outside nodes send none)."""
        return frozenset(p for p in READY.publishers
                         if self.ours(p) and p != TIME_MASTER)

    def column_sources(self, n_weights: int) -> dict[str, tuple[Topic, Column]]:
        """Run-table column -> (the topic recorded in this graph that carries it, where).

        A column of a bypassed topic comes from the topic it was remapped onto; a column whose
        topic has no publisher here is missing (see :attr:`Topic.absent`); an
        :meth:`optional` topic is a source (NaN where it did not come).
        """
        out: dict[str, tuple[Topic, Column]] = {}
        for t in TOPICS:
            on = self.resolve(t.name) if self.exists(t) or t.hop is None else t.hop[0]
            for c in t.columns_for(n_weights):
                src = _find(on)
                if src is not None and (self.publishers(src.name) or self.optional(src)):
                    out[c.column] = (src, c)
        return out

    def absent_columns(self, n_weights: int) -> dict[str, float]:
        """Run-table column -> its value, for the columns no present node publishes."""
        have = self.column_sources(n_weights)
        return {c.column: t.absent for t in TOPICS for c in t.columns_for(n_weights)
                if c.column not in have}


def _find(name: str) -> Topic | None:
    return _TOPICS_BY_NAME.get(name)


FULL_GRAPH = Graph()
