"""cartpend_ros: attacked-actuator experiments on a cart-pendulum robot (ROS 2 Jazzy).

The Python API (interfaces.md)::

    from cartpend_ros import load_experiment, simulate, simulate_batch
    exp = load_experiment('config/paper.yaml', overrides={'fdi_attacker.attack.type': 'none'})
    res = simulate(exp, duration=60.0)       # res.columns['x'], res.columns['w_hat_1'], ...

Importing the package stays light: the compiled core loads on first use.
"""

from __future__ import annotations

from typing import Any

__version__ = '0.1.0'
__all__ = ['load_experiment', 'simulate', 'simulate_batch']


def __getattr__(name: str) -> Any:
    if name == 'load_experiment':
        from cartpend_ros.experiment import load_experiment

        return load_experiment
    if name in ('simulate', 'simulate_batch'):
        from cartpend_ros.core import loop

        return getattr(loop, name)
    raise AttributeError(f'module cartpend_ros has no attribute {name!r}')
