"""The compiled core's cache directory follows the core's sources (cartpend_ros/core/__init__).

numba's own cache would keep a kernel compiled against an older version of a function it
calls from another file; the directory named after a digest of every core source prevents it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import cartpend_ros.core as core

CODE = 'import os, cartpend_ros.core.params; print(os.environ.get("NUMBA_CACHE_DIR", ""))'


def _child(env_extra: dict[str, str]) -> str:
    env = {k: v for k, v in os.environ.items() if k != 'NUMBA_CACHE_DIR'}
    env.update(env_extra)
    out = subprocess.run([sys.executable, '-c', CODE], capture_output=True, text=True, env=env,
                         check=True, timeout=60)
    return out.stdout.strip()


def test_cache_directory_is_named_after_the_sources() -> None:
    got = _child({})
    assert Path(got).name == f'numba-{core._sources_digest()}'


def test_a_user_cache_directory_is_respected(tmp_path: Path) -> None:
    assert _child({'NUMBA_CACHE_DIR': str(tmp_path)}) == str(tmp_path)


def _copy_core(to: Path) -> Path:
    to.mkdir()
    for p in Path(core.__file__).parent.glob('*.py'):
        (to / p.name).write_bytes(p.read_bytes())
    return to


def test_the_digest_follows_every_core_source(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """The digest is of the sources' names and contents (not where they are), and changes
    when any one of them changes or a module is added."""
    def digest(folder: Path) -> str:
        monkeypatch.setattr(core, '__file__', str(folder / '__init__.py'))
        return core._sources_digest()

    a = _copy_core(tmp_path / 'a')
    b = tmp_path / 'b'
    b.mkdir()
    for p in a.glob('*.py'):
        (b / p.name).write_bytes(p.read_bytes())
    before = digest(a)
    assert digest(b) == before
    names = sorted(p.name for p in a.glob('*.py'))
    assert {'ismc.py', 'loop.py', 'eigen.py', 'columns.py'} <= set(names)
    for name in names:
        text = (a / name).read_bytes()
        (a / name).write_bytes(text + b'\n')
        assert digest(a) != before, name
        (a / name).write_bytes(text)
    assert digest(a) == before
    (a / 'detector.py').write_text('"""A new module of the core."""\n')
    assert digest(a) != before
