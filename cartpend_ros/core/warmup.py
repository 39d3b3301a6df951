"""Compile every kernel of the core into its cache ahead of the first run.

    python -m cartpend_ros.core.warmup

``make setup`` runs it, so that neither the first ``make run`` nor the nodes started by hand
nor the first ``cartpend sim`` compile. It calls each compiled entry point once, on short
experiments: the closed loop (:func:`~cartpend_ros.core.loop.simulate`, one lane) and its
batch (several lanes, every control law), the per-node steppers of
:mod:`cartpend_ros.core.runtime` and the attack detector's step.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace

import numpy as np

from cartpend_ros.core import cache_dir, cache_is_warm
from cartpend_ros.core.params import Experiment


def warm_cache() -> float:
    """Compile (or load) every kernel; returns the wall time it took, in s."""
    from cartpend_ros.core.detection import Detector
    from cartpend_ros.core.loop import simulate, simulate_batch
    from cartpend_ros.core.params import CONTROLS
    from cartpend_ros.core.runtime import AttackerRuntime, ControllerRuntime, PlantSim

    t0 = time.perf_counter()
    base = Experiment(duration=0.01)
    simulate(base)
    simulate_batch([_with_control(base, c) for c in CONTROLS] * 2)
    simulate_batch([base, base], record=('x', 'theta'))
    e0 = np.array(base.e0, dtype=np.float64)
    ControllerRuntime(base).step(0, 0.0, e0)
    AttackerRuntime(base, 1).step(0, np.zeros(4), np.zeros(4), 0.0)
    PlantSim(base, 1).advance(0, 0.0, 0.0)
    Detector(base).advance(e0, np.zeros(4), np.zeros(4), 0.0)
    return time.perf_counter() - t0


def _with_control(exp: Experiment, control: str) -> Experiment:
    return replace(exp, ismc_controller=replace(exp.ismc_controller, control=control))


def main() -> int:
    """Console entry: warm the cache and say where it is."""
    cold = not cache_is_warm()
    if cold:
        print('compiling the core into its cache (once per version of the core sources) ...',
              file=sys.stderr, flush=True)
    seconds = warm_cache()
    print(f'core cache {"compiled" if cold else "already warm"} in {seconds:.1f} s: '
          f'{cache_dir()}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
