"""Names of the run-table columns (interfaces.md), in order: the one definition.

Kept free of numba and numpy so that the analysis side (bag reading, tables) can import it
without loading the compiled core.
"""

from __future__ import annotations

BASE_COLUMNS: tuple[str, ...] = (
    't', 'x', 'theta', 'x_dot', 'theta_dot',
    'x_ref', 'theta_ref', 'x_dot_ref', 'theta_dot_ref',
    'effort_cmd', 'effort', 'attack', 'sliding_surface',
)
"""The base columns, before ``w_hat_1 ... w_hat_n``."""

SIM_EXTRA_COLUMNS: tuple[str, ...] = (
    'reference_input',  # T(t_k), N
    'attack_active',  # 1 while the attack window is open, else 0
    'delta_r_hat',  # adaptive switching gain of (36)-(37), N
    'lambda_min_M',  # smallest eigenvalue of M_k of (17)
    'tau_1', 'tau_2', 'tau_3',  # the three terms of u_k (25), N
)
"""Columns after the weights that the loop (and the graph's bag) always has."""

REALTIME_COLUMNS: tuple[str, ...] = (
    'latency',  # realtime: /joint_states k to /effort k, steady clock, s (NaN when missing)
    'late',  # realtime: 1 if /effort k arrived after step k+1 was due
    'missing',  # realtime: 1 if /effort k never arrived
)
"""Columns of realtime runs only, after the others."""


def table_columns(n: int) -> tuple[str, ...]:
    """Run-table column names of a simulated or lockstep run with n weights."""
    return BASE_COLUMNS + tuple(f'w_hat_{i + 1}' for i in range(n)) + SIM_EXTRA_COLUMNS
