"""The shape of cartpend_ros.experiment: its public API, its module boundaries, its __main__."""

from __future__ import annotations

import ast
import importlib
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import cartpend_ros.experiment as experiment

ROOT = Path(__file__).resolve().parents[1]
MODULES = sorted(m.name for m in pkgutil.iter_modules(experiment.__path__)
                 if m.name != '__main__')


def test_every_exported_name_exists() -> None:
    for name in experiment.__all__:
        assert hasattr(experiment, name), name
    for module in MODULES:
        mod = importlib.import_module(f'cartpend_ros.experiment.{module}')
        for name in mod.__all__:
            assert hasattr(mod, name), f'{module}.{name}'


def _private_imports(path: Path) -> list[str]:
    """``from cartpend_ros.experiment... import _x`` and ``alias._x`` of such a module."""
    tree = ast.parse(path.read_text(encoding='utf-8'))
    found: list[str] = []
    aliases: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            for a in node.names:
                if node.module.startswith('cartpend_ros.experiment') and a.name.startswith('_'):
                    found.append(f'{path}:{node.lineno} {node.module}.{a.name}')
                if node.module.startswith('cartpend_ros') and (
                        f'{node.module}.{a.name}'.startswith('cartpend_ros.experiment')):
                    aliases.add(a.asname or a.name)
        elif isinstance(node, ast.Import):
            aliases.update(a.asname or a.name for a in node.names
                           if a.name.startswith('cartpend_ros.experiment'))
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith('_') \
                and isinstance(node.value, ast.Name) and node.value.id in aliases:
            found.append(f'{path}:{node.lineno} {node.value.id}.{node.attr}')
    return found


def test_no_module_imports_a_private_name_of_the_package() -> None:
    found = [hit for path in sorted((ROOT / 'cartpend_ros').rglob('*.py'))
             for hit in _private_imports(path)]
    assert not found, found


@pytest.mark.parametrize('module', MODULES)
def test_modules_stay_small(module: str) -> None:
    path = ROOT / 'cartpend_ros' / 'experiment' / f'{module}.py'
    assert len(path.read_text(encoding='utf-8').splitlines()) <= 400


def test_python_m_checks_the_parameter_docs() -> None:
    proc = subprocess.run([sys.executable, '-m', 'cartpend_ros.experiment',
                           str(ROOT / 'docs' / 'parameters.md'), '--check'],
                          capture_output=True, text=True, check=False, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
