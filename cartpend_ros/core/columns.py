"""Names of the run-table columns (interfaces.md), in order: the one definition.

Kept free of numba and numpy so that the analysis side (bag reading, tables) can import it
without loading the compiled core. The ``COL_*`` and ``EXTRA_*`` integers are the positions of
the columns in a row of :func:`table_columns`, computed from the names: the compiled loop writes
its rows with them, so a column moved or added here moves in the loop's rows too.
"""

from __future__ import annotations

STATE_COLUMNS: tuple[str, ...] = ('x', 'theta', 'x_dot', 'theta_dot')
"""The plant state x_k, in the order of the state vector (:mod:`cartpend_ros.core.model`)."""

REFERENCE_COLUMNS: tuple[str, ...] = ('x_ref', 'theta_ref', 'x_dot_ref', 'theta_dot_ref')
"""The reference-model state r_k, in the same order."""

BASE_COLUMNS: tuple[str, ...] = (
    't', *STATE_COLUMNS, *REFERENCE_COLUMNS,
    'effort_cmd', 'effort', 'attack', 'sliding_surface',
)
"""The base columns, before ``w_hat_1 ... w_hat_n``."""

SIM_EXTRA_COLUMNS: tuple[str, ...] = (
    'reference_input',  # T(t_k), N
    'attack_active',  # 1 while the attack window is open, else 0
    'delta_r_hat',  # adaptive switching gain of (36)-(37), N
    'lambda_min_M',  # smallest eigenvalue of M_k of (17)
    'tau_1', 'tau_2', 'tau_3',  # the three terms of u_k (25), N
    'effort_applied',  # the force the actuator applied over [t_k, t_k + dt], N
    'saturated',  # 1 when the actuator's force limit clipped the command of step k
    'x_meas', 'theta_meas', 'x_dot_meas', 'theta_dot_meas',  # y_k, what the sensors measured
    # y_c,k, what the controller received: y_k unless fdi_attacker.sensor_attack changed it
    'x_ctrl', 'theta_ctrl', 'x_dot_ctrl', 'theta_dot_ctrl',
)
"""Columns after the weights that the loop (and the graph's bag) always has."""

DETECTOR_COLUMNS: tuple[str, ...] = (
    'residual_x', 'residual_theta', 'residual_x_dot', 'residual_theta_dot',  # r_k, m ... rad/s
    'detector_z',  # z_k = r_k^T Sigma^-1 r_k, the normalized residual
    'detector_chi2',  # the chi2 test's statistic: the sum of z over the last N steps
    'detector_cusum',  # the CUSUM test's statistic g_k
    'sigma_hat',  # the estimator's attack estimate Psi(e_k) W_hat_k, N (test on |sigma_hat|)
    'alarm_chi2', 'alarm_cusum', 'alarm_sigma_hat',  # 1 while the test alarms, else 0
)
"""The attack detector's columns (core/detection.py, the ``attack_detector`` node), after the
loop's: computed by the loop's kernel at each step (the detector only observes), published by
the node in the graph (NaN in a bag recorded without it)."""

REALTIME_COLUMNS: tuple[str, ...] = (
    'latency',  # realtime: /joint_states k to /effort k, steady clock, s (NaN when missing)
    'late',  # realtime: 1 if /effort k arrived after step k+1 was due
    'missing',  # realtime: 1 if /effort k never arrived
)
"""Columns of realtime runs only, after the others."""


def w_hat_name(i: int) -> str:
    """Column (and label) of the i-th weight estimate, 1-based as in the paper: ``w_hat_1``."""
    return f'w_hat_{i}'


def weight_columns(n: int) -> tuple[str, ...]:
    """``w_hat_1 ... w_hat_n``."""
    return tuple(w_hat_name(i + 1) for i in range(n))


def loop_columns(n: int) -> tuple[str, ...]:
    """The run table without the detector's columns, n weights."""
    return BASE_COLUMNS + weight_columns(n) + SIM_EXTRA_COLUMNS


def table_columns(n: int) -> tuple[str, ...]:
    """Run-table column names of a simulated or lockstep run with n weights."""
    return loop_columns(n) + DETECTOR_COLUMNS


# Positions in a row of loop_columns(n): base columns directly, the weights from COL_W_HAT,
# the columns after them at COL_W_HAT + n + EXTRA_*; a row has COL_W_HAT + n + N_EXTRA columns.
COL_T = BASE_COLUMNS.index('t')
COL_STATE = tuple(BASE_COLUMNS.index(c) for c in STATE_COLUMNS)
COL_REFERENCE = tuple(BASE_COLUMNS.index(c) for c in REFERENCE_COLUMNS)
COL_EFFORT_CMD = BASE_COLUMNS.index('effort_cmd')
COL_EFFORT = BASE_COLUMNS.index('effort')
COL_ATTACK = BASE_COLUMNS.index('attack')
COL_SLIDING_SURFACE = BASE_COLUMNS.index('sliding_surface')
COL_W_HAT = len(BASE_COLUMNS)
EXTRA_REFERENCE_INPUT = SIM_EXTRA_COLUMNS.index('reference_input')
EXTRA_ATTACK_ACTIVE = SIM_EXTRA_COLUMNS.index('attack_active')
EXTRA_DELTA_R_HAT = SIM_EXTRA_COLUMNS.index('delta_r_hat')
EXTRA_LAMBDA_MIN = SIM_EXTRA_COLUMNS.index('lambda_min_M')
EXTRA_TAU_1 = SIM_EXTRA_COLUMNS.index('tau_1')
EXTRA_TAU_2 = SIM_EXTRA_COLUMNS.index('tau_2')
EXTRA_TAU_3 = SIM_EXTRA_COLUMNS.index('tau_3')
EXTRA_EFFORT_APPLIED = SIM_EXTRA_COLUMNS.index('effort_applied')
EXTRA_SATURATED = SIM_EXTRA_COLUMNS.index('saturated')
EXTRA_MEASURED = tuple(SIM_EXTRA_COLUMNS.index(f'{c}_meas') for c in STATE_COLUMNS)
EXTRA_RECEIVED = tuple(SIM_EXTRA_COLUMNS.index(f'{c}_ctrl') for c in STATE_COLUMNS)
N_EXTRA = len(SIM_EXTRA_COLUMNS)
