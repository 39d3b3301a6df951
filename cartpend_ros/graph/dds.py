"""The DDS side of a run's environment: its own domain, reachable only from this machine.

Without DDS security (not compiled into this Fast DDS) the graph is confined by its transports.
Every participant of a run (the nodes and the supervisor's listener) loads the profile below as
its default: no built-in transports, a UDPv4 transport limited to the loopback interface, shared
memory, discovery by unicast to 127.0.0.1 only (no multicast locator), so no socket of the run is
bound to another address. ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is ``SYSTEM_DEFAULT`` under it:
rmw's ``LOCALHOST`` range adds Fast DDS's built-in transports back (measured with Fast DDS 2.14:
a socket on 0.0.0.0 and one on the external interface per participant).

The data goes over shared memory: a participant's default data locators are those of its two
transports (SHM, and UDP on 127.0.0.1 for a peer SHM cannot reach). A
``defaultUnicastLocatorList`` of UDP locators alone, as this profile had until 2026-12-24,
leaves the SHM transport without a data locator, and every message then went over UDP loopback
(measured: no ``fastrtps_port*`` file during a run).

Every writer announces what it holds (a heartbeat) every ``HEARTBEAT_MS`` instead of Fast
DDS's 3 s: a reader learns of a message the transport dropped (a full shared-memory port, a
starved or stopped recorder) and asks for it again within that time, not 3 s later; and a node
that waits at its end for its messages to be acknowledged (``nodes/delivery.py``) is answered
as soon.

A participant that announces nothing for its lease (Fast DDS: 20 s) is dropped by its peers:
its readers are unmatched, and what was published meanwhile never reaches them, also once it
resumes (``python bench/stalled_reader.py --resume 25``: a reader stopped 15 s gets all
4,800 messages, one stopped 25 s 756, under UDP 893). A run
gives its participants a lease longer than any silence its watchdogs wait out
(:func:`lease_ms`), so a stopped or starved node is either resumed whole or named by a
watchdog, never cut off by discovery first.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator, Mapping
from functools import cache
from pathlib import Path

PROFILE_NAME = 'fastdds_localhost.xml'
PROFILE_ENV = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
MAX_PARTICIPANTS = 32  # initial peers: participant IDs 0..31 on 127.0.0.1 (a run uses 5)
HEARTBEAT_MS = 100  # reliable writers' heartbeat period (Fast DDS default: 3 s)
LEASE_MS = 20_000  # a participant's lease, Fast DDS's default (a run's: lease_ms)
LEASE_MARGIN_S = 10.0  # a run's lease beyond the longest silence its watchdogs wait out


def duration_xml(ms: int) -> str:
    """A Fast DDS XML duration of ``ms`` milliseconds: whole seconds and the nanoseconds below
    one second (Fast DDS takes a nanosec of 10^9 or more for invalid, and then spins at full CPU
    in the first participant's creation instead of failing)."""
    if ms < 0:
        raise ValueError(f'a duration of {ms} ms')
    return f'<sec>{ms // 1000}</sec><nanosec>{(ms % 1000) * 1_000_000}</nanosec>'


def lease_ms(longest_silence_s: float) -> int:
    """A run's participant lease: :data:`LEASE_MARGIN_S` beyond ``longest_silence_s`` (the
    longest a participant may be silent before a watchdog of the run reports it), at least
    :data:`LEASE_MS`."""
    return max(LEASE_MS, math.ceil(1000.0 * (longest_silence_s + LEASE_MARGIN_S)))


def profile_xml(lease: int = LEASE_MS) -> str:
    """The profile, with a participant lease of ``lease`` ms."""
    return _PROFILE_XML.replace('{LEASE}', duration_xml(lease))


_PROFILE_XML = f'''<?xml version="1.0" encoding="UTF-8"?>
<!-- cartpend_ros: a run's participants reach each other on this machine only. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>cartpend_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
        <maxInitialPeersRange>{MAX_PARTICIPANTS}</maxInitialPeersRange>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>cartpend_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="cartpend_localhost" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration>{{LEASE}}</leaseDuration>
          </discovery_config>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <userTransports>
          <transport_id>cartpend_udp_loopback</transport_id>
          <transport_id>cartpend_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <data_writer profile_name="cartpend_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          {duration_xml(HEARTBEAT_MS)}
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
'''
PROFILE_XML = profile_xml()


def write_profile(directory: Path, lease: int = LEASE_MS) -> Path:
    """Write the profile (a participant lease of ``lease`` ms) into ``directory`` (a run's
    ``logs/``); its path."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / PROFILE_NAME
    path.write_text(profile_xml(lease))
    return path


@cache
def default_profile() -> Path:
    """The profile in a private temporary directory of this process (callers without a run
    directory); removed when the process exits."""
    import atexit
    import shutil
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix='cartpend_ros-dds-'))
    atexit.register(shutil.rmtree, tmp, True)
    return write_profile(tmp)


def dds_variables(domain_id: int, profile: Path) -> dict[str, str]:
    """The variables that put a participant into the run's domain, confined to this machine."""
    out = {'ROS_DOMAIN_ID': str(domain_id), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
           'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}
    out.update(dict.fromkeys(PROFILE_ENV, str(profile)))
    return out


def graph_environment(domain_id: int, base: Mapping[str, str] | None = None,
                      profile: Path | None = None) -> dict[str, str]:
    """The environment of every node of a run: its own domain, the localhost-only Fast DDS
    profile (``profile``, default :func:`default_profile`), unbuffered logs."""
    env = dict(os.environ if base is None else base)
    env.pop('ROS_LOCALHOST_ONLY', None)  # deprecated; rmw would add its own transports back
    env.pop('ROS_STATIC_PEERS', None)
    env.update(dds_variables(domain_id, default_profile() if profile is None else profile))
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_LOGGING_BUFFERED_STREAM'] = '0'  # a node's last words reach its log
    env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    return env


@contextlib.contextmanager
def process_environment(variables: Mapping[str, str]) -> Iterator[None]:
    """``variables`` set in this process's environment for the block (the supervisor's own
    participant reads them when it is created), the previous values restored after."""
    saved = {k: os.environ.get(k) for k in variables}
    os.environ.update(variables)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
