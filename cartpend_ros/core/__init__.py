"""The compiled core: model, controller, attacks, signals and the closed loop (no ROS).

Numba's on-disk cache (``cache=True``) checks only the source file of each compiled function,
not the files of the functions it calls: after an edit to ``ismc.py`` the cached kernel of
``loop.py`` would still run the old controller. So the cache lives in a directory named after
a hash of every source file of this package: any change to the core compiles afresh, and an
unchanged core loads in a fraction of a second. ``NUMBA_CACHE_DIR``, when set, is respected.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path


def _sources_digest() -> str:
    h = hashlib.sha256()
    for p in sorted(Path(__file__).parent.glob('*.py')):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def cache_dir() -> Path | None:
    """The directory of the compiled core's cache (``NUMBA_CACHE_DIR``), None if there is no
    writable place for one."""
    given = os.environ.get('NUMBA_CACHE_DIR')
    return Path(given) if given else _cache_dir()


COMPILE_SECONDS = '40 s on an idle 2-core machine, minutes on a busy one'
"""How long compiling the whole core takes here (bench_core's compile figure; 250 s measured
with four other jobs on the two cores)."""


def cache_is_warm(functions: tuple[str, ...] = ('ismc.controller_lanes',)) -> bool:
    """Whether the cache holds the compiled ``functions`` (module.function) of this version
    of the core sources; if not, the first call compiles (:data:`COMPILE_SECONDS`)."""
    d = cache_dir()
    if d is None or not d.is_dir():
        return False
    names = [p.name for p in d.rglob('*.nbi')]
    return all(any(n.startswith(f + '-') for n in names) for f in functions)


def compile_notice(functions: tuple[str, ...] = ('ismc.controller_lanes',)) -> str:
    """The line to print before the first use of a cold cache, '' when the cache is warm."""
    if cache_is_warm(functions):
        return ''
    return (f'compiling the core (the first start after an install or an edit of it, about '
            f'{COMPILE_SECONDS}; cached afterwards; `make setup` does it ahead) ...')


def _cache_dir() -> Path | None:
    name = f'numba-{_sources_digest()}'
    user = Path(os.environ.get('XDG_CACHE_HOME') or Path.home() / '.cache') / 'cartpend_ros'
    for base in (Path(__file__).parent / '__pycache__', user):
        try:
            base.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(base, os.W_OK):
            return base / name
    return None


if 'NUMBA_CACHE_DIR' not in os.environ:
    _dir = _cache_dir()
    if _dir is not None:
        # numba reads the variable when it is imported; if it already was, set its config
        # (read when a cached function is first compiled or loaded). numba is not imported
        # here: the experiment loader uses core.params without the compiled core.
        os.environ['NUMBA_CACHE_DIR'] = str(_dir)
        _numba = sys.modules.get('numba')
        if _numba is not None:
            _numba.config.CACHE_DIR = str(_dir)
