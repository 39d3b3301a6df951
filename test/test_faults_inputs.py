"""Output paths, lock files and the run's own files (issue 18).

Fast tests (no ROS): the runtime parameters file quotes whatever a path holds, domain lock files
that are directories or symlinks are skipped (never written through), an untrustworthy lock
directory is refused, a lease lives while a child that inherited it lives, a table shorter than
the run fails it, and so does a hole in its middle (the recorder's ledger finds them). Through
real processes: ``--out`` and experiment file names that YAML would misread reach the recorder
intact.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from cartpend_ros.core.errors import GraphError, InputError
from cartpend_ros.graph import allocate_domain
from cartpend_ros.graph.processes import write_runtime_params, yaml_quoted
from cartpend_ros.nodes.common import experiment_files

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'paper.yaml'
NASTY = ['#c', 'out/run #1', 'a\nb', '[y', 'a: b', '{x', '*a', '&b', '!t', "it's", 'q"d',
         'back\\slash', '- x', '? k', '%p', '@r', '`b', 'tab\there', 'del\x7f', 'é ü',
         '\u2028', 'true', '1e3', '~', 'null', '']


# -- the runtime parameters file -----------------------------------------------------------------
@pytest.mark.parametrize('text', NASTY)
def test_yaml_quoted_reads_back_as_the_same_string(text: str) -> None:
    assert yaml.safe_load(yaml_quoted(text)) == text


def test_the_runtime_file_round_trips_and_is_not_an_experiment(tmp_path: Path) -> None:
    params = {'/**': {'graph.name': '[exp', 'graph.attacker': True, 'graph.run_id': 2**52},
              'recorder': {'output': 'out/run #1\n: [x/bag'}}
    path = write_runtime_params(tmp_path / 'graph_params.yaml', params)
    loaded = yaml.safe_load(path.read_text())
    assert loaded == {k: {'ros__parameters': v} for k, v in params.items()}
    argv = ['plant', '--ros-args', '--params-file', str(PAPER), '--params-file', str(path)]
    assert experiment_files(argv) == [str(PAPER)]


def test_an_undecodable_path_is_refused() -> None:
    with pytest.raises(InputError, match='not valid UTF-8'):
        yaml_quoted('bad\udcff')


# -- domain lock files -------------------------------------------------------------------------
def test_a_lock_file_that_is_a_directory_is_skipped(tmp_path: Path) -> None:
    (tmp_path / '5.lock').mkdir()
    lease = allocate_domain(tmp_path, 5, 6)
    try:
        assert lease.domain_id == 6
    finally:
        lease.close()
    with pytest.raises(GraphError, match=r'no free ROS_DOMAIN_ID in 5\.\.5'):
        allocate_domain(tmp_path, 5, 5)


@pytest.mark.parametrize('target_exists', [False, True])
def test_lock_files_never_follow_symlinks(tmp_path: Path, target_exists: bool) -> None:
    locks, elsewhere = tmp_path / 'locks', tmp_path / 'elsewhere'
    locks.mkdir()
    elsewhere.mkdir()
    targets = [elsewhere / f'{d}.target' for d in (5, 6)]
    for d, target in zip((5, 6), targets, strict=True):
        if target_exists:
            target.write_text('precious')
        (locks / f'{d}.lock').symlink_to(target)
    lease = allocate_domain(locks, 5, 7)
    try:
        assert lease.domain_id == 7
    finally:
        lease.close()
    for target in targets:
        assert target.exists() == target_exists
        if target_exists:
            assert target.read_text() == 'precious'
    assert sorted(p.name for p in elsewhere.iterdir()) == (
        sorted(t.name for t in targets) if target_exists else [])


def test_a_hard_link_or_fifo_is_skipped(tmp_path: Path) -> None:
    other = tmp_path / 'other'
    other.write_text('x')
    locks = tmp_path / 'locks'
    locks.mkdir()
    os.link(other, locks / '5.lock')
    os.mkfifo(locks / '6.lock')
    lease = allocate_domain(locks, 5, 7)  # a FIFO would block an open without O_NONBLOCK
    try:
        assert lease.domain_id == 7
    finally:
        lease.close()


def test_an_untrustworthy_lock_directory_is_refused(tmp_path: Path) -> None:
    real = tmp_path / 'real'
    real.mkdir()
    link = tmp_path / 'link'
    link.symlink_to(real)
    with pytest.raises(GraphError, match='symlink'):
        allocate_domain(link, 5, 5)
    open_dir = tmp_path / 'open'
    open_dir.mkdir()
    open_dir.chmod(0o777)
    with pytest.raises(GraphError, match='writable by others and not sticky'):
        allocate_domain(open_dir, 5, 5)
    open_dir.chmod(0o1777)  # as /tmp: fine
    allocate_domain(open_dir, 5, 5).close()


def test_a_new_lock_directory_is_sticky(tmp_path: Path) -> None:
    allocate_domain(tmp_path / 'new', 5, 5).close()
    assert (tmp_path / 'new').stat().st_mode & 0o7777 == 0o1777


_CHILD_HOLDS = """
import sys
sys.stdin.read()
"""


def test_a_lease_lives_while_a_child_that_inherited_it_lives(tmp_path: Path) -> None:
    lease = allocate_domain(tmp_path, 5, 5)
    child = subprocess.Popen([sys.executable, '-c', _CHILD_HOLDS], stdin=subprocess.PIPE,
                             pass_fds=(lease.fd,))
    try:
        lease.close()  # the supervisor is gone ...
        with pytest.raises(GraphError, match='no free ROS_DOMAIN_ID'):
            allocate_domain(tmp_path, 5, 5)  # ... but a node of its run still lives
    finally:
        child.communicate(b'', timeout=30)
    allocate_domain(tmp_path, 5, 5).close()


# -- a table shorter than the run ------------------------------------------------------------
def test_a_table_shorter_than_the_run_fails_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                               ) -> None:
    from test_bag import run_messages, write_bag

    from cartpend_ros.core.loop import simulate
    from cartpend_ros.experiment import load_experiment
    from cartpend_ros.graph import analyze_into

    exp = load_experiment(PAPER, {'duration': 0.05})
    n = exp.n_steps()
    messages = run_messages(exp, simulate(exp).columns)
    keep = [(t, d) for t, d in messages if t != '/joint_states'
            or _stamp_ns(d) < (n - 10) * exp.dt_ns]
    write_bag(tmp_path / 'bag', exp, keep)
    assert analyze_into(tmp_path / 'bag', tmp_path / 'run', n) == 1
    err = capsys.readouterr().err
    assert f'error: the bag holds {n - 10} of the {n} steps the graph ran' in err
    assert (tmp_path / 'run' / 'table.csv').exists()


def test_a_hole_in_the_middle_of_the_bag_fails_the_run(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Steps lost in the middle (later ones recorded, the table as long as the run) fail it,
    as a short tail does: rows = steps is not enough."""
    from test_bag import run_messages, write_bag

    from cartpend_ros.core.loop import simulate
    from cartpend_ros.experiment import load_experiment
    from cartpend_ros.graph import analyze_into

    exp = load_experiment(PAPER, {'duration': 0.05})
    n = exp.n_steps()
    messages = run_messages(exp, simulate(exp).columns)
    lost = range(20 * exp.dt_ns, 27 * exp.dt_ns)
    keep = [(t, d) for t, d in messages if t != '/joint_states' or _stamp_ns(d) not in lost]
    write_bag(tmp_path / 'bag', exp, keep)
    assert analyze_into(tmp_path / 'bag', tmp_path / 'run', n) == 1
    err = capsys.readouterr().err
    assert 'error: the bag lacks steps the graph ran, in the middle' in err
    assert '/joint_states 7' in err
    assert (tmp_path / 'run' / 'table.csv').exists()


def test_the_recorders_ledger_finds_holes_not_only_a_short_tail() -> None:
    from cartpend_ros.nodes.steps import StepLedger, describe_holes

    dt = 1_000_000
    led = StepLedger(dt, 1000)
    assert not any(led.add(k * dt) for k in range(552))
    assert led.add(559 * dt)  # steps 552-558 never came
    assert led.add(560 * dt)  # beyond the hole as well
    assert (led.prefix, led.received, led.last) == (552, 554, 560)
    assert led.holes() == [(552, 558)]
    assert describe_holes({'/joint_states': led}, ['/joint_states']) == (
        '/joint_states: steps 552-558 (7 missing before step 560)')
    for k in (552, 555):
        led.add(k * dt)
    assert led.holes() == [(553, 554), (556, 558)]
    for k in (553, 554, 556, 557, 558):
        led.add(k * dt)
    assert (led.prefix, led.holes(), describe_holes({'t': led}, ['t'])) == (561, [], '')
    # duplicates, stamps between steps or outside the run are no step of it
    for stamp in (3 * dt, 560 * dt, 561 * dt + 1, -dt, 100_000 * dt):
        assert not led.add(stamp)
    assert (led.extra, led.prefix) == (5, 561)
    short = StepLedger(dt, 3)
    for k in range(3):
        short.add(k * dt)
    assert short.complete() and short.holes() == []


def _stamp_ns(data: bytes) -> int:
    from cartpend_ros.nodes.messages import raw_stamp_ns

    return int(raw_stamp_ns(data))


# -- paths through the real graph --------------------------------------------------------------
@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('out', ['#c', 'out/run #1', 'new\nline', '[y', 'a: b'])
def test_out_paths_reach_the_recorder_intact(tmp_path: Path, out: str) -> None:
    proc = subprocess.run([sys.executable, '-m', 'cartpend_ros.cli', 'run', str(PAPER),
                           '--duration', '0.3', '--out', out], cwd=tmp_path,
                          capture_output=True, text=True, timeout=180, check=False)
    assert proc.returncode == 0, proc.stderr
    rundir = tmp_path / out
    assert (rundir / 'bag' / 'metadata.yaml').exists()
    assert (rundir / 'table.csv').exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.split('/')[0]], 'a bag elsewhere'


@pytest.mark.ros
@pytest.mark.slow
def test_an_experiment_file_yaml_would_misread_runs(tmp_path: Path) -> None:
    config = tmp_path / '[exp.yaml'
    config.write_text(PAPER.read_text())
    proc = subprocess.run([sys.executable, '-m', 'cartpend_ros.cli', 'run', str(config),
                           '--duration', '0.3'], cwd=tmp_path, capture_output=True, text=True,
                          timeout=180, check=False)
    assert proc.returncode == 0, proc.stderr
    (rundir,) = (tmp_path / 'runs').iterdir()
    assert (rundir / 'bag' / 'metadata.yaml').exists()
    assert (rundir / 'table.csv').exists()
