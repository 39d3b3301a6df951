"""The shape of the code (ARCHITECTURE.md, STYLE.md): floors, one home per topic, module size.

These read the source with :mod:`ast`; they fail with the file and line of each offence.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from cartpend_ros.core import topology

PKG = Path(__file__).resolve().parents[1] / 'cartpend_ros'
MODULES = sorted(PKG.rglob('*.py'))
MAX_LINES = 600

# ARCHITECTURE.md's floors: nothing lower imports anything higher.
FLOORS = {
    'core': 1,
    'experiment': 2, 'thirdparty': 2, 'progress': 2,
    'nodes': 3, 'analysis': 3,
    'graph': 4, 'sweep': 4, 'sim': 4,
    'cli': 5,
}
ROS = ('rclpy', 'rosidl', 'rosgraph_msgs', 'sensor_msgs', 'std_msgs', 'builtin_interfaces',
       'lifecycle_msgs', 'rosbags', 'mcap', 'matplotlib')


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix('')
    parts = list(rel.parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def _part(module: str) -> str:
    """The floor-bearing part of ``cartpend_ros.X...``: X."""
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else ''


def _imports(tree: ast.AST, here: str, is_pkg: bool) -> list[tuple[str, list[str], int]]:
    """(absolute module, imported names, line) of every import, lazy ones included."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ''
            if node.level:
                base = here.split('.')
                base = base[:len(base) - node.level + (1 if is_pkg else 0)]
                mod = '.'.join([*base, mod] if mod else base)
            out.append((mod, [a.name for a in node.names], node.lineno))
    return out


def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                ids.add(id(body[0].value))
        # attribute docstrings: a bare string right after an assignment
        for field in ('body', 'orelse'):
            stmts = getattr(node, field, None)
            if isinstance(stmts, list):
                for s in stmts:
                    if isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant) \
                            and isinstance(s.value.value, str):
                        ids.add(id(s.value))
    return ids


def _parsed() -> list[tuple[Path, str, ast.Module]]:
    return [(p, _module_name(p), ast.parse(p.read_text(), str(p))) for p in MODULES]


def test_no_module_is_longer_than_the_limit() -> None:
    long = {str(p.relative_to(PKG)): n for p in MODULES
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f'modules over {MAX_LINES} lines: {long}'


def test_every_module_has_a_floor() -> None:
    missing = sorted({_part(m) for _, m, _ in _parsed() if _part(m) and _part(m) not in FLOORS})
    assert not missing, f'modules without a floor in this test (add them to FLOORS): {missing}'


def test_nothing_lower_imports_anything_higher() -> None:
    bad = []
    for path, mod, tree in _parsed():
        here = FLOORS.get(_part(mod))
        if here is None:
            continue
        for target, _, line in _imports(tree, mod, path.name == '__init__.py'):
            there = FLOORS.get(_part(target)) if target.startswith('cartpend_ros.') else None
            if there is not None and there > here:
                bad.append(f'{path.relative_to(PKG)}:{line} imports {target}')
            if here == 1 and target.split('.')[0] in ROS:
                bad.append(f'{path.relative_to(PKG)}:{line}: the core imports {target}')
    assert not bad, '\n'.join(bad)


def test_no_module_imports_another_modules_private_names() -> None:
    bad = []
    for path, mod, tree in _parsed():
        aliases: set[str] = set()
        for target, names, line in _imports(tree, mod, path.name == '__init__.py'):
            if not target.startswith('cartpend_ros'):
                continue
            for n in names:
                if n.startswith('_'):
                    bad.append(f'{path.relative_to(PKG)}:{line} imports {target}.{n}')
                else:
                    aliases.add(n)
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                aliases |= {(a.asname or a.name).split('.')[0] for a in node.names
                            if a.name.startswith('cartpend_ros')}
            if isinstance(node, ast.ImportFrom):
                aliases |= {a.asname for a in node.names if a.asname}
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr.startswith('_') \
                    and not node.attr.startswith('__') and isinstance(node.value, ast.Name) \
                    and node.value.id in aliases and node.value.id not in ('self', 'cls'):
                bad.append(f'{path.relative_to(PKG)}:{node.lineno} uses '
                           f'{node.value.id}.{node.attr}')
    assert not bad, '\n'.join(bad)


@pytest.mark.parametrize('name', [t.name for t in topology.TOPICS])
def test_each_topic_name_is_written_once_in_its_declaration(name) -> None:
    pattern = re.compile(rf'(?<![\w/]){re.escape(name)}(?![\w/])')
    where = []
    for path, _, tree in _parsed():
        skip = _docstrings(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                    and id(node) not in skip and pattern.search(node.value):
                where.append(f'{path.relative_to(PKG)}:{node.lineno}')
    assert len(where) == 1 and where[0].startswith('core/topology.py:'), where
