"""The real ROS 2 graph: separate processes, real DDS topics, real bags (issue 4).

- ``ros2 run`` for real: the package built with colcon, each executable resolved through the
  ament index as ``ros2 run`` resolves it, one started with a params file;
- lockstep: the graph without an attacker (``-r effort_cmd:=effort``) and with
  ``attack.type: none`` agree with each other and with :func:`simulate`;
- realtime mode runs, and its latency and missed-step columns reach the run table; 30 s of it
  with the detector keep every message.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cartpend_ros.core.loop import simulate
from cartpend_ros.experiment import load_experiment

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / 'config' / 'paper.yaml'
EXECUTABLES = ('plant', 'ismc_controller', 'fdi_attacker', 'attack_detector', 'recorder')

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture(autouse=True)
def _localhost(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    colcon = Path(sys.executable).parent / 'colcon'
    if not colcon.exists():
        pytest.skip('colcon is not installed in this environment')
    tmp = tmp_path_factory.mktemp('ws')
    env = {**os.environ, 'COLCON_HOME': str(tmp / 'colcon_home')}
    proc = subprocess.run([str(colcon), '--log-base', str(tmp / 'log'), 'build',
                           '--base-paths', str(REPO), '--build-base', str(tmp / 'build'),
                           '--install-base', str(tmp / 'install')],
                          cwd=tmp, env=env, capture_output=True, text=True, timeout=600,
                          check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return tmp / 'install'


_LEASES: list[object] = []  # held until pytest exits


def _leased_domain() -> int:
    from cartpend_ros.graph import allocate_domain

    if not _LEASES:
        _LEASES.append(allocate_domain())
    return int(_LEASES[0].domain_id)  # type: ignore[attr-defined]


def _ros2_run_path(install: Path, exe: str) -> tuple[Path, dict[str, str]]:
    """Resolve ``ros2 run cartpend_ros <exe>`` the way ros2cli does: the ament index gives the
    package prefix, the executable is ``<prefix>/lib/cartpend_ros/<exe>``."""
    prefix_path = str(install / 'cartpend_ros')
    env = {**os.environ, 'AMENT_PREFIX_PATH': prefix_path}
    query = ('from ament_index_python.packages import get_package_prefix; '
             "print(get_package_prefix('cartpend_ros'))")
    found = subprocess.run([sys.executable, '-c', query], env=env, capture_output=True,
                           text=True, timeout=60, check=True)
    prefix = Path(found.stdout.strip())
    site = prefix / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' / \
        'site-packages'
    env['PYTHONPATH'] = str(site)
    env['ROS_DOMAIN_ID'] = str(_leased_domain())  # never a domain another run on the machine uses
    env['RCUTILS_LOGGING_BUFFERED_STREAM'] = '0'
    return prefix / 'lib' / 'cartpend_ros' / exe, env


@pytest.mark.parametrize('exe', EXECUTABLES)
def test_ros2_run_resolves_each_executable(colcon_install: Path, exe: str) -> None:
    path, _ = _ros2_run_path(colcon_install, exe)
    assert path.is_file() and os.access(path, os.X_OK)


def test_ros2_run_starts_a_node_with_a_params_file(colcon_install: Path) -> None:
    path, env = _ros2_run_path(colcon_install, 'plant')
    params = colcon_install / 'cartpend_ros' / 'share' / 'cartpend_ros' / 'config' / 'paper.yaml'
    proc = subprocess.Popen([str(path), '--ros-args', '--params-file', str(params)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    lines = []
    deadline = time.monotonic() + 60
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        lines.append(line)
        if 'waiting for peers' in line or not line:
            break
    os.killpg(proc.pid, signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    text = ''.join(lines) + out
    assert 'paper: 60000 steps of 1000000 ns (lockstep); waiting for peers' in text, text
    assert proc.returncode == 0, text


def test_ros2_run_rejects_a_bad_params_file(colcon_install: Path, tmp_path: Path) -> None:
    path, env = _ros2_run_path(colcon_install, 'ismc_controller')
    bad = tmp_path / 'bad.yaml'
    bad.write_text(PAPER.read_text().replace('eta: 1.6', 'eat: 1.6'))
    proc = subprocess.run([str(path), '--ros-args', '--params-file', str(bad)], env=env,
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('error:'), proc.stderr
    assert "'ismc_controller.eat'" in lines[0] and 'ismc_controller.eta' in lines[0]


def _graph_table(exp, rundir: Path, *, attacker: bool = True) -> dict[str, np.ndarray]:
    from cartpend_ros.analysis.bag import read_bag
    from cartpend_ros.graph import run_experiment_graph

    rundir.mkdir(parents=True)
    res = run_experiment_graph(exp, rundir, attacker=attacker, quiet=True)
    assert res.exit_code == 0, res.message
    data = read_bag(rundir / 'bag')
    assert not data.warnings, data.warnings
    return data.columns


def test_without_attacker_and_with_attack_none_the_runs_agree(tmp_path: Path) -> None:
    exp = load_experiment(PAPER, {'duration': 1.5, 'fdi_attacker.attack.type': 'none'},
                          name='none')
    direct = _graph_table(exp, tmp_path / 'direct', attacker=False)
    forwarded = _graph_table(exp, tmp_path / 'forwarded', attacker=True)
    offline = simulate(exp).columns
    n = exp.n_steps()
    assert np.array_equal(direct['effort_cmd'], direct['effort'])
    assert np.array_equal(direct['attack'], np.zeros(n))
    assert np.array_equal(forwarded['attack'], np.zeros(n))
    for name, col in offline.items():
        assert np.array_equal(direct[name], col, equal_nan=True), name
        assert np.array_equal(forwarded[name], col, equal_nan=True), name


def test_realtime_mode_records_latency_and_missed_steps(tmp_path: Path) -> None:
    exp = load_experiment(PAPER, {'duration': 2.0, 'mode': 'realtime'}, name='rt')
    cols = _graph_table(exp, tmp_path / 'rt')
    n = exp.n_steps()
    for name in ('latency', 'late', 'missing'):
        assert name in cols and len(cols[name]) == n
    arrived = np.isfinite(cols['latency'])
    assert arrived.any()
    assert np.all(cols['latency'][arrived] > 0.0)
    # a step whose command arrived on time has no 'missing' mark
    assert np.all(cols['missing'][arrived] == 0.0)
    # the state follows the applied efforts: the table is a closed loop, not noise
    assert np.all(np.isfinite(cols['x']))
    # realtime scheduling: the loop's nodes under SCHED_FIFO (or a warning saying why not),
    # the recorder and the detector under SCHED_FIFO below them (or at nice 10, saying why)
    logs = tmp_path / 'rt' / 'logs'
    for node in ('plant', 'ismc_controller', 'fdi_attacker'):
        text = (logs / f'{node}.log').read_text()
        assert ('realtime: SCHED_FIFO priority 50 on' in text
                or 'SCHED_FIFO 50 refused' in text), (node, text)
    for node in ('recorder', 'attack_detector'):
        text = (logs / f'{node}.log').read_text()
        assert ('realtime: background, SCHED_FIFO priority 40 on' in text
                or ('SCHED_FIFO 40 refused' in text and 'running at nice 10' in text)), text


def _fifo_refused() -> str:
    """'' if this machine lets a process take SCHED_FIFO (in a child: it must not leak)."""
    code = ('from cartpend_ros.nodes.realtime import set_realtime_priority\n'
            'print(set_realtime_priority(1))\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60, check=True)
    return out.stdout.strip()


def test_a_realtime_run_with_the_detector_keeps_every_message(tmp_path: Path) -> None:
    """Issue 15: 30 s at 1 kHz with all five nodes ends with exit 0 and one message per step on
    every per-step topic. It failed on 2026-12-23 (at steps 44,426 and 25,736 of 60 s): the
    data went over UDP loopback, not shared memory, and the recorder and the detector ran at
    nice 10, starved until a loop publisher gave up on a reader 5,000 samples behind."""
    why = _fifo_refused()
    if why:
        pytest.skip(f'realtime scheduling is refused here: {why}')
    exp = load_experiment(PAPER, {'duration': 30.0, 'mode': 'realtime'}, name='rt30')
    cols = _graph_table(exp, tmp_path / 'rt30')  # exit 0 and a bag without warnings
    n = exp.n_steps()
    for name in ('x', 'effort_cmd', 'effort', 'attack', 'sliding_surface', 'detector_chi2',
                 'detector_cusum', 'alarm_chi2', 'latency'):
        assert len(cols[name]) == n, name
    for name in ('x', 'effort', 'detector_chi2', 'detector_cusum', 'sigma_hat'):
        assert np.all(np.isfinite(cols[name])), name
    assert np.isfinite(cols['latency']).mean() > 0.9  # commands arrived, the loop was closed


def test_graph_with_the_hardware_and_the_controller_options_equals_simulate(
        tmp_path: Path) -> None:
    """Issue 14: sensor noise and quantization, saturation, rate limit and delay on the plant,
    every bounding option of the controller and the worst-case attack (the attacker's own copy
    of the sliding variable), through the real graph, bit for bit."""
    exp = load_experiment(REPO / 'config' / 'designed.yaml', {
        'duration': 1.5, 'seed': 11,
        'plant.force_limit': 6.0, 'plant.rate_limit': 3000.0, 'plant.delay_steps': 4,
        'plant.sensor_noise': [2e-3, 1e-3, 0.02, 0.0],
        'plant.sensor_resolution': [1e-4, 2 * 3.141592653589793 / 4096, 0.0, 0.0],
        'ismc_controller.force_limit': 6.0, 'ismc_controller.w_bound': 0.3,
        'ismc_controller.w_leakage': 0.1, 'ismc_controller.switching': 'adaptive',
        'ismc_controller.delta_r_max': 0.5, 'ismc_controller.r': 20.0,
        'fdi_attacker.attack.type': 'worst_case', 'fdi_attacker.attack.magnitude': 4.0,
        'fdi_attacker.attack.start': 0.5}, name='hardware')
    graph = _graph_table(exp, tmp_path / 'hw')
    offline = simulate(exp).columns
    assert np.any(offline['saturated'] != 0.0)
    assert not np.array_equal(offline['x_meas'], offline['x'])
    differ = [name for name, col in offline.items()
              if not np.array_equal(graph[name], col, equal_nan=True)]
    assert not differ, differ


def test_graph_with_a_covert_attack_on_both_channels_equals_simulate(tmp_path: Path) -> None:
    """Issue 14, items 2 and 3: the attacker on the measurement path too (the sensor hop,
    /joint_states_attacked, the controller's joint_states remapped onto it), a covert attack
    (a sine on the actuator, the nominal model's response to it subtracted from what the
    controller receives) with sensor noise, saturation and delay, through the real graph, bit
    for bit; the bag records the hop and the experiment that ran."""
    from cartpend_ros.analysis.bag import read_bag

    exp = load_experiment(REPO / 'config' / 'designed.yaml', {
        'duration': 1.5, 'seed': 5,
        'plant.force_limit': 25.0, 'plant.delay_steps': 3, 'plant.substeps': 2,
        'plant.sensor_noise': [1e-3, 2e-3, 0.01, 0.0],
        'fdi_attacker.attack.type': 'sine', 'fdi_attacker.attack.magnitude': 30.0,
        'fdi_attacker.attack.frequency': 4.0, 'fdi_attacker.attack.start': 0.3,
        'fdi_attacker.sensor_attack.type': 'covert'}, name='covert')
    graph = _graph_table(exp, tmp_path / 'covert')
    offline = simulate(exp).columns
    assert np.any(offline['saturated'] != 0.0)
    assert not np.array_equal(offline['x_ctrl'], offline['x_meas'])
    differ = [name for name, col in offline.items()
              if not np.array_equal(graph[name], col, equal_nan=True)]
    assert not differ, differ
    data = read_bag(tmp_path / 'covert' / 'bag')
    assert data.experiment is not None
    assert data.experiment.fdi_attacker.sensor_attack.type == 'covert'
    assert '/joint_states_attacked' in (tmp_path / 'covert' / 'bag' / 'metadata.yaml').read_text()
