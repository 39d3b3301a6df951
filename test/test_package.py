"""Packaging (interfaces.md, "Layout and set-up"): one version, package.xml, setup.cfg, colcon.

The slow test builds the package with the virtual environment's colcon into a temporary
workspace (nothing is written into the repository) and finds it through the ament index, as
``ros2 run cartpend_ros <executable>`` would.
"""

from __future__ import annotations

import ast
import configparser
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = 'cartpend_ros'
EXECUTABLES = ('cartpend', 'plant', 'ismc_controller', 'fdi_attacker', 'attack_detector',
               'recorder')


def setup_call() -> dict[str, ast.expr]:
    """The keyword arguments of ``setup(...)`` in setup.py, resolved through simple names."""
    tree = ast.parse((REPO / 'setup.py').read_text(encoding='utf-8'))
    names = {t.id: node.value for node in tree.body if isinstance(node, ast.Assign)
             for t in node.targets if isinstance(t, ast.Name)}
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                and node.func.id == 'setup'):
            kw = {k.arg: k.value for k in node.keywords if k.arg}
            return {k: names.get(v.id, v) if isinstance(v, ast.Name) else v
                    for k, v in kw.items()}
    raise AssertionError('setup.py has no setup(...) call')


def package_xml() -> ET.Element:
    return ET.parse(REPO / 'package.xml').getroot()


def test_one_version_in_setup_py_and_package_xml() -> None:
    version = ast.literal_eval(setup_call()['version'])
    assert isinstance(version, str)
    assert version.count('.') == 2
    assert package_xml().findtext('version') == version


def test_package_xml_is_format_3_with_the_runtime_depends() -> None:
    root = package_xml()
    assert root.tag == 'package'
    assert root.get('format') == '3'
    assert root.findtext('name') == PACKAGE
    exec_depends = {e.text for e in root.findall('exec_depend')}
    assert {'rclpy', 'std_msgs', 'sensor_msgs', 'rosgraph_msgs'} <= exec_depends
    assert root.findtext('export/build_type') == 'ament_python'


def test_setup_cfg_puts_scripts_in_lib_package() -> None:
    cfg = configparser.ConfigParser()
    cfg.read(REPO / 'setup.cfg', encoding='utf-8')
    assert cfg.get('develop', 'script_dir') == f'$base/lib/{PACKAGE}'
    assert cfg.get('install', 'install_scripts') == f'$base/lib/{PACKAGE}'


def test_setup_py_declares_the_ament_resource_and_executables() -> None:
    assert (REPO / 'resource' / PACKAGE).is_file()
    assert ast.literal_eval(setup_call()['name']) == PACKAGE
    scripts = ast.literal_eval(setup_call()['entry_points'])['console_scripts']
    declared = {s.split('=')[0].strip(): s.split('=')[1].strip() for s in scripts}
    assert set(declared) == set(EXECUTABLES)
    assert declared['cartpend'] == 'cartpend_ros.cli:main'


@pytest.mark.slow
def test_colcon_build_installs_an_indexed_package(tmp_path: Path) -> None:
    colcon = Path(sys.executable).parent / 'colcon'
    if not colcon.exists():
        pytest.skip(f'colcon is not installed next to {sys.executable}')
    before = {name: (REPO / name).exists() for name in ('build', 'install', 'log')}
    env = {**os.environ, 'COLCON_HOME': str(tmp_path / 'colcon_home')}
    env.pop('AMENT_PREFIX_PATH', None)
    cmd = [str(colcon), '--log-base', str(tmp_path / 'log'), 'build',
           '--base-paths', str(REPO), '--build-base', str(tmp_path / 'build'),
           '--install-base', str(tmp_path / 'install')]
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert '1 package finished' in proc.stdout

    # colcon wrote nothing into the repository.
    for name, existed in before.items():
        assert (REPO / name).exists() == existed, f'colcon created {name}/ in the repository'

    prefix = tmp_path / 'install' / PACKAGE
    query = ('from ament_index_python.packages import get_package_prefix; '
             f'print(get_package_prefix({PACKAGE!r}))')
    found = subprocess.run([sys.executable, '-c', query], env={**env,
                           'AMENT_PREFIX_PATH': str(prefix)}, capture_output=True, text=True,
                           timeout=60, check=False)
    assert found.returncode == 0, found.stderr
    assert Path(found.stdout.strip()) == prefix

    for exe in EXECUTABLES:  # where `ros2 run cartpend_ros <exe>` looks
        assert (prefix / 'lib' / PACKAGE / exe).is_file(), exe
    assert (prefix / 'share' / PACKAGE / 'package.xml').is_file()
    if (REPO / 'config' / 'paper.yaml').is_file():
        assert (prefix / 'share' / PACKAGE / 'config' / 'paper.yaml').is_file()

    # The installed launcher runs from the install tree's site-packages.
    site = prefix / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' / \
        'site-packages'
    assert (site / PACKAGE / 'cli.py').is_file()
    helped = subprocess.run([sys.executable, str(prefix / 'lib' / PACKAGE / 'cartpend'),
                             'design', '--help'],
                            env={**env, 'PYTHONPATH': str(site)}, cwd=tmp_path,
                            capture_output=True, text=True, timeout=120, check=False)
    assert helped.returncode == 0, helped.stderr
    assert helped.stdout.startswith('usage: cartpend design')
