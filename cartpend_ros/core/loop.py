"""The sampled-data closed loop of model.md section 6, offline and in batches.

One compiled kernel, :func:`_run_one`, runs one experiment step by step with the same step
functions the ROS 2 nodes call (:func:`~cartpend_ros.core.ismc.controller_step`,
:func:`~cartpend_ros.core.attacks.attack_step`, :func:`~cartpend_ros.core.model.rk4_step`,
:func:`~cartpend_ros.core.signals.reference_input`). :func:`simulate_batch` stacks experiments of
the same shape along a leading batch axis and runs them in parallel (``prange``); each result is
bit-for-bit the result of :func:`simulate`, which is :func:`simulate_batch` of one.

Per step k (t_k = k dt_ns / 1e9, from the integer step):

1. e_k = x_k - r_k (plant state minus reference-model state);
2. the controller advances to t_k and computes u_k; tau_cmd = T(t_k) + u_k (feed-forward);
3. the attacker computes sigma_k from e_k; the plant receives tau_tilde = tau_cmd + sigma_k;
4. the plant integrates over [t_k, t_k + dt] with RK4, tau_tilde and omega_k held; the
   reference model advances the same way with T(t_k) held (one RK4 step, on both sides).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

from cartpend_ros.core.attacks import A_NOISE, ATTACK_CODES, Q_N, attack_step, pack_attack
from cartpend_ros.core.columns import table_columns
from cartpend_ros.core.ismc import (
    N_OUT,
    O_DR,
    O_LMIN,
    O_S,
    O_TAU1,
    O_TAU2,
    O_TAU3,
    O_U,
    P_FF,
    P_N,
    S_TAIL,
    controller_step,
    pack_controller,
)
from cartpend_ros.core.model import LINEAR, MODEL_CODES, plant_coefficients, rk4_step
from cartpend_ros.core.params import Experiment
from cartpend_ros.core.signals import (
    DIST_NOISE,
    STREAM_ATTACK,
    STREAM_DISTURBANCE,
    disturbance,
    noise_sequence,
    pack_disturbance,
    pack_reference,
    reference_input,
)

F64 = NDArray[np.float64]

@dataclass
class SimResult:
    """Result of one simulated experiment.

    ``columns`` maps each run-table column name to an array (n_steps,); ``failed`` is set when
    the loop produced a non-finite value at step ``failed_step`` (later rows are NaN).
    """

    experiment: Experiment
    columns: dict[str, F64] = field(repr=False)
    failed: bool = False
    failed_step: int | None = None
    message: str = ''

    @property
    def n_steps(self) -> int:
        """Number of rows."""
        return len(next(iter(self.columns.values()))) if self.columns else 0


@njit(cache=True)
def _run_one(n_steps: int, dt_ns: int, model: int, pc: F64, substeps: int, dp: F64,
             nc: F64, rp: F64, x0: F64, cp: F64, ckind: int, ccent: F64, cwidth: float,
             cs: F64, ap: F64, akind: int, acent: F64, awidth: float, ast: F64,
             noise_att: F64, noise_dist: F64, with_lambda: bool, sel: NDArray[np.int64],
             out: F64) -> int:
    """Run one experiment; write the selected columns ``sel`` of each row into ``out``.

    Returns -1, or the first step whose state or force is not finite (rows from there on NaN).
    """
    n = int(cp[P_N])
    ncol = 13 + n + 7
    row = np.empty(ncol)
    x = x0.copy()
    r = np.zeros(4)
    e = np.empty(4)
    k1 = np.empty(4)
    k2 = np.empty(4)
    k3 = np.empty(4)
    k4 = np.empty(4)
    tmp = np.empty(4)
    scratch = np.empty(3 * n + 4 + 3 * n * n)
    cout = np.empty(N_OUT)
    aout = np.empty(2)
    apsi = np.empty(max(int(ap[Q_N]), 1))
    dt = dt_ns / 1e9
    ff = cp[P_FF] != 0.0
    na = noise_att.shape[0]
    nd = noise_dist.shape[0]
    failed = -1
    for k in range(n_steps):
        t = (k * dt_ns) / 1e9
        for i in range(4):
            e[i] = x[i] - r[i]
        T = reference_input(rp, t)
        controller_step(k, e, cp, ckind, ccent, cwidth, cs, scratch, cout, with_lambda)
        tau_cmd = (T + cout[O_U]) if ff else cout[O_U]
        attack_step(k, e, tau_cmd, noise_att[k] if k < na else 0.0, ap, akind, acent, awidth,
                    ast, apsi, aout)
        tau = tau_cmd + aout[0]
        wd = disturbance(dp, t, e[0], noise_dist[k] if k < nd else 0.0)
        row[0] = t
        for i in range(4):
            row[1 + i] = x[i]
            row[5 + i] = r[i]
        row[9] = tau_cmd
        row[10] = tau
        row[11] = aout[0]
        row[12] = cout[O_S]
        o = S_TAIL + 4 * n  # the W_hat block of the controller state
        for i in range(n):
            row[13 + i] = cs[o + i]
        b = 13 + n
        row[b] = T
        row[b + 1] = aout[1]
        row[b + 2] = cout[O_DR]
        row[b + 3] = cout[O_LMIN]
        row[b + 4] = cout[O_TAU1]
        row[b + 5] = cout[O_TAU2]
        row[b + 6] = cout[O_TAU3]
        if not np.isfinite(tau) or not np.isfinite(cout[O_S]):
            failed = k
            break
        for j in range(sel.shape[0]):
            out[k, j] = row[sel[j]]
        rk4_step(model, pc, x, tau, wd, wd, dt, substeps, k1, k2, k3, k4, tmp)
        rk4_step(LINEAR, nc, r, T, 0.0, 0.0, dt, 1, k1, k2, k3, k4, tmp)
        finite = True
        for i in range(4):
            if not np.isfinite(x[i]):
                finite = False
        if not finite:
            failed = k + 1
            break
    if failed >= 0:
        for k in range(failed, n_steps):
            for j in range(sel.shape[0]):
                out[k, j] = np.nan
    return failed


@njit(cache=True, parallel=True)
def _run_many(n_steps: int, dt_ns: int, model: int, PC: F64, substeps: int, DP: F64, NC: F64,
              RP: F64, X0: F64, CP: F64, ckind: int, CCENT: F64, cwidth: F64, CS: F64,
              AP: F64, akind: NDArray[np.int64], ACENT: F64, awidth: F64, AST: F64,
              NA: F64, ND: F64, with_lambda: bool, sel: NDArray[np.int64], OUT: F64,
              FAILED: NDArray[np.int64]) -> None:
    for b in prange(PC.shape[0]):
        FAILED[b] = _run_one(n_steps, dt_ns, model, PC[b], substeps, DP[b], NC[b], RP[b],
                             X0[b], CP[b], ckind, CCENT[b], cwidth[b], CS[b], AP[b], akind[b],
                             ACENT[b], awidth[b], AST[b], NA[b], ND[b], with_lambda, sel,
                             OUT[b])


class _Prepared:
    """Packed arrays of one experiment, and the key of the batch group it can join."""

    def __init__(self, exp: Experiment, n_steps: int) -> None:
        self.exp = exp
        ctrl = pack_controller(exp)
        att = pack_attack(exp)
        plant = exp.plant
        self.pc = plant_coefficients(exp.robot, plant.delta_cm, plant.delta_cM)
        self.nc = plant_coefficients(exp.robot)
        self.dp = pack_disturbance(plant.disturbance)
        self.rp = pack_reference(exp.reference)
        self.x0 = np.array(exp.e0, dtype=np.float64)  # q_d(0) = q_d_dot(0) = 0
        self.cp, self.cact, self.cs = ctrl.cp, ctrl.act, ctrl.cs0.copy()
        self.ap, self.aact, self.ast = att.ap, att.act, att.as0.copy()
        self.n = ctrl.n
        a_noise = ATTACK_CODES[exp.fdi_attacker.attack.type] == A_NOISE
        d_noise = self.dp[0] == DIST_NOISE
        self.na = noise_sequence(exp.seed, STREAM_ATTACK, n_steps) if a_noise else np.zeros(0)
        self.nd = (noise_sequence(exp.seed, STREAM_DISTURBANCE, n_steps) if d_noise
                   else np.zeros(0))
        self.key = (MODEL_CODES[plant.model], plant.substeps, exp.dt_ns, self.n, self.cact.kind,
                    self.cp.shape, self.ap.shape, self.ast.shape, self.aact.centers.shape,
                    self.cact.centers.shape, self.rp.shape, self.na.shape, self.nd.shape)


def _columns_selection(n: int, record: Sequence[str] | None
                       ) -> tuple[list[str], NDArray[np.int64]]:
    names = list(table_columns(n))
    if record is None:
        return names, np.arange(len(names), dtype=np.int64)
    idx = []
    for c in record:
        if c not in names:
            from cartpend_ros.core.errors import InputError
            raise InputError(f'unknown run-table column {c!r}')
        idx.append(names.index(c))
    return list(record), np.array(idx, dtype=np.int64)


def simulate_batch(exps: Sequence[Experiment], duration: float | None = None, *,
                   record: Sequence[str] | None = None, with_lambda: bool | None = None
                   ) -> list[SimResult]:
    """Simulate many experiments, grouped along a leading batch axis and run in parallel.

    Parameters
    ----------
    exps : experiments; those that share a shape (model, substeps, dt, feature counts,
        attack-state size) go in one group.
    duration : seconds (default: each experiment's own ``duration``); a whole multiple of dt.
    record : run-table columns to keep (default: all); fewer columns, less memory.
    with_lambda : compute lambda_min(M) at every step (a small eigenvalue problem, half the
        cost of a step); default: when ``lambda_min_M`` is among the recorded columns.

    Returns
    -------
    One :class:`SimResult` per experiment, in order; each equals :func:`simulate` of the same
    experiment bit for bit. A failing experiment (non-finite values) is marked, not fatal.
    """
    results: list[SimResult | None] = [None] * len(exps)
    groups: dict[tuple[object, ...], list[tuple[int, _Prepared]]] = {}
    for i, exp in enumerate(exps):
        n_steps = exp.n_steps(duration)
        prep = _Prepared(exp, n_steps)
        groups.setdefault((n_steps, *prep.key), []).append((i, prep))
    for key, members in groups.items():
        n_steps = int(key[0])  # type: ignore[call-overload]
        first = members[0][1]
        names, sel = _columns_selection(first.n, record)
        lam = ('lambda_min_M' in names) if with_lambda is None else with_lambda
        B = len(members)
        out = np.empty((B, n_steps, len(sel)))
        failed = np.full(B, -1, dtype=np.int64)

        def stack(attr: str, ms: list[tuple[int, _Prepared]] = members) -> F64:
            return np.ascontiguousarray(np.stack([getattr(p, attr) for _, p in ms]))

        _run_many(n_steps, first.exp.dt_ns, MODEL_CODES[first.exp.plant.model],
                  stack('pc'), first.exp.plant.substeps, stack('dp'), stack('nc'), stack('rp'),
                  stack('x0'), stack('cp'), first.cact.kind,
                  np.ascontiguousarray(np.stack([p.cact.centers for _, p in members])),
                  np.array([p.cact.width for _, p in members]), stack('cs'), stack('ap'),
                  np.array([p.aact.kind for _, p in members], dtype=np.int64),
                  np.ascontiguousarray(np.stack([p.aact.centers for _, p in members])),
                  np.array([p.aact.width for _, p in members]), stack('ast'), stack('na'),
                  stack('nd'), lam, sel, out, failed)
        for b, (i, prep) in enumerate(members):
            cols = {name: out[b, :, j] for j, name in enumerate(names)}
            f = int(failed[b])
            msg = (f'non-finite values at step {f} (t = {f * prep.exp.dt_ns / 1e9:g} s)'
                   if f >= 0 else '')
            results[i] = SimResult(prep.exp, cols, f >= 0, f if f >= 0 else None, msg)
    return [r for r in results if r is not None]


def simulate(exp: Experiment, duration: float | None = None, *,
             record: Sequence[str] | None = None, with_lambda: bool | None = None
             ) -> SimResult:
    """Simulate one experiment (model.md section 6); ``simulate_batch`` of one."""
    return simulate_batch([exp], duration, record=record, with_lambda=with_lambda)[0]
