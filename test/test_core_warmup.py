"""The compile notice: said before a cold cache is used, silent once the cache is warm."""

from __future__ import annotations

from pathlib import Path

import pytest

from cartpend_ros import core


def test_a_cold_cache_is_announced_and_a_warm_one_is_not(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('NUMBA_CACHE_DIR', str(tmp_path / 'cache'))
    assert not core.cache_is_warm()
    assert 'compiling the core' in core.compile_notice()
    (tmp_path / 'cache' / 'core_x').mkdir(parents=True)
    (tmp_path / 'cache' / 'core_x' / 'ismc.controller_lanes-158.py311.nbi').write_bytes(b'')
    assert core.cache_is_warm() and core.compile_notice() == ''
    assert not core.cache_is_warm(('ismc.controller_lanes', 'loop._run_lanes'))


def test_the_cache_in_use_is_warm_after_a_simulation() -> None:
    from cartpend_ros.core.loop import simulate
    from cartpend_ros.core.params import Experiment

    simulate(Experiment(duration=0.01))
    assert core.cache_is_warm()
