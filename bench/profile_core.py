"""Where the time of the compiled closed loop goes, and prototypes of speed-ups (bench only).

:func:`profile` measures, per control step of the paper experiment, the cost of each piece the
loop calls (each in its own compiled loop over the inputs of a real paper run): the controller
step with and without lambda_min(M), lambda_min_sym alone, Psi = tanh, one RK4 step of the
linear plant, the attack step, T(t) and omega; and the cost of recording all 25 run-table columns
instead of three. It then runs :func:`proto_run_many`, a copy of the core's batch kernel with
optional changes, and checks each change is bit-for-bit the core's result before timing it:

- ``shared_ref``: the reference model (5) and T(t_k) are the same for every experiment of a
  batch that shares the reference parameters: integrate them once, not once per experiment;
- ``reuse_psi``: the paper attacker's Psi is the controller's Psi of the same e_k: reuse the
  controller's features instead of a second tanh of e_k;
- ``lambda_stride``: lambda_min(M) every ``s`` steps (NaN in between) instead of every step;
- ``newton``: lambda_min(M) by Newton's method on det(M - lambda I) from below, warm-started at
  the previous step's value (:func:`lambda_min_newton`), instead of cyclic Jacobi from scratch;
  not bit-for-bit (it agrees with lambda_min_sym to a few ulps of ||M||, checked).

Nothing here changes the core; the figures say what a change to the core would buy.
"""

from __future__ import annotations

import resource
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

from cartpend_ros.core.activations import psi_eval
from cartpend_ros.core.attacks import Q_DELTA, Q_W, attack_step
from cartpend_ros.core.ismc import (
    N_OUT,
    O_LMIN,
    O_S,
    O_U,
    P_FF,
    P_N,
    S_TAIL,
    controller_step,
    lambda_min_sym,
)
from cartpend_ros.core.loop import _Prepared, simulate, simulate_batch
from cartpend_ros.core.model import LINEAR, rk4_step
from cartpend_ros.core.params import Experiment
from cartpend_ros.core.signals import disturbance, reference_input

F64 = NDArray[np.float64]
PAPER = Experiment(name='paper')


def _cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _median(fn: Callable[[], Any], repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


# --- component loops ---------------------------------------------------------------------------

@njit(cache=True)
def _t_controller(E: F64, cp: F64, kind: int, cent: F64, width: float, cs0: F64,
                  with_lambda: bool, Ms: F64) -> float:
    n = int(cp[P_N])
    cs = cs0.copy()
    scratch = np.empty(3 * n + 4 + 3 * n * n)
    out = np.empty(N_OUT)
    acc = 0.0
    o_M = S_TAIL + 6 * n
    for k in range(E.shape[0]):
        controller_step(k, E[k], cp, kind, cent, width, cs, scratch, out, with_lambda)
        acc += out[O_U]
        if Ms.shape[0] > 0:
            for i in range(n * n):
                Ms[k, i] = cs[o_M + i]
    return acc


@njit(cache=True)
def _t_lambda(Ms: F64, n: int) -> float:
    work = np.empty(n * n)
    acc = 0.0
    for k in range(Ms.shape[0]):
        acc += lambda_min_sym(Ms[k], n, work)
    return acc


@njit(cache=True)
def _jacobi_sweeps(Ms: F64, n: int) -> F64:
    """Sweeps cyclic Jacobi needs per matrix (the stopping rule of lambda_min_sym)."""
    out = np.zeros(Ms.shape[0])
    w = np.empty(n * n)
    for k in range(Ms.shape[0]):
        for i in range(n * n):
            w[i] = Ms[k, i]
        scale = 0.0
        for i in range(n * n):
            scale += w[i] * w[i]
        if scale == 0.0:
            continue
        sweeps = 0
        for _ in range(60):
            off = 0.0
            for p in range(n):
                for q in range(p + 1, n):
                    off += w[p * n + q] ** 2
            if off <= 1e-32 * scale:
                break
            sweeps += 1
            for p in range(n):
                for q in range(p + 1, n):
                    apq = w[p * n + q]
                    if apq == 0.0:
                        continue
                    theta = (w[q * n + q] - w[p * n + p]) / (2.0 * apq)
                    t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + np.sqrt(theta**2 + 1))
                    c = 1.0 / np.sqrt(t * t + 1.0)
                    s = t * c
                    for r in range(n):
                        arp, arq = w[r * n + p], w[r * n + q]
                        w[r * n + p] = c * arp - s * arq
                        w[r * n + q] = s * arp + c * arq
                    for r in range(n):
                        apr, aqr = w[p * n + r], w[q * n + r]
                        w[p * n + r] = c * apr - s * aqr
                        w[q * n + r] = s * apr + c * aqr
        out[k] = sweeps
    return out


@njit(cache=True)
def _t_psi(E: F64, cent: F64) -> float:
    out = np.empty(4)
    acc = 0.0
    for k in range(E.shape[0]):
        psi_eval(0, cent, 1.0, E[k], out)
        acc += out[0]
    return acc


@njit(cache=True)
def _t_rk4(E: F64, pc: F64) -> float:
    x = np.empty(4)
    k1, k2, k3, k4, tmp = np.empty(4), np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    acc = 0.0
    for k in range(E.shape[0]):
        for i in range(4):
            x[i] = E[k, i]
        rk4_step(LINEAR, pc, x, 1.0, 0.01, 0.01, 1e-3, 1, k1, k2, k3, k4, tmp)
        acc += x[0]
    return acc


@njit(cache=True)
def _t_attack(E: F64, ap: F64, cent: F64, ast0: F64) -> float:
    ast = ast0.copy()
    psi = np.empty(4)
    out = np.empty(2)
    acc = 0.0
    for k in range(E.shape[0]):
        attack_step(k, E[k], 1.0, 0.0, ap, 0, cent, 1.0, ast, psi, out)
        acc += out[0]
    return acc


@njit(cache=True)
def _t_signals(E: F64, rp: F64, dp: F64) -> float:
    acc = 0.0
    for k in range(E.shape[0]):
        t = k * 1e-3
        acc += reference_input(rp, t) + disturbance(dp, t, E[k, 0], 0.0)
    return acc


@njit(cache=True)
def _ldl_trinv(M: F64, n: int, lam: float, work: F64) -> float:
    """tr((M - lam I)^-1) by an LDL^T factorization in ``work``; -1 if not positive definite."""
    for i in range(n * n):
        work[i] = M[i]
    for i in range(n):
        work[i * n + i] -= lam
    # LDL^T in place: unit lower L below the diagonal, D on the diagonal
    for j in range(n):
        d = work[j * n + j]
        for k in range(j):
            d -= work[j * n + k] * work[j * n + k] * work[k * n + k]
        if not d > 0.0:
            return -1.0
        work[j * n + j] = d
        for i in range(j + 1, n):
            s = work[i * n + j]
            for k in range(j):
                s -= work[i * n + k] * work[j * n + k] * work[k * n + k]
            work[i * n + j] = s / d
    # tr(A^-1) = sum_j sum_i (L^-1)_ij^2 / d_i, column by column of L^-1
    tr = 0.0
    col = np.empty(n)
    for j in range(n):
        for i in range(n):
            col[i] = 0.0
        col[j] = 1.0
        for i in range(j + 1, n):
            s = 0.0
            for k in range(j, i):
                s -= work[i * n + k] * col[k]
            col[i] = s
        for i in range(j, n):
            tr += col[i] * col[i] / work[i * n + i]
    return tr


@njit(cache=True)
def lambda_min_newton(M: F64, n: int, lam0: float, work: F64, jac: F64) -> float:
    """Smallest eigenvalue of the symmetric positive semi-definite M (flat): Newton's method on
    det(M - lam I) from below, lam <- lam + 1 / tr((M - lam I)^-1), started at ``lam0`` (the
    previous step's value, shrunk) or at 0; falls back to lambda_min_sym when M - lam0 I is not
    positive definite at 0 (M singular)."""
    lam = lam0
    tr = _ldl_trinv(M, n, lam, work)
    if tr < 0.0:
        lam = 0.0
        tr = _ldl_trinv(M, n, lam, work)
        if tr < 0.0:
            return lambda_min_sym(M, n, jac)
    for _ in range(50):
        step = 1.0 / tr
        nxt = lam + step
        if step <= 1e-16 * nxt:
            return nxt
        t2 = _ldl_trinv(M, n, nxt, work)
        if t2 < 0.0:  # rounding put nxt past lambda_min: lam is as close as it gets
            return nxt
        lam, tr = nxt, t2
    return lam


@njit(cache=True)
def _t_newton(Ms: F64, n: int, out: F64) -> float:
    work = np.empty(n * n)
    jac = np.empty(n * n)
    lam = 0.0
    acc = 0.0
    for k in range(Ms.shape[0]):
        lam = lambda_min_newton(Ms[k], n, 0.999 * lam, work, jac)
        out[k] = lam
        acc += lam
    return acc


@njit(cache=True)
def _lambda_all(Ms: F64, n: int, out: F64) -> None:
    work = np.empty(n * n)
    for k in range(Ms.shape[0]):
        out[k] = lambda_min_sym(Ms[k], n, work)


# --- prototype kernel: the core's _run_one with optional changes ------------------------------

@njit(cache=True)
def proto_reference(n_steps: int, dt_ns: int, nc: F64, rp: F64) -> tuple[F64, F64]:
    """The reference model's states r_k (n, 4) and T(t_k) (n,), integrated once."""
    R = np.empty((n_steps, 4))
    T = np.empty(n_steps)
    r = np.zeros(4)
    k1, k2, k3, k4, tmp = np.empty(4), np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    dt = dt_ns / 1e9
    for k in range(n_steps):
        t = (k * dt_ns) / 1e9
        T[k] = reference_input(rp, t)
        for i in range(4):
            R[k, i] = r[i]
        rk4_step(LINEAR, nc, r, T[k], 0.0, 0.0, dt, 1, k1, k2, k3, k4, tmp)
    return R, T


@njit(cache=True)
def _proto_one(n_steps: int, dt_ns: int, model: int, pc: F64, substeps: int, dp: F64,
               nc: F64, rp: F64, x0: F64, cp: F64, ckind: int, ccent: F64, cwidth: float,
               cs: F64, ap: F64, akind: int, acent: F64, awidth: float, ast: F64,
               noise_att: F64, noise_dist: F64, with_lambda: bool, sel: NDArray[np.int64],
               out: F64, R: F64, TT: F64, reuse_psi: bool, stride: int, newton: bool) -> int:
    n = int(cp[P_N])
    ncol = 13 + n + 8
    row = np.empty(ncol)
    x = x0.copy()
    r = np.zeros(4)
    e = np.empty(4)
    k1, k2, k3, k4, tmp = np.empty(4), np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    scratch = np.empty(3 * n + 4 + 3 * n * n)
    work = np.empty(n * n)
    jac = np.empty(n * n)
    lam_prev = 0.0
    cout = np.empty(N_OUT)
    aout = np.empty(2)
    apsi = np.empty(n)
    dt = dt_ns / 1e9
    ff = cp[P_FF] != 0.0
    na = noise_att.shape[0]
    nd = noise_dist.shape[0]
    shared = R.shape[0] > 0
    o_M = S_TAIL + 6 * n
    failed = -1
    for k in range(n_steps):
        t = (k * dt_ns) / 1e9
        if shared:
            for i in range(4):
                r[i] = R[k, i]
            T = TT[k]
        else:
            T = reference_input(rp, t)
        for i in range(4):
            e[i] = x[i] - r[i]
        lam_now = with_lambda and stride == 1 and not newton
        controller_step(k, e, cp, ckind, ccent, cwidth, cs, scratch, cout, lam_now)
        if with_lambda and newton:
            lam_prev = lambda_min_newton(cs[o_M:o_M + n * n], n, 0.999 * lam_prev, work, jac)
            cout[O_LMIN] = lam_prev
        elif with_lambda and stride > 1:
            cout[O_LMIN] = (lambda_min_sym(cs[o_M:o_M + n * n], n, work) if k % stride == 0
                            else np.nan)
        tau_cmd = (T + cout[O_U]) if ff else cout[O_U]
        if reuse_psi:
            s = 0.0
            for i in range(n):
                s += scratch[i] * ap[Q_W + i]
            aout[0] = s + ap[Q_DELTA]
            aout[1] = 1.0
        else:
            attack_step(k, e, tau_cmd, noise_att[k] if k < na else 0.0, ap, akind, acent,
                        awidth, ast, apsi, aout)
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
        o = S_TAIL + 4 * n
        for i in range(n):
            row[13 + i] = cs[o + i]
        b = 13 + n
        row[b] = T
        row[b + 1] = aout[1]
        row[b + 2] = cout[6]
        row[b + 3] = cout[O_LMIN]
        row[b + 4] = cout[1]
        row[b + 5] = cout[2]
        row[b + 6] = cout[3]
        row[b + 7] = wd
        if not np.isfinite(tau) or not np.isfinite(cout[O_S]):
            failed = k
            break
        for j in range(sel.shape[0]):
            out[k, j] = row[sel[j]]
        rk4_step(model, pc, x, tau, wd, wd, dt, substeps, k1, k2, k3, k4, tmp)
        if not shared:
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
def _proto_many(n_steps: int, dt_ns: int, model: int, PC: F64, substeps: int, DP: F64,
                NC: F64, RP: F64, X0: F64, CP: F64, ckind: int, CCENT: F64, cwidth: F64,
                CS: F64, AP: F64, akind: NDArray[np.int64], ACENT: F64, awidth: F64, AST: F64,
                NA: F64, ND: F64, with_lambda: bool, sel: NDArray[np.int64], OUT: F64,
                FAILED: NDArray[np.int64], R: F64, TT: F64, reuse_psi: bool,
                stride: int, newton: bool) -> None:
    for b in prange(PC.shape[0]):
        FAILED[b] = _proto_one(n_steps, dt_ns, model, PC[b], substeps, DP[b], NC[b], RP[b],
                               X0[b], CP[b], ckind, CCENT[b], cwidth[b], CS[b], AP[b],
                               akind[b], ACENT[b], awidth[b], AST[b], NA[b], ND[b],
                               with_lambda, sel, OUT[b], R, TT, reuse_psi, stride, newton)


def proto_run_many(exps: list[Experiment], record: list[str], with_lambda: bool, *,
                   shared_ref: bool = False, reuse_psi: bool = False, stride: int = 1,
                   newton: bool = False) -> F64:
    """The batch kernel with the prototype changes, for experiments of one shape (paper-like:
    nn attack with the controller's Psi, one reference). Returns OUT (B, n_steps, len(record))."""
    from cartpend_ros.core.loop import _columns_selection

    n_steps = exps[0].n_steps()
    preps = [_Prepared(e, n_steps) for e in exps]
    p0 = preps[0]
    _, sel = _columns_selection(p0.n, record)
    B = len(preps)
    out = np.empty((B, n_steps, len(sel)))
    failed = np.full(B, -1, dtype=np.int64)

    def stack(attr: str) -> F64:
        return np.ascontiguousarray(np.stack([getattr(p, attr) for p in preps]))

    if shared_ref:
        R, TT = proto_reference(n_steps, exps[0].dt_ns, p0.nc, p0.rp)
    else:
        R, TT = np.zeros((0, 4)), np.zeros(0)
    _proto_many(n_steps, exps[0].dt_ns, 0, stack('pc'), 1, stack('dp'), stack('nc'),
                stack('rp'), stack('x0'), stack('cp'), p0.cact.kind,
                np.ascontiguousarray(np.stack([p.cact.centers for p in preps])),
                np.array([p.cact.width for p in preps]), stack('cs'), stack('ap'),
                np.array([p.aact.kind for p in preps], dtype=np.int64),
                np.ascontiguousarray(np.stack([p.aact.centers for p in preps])),
                np.array([p.aact.width for p in preps]), stack('ast'), stack('na'),
                stack('nd'), with_lambda, sel, out, failed, R, TT, reuse_psi, stride, newton)
    if np.any(failed >= 0):
        msg = 'prototype run failed'
        raise RuntimeError(msg)
    return out


# --- the profile -----------------------------------------------------------------------------

def profile(quick: bool = False, repeats: int = 3) -> dict[str, Any]:
    from bench_core import RECORD, batch_experiments

    res = simulate(PAPER)
    c = res.columns
    E = np.ascontiguousarray(np.stack([c['x'] - c['x_ref'], c['theta'] - c['theta_ref'],
                                       c['x_dot'] - c['x_dot_ref'],
                                       c['theta_dot'] - c['theta_dot_ref']], axis=1))
    n_steps = E.shape[0]
    prep = _Prepared(PAPER, n_steps)
    cent = np.zeros((4, 4))
    Ms = np.empty((n_steps, 16))
    _t_controller(E, prep.cp, 0, cent, 1.0, prep.cs, False, Ms)  # also fills Ms
    none = np.empty((0, 16))

    per_step: dict[str, float] = {}

    def put(name: str, fn: Callable[[], Any]) -> None:
        fn()  # compile / load
        per_step[name] = _median(fn, repeats) / n_steps * 1e9

    put('simulate_3_columns_with_lambda',
        lambda: simulate(PAPER, record=RECORD, with_lambda=True))
    put('simulate_3_columns_without_lambda',
        lambda: simulate(PAPER, record=RECORD, with_lambda=False))
    put('simulate_all_columns_with_lambda', lambda: simulate(PAPER, with_lambda=True))
    put('controller_step_with_lambda',
        lambda: _t_controller(E, prep.cp, 0, cent, 1.0, prep.cs, True, none))
    put('controller_step_without_lambda',
        lambda: _t_controller(E, prep.cp, 0, cent, 1.0, prep.cs, False, none))
    put('lambda_min_sym', lambda: _t_lambda(Ms, 4))
    lam_newton = np.empty(n_steps)
    put('lambda_min_newton (prototype, warm start)', lambda: _t_newton(Ms, 4, lam_newton))
    lam_jacobi = np.empty(n_steps)
    _lambda_all(Ms, 4, lam_jacobi)
    newton_err = float(np.max(np.abs(lam_newton - lam_jacobi)
                              / (np.linalg.norm(Ms, axis=1) + 1e-300)))
    if not newton_err < 1e-14:
        msg = f'newton lambda prototype is inaccurate: {newton_err:g} of ||M||'
        raise RuntimeError(msg)
    put('psi_tanh', lambda: _t_psi(E, cent))
    put('rk4_step_linear', lambda: _t_rk4(E, prep.pc))
    put('attack_step_nn', lambda: _t_attack(E, prep.ap, cent, prep.ast))
    put('reference_and_disturbance', lambda: _t_signals(E, prep.rp, prep.dp))
    sweeps = _jacobi_sweeps(Ms, 4)[1:]
    total = per_step['simulate_3_columns_with_lambda']
    fractions = {
        'lambda_min': per_step['lambda_min_sym'] / total,
        'tanh (controller + attacker)': 2 * per_step['psi_tanh'] / total,
        'rk4 (plant + reference)': 2 * per_step['rk4_step_linear'] / total,
        'controller without lambda (incl. 1 tanh)':
            per_step['controller_step_without_lambda'] / total,
        'attack step (incl. 1 tanh)': per_step['attack_step_nn'] / total,
        'T(t) and omega': per_step['reference_and_disturbance'] / total,
        'memory writes (all 25 columns minus 3)':
            (per_step['simulate_all_columns_with_lambda'] - total) / total,
    }

    # prototypes, bit-for-bit against the core, then timed on a batch
    n_b = 40 if quick else 100  # the rate per experiment does not depend on N beyond the cores
    exps = batch_experiments(n_b)
    check = exps[:4]
    core = simulate_batch(check, record=RECORD)
    variants: dict[str, dict[str, Any]] = {
        'core (simulate_batch)': {},
        'prototype, unchanged': {'kernel': True},
        'shared_ref': {'kernel': True, 'shared_ref': True},
        'shared_ref + reuse_psi': {'kernel': True, 'shared_ref': True, 'reuse_psi': True},
        'shared_ref + reuse_psi + newton lambda': {'kernel': True, 'shared_ref': True,
                                                   'reuse_psi': True, 'newton': True},
    }
    proto: dict[str, Any] = {'N': n_b, 'duration_s': PAPER.duration}
    runs: dict[str, Callable[[], Any]] = {}
    for wl in (True, False):
        for name, opt in variants.items():
            if 'newton' in opt and not wl:
                continue
            kw = {k: v for k, v in opt.items() if k != 'kernel'}
            label = f'{name}, {"with" if wl else "without"} lambda'
            if opt.get('kernel'):
                got = proto_run_many(check, RECORD, wl, **kw)
                want = np.stack([np.stack([r.columns[k] for k in RECORD], axis=1)
                                 for r in (core if wl else simulate_batch(
                                     check, record=RECORD, with_lambda=False))])
                if not np.array_equal(got, want):
                    msg = f'prototype {name} is not bit-for-bit the core'
                    raise RuntimeError(msg)
                runs[label] = (lambda kw=kw, wl=wl: proto_run_many(exps, RECORD, wl, **kw))
            else:
                runs[label] = (lambda wl=wl: simulate_batch(exps, record=RECORD,
                                                            with_lambda=wl))
    # lambda every 10 steps (the column then has NaN between samples: not bit-for-bit)
    rec_l = [*RECORD, 'lambda_min_M']
    got = proto_run_many(check[:1], rec_l, True, shared_ref=True, reuse_psi=True, stride=10)
    full = simulate(check[0], record=rec_l).columns['lambda_min_M']
    if not np.array_equal(got[0, ::10, 3], full[::10]):
        msg = 'lambda stride prototype differs from the core at the sampled steps'
        raise RuntimeError(msg)
    runs['shared_ref + reuse_psi + lambda every 10 steps'] = (
        lambda: proto_run_many(exps, RECORD, True, shared_ref=True, reuse_psi=True, stride=10))
    # round robin, so that a change of the machine's load hits every variant alike
    walls: dict[str, list[float]] = {k: [] for k in runs}
    cpus: dict[str, list[float]] = {k: [] for k in runs}
    for fn in runs.values():
        fn()  # compile / load
    for _ in range(repeats):
        for label, fn in runs.items():
            c0, t0 = _cpu(), time.perf_counter()
            fn()
            walls[label].append(time.perf_counter() - t0)
            cpus[label].append(_cpu() - c0)
    for label in runs:
        wall, cpu = statistics.median(walls[label]), statistics.median(cpus[label])
        proto[label] = {'wall_s': wall, 'cpu_s': cpu,
                        'sim_s_per_wall_s': n_b * PAPER.duration / wall,
                        'sim_s_per_cpu_s': n_b * PAPER.duration / cpu}
    # thread scaling of the core batch kernel
    import numba

    threads = {}
    for nt in range(1, numba.config.NUMBA_NUM_THREADS + 1):
        numba.set_num_threads(nt)
        sub = exps[:max(10, n_b // 10)]
        wall = _median(lambda sub=sub: simulate_batch(sub, record=RECORD, with_lambda=False),
                       repeats)
        threads[nt] = len(sub) * PAPER.duration / wall
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)

    md = ['Per-step cost (ns, median; paper run, 60 000 steps):', '',
          '| piece | ns per step | share of simulate (3 columns, with lambda) |',
          '|---|---:|---:|']
    share = {'lambda_min_sym': fractions['lambda_min'],
             'psi_tanh': per_step['psi_tanh'] / total,
             'rk4_step_linear': per_step['rk4_step_linear'] / total}
    for k, v in per_step.items():
        s = share.get(k)
        md.append(f'| {k} | {v:.0f} | {"" if s is None else f"{100 * s:.0f} % (x1)"} |')
    md += ['', 'Shares of one simulate step: ' + ', '.join(
        f'{k} {100 * v:.0f} %' for k, v in fractions.items()),
        f'Jacobi sweeps per lambda_min: median {np.median(sweeps):.0f}, max {sweeps.max():.0f}',
        f'Newton prototype vs lambda_min_sym along the run: max |difference| = '
        f'{newton_err:.1e} ||M||',
        '', f'Prototypes (N = {n_b}, 60 s each, record t, x, theta; bit-for-bit checked):', '',
        '| kernel | wall (s) | sim s per wall s | sim s per CPU s |', '|---|---:|---:|---:|']
    for k, v in proto.items():
        if isinstance(v, dict):
            md.append(f'| {k} | {v["wall_s"]:.2f} | {v["sim_s_per_wall_s"]:.0f} | '
                      f'{v["sim_s_per_cpu_s"]:.0f} |')
    md += ['', 'Thread scaling (core, without lambda): ' + ', '.join(
        f'{k} thread(s) {v:.0f} sim s per wall s' for k, v in threads.items())]
    return {'per_step_ns': per_step, 'fractions': fractions,
            'jacobi_sweeps_median': float(np.median(sweeps)),
            'jacobi_sweeps_max': float(sweeps.max()), 'newton_max_diff_rel_norm_M': newton_err,
            'prototypes': proto,
            'threads': threads, 'markdown': '\n'.join(md)}


if __name__ == '__main__':
    import sys

    prof = profile(quick='--quick' in sys.argv)
    print(prof['markdown'])
