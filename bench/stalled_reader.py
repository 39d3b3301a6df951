#!/usr/bin/env python3
"""What a stalled reader does to a writer of the run's transports (docs/faults.md).

    python bench/stalled_reader.py [--seconds S] [--variant NAME ...]
    python bench/stalled_reader.py --resume S [--variant NAME ...]

A publisher sends a Float64MultiArray of 20 values at 1 kHz (reliable, keep-all, as the
graph's data topics) to one subscriber in another process; after 2 s the subscriber is stopped
(SIGSTOP), as a starved or stopped recorder is. Printed per second: the messages sent and the
longest publish call, until the publish fails (Fast DDS refuses it once the reader is 5,000
samples behind) or the time is up. Each variant writes the run's Fast DDS profile
(``cartpend_ros/graph/dds.py``) and changes one thing:

- ``profile``: the profile as it is (data over shared memory, Fast DDS's SHM sizes);
- ``udp``: with a ``defaultUnicastLocatorList`` of 127.0.0.1 alone (the data over UDP
  loopback: the profile until 2026-12-24);
- ``big_shm``: with a 16 MiB segment and a port of 65,536 messages;
- ``run_lease``: with the participant lease a run of ``config/paper.yaml`` gives its nodes
  (``graph/dds.py``: ``lease_ms``; the others have Fast DDS's 20 s).

With ``--resume S`` the reader is stopped for S s instead and then resumed: 400 messages
before, up to 4,000 at 400 Hz while it is stopped (below the 5,000 at which the publish fails),
400 after it resumed; printed: how many it received of those sent.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

_ROLE = '''
import sys, time
import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
rclpy.init()
node = rclpy.create_node('stalled_' + sys.argv[1])
qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
if sys.argv[1] == 'sub':  # counts what it receives, says so every 0.25 s
    got = [0]
    def on_msg(msg):
        got[0] += 1
    node.create_subscription(Float64MultiArray, '/stalled', on_msg, qos)
    node.create_timer(0.25, lambda: print('got', got[0], flush=True))
    print('up', flush=True)
    rclpy.spin(node)
pub = node.create_publisher(Float64MultiArray, '/stalled', qos)
while pub.get_subscription_count() < 1:
    rclpy.spin_once(node, timeout_sec=0.05)
print('matched', flush=True)
msg = Float64MultiArray(data=[0.0] * 20)
if sys.argv[1] == 'pub_at':  # for each count read: publish that many at argv[2] Hz, say the total
    sent = 0
    for line in sys.stdin:
        for _ in range(int(line)):
            pub.publish(msg)
            sent += 1
            time.sleep(1.0 / float(sys.argv[2]))
        print('sent', sent, flush=True)
    sys.exit(0)
t0 = nxt = time.monotonic()  # 'pub': 1 kHz for argv[2] s, each second its count and longest
sec, worst, n = 0, 0.0, 0
while time.monotonic() - t0 < float(sys.argv[2]):
    a = time.monotonic()
    try:
        pub.publish(msg)
    except Exception:
        print(f'failed after {n} messages, {time.monotonic() - t0:.1f} s', flush=True)
        break
    worst = max(worst, time.monotonic() - a)
    n += 1
    nxt += 0.001
    if nxt > time.monotonic():
        time.sleep(nxt - time.monotonic())
    if int(time.monotonic() - t0) != sec:
        print(f'{sec} {n} {worst * 1e3:.2f}', flush=True)
        sec, worst = int(time.monotonic() - t0), 0.0
'''


def profile_text(variant: str) -> str:
    from cartpend_ros.graph.dds import PROFILE_XML

    if variant == 'udp':
        return PROFILE_XML.replace('<userTransports>', '<defaultUnicastLocatorList><locator>'
                                   '<udpv4><address>127.0.0.1</address></udpv4></locator>'
                                   '</defaultUnicastLocatorList><userTransports>')
    if variant == 'run_lease':
        from cartpend_ros.experiment import load_experiment
        from cartpend_ros.graph.dds import lease_ms, profile_xml
        from cartpend_ros.graph.run import plant_silence_limit

        exp = load_experiment(REPO / 'config' / 'paper.yaml')
        return profile_xml(lease_ms(plant_silence_limit(exp)))
    if variant == 'big_shm':
        return PROFILE_XML.replace('<type>SHM</type>', '<type>SHM</type><segment_size>16777216'
                                   '</segment_size><port_queue_capacity>65536'
                                   '</port_queue_capacity>')
    return PROFILE_XML


RESUME_HZ = 400.0


def resume(profile: str, stopped_s: float) -> tuple[int, int]:
    """A reader stopped for ``stopped_s`` s, then resumed, under the Fast DDS profile text
    ``profile``: (messages sent, messages it received)."""
    from cartpend_ros.graph import allocate_domain, graph_environment

    with tempfile.TemporaryDirectory() as tmpd:
        path = Path(tmpd) / 'profile.xml'
        path.write_text(profile)
        lease = allocate_domain()
        env = graph_environment(lease.domain_id, profile=path)
        procs: list[subprocess.Popen[str]] = []
        try:
            sub = subprocess.Popen([sys.executable, '-c', _ROLE, 'sub'], env=env, text=True,
                                   stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
            procs.append(sub)
            assert sub.stdout is not None and sub.stdout.readline().strip() == 'up'
            pub = subprocess.Popen([sys.executable, '-c', _ROLE, 'pub_at', str(RESUME_HZ)],
                                   env=env, text=True, stdin=subprocess.PIPE,
                                   stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
            procs.append(pub)
            assert pub.stdin is not None and pub.stdout is not None
            assert pub.stdout.readline().strip() == 'matched'

            def send(count: int) -> int:
                assert pub.stdin is not None and pub.stdout is not None
                pub.stdin.write(f'{count}\n')
                pub.stdin.flush()
                return int(pub.stdout.readline().split()[1])

            send(400)
            os.kill(sub.pid, signal.SIGSTOP)
            resume_at = time.monotonic() + stopped_s
            send(int(min(stopped_s * RESUME_HZ, 4000)))
            time.sleep(max(0.0, resume_at - time.monotonic()))
            os.kill(sub.pid, signal.SIGCONT)
            sent = send(400)
            time.sleep(5.0)  # the resends
            sub.send_signal(signal.SIGINT)
            out = sub.communicate(timeout=30.0)[0]
            got = [int(line.split()[1]) for line in out.splitlines() if line.startswith('got')]
            return sent, max(got, default=0)
        finally:
            for p in procs:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p.pid, signal.SIGCONT)
                    p.kill()
                p.wait()
            lease.close()


def run(variant: str, seconds: float) -> None:
    from cartpend_ros.graph import allocate_domain, graph_environment

    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        profile = tmp / 'profile.xml'
        profile.write_text(profile_text(variant))
        lease = allocate_domain()
        env = graph_environment(lease.domain_id, profile=profile)
        sub = subprocess.Popen([sys.executable, '-c', _ROLE, 'sub'], env=env, text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        pub = None
        try:
            assert sub.stdout is not None and sub.stdout.readline().strip() == 'up'
            pub = subprocess.Popen([sys.executable, '-c', _ROLE, 'pub', str(seconds)], env=env,
                                   text=True, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
            assert pub.stdout is not None and pub.stdout.readline().strip() == 'matched'
            stop_at = time.monotonic() + 2.0
            stopped = False
            rows = []
            for line in pub.stdout:
                if not stopped and time.monotonic() >= stop_at:
                    os.kill(sub.pid, signal.SIGSTOP)
                    stopped = True
                    rows.append('   (reader stopped)')
                f = line.split()
                if f[0] == 'failed':
                    rows.append('   ' + line.strip())
                    break
                rows.append(f'   s {int(f[0]):2d}: {int(f[1]):6d} sent, longest publish '
                            f'{float(f[2]):.2f} ms')
            print(f'{variant}:\n' + '\n'.join(rows), flush=True)
        finally:
            for p in (pub, sub):
                if p is not None:
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(p.pid, signal.SIGCONT)
                        p.kill()
                    p.communicate()
            lease.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=12.0)
    ap.add_argument('--resume', type=float, metavar='S',
                    help='stop the reader for S s, resume it, count what it received')
    ap.add_argument('--variant', action='append',
                    choices=('profile', 'udp', 'big_shm', 'run_lease'))
    args = ap.parse_args()
    if args.resume is not None:
        for v in args.variant or ['profile', 'udp', 'run_lease']:
            sent, got = resume(profile_text(v), args.resume)
            print(f'{v}: reader stopped {args.resume:g} s, then resumed: received {got} of '
                  f'{sent}', flush=True)
        return 0
    for v in args.variant or ['profile', 'udp', 'big_shm']:
        run(v, args.seconds)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
