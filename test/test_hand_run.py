"""Nodes started by hand, as separate processes, the way the README prints it (issue 13):
-p values applied and checked per node, the README's recipes run as printed, every node ending
by itself, a disagreeing shared value refused before step 0, and `cartpend run --no-attacker`
recorded as the run without an attack that it is."""

from __future__ import annotations

import csv
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cartpend_ros.analysis.bag import read_bag
from cartpend_ros.core.columns import DETECTOR_COLUMNS
from cartpend_ros.core.detection import detector_columns
from cartpend_ros.graph import allocate_domain

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PAPER = ROOT / 'config' / 'paper.yaml'
TIMEOUT_S = 300  # a loaded machine (make setup compiles the core ahead)


@pytest.fixture
def env() -> object:
    """The environment of a hand-started graph: the venv's executables on PATH, a ROS domain
    of its own (leased, so that no other run on the machine shares it)."""
    lease = allocate_domain()
    e = {**os.environ, 'PATH': f'{BIN}{os.pathsep}{os.environ.get("PATH", "")}',
         'ROS_DOMAIN_ID': str(lease.domain_id), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
         'RCUTILS_LOGGING_BUFFERED_STREAM': '0'}
    e.pop('ROS_LOCALHOST_ONLY', None)
    yield e
    lease.close()


def readme_recipes() -> dict[str, list[str]]:
    """README.md's hand-run recipes: ``<!-- recipe: NAME -->`` then an indented block."""
    lines = (ROOT / 'README.md').read_text(encoding='utf-8').splitlines()
    out: dict[str, list[str]] = {}
    for i, line in enumerate(lines):
        m = re.fullmatch(r'<!-- recipe: (.+) -->', line.strip())
        if not m:
            continue
        j = i + 1
        while j < len(lines) and not lines[j].strip():
            j += 1
        block = []
        while j < len(lines) and lines[j].startswith('    '):
            block.append(lines[j][4:])
            j += 1
        out[m.group(1)] = block
    return out


def start_by_hand(commands: list[str], cwd: Path, env: object) -> list[subprocess.Popen[str]]:
    """Each command line as printed (a trailing ``&`` is the shell's), as its own process."""
    procs = []
    for line in commands:
        cmd = line.removesuffix('&').strip()
        procs.append(subprocess.Popen(['bash', '-c', cmd], cwd=cwd, env=env,  # type: ignore[arg-type]
                                      stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      text=True, start_new_session=True))
    return procs


def finish(procs: list[subprocess.Popen[str]]) -> list[tuple[int, str]]:
    """Wait for every process to end by itself: (exit code, output) each."""
    out = []
    try:
        for p in procs:
            text, _ = p.communicate(timeout=TIMEOUT_S)
            out.append((p.returncode, text))
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, 9)
                p.communicate()
    return out


def workdir(tmp_path: Path) -> Path:
    (tmp_path / 'config').symlink_to(ROOT / 'config')
    return tmp_path


# -- -p applied and checked per node ------------------------------------------------------------
@pytest.mark.parametrize(('exe', 'param', 'culprit'), [
    ('plant', 'model:=bogus', "plant.model: expected one of 'linear', 'nonlinear', got 'bogus'"),
    ('recorder', 'chunk_size:=1', 'recorder.chunk_size: expected an integer in [4096'),
    ('ismc_controller', 'c2:=fast', 'ismc_controller.c2'),
    ('fdi_attacker', 'attack.type:=laser', 'fdi_attacker.attack.type'),
    ('attack_detector', 'window:=0', 'attack_detector.window: expected an integer in [1'),
    ('plant', 'duration:=60', 'duration: expected a double, got the integer 60'),
])
def test_a_bad_p_value_exits_2_with_one_line(exe: str, param: str, culprit: str,
                                             env: object) -> None:
    proc = subprocess.run([str(BIN / exe), '--ros-args', '--params-file', str(PAPER), '-p',
                           param], env=env, capture_output=True, text=True,  # type: ignore[arg-type]
                          timeout=TIMEOUT_S, check=False)
    assert proc.returncode == 2, proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith('error:')]
    assert len(errors) == 1, proc.stderr
    assert culprit in errors[0]
    assert f'-p {param}' in errors[0]
    assert 'Traceback' not in proc.stderr


# -- the README's recipes, as printed ---------------------------------------------------------
def test_the_readme_has_the_three_recipes() -> None:
    assert set(readme_recipes()) == {'full graph', 'without the attacker',
                                     'without the recorder'}


def _output_dir(commands: list[str]) -> str | None:
    for line in commands:
        for word in shlex.split(line.removesuffix('&')):
            if word.startswith('output:='):
                return word.removeprefix('output:=')
    return None


@pytest.mark.slow
@pytest.mark.parametrize('name', ['full graph', 'without the attacker', 'without the recorder'])
def test_a_readme_recipe_runs_as_printed(name: str, tmp_path: Path, env: object) -> None:
    commands = readme_recipes()[name]
    cwd = workdir(tmp_path)
    results = finish(start_by_hand(commands, cwd, env))
    for (code, text), line in zip(results, commands, strict=True):
        assert code == 0, f'{line}\n{text}'  # every node ended by itself, exit 0
    bag = _output_dir(commands)
    if name == 'without the recorder':
        assert bag is None
        assert 'done: ending' in results[-1][1]
        return
    assert bag is not None
    data = read_bag(cwd / bag)
    assert len(data.columns['t']) == 2000  # -p duration:=2.0, on every node
    assert data.experiment.duration == 2.0  # the bag's experiment is the run's
    assert data.experiment.n_steps() == 2000
    assert not data.warnings
    attack = data.experiment.fdi_attacker.attack.type
    assert attack == ('none' if name == 'without the attacker' else 'nn')
    if name == 'without the attacker':
        assert (data.columns['effort'] == data.columns['effort_cmd']).all()


@pytest.mark.slow
def test_a_node_own_p_value_is_what_the_bag_records(tmp_path: Path, env: object) -> None:
    cwd = workdir(tmp_path)
    # two parameters files in ROS order: the second, partial one, changes the duration
    (cwd / 'short.yaml').write_text('/**:\n  ros__parameters:\n    duration: 1.0\n')
    common = '--params-file config/paper.yaml --params-file short.yaml'
    procs = start_by_hand([f'recorder --ros-args {common} -p output:=out/bag',
                           f'fdi_attacker --ros-args {common} -p attack.magnitude:=0.5',
                           f'attack_detector --ros-args {common} -p window:=7',
                           f'ismc_controller --ros-args {common} -p c2:=2.5',
                           f'plant --ros-args {common}'], cwd, env)
    for code, text in finish(procs):
        assert code == 0, text
    data = read_bag(cwd / 'out' / 'bag')
    exp = data.experiment
    assert exp.duration == 1.0 and len(data.columns['t']) == 1000
    assert exp.ismc_controller.c2 == 2.5
    assert exp.fdi_attacker.attack.magnitude == 0.5
    assert exp.attack_detector.window == 7 and exp.attack_detector.enabled
    assert exp.recorder.output == 'out/bag'
    # the detector ran with its own window: its columns are the core's on the bag's inputs
    want = detector_columns(data.columns, exp)
    assert all(np.array_equal(data.columns[c], want[c]) for c in want)


# -- a disagreeing shared value ---------------------------------------------------------------
@pytest.mark.slow
def test_a_disagreeing_shared_value_stops_every_node_before_step_0(tmp_path: Path,
                                                                   env: object) -> None:
    cwd = workdir(tmp_path)
    f = '--params-file config/paper.yaml'
    procs = start_by_hand([f'recorder --ros-args {f} -p duration:=2.0 -p output:=bag',
                           f'fdi_attacker --ros-args {f} -p duration:=2.0',
                           f'attack_detector --ros-args {f} -p duration:=2.0',
                           f'ismc_controller --ros-args {f} -p duration:=3.0',
                           f'plant --ros-args {f} -p duration:=2.0'], cwd, env)
    results = finish(procs)
    for code, text in results:
        assert code == 2, text
        assert 'the nodes were given different shared values, refusing to start: duration:' \
            in text
        assert 'ismc_controller 3.0' in text
    plant = results[-1][1]
    assert 'graph ready' not in plant  # stopped before step 0
    assert not (cwd / 'bag').exists()  # nothing written


# -- cartpend run --no-attacker ---------------------------------------------------------------
@pytest.mark.slow
def test_no_attacker_is_recorded_as_no_attack_and_sim_reproduces_it(tmp_path: Path) -> None:
    run = tmp_path / 'run'
    proc = subprocess.run([str(BIN / 'cartpend'), 'run', str(PAPER), '--duration', '1.0',
                           '--no-attacker', '--out', str(run)], capture_output=True, text=True,
                          timeout=TIMEOUT_S, check=False)
    assert proc.returncode == 0, proc.stderr
    config = (run / 'config.yaml').read_text()
    assert re.search(r'attack:\n\s+type: none', config) or 'type: none' in config
    metrics = json.loads((run / 'metrics.json').read_text())
    assert metrics.get('w_comparable', 0) == 0
    report = (run / 'report.md').read_text()
    assert 'Attack: nn' not in report
    sim = tmp_path / 'sim'
    proc = subprocess.run([str(BIN / 'cartpend'), 'sim', str(run / 'config.yaml'), '--out',
                           str(sim)], capture_output=True, text=True, timeout=TIMEOUT_S,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    with (run / 'table.csv').open() as a, (sim / 'table.csv').open() as b:
        graph_rows, sim_rows = list(csv.reader(a)), list(csv.reader(b))
    header = graph_rows[0]
    common = [c for c in header if c in sim_rows[0]]
    assert {'x', 'theta', 'effort', 'attack'} <= set(common)
    gi = [header.index(c) for c in common]
    si = [sim_rows[0].index(c) for c in common]
    assert len(graph_rows) == len(sim_rows) == 1001
    for g, s in zip(graph_rows[1:], sim_rows[1:], strict=True):
        assert [g[i] for i in gi] == [s[i] for i in si]


# -- cartpend run --no-detector ---------------------------------------------------------------
@pytest.mark.slow
def test_no_detector_is_recorded_and_its_columns_are_nan(tmp_path: Path) -> None:
    run = tmp_path / 'run'
    proc = subprocess.run([str(BIN / 'cartpend'), 'run', str(PAPER), '--duration', '0.5',
                           '--no-detector', '--out', str(run)], capture_output=True, text=True,
                          timeout=TIMEOUT_S, check=False)
    assert proc.returncode == 0, proc.stderr
    data = read_bag(run / 'bag')
    assert not data.warnings, data.warnings
    assert data.experiment.attack_detector.enabled is False  # the record is the run
    assert re.search(r'attack_detector:\n  ros__parameters:\n(.*\n)*?\s+enabled: false',
                     (run / 'config.yaml').read_text())
    for c in DETECTOR_COLUMNS:
        assert np.isnan(data.columns[c]).all(), c
    assert not (run / 'logs' / 'attack_detector.log').exists()


def test_a_disabled_detector_refuses_to_start(env: object) -> None:
    proc = subprocess.run([str(BIN / 'attack_detector'), '--ros-args', '--params-file',
                           str(PAPER), '-p', 'enabled:=false'], env=env,  # type: ignore[arg-type]
                          capture_output=True, text=True, timeout=TIMEOUT_S, check=False)
    assert proc.returncode == 2, proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith('error:')]
    assert len(errors) == 1 and 'attack_detector.enabled is false' in errors[0], proc.stderr
    assert 'Traceback' not in proc.stderr
