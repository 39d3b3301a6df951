#!/usr/bin/env python3
"""Where a control step of the batch kernel spends its time (the paper experiment).

    python bench/profile_core.py [--quick]

Each piece of a step is timed in its own compiled loop, per lane-step (one experiment, one
step), with 1 lane (how ``simulate`` and the nodes call it) and with ``LANES`` lanes (how
``simulate_batch`` steps the experiments of a thread together):

- ``controller_lanes`` without lambda_min (filters, M, N, the W_hat solve, Psi);
- lambda_min(M): the warm-started Newton the controller uses (``lambda_min_lanes``, with 1
  and ``LANES`` lanes) and cyclic Jacobi from scratch (``lambda_min_sym``, its fallback), on
  the M of a paper run (copying M into the lanes included);
- ``rk4_lanes`` of the linear plant (two per step: the plant and the reference model);
- ``attack_step`` (nn, with its own Psi) and ``attack_from_psi`` (Psi passed on);
- the whole batch kernel (``simulate_batch``, one thread) one feature at a time: the bare
  step, lambda_min(M), the streamed metrics, recording t, x, theta, recording every column
  (:func:`batch_profile`; ``--batch`` runs only this);
- the same kernel on the same 256 experiments cut into tiles of 16 to 256 lanes (a sweep's
  step: metrics streamed, lambda_min; :func:`lanes_profile`; ``--lanes`` runs only this): what
  a step costs whatever its width (the loop set-up of each equation, the shared reference
  model) is shared by the lanes of a tile.

``bench/bench_core.py`` calls :func:`profile` unless ``--no-profile``; run alone it prints the
table. Figures move with the load of the machine; compare pieces of one run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cartpend_ros.core.attacks import attack_from_psi, attack_step, pack_attack  # noqa: E402
from cartpend_ros.core.columns import loop_columns  # noqa: E402
from cartpend_ros.core.eigen import (  # noqa: E402
    jacobi_scratch_size,
    lambda_min_lanes,
    lambda_min_sym,
    newton_scratch_rows,
)
from cartpend_ros.core.ismc import (  # noqa: E402
    N_OUT,
    controller_lanes,
    lane_scratch_rows,
    m_view,
    pack_controller,
)
from cartpend_ros.core.loop import LANES  # noqa: E402
from cartpend_ros.core.model import LINEAR, plant_coefficients, rk4_lanes  # noqa: E402
from cartpend_ros.experiment import load_experiment  # noqa: E402

F64 = NDArray[np.float64]


@njit(cache=True)
def _t_controller(steps: int, CP: F64, kind: int, CENT: F64, WID: F64, CS: F64) -> float:
    nb = CP.shape[1]
    n = CENT.shape[1]
    E = np.empty((4, nb))
    SC = np.empty((lane_scratch_rows(n), nb))
    OUT = np.empty((N_OUT, nb))
    LW = np.empty(jacobi_scratch_size(n))
    acc = 0.0
    for k in range(steps):
        for i in range(4):
            for b in range(nb):
                E[i, b] = 0.1 * ((k + 7 * i + 3 * b) % 17 - 8) / 8.0
        controller_lanes(k, E, CP, kind, CENT, WID, CS, SC, OUT, LW, False)
        acc += OUT[0, 0]
    return acc


@njit(cache=True)
def _t_rk4(steps: int, C: F64, X: F64) -> float:
    nb = X.shape[1]
    K = np.empty((20, nb))
    TAU = np.full(nb, 0.5)
    W = np.full(nb, 0.01)
    for _ in range(steps):
        rk4_lanes(LINEAR, C, X, TAU, W, W, 1e-3, 1, K)
    return X[0, 0]


@njit(cache=True)
def _t_newton(Ms: F64, n: int, g: float, nb: int, out: F64) -> None:
    """lambda_min_lanes along the run, the same M in each of nb lanes."""
    nn = n * n
    MS = np.empty((nn, nb))
    W = np.empty((newton_scratch_rows(n), nb))
    JW = np.empty(jacobi_scratch_size(n))
    low = np.zeros(nb)
    lam = np.zeros(nb)
    for k in range(Ms.shape[0]):
        for i in range(nn):
            for b in range(nb):
                MS[i, b] = Ms[k, i]
        for b in range(nb):
            low[b] = g * (1.0 - 1e-9) * lam[b]
        lambda_min_lanes(MS, 0, n, low, lam, W, JW)
        out[k] = lam[0]


@njit(cache=True)
def _t_jacobi(Ms: F64, n: int, out: F64) -> None:
    work = np.empty(n * n)
    for k in range(Ms.shape[0]):
        out[k] = lambda_min_sym(Ms[k], n, work)


@njit(cache=True)
def _t_attack(steps: int, ap: F64, kind: int, cent: F64, ast: F64, reuse: bool) -> float:
    e = np.empty(4)
    psi = np.tanh(np.full(4, 0.1))
    out = np.empty(2)
    acc = 0.0
    for k in range(steps):
        for i in range(4):
            e[i] = 0.1 * ((k + 7 * i) % 17 - 8) / 8.0
        if reuse:
            attack_from_psi(k, 1.0, 0.0, ap, ast, psi, out)
        else:
            attack_step(k, e, 1.0, 0.0, ap, kind, cent, 1.0, ast, psi, out)
        acc += out[0]
    return acc


def _best(fn: Any, repeats: int) -> float:
    fn()  # compile or load
    best = float('inf')
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def _paper_Ms(exp: Any, steps: int) -> F64:
    """M_k of the controller along the paper run (through the one-lane controller_step)."""
    from cartpend_ros.core.ismc import controller_step, scratch_size
    from cartpend_ros.core.model import rk4_step
    from cartpend_ros.core.signals import pack_reference, reference_input

    ctrl = pack_controller(exp)
    pc = plant_coefficients(exp.robot)
    rp = pack_reference(exp.reference)
    x, r = np.array(exp.e0, dtype=float), np.zeros(4)
    cs, sc, co, K = ctrl.cs0.copy(), np.empty(scratch_size(ctrl.n)), np.empty(N_OUT), np.empty(20)
    out = np.empty((steps, ctrl.n * ctrl.n))
    for k in range(steps):
        T = reference_input(rp, k * exp.dt_ns / 1e9)
        controller_step(k, x - r, ctrl.cp, ctrl.act.kind, ctrl.act.centers, ctrl.act.width, cs,
                        sc, co, False)
        out[k] = m_view(cs, ctrl.n).ravel()
        rk4_step(LINEAR, pc, x, T + co[0], 0.0, 0.0, exp.dt, 1, K)
        rk4_step(LINEAR, pc, r, T, 0.0, 0.0, exp.dt, 1, K)
    return out


def profile(quick: bool = False, repeats: int = 3) -> dict[str, Any]:
    """Per-lane-step nanoseconds of each piece, and a markdown table."""
    exp = load_experiment(ROOT / 'config' / 'paper.yaml')
    ctrl = pack_controller(exp)
    att = pack_attack(exp)
    n = ctrl.n
    total = 20_000 if quick else 200_000  # lane-steps per timing
    ns: dict[str, float] = {}
    for nb in (1, LANES):
        steps = total // nb
        CP = np.ascontiguousarray(np.repeat(ctrl.cp[:, None], nb, 1))
        CENT = np.repeat(ctrl.act.centers[None], nb, 0)
        WID = np.full(nb, ctrl.act.width)

        def run_c(CP: F64 = CP, CENT: F64 = CENT, WID: F64 = WID, nb: int = nb,
                  steps: int = steps) -> None:
            CS = np.ascontiguousarray(np.repeat(ctrl.cs0[:, None], nb, 1))
            _t_controller(steps, CP, ctrl.act.kind, CENT, WID, CS)

        ns[f'controller_lanes, {nb} lane(s)'] = _best(run_c, repeats) / total * 1e9
        C = np.ascontiguousarray(np.repeat(plant_coefficients(exp.robot)[:, None], nb, 1))

        def run_r(C: F64 = C, nb: int = nb, steps: int = steps) -> None:
            _t_rk4(steps, C, np.full((4, nb), 0.1))

        ns[f'rk4_lanes (linear), {nb} lane(s)'] = _best(run_r, repeats) / total * 1e9
    Ms = _paper_Ms(exp, 2_000 if quick else 20_000)
    lam_n = np.empty(len(Ms))
    lam_j = np.empty(len(Ms))
    hc = 0.5 * exp.ismc_controller.chi * exp.dt
    g = (1.0 - hc) / (1.0 + hc)
    for nb in (1, LANES):
        ns[f'lambda_min_lanes (Newton, warm start), {nb} lane(s)'] = (
            _best(lambda nb=nb: _t_newton(Ms, n, g, nb, lam_n), repeats) / len(Ms) / nb * 1e9)
    ns['lambda_min_sym (Jacobi)'] = _best(lambda: _t_jacobi(Ms, n, lam_j), repeats) / len(Ms) * 1e9
    norm = float(np.max(np.abs(Ms)))
    diff = float(np.max(np.abs(lam_n - lam_j))) / norm if norm > 0 else 0.0
    for reuse in (False, True):
        name = 'attack_from_psi (Psi passed on)' if reuse else 'attack_step (nn, own Psi)'
        ns[name] = _best(lambda reuse=reuse: _t_attack(total, att.ap, att.act.kind,
                                                       att.act.centers, att.as0.copy(), reuse),
                         repeats) / total * 1e9
    lines = ['| piece | ns per lane-step |', '|---|---:|']
    lines += [f'| {k} | {v:.0f} |' for k, v in ns.items()]
    lines += ['', f'Newton and Jacobi agree to {diff:.1e} of max|M| along {len(Ms)} steps of '
              'the paper run.']
    return {'ns_per_lane_step': ns, 'newton_vs_jacobi_rel': diff, 'lanes': LANES,
            'markdown': '\n'.join(lines)}


BATCH_CASES: dict[str, dict[str, Any]] = {
    'bare step (no table, no lambda_min, no metrics)': {'record': (), 'with_lambda': False},
    '+ lambda_min(M) at every step': {'record': (), 'with_lambda': True},
    '+ metrics streamed (no lambda_min)': {'record': (), 'with_lambda': False, 'stream': True},
    '+ metrics streamed and lambda_min (a sweep)': {'record': (), 'with_lambda': True,
                                                   'stream': True},
    '+ recording t, x, theta': {'record': ('t', 'x', 'theta'), 'with_lambda': False},
    '+ recording t and detector_z (the attack detector at every step)': {
        'record': ('t', 'detector_z'), 'with_lambda': False},
    '+ recording the loop\'s 30 columns (lambda_min included)': {
        'record': tuple(loop_columns(4)), 'with_lambda': True},
    '+ recording every column (the default, lambda_min included)': {},
}


def _sweep_samples(samples: int, duration: float) -> list[Any]:
    """The experiments of a sweep of the paper experiment (per-lane W[1] and c2, seed 1)."""
    from cartpend_ros.sweep import build_design, validate

    return list(validate(build_design(ROOT / 'config' / 'paper.yaml',
                                      ['fdi_attacker.attack.W[1]=uniform(-2.0, 2.0)',
                                       'ismc_controller.c2=uniform(0.5, 3.0)'],
                                      samples=samples, seed=1, duration=duration)))


def batch_profile(quick: bool = False, repeats: int = 5) -> dict[str, Any]:
    """The whole batch kernel, one thread, one feature at a time: ns per lane-step of each
    case on the same experiments (a sweep's: per-lane W and c2), best of ``repeats``; the
    differences to the bare step are what each feature costs inside the kernel (the cases
    in turn, ``repeats`` rounds)."""
    import numba

    from cartpend_ros.core.loop import simulate_batch

    lanes = 32 if quick else 64  # one tile of as many lanes (loop.tile_lanes, 1 thread)
    duration = 2.0 if quick else 10.0
    exps = _sweep_samples(lanes, duration)
    steps = exps[0].n_steps() * lanes
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    calls = {}
    for name, case in BATCH_CASES.items():
        kw = {k: v for k, v in case.items() if k != 'stream'}
        if case.get('stream'):
            kw['settle_times'] = [duration / 2] * lanes
        calls[name] = kw
    best = dict.fromkeys(calls, float('inf'))
    best_cpu = dict.fromkeys(calls, float('inf'))
    try:
        for kw in calls.values():  # load the cached kernels
            simulate_batch(exps[:1], 0.01, **{**kw, 'settle_times': [0.005]}
                           if 'settle_times' in kw else kw)
        for _ in range(repeats):  # round robin: a change of the machine's load hits every case
            for name, kw in calls.items():
                t, c = time.perf_counter(), time.process_time()
                simulate_batch(exps, **kw)
                best[name] = min(best[name], time.perf_counter() - t)
                best_cpu[name] = min(best_cpu[name], time.process_time() - c)
    finally:
        numba.set_num_threads(threads)
    ns = {k: v / steps * 1e9 for k, v in best.items()}
    cpu = {k: v / steps * 1e9 for k, v in best_cpu.items()}
    bare, bare_cpu = next(iter(ns.values())), next(iter(cpu.values()))
    # CPU time (the process's; one numba thread) moves less than wall time when other work
    # waits for the cores
    lines = [f'| case ({lanes} experiments x {duration:g} s, 1 thread) | ns per lane-step | '
             'over the bare step | CPU ns per lane-step | over the bare step |',
             '|---|---:|---:|---:|---:|']
    lines += [f'| {k} | {v:.0f} | {v - bare:+.0f} | {cpu[k]:.0f} | {cpu[k] - bare_cpu:+.0f} |'
              for k, v in ns.items()]
    return {'ns_per_lane_step': ns, 'cpu_ns_per_lane_step': cpu, 'experiments': lanes,
            'duration_s': duration, 'markdown': '\n'.join(lines)}


def lanes_profile(quick: bool = False, repeats: int = 3,
                  widths: tuple[int, ...] = (16, 32, 64, 128, 256)) -> dict[str, Any]:
    """CPU ns per lane-step of a sweep's step (metrics streamed, lambda_min) on one thread,
    the same experiments in tiles of each width in turn (``loop.LANES`` set for the call),
    best of ``repeats`` rounds."""
    import numba

    from cartpend_ros.core import loop

    n_exp = max(widths)
    duration = 1.0 if quick else 4.0
    exps = _sweep_samples(n_exp, duration)
    steps = exps[0].n_steps() * n_exp
    settle = [duration / 2] * n_exp
    threads, most = numba.get_num_threads(), loop.LANES
    best = dict.fromkeys(widths, float('inf'))
    numba.set_num_threads(1)
    try:
        loop.simulate_batch(exps[:1], 0.01, record=(), with_lambda=True, settle_times=[0.005])
        for _ in range(repeats):
            for w in widths:
                loop.LANES = w
                c = time.process_time()
                loop.simulate_batch(exps, record=(), with_lambda=True, settle_times=settle)
                best[w] = min(best[w], time.process_time() - c)
    finally:
        numba.set_num_threads(threads)
        loop.LANES = most
    cpu = {w: v / steps * 1e9 for w, v in best.items()}
    lines = [f'| lanes per tile ({n_exp} experiments x {duration:g} s, 1 thread, metrics '
             'streamed, lambda_min) | CPU ns per lane-step |', '|---:|---:|']
    lines += [f'| {w} | {v:.0f} |' for w, v in cpu.items()]
    return {'cpu_ns_per_lane_step': {str(w): v for w, v in cpu.items()}, 'experiments': n_exp,
            'duration_s': duration, 'markdown': '\n'.join(lines)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true')
    ap.add_argument('--json', action='store_true')
    ap.add_argument('--batch', action='store_true', help='only the whole-kernel cases')
    ap.add_argument('--lanes', action='store_true', help='only the tile widths')
    args = ap.parse_args()
    res = {} if (args.batch or args.lanes) else profile(quick=args.quick)
    if not args.lanes:
        res['batch'] = batch_profile(quick=args.quick)
    if not args.batch:
        res['lanes'] = lanes_profile(quick=args.quick)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for part in (res, res.get('batch', {}), res.get('lanes', {})):
            if part.get('markdown'):
                print(part['markdown'])
                print()
    return 0


if __name__ == '__main__':
    sys.exit(main())
