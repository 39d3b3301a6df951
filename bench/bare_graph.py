"""The bare floor of the real lockstep graph: its processes, topics and subscriptions, no work.

    python bench/bare_graph.py [--steps N] [--no-detector] [--no-recorder] [--repeat R]

Starts one process per seat of the graph (plant, ismc_controller, fdi_attacker and, unless
left out, attack_detector and recorder), each with exactly the publishers and raw
subscriptions that ``cartpend_ros.core.topology`` gives that seat for the per-step topics
(``/joint_states`` ... ``/detector/alarm``; ``/plant/status`` every 1,000 steps), the same QoS,
the same executor (``EventsExecutor``), the messages encoded as the nodes encode them and sent
in the order the nodes send them, the detector and the recorder draining their subscriptions
with a timer (``take_message``) as the nodes do, and the plant's flow control on
``/recorder/progress``. Nothing is computed: the controller answers ``/joint_states`` k with
zeros, the attacker forwards, the plant does not integrate, the detector does not test, the
recorder does not write. What the graph costs beyond this floor is our code; what this floor
costs is rclpy and Fast DDS carrying the graph's messages on this machine.

Prints the steps per second from the plant's first publication to its last ``/effort``, as
the real plant's ``done: N steps in X s`` line measures them (``bench/bench_graph.py`` runs
both side by side). A role is run as ``python bench/bare_graph.py --role ROLE STEPS SEATS``.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from _bare import handshake  # noqa: E402

LAG_MAX = 1000  # steps the plant runs ahead of the recorder (plant.RECORDER_LAG_MAX)
STATUS_EVERY = 1000  # lockstep /plant/status period (plant.PROGRESS_EVERY)
DETECTOR_DRAIN_S = 0.005  # detector.DRAIN_PERIOD_S
RECORDER_DRAIN_S = 0.01  # recorder.DRAIN_PERIOD_S


def _step_topics(seats: set[str], lean: bool = False) -> list[Any]:
    """The per-step topics (and /plant/status) among ``seats``. ``lean``: the detector fed by
    /ismc/state alone (were y_k and tau_cmd,k in it) and its alarms inside /detector/residual
    (no /detector/alarm): 3 subscriptions and 1 topic fewer, the floor of that design."""
    import dataclasses

    from cartpend_ros.core import topology

    out = []
    for t in topology.TOPICS:
        if t.kind not in ('step', 'status') or t.hop is not None:  # no sensor attack
            continue
        if t.publishers[0] not in seats:
            continue
        if lean and t is topology.DETECTOR_ALARM:
            continue
        if lean and t is not topology.ISMC_STATE and 'attack_detector' in t.subscribers:
            t = dataclasses.replace(t, subscribers=tuple(s for s in t.subscribers
                                                         if s != 'attack_detector'))
        out.append(t)
    return out


def role_main(role: str, steps: int, seats: set[str], lean: bool = False) -> int:
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from std_msgs.msg import Int64MultiArray

    from cartpend_ros.core import topology
    from cartpend_ros.nodes.common import _qos_of, message_class
    from cartpend_ros.nodes.messages import clock_bytes, codec

    topics = _step_topics(seats, lean)
    n = _paper_weights()  # /ismc/state as wide as in the paper experiment
    rclpy.init()
    node = Node(f'bare_{role}')
    ex = EventsExecutor()
    ex.add_node(node)
    dt_ns = 1_000_000
    pubs: dict[str, Any] = {}
    enc: dict[str, Any] = {}
    need: list[tuple[Any, int]] = []
    subs: list[Any] = []  # every subscription waits for its one publisher
    for t in topics:
        if t.publishers[0] != role:
            continue
        pubs[t.name] = pub = node.create_publisher(message_class(t.type), t.name, _qos_of(t))
        readers = [s for s in t.subscribers if s in seats]
        need.append((pub, len(readers)))
        if t.layout is not None:
            enc[t.name] = codec(t, n).encode
    mine = [t for t in topics if role in t.subscribers]
    state: dict[str, Any] = {'k': 0, 'done': False, 'recorded': 0, 'held': False, 't0': 0.0}

    def send(name: str, k: int) -> None:
        t_ns = k * dt_ns
        if name == topology.CLOCK_TOPIC.name:
            pubs[name].publish(clock_bytes(t_ns))
        elif name in (topology.JOINT_STATES.name, topology.REFERENCE.name,
                      topology.PLANT_STATE.name):
            pubs[name].publish(enc[name](t_ns, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)))
        elif name in (topology.EFFORT_CMD.name, topology.EFFORT.name):
            pubs[name].publish(enc[name](t_ns, (), (), (0.0,)))
        else:  # a labelled vector: ismc/state, attack/signal, detector, status
            pubs[name].publish(enc[name](t_ns, _zeros(name)))

    def _zeros(name: str) -> tuple[float, ...]:
        t = topology.topic(name)
        assert t.layout is not None
        return (0.0,) * t.layout.expand(n).position

    if role == 'plant':
        progress_q = _qos_of(topology.PROGRESS)

        def publish_step() -> None:
            k = state['k']
            send(topology.JOINT_STATES.name, k)
            send(topology.CLOCK_TOPIC.name, k)
            if k % STATUS_EVERY == 0:
                send(topology.PLANT_STATUS.name, k)

        def on_effort(data: bytes) -> None:
            k = state['k']
            send(topology.PLANT_STATE.name, k)
            state['k'] = k = k + 1
            if k >= steps:
                state['wall'] = time.perf_counter() - state['t0']
                state['done'] = True
                return
            if 'recorder' in seats and k - state['recorded'] > LAG_MAX:
                state['held'] = True
                return
            publish_step()

        def on_progress(msg: Any) -> None:
            state['recorded'] = int(msg.data[0])
            if state['held'] and state['k'] - state['recorded'] <= LAG_MAX:
                state['held'] = False
                publish_step()

        subs.append(node.create_subscription(message_class(topology.EFFORT.type),
                                             topology.EFFORT.name, on_effort,
                                             _qos_of(topology.EFFORT), raw=True))
        if 'recorder' in seats:
            node.create_subscription(Int64MultiArray, topology.PROGRESS.name, on_progress,
                                     progress_q)
    elif role == 'ismc_controller':
        def on_state(data: bytes) -> None:
            k = state['k']
            if k == 0:
                send(topology.REFERENCE.name, 0)
            send(topology.EFFORT_CMD.name, k)
            send(topology.ISMC_STATE.name, k)
            state['k'] = k = k + 1
            if k < steps:
                send(topology.REFERENCE.name, k)
            else:
                state['done'] = True

        subs.append(node.create_subscription(message_class(topology.JOINT_STATES.type),
                                             topology.JOINT_STATES.name, on_state,
                                             _qos_of(topology.JOINT_STATES), raw=True))
    elif role == 'fdi_attacker':
        def on_cmd(data: bytes) -> None:
            k = state['k']
            send(topology.EFFORT.name, k)
            send(topology.ATTACK_SIGNAL.name, k)
            state['k'] = k + 1
            if k + 1 >= steps:
                state['done'] = True

        for t in mine:
            cb = on_cmd if t.name == topology.EFFORT_CMD.name else _ignore
            subs.append(node.create_subscription(message_class(t.type), t.name, cb, _qos_of(t),
                                                 raw=True))
    else:  # attack_detector, recorder: drained by a timer from a node that is not spun
        sink = Node(f'bare_{role}_sink')
        subs += [sink.create_subscription(message_class(t.type), t.name, _ignore, _qos_of(t),
                                          raw=True) for t in mine]
        handles = [(sub.handle, message_class(t.type), t) for sub, t in zip(subs, mine,
                                                                           strict=True)]
        counts = {t.name: 0 for t in mine}
        per_step = [t.name for t in mine if t.kind == 'step']
        progress = None
        if role == 'recorder':
            progress = node.create_publisher(Int64MultiArray, topology.PROGRESS.name,
                                             _qos_of(topology.PROGRESS))
            need.append((progress, 1))
        pmsg = Int64MultiArray()
        pmsg.data = [0, 0]

        def drain() -> None:
            for handle, msg_type, t in handles:
                while handle.take_message(msg_type, True) is not None:
                    counts[t.name] += 1
            done = min(counts[name] for name in per_step)
            if role == 'attack_detector':
                while state['k'] < done:
                    for name in pubs:
                        send(name, state['k'])
                    state['k'] += 1
            elif progress is not None and done != pmsg.data[0]:
                pmsg.data[0] = done
                progress.publish(pmsg)
            if done >= steps:
                state['done'] = True

        period = DETECTOR_DRAIN_S if role == 'attack_detector' else RECORDER_DRAIN_S
        node.create_timer(period, drain)
    # readiness, as the graph's own handshake (_bare.handshake): the plant starts once every
    # other seat's endpoints have matched both ways
    error = handshake(node, ex, role, need, subs, seats - {'plant'} if role == 'plant' else set())
    if error:
        print(error, file=sys.stderr)
        return 1
    if role == 'plant':
        state['t0'] = time.perf_counter()
        publish_step()
    deadline = time.monotonic() + 600
    while not state['done'] and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.1)
    if role == 'plant':
        print(f'{steps / state["wall"]:.1f}' if state['done'] else 'nan')
    # linger: a publisher destroyed at once can drop what it has not delivered yet
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0 if state['done'] else 1


def _paper_weights() -> int:
    from cartpend_ros.core.params import n_features
    from cartpend_ros.experiment import load_experiment

    c = load_experiment(REPO / 'config' / 'paper.yaml').ismc_controller
    return int(n_features(c.psi, tuple(c.rbf_centers)))


def _ignore(_: Any) -> None:
    pass


def bare_graph(steps: int, *, detector: bool = True, recorder: bool = True, lean: bool = False
               ) -> float:
    """Steps per second of one bare run (its own domain, the graph's environment); ``lean``:
    see :func:`_step_topics`."""
    from cartpend_ros.graph import allocate_domain, graph_environment

    seats = ['plant', 'ismc_controller', 'fdi_attacker']
    seats += ['attack_detector'] if detector else []
    seats += ['recorder'] if recorder else []
    lease = allocate_domain()
    env = graph_environment(lease.domain_id)
    me = str(Path(__file__).resolve())
    arg = ','.join(seats) + (',lean' if lean else '')
    others: list[subprocess.Popen[bytes]] = []
    try:
        others = [subprocess.Popen([sys.executable, me, '--role', s, str(steps), arg], env=env,
                                   stdout=subprocess.DEVNULL) for s in seats[1:]]
        # a stalled floor ends in a TimeoutExpired, not a hung benchmark
        out = subprocess.run([sys.executable, me, '--role', 'plant', str(steps), arg], env=env,
                             capture_output=True, text=True, timeout=120 + steps / 50,
                             check=False)
    finally:
        deadline = time.monotonic() + 30  # the seats' linger; then none of them is left behind
        for p in others:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        lease.close()
    if out.returncode != 0:
        raise RuntimeError(f'bare graph failed: {out.stderr.strip()}')
    return float(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--steps', type=int, default=20000)
    ap.add_argument('--repeat', type=int, default=1)
    ap.add_argument('--no-detector', action='store_true')
    ap.add_argument('--no-recorder', action='store_true')
    ap.add_argument('--lean', action='store_true',
                    help='the detector on /ismc/state alone, no /detector/alarm')
    ap.add_argument('--role', nargs=3, metavar=('ROLE', 'STEPS', 'SEATS'), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role:
        role, steps, seats = args.role
        names = set(seats.split(','))
        return role_main(role, int(steps), names - {'lean'}, 'lean' in names)
    vals = [bare_graph(args.steps, detector=not args.no_detector,
                       recorder=not args.no_recorder, lean=args.lean)
            for _ in range(args.repeat)]
    print(f'bare graph: {statistics.median(vals):.0f} steps/s (median of {len(vals)}: '
          f'{", ".join(f"{v:.0f}" for v in vals)})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
