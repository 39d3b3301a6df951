"""The bare rclpy floor for the lockstep graph: a 3-hop JointState ping-pong, no computation.

Roles, each its own process (``python bench/bare_pipeline.py ROLE EXECUTOR TOPICS STEPS``):

- ``master``: publishes ``/bare/joint_states`` k (and ``/bare/clock`` k in the ``graph`` topic
  set), waits for ``/bare/effort`` k, then publishes k+1; prints the steps per second;
- ``hop1``: answers ``/bare/joint_states`` with ``/bare/effort_cmd`` (plus ``/bare/reference``
  and ``/bare/ismc_state`` in the ``graph`` set);
- ``hop2``: answers ``/bare/effort_cmd`` with ``/bare/effort`` (plus ``/bare/attack_signal``);
- ``sink``: a raw subscriber of every topic (the recorder without writing).

TOPICS is ``minimal`` (4 topics: joint_states, effort_cmd, effort, clock) or ``graph`` (the real
graph's 7 per-step topics). EXECUTOR is ``events`` or ``single``.
"""

from __future__ import annotations

import sys
import time

import rclpy
from _bare import handshake
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_ALL)


def js(names: list[str]) -> JointState:
    m = JointState()
    m.name = names
    return m


def fill(m: JointState, k: int, pos: list[float], vel: list[float], eff: list[float]) -> None:
    m.header.stamp.sec = k // 1000
    m.header.stamp.nanosec = (k % 1000) * 1_000_000
    m.position = pos
    m.velocity = vel
    m.effort = eff


def k_of(m: JointState) -> int:
    return m.header.stamp.sec * 1000 + m.header.stamp.nanosec // 1_000_000


def main() -> int:
    role, executor_kind, topics, steps_s = sys.argv[1:5]
    steps = int(steps_s)
    graph = topics == 'graph'
    rclpy.init()
    node = Node(f'bare_{role}')
    if executor_kind == 'events':
        from rclpy.experimental import EventsExecutor

        ex = EventsExecutor()
    else:
        from rclpy.executors import SingleThreadedExecutor

        ex = SingleThreadedExecutor()
    ex.add_node(node)
    need: list[tuple[object, int]] = []
    subs: list[object] = []  # every subscription waits for its one publisher

    def sub(*args: object, **kwargs: object) -> None:
        subs.append(node.create_subscription(*args, **kwargs))  # type: ignore[arg-type]
    state = {'k': 0, 't0': 0.0, 'done': False}
    n_sub = 1  # the sink

    if role == 'master':
        pub = node.create_publisher(JointState, '/bare/joint_states', QOS)
        clk = node.create_publisher(Clock, '/bare/clock', QOS)
        msg = js(['cart_slider', 'pendulum_joint'])
        cmsg = Clock()

        def publish() -> None:
            k = state['k']
            fill(msg, k, [0.1 * k, 0.2], [0.3, 0.4], [0.5, 0.0])
            pub.publish(msg)
            cmsg.clock.sec = k // 1000
            cmsg.clock.nanosec = (k % 1000) * 1_000_000
            clk.publish(cmsg)

        def on_effort(m: JointState) -> None:
            if k_of(m) != state['k']:
                return
            state['k'] += 1
            if state['k'] >= steps:
                state['done'] = True
                return
            publish()

        sub(JointState, '/bare/effort', on_effort, QOS)
        need += [(pub, 1 + int(graph) + n_sub), (clk, n_sub)]
    elif role == 'hop1':
        cmd = node.create_publisher(JointState, '/bare/effort_cmd', QOS)
        ref = node.create_publisher(JointState, '/bare/reference', QOS) if graph else None
        st = node.create_publisher(JointState, '/bare/ismc_state', QOS) if graph else None
        cm, rm, sm = js(['cart_slider']), js(['cart_slider', 'pendulum_joint']), js(list('SABCD'))

        def on_state(m: JointState) -> None:
            k = k_of(m)
            if ref is not None:
                fill(rm, k, [1.0, 2.0], [3.0, 4.0], [5.0, 0.0])
                ref.publish(rm)
            fill(cm, k, [], [], [1.0])
            cmd.publish(cm)
            if st is not None:
                fill(sm, k, [1.0] * 10, [], [])
                st.publish(sm)
            if k == steps - 1:
                state['done'] = True

        sub(JointState, '/bare/joint_states', on_state, QOS)
        need += [(cmd, 1 + n_sub)]
        if graph:
            need += [(ref, 1 + n_sub), (st, n_sub)]
    elif role == 'hop2':
        eff = node.create_publisher(JointState, '/bare/effort', QOS)
        sig = node.create_publisher(JointState, '/bare/attack_signal', QOS) if graph else None
        em, gm = js(['cart_slider']), js(['sigma', 'active'])
        if graph:
            sub(JointState, '/bare/joint_states', lambda m: None, QOS)
            sub(JointState, '/bare/reference', lambda m: None, QOS)

        def on_cmd(m: JointState) -> None:
            k = k_of(m)
            fill(em, k, [], [], [m.effort[0] + 0.1])
            eff.publish(em)
            if sig is not None:
                fill(gm, k, [0.1, 1.0], [], [])
                sig.publish(gm)
            if k == steps - 1:
                state['done'] = True

        sub(JointState, '/bare/effort_cmd', on_cmd, QOS)
        need += [(eff, 1 + n_sub)]
        if graph:
            need += [(sig, n_sub)]
    else:  # sink
        names = ['joint_states', 'effort_cmd', 'effort']
        if graph:
            names += ['reference', 'ismc_state', 'attack_signal']
        counts = {n: 0 for n in [*names, 'clock']}

        def counter(name: str):  # type: ignore[no-untyped-def]
            def cb(data: bytes) -> None:
                counts[name] += 1
                if all(c >= steps for c in counts.values()):
                    state['done'] = True
            return cb

        for n in names:
            sub(JointState, f'/bare/{n}', counter(n), QOS, raw=True)
        sub(Clock, '/bare/clock', counter('clock'), QOS, raw=True)

    peers = {'hop1', 'hop2', 'sink'} if role == 'master' else set()
    error = handshake(node, ex, role, need, subs, peers)
    if error:
        print(error, file=sys.stderr)
        return 1
    if role == 'master':
        state['t0'] = time.perf_counter()
        publish()
    deadline = time.monotonic() + 600
    while not state['done'] and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.1)
    if role == 'master':
        dt = time.perf_counter() - state['t0']
        print(f'{steps / dt:.1f}')
    else:
        # linger: a publisher destroyed at once can drop what it has not delivered yet
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0 if state['done'] else 1


if __name__ == '__main__':
    raise SystemExit(main())
