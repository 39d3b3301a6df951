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


def test_the_digest_changes_with_any_core_source(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    src = Path(core.__file__).parent
    for p in src.glob('*.py'):
        (tmp_path / p.name).write_bytes(p.read_bytes())
    monkeypatch.setattr(core, '__file__', str(tmp_path / '__init__.py'))
    before = core._sources_digest()
    assert before == _digest_of(src)
    (tmp_path / 'ismc.py').write_bytes((src / 'ismc.py').read_bytes() + b'\n# edited\n')
    assert core._sources_digest() != before


def _digest_of(folder: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    for p in sorted(folder.glob('*.py')):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]
