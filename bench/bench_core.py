"""Benchmark of the compiled closed loop (cartpend_ros.core.loop) against two baselines.

Run ``.venv/bin/python bench/bench_core.py [--quick]``. Measured in one run, each figure the
median of ``--repeats`` (>= 3) repetitions:

a. :func:`simulate` of the paper experiment (60 s at 1 ms): warm wall time and real-time
   factor, with and without lambda_min(M); the cold start (fresh interpreter: import plus the
   first call) with numba's on-disk cache (cache load) and with an empty cache (compile).
b. The same closed loop as a continuous-time ODE (plant, reference model, e_f, tau_f, psi_f, I,
   M, N, W_hat as states, the ISMC law (25) evaluated inside the right-hand side) integrated by
   scipy ``solve_ivp`` (RK45, rtol 1e-6).
c. A naive per-step loop in plain Python and numpy of the discrete equations of model.md
   section 6 (no numba), over ``--naive-seconds`` and scaled to 60 s; it is checked against
   :func:`simulate` first.
d. :func:`simulate_batch` of N = 1, 10, 100, 1000 paper experiments with random attack weights W
   (60 s each, record = t, x, theta), with and without lambda_min, in simulated seconds per wall
   second and per CPU second; each case in its own process for its peak RSS.

Prints a Markdown table, writes JSON (``bench/results_core.json``), and exits non-zero if a
measurement could not be made (the figure is then ``null``, never made up). The profile of a
step, piece by piece, is ``bench/profile_core.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from _machine import cpu_model

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cartpend_ros.core.loop import simulate, simulate_batch  # noqa: E402
from cartpend_ros.core.model import error_system, plant_coefficients  # noqa: E402
from cartpend_ros.core.params import Experiment  # noqa: E402

PAPER = Experiment(name='paper')
RECORD = ['t', 'x', 'theta']
TARGET_RTF = 100.0
TARGET_BATCH = 5000.0  # simulated s per wall s at N = 1000


class MeasurementError(RuntimeError):
    """A figure could not be measured."""


def median_time(fn: Callable[[], Any], repeats: int) -> tuple[float, list[float], Any]:
    times = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, out


def check_paper_assumptions(exp: Experiment) -> None:
    """The two baselines implement the paper preset only; refuse anything else."""
    c, a, p = exp.ismc_controller, exp.fdi_attacker.attack, exp.plant
    ok = (c.control == 'ismc' and c.psi == 'tanh' and c.switching == 'fixed'
          and c.weight_law == 'filtered' and c.discretization == 'trapezoid'
          and c.compensation and c.feedforward and c.boundary_layer == 0.0
          and a.type == 'nn' and a.psi == 'tanh' and a.start == 0.0 and a.stop < 0
          and p.model == 'linear' and p.substeps == 1 and p.disturbance.type == 'paper'
          and exp.reference.type == 'sine')
    if not ok:
        msg = 'the baselines implement the paper preset only'
        raise MeasurementError(msg)


class PaperLoop:
    """Constants of the paper closed loop shared by the two baselines."""

    def __init__(self, exp: Experiment) -> None:
        check_paper_assumptions(exp)
        c = exp.ismc_controller
        self.exp = exp
        self.A, self.B = error_system(exp.robot)
        pc = plant_coefficients(exp.robot, exp.plant.delta_cm, exp.plant.delta_cM)
        self.Ap, self.Bp, self.invD = pc[:16].reshape(4, 4), pc[16:20], float(pc[20])
        self.L, self.C = np.array(c.L), np.array(c.C)
        self.LB = float(self.L @ self.B)
        self.ABC = self.A + np.outer(self.B, self.C)
        self.btb = float(self.B @ self.B)
        self.Phi = np.array(c.Phi)
        self.W = np.array(exp.fdi_attacker.attack.W)
        self.delta_f = exp.fdi_attacker.attack.delta_f
        self.c = c
        self.e0 = np.array(exp.e0)
        ref, dist = exp.reference, exp.plant.disturbance
        self.T = lambda t: ref.amplitude * np.sin(ref.frequency * t + ref.phase)
        self.wd = lambda t, e1: dist.amplitude * np.sin(e1 * t)


# --- (b) continuous-time reference model ------------------------------------------------------

def ct_rhs(P: PaperLoop) -> Callable[[float, np.ndarray], np.ndarray]:
    """dy/dt of the closed loop in continuous time (paper Section 3, no sampling).

    y = [x (4), r (4), e_f (4), tau_f, psi_f (4), I (4), M (16), N (4), W_hat (4)]: plant,
    reference model (5), filters (12)-(14) (Y_f = B psi_f), the integral of (26), the
    auxiliaries (17)-(18) and the adaptive law (24); u is the law (25) with tau_3 of (30).
    """
    A, B, c = P.A, P.B, P.c
    xi, chi, eta = c.xi, c.chi, c.eta

    def f(t: float, y: np.ndarray) -> np.ndarray:
        x, r, ef, tauf = y[0:4], y[4:8], y[8:12], y[12]
        psif, integ, M, N, Wh = y[13:17], y[17:21], y[21:37].reshape(4, 4), y[37:41], y[41:45]
        e = x - r
        psi = np.tanh(e)
        S = float(P.L @ (e - P.e0 - integ))
        z = P.LB * S
        u = float(P.C @ e) - float(psi @ Wh) - c.c1 * z - c.c2 * np.sign(z)
        T = P.T(t)
        tau = T + u + float(psi @ P.W) + P.delta_f
        wd = P.wd(t, e[0])
        dy = np.empty_like(y)
        dy[0:4] = P.Ap @ x + P.Bp * tau
        dy[2:4] -= wd * P.invD
        dy[4:8] = P.Ap @ r + P.Bp * T
        dy[8:12] = (e - ef) / xi
        dy[12] = (u - tauf) / xi
        dy[13:17] = (psi - psif) / xi
        dy[17:21] = P.ABC @ e
        dy[21:37] = (-chi * M + P.btb * np.outer(psif, psif)).ravel()
        v = (e - ef) / xi - A @ ef - B * tauf
        dy[37:41] = -chi * N + psif * float(B @ v)
        dy[41:45] = -P.Phi * (eta * (M @ Wh - N) - P.LB * psi * S)
        return dy

    return f


def run_ct(exp: Experiment, t_end: float) -> tuple[np.ndarray, int]:
    from scipy.integrate import solve_ivp

    P = PaperLoop(exp)
    y0 = np.zeros(45)
    y0[0:4] = P.e0
    y0[41:45] = exp.ismc_controller.W_hat0
    sol = solve_ivp(ct_rhs(P), (0.0, t_end), y0, method='RK45', rtol=1e-6)
    if sol.status != 0:
        msg = f'solve_ivp failed: {sol.message}'
        raise MeasurementError(msg)
    return sol.y[:, -1], int(sol.nfev)


# --- (c) naive numpy loop ----------------------------------------------------------------------

def run_naive(exp: Experiment, n_steps: int) -> dict[str, np.ndarray]:
    """model.md section 6 step by step in plain Python and numpy (paper preset)."""
    P = PaperLoop(exp)
    c = P.c
    dt = exp.dt_ns / 1e9
    xi, chi, eta = c.xi, c.chi, c.eta
    h = dt / (2 * xi)
    ta, tb, rho = (1 - h) / (1 + h), h / (1 + h), np.exp(-dt / xi)
    a0, a1 = 1 - chi * dt / 2, 1 + chi * dt / 2
    Ap, Bp, invD = P.Ap, P.Bp, P.invD

    def plant(x: np.ndarray, tau: float, w: float) -> np.ndarray:
        d = np.empty(4)
        d[0:2] = x[2:4]
        d[2:4] = Ap[2:] @ x + Bp[2:] * tau - w * invD
        return d

    def rk4(x: np.ndarray, tau: float, w: float) -> np.ndarray:
        k1 = plant(x, tau, w)
        k2 = plant(x + 0.5 * dt * k1, tau, w)
        k3 = plant(x + 0.5 * dt * k2, tau, w)
        k4 = plant(x + dt * k3, tau, w)
        return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    x, r = P.e0.copy(), np.zeros(4)
    ef, psif, integ = np.zeros(4), np.zeros(4), np.zeros(4)
    M, N, FM, FN = np.zeros((4, 4)), np.zeros(4), np.zeros((4, 4)), np.zeros(4)
    Wh = np.array(c.W_hat0, dtype=float)
    tauf = 0.0
    out = {'x': np.empty(n_steps), 'theta': np.empty(n_steps), 'w_hat': np.empty((n_steps, 4))}
    e_prev = psi_prev = f_prev = None
    u_prev = 0.0
    for k in range(n_steps):
        t = k * exp.dt_ns / 1e9
        e = x - r
        psi = np.tanh(e)
        if k > 0:
            ef = ta * ef + tb * (e_prev + e)
            psif = ta * psif + tb * (psi_prev + psi)
            tauf = rho * tauf + (1 - rho) * u_prev
            integ = integ + dt / 2 * P.ABC @ (e_prev + e)
            FMk = P.btb * np.outer(psif, psif)
            FNk = psif * float(P.B @ ((e - ef) / xi - P.A @ ef - P.B * tauf))
            M = (a0 * M + dt / 2 * (FM + FMk)) / a1
            N = (a0 * N + dt / 2 * (FN + FNk)) / a1
            FM, FN = FMk, FNk
        S = float(P.L @ (e - P.e0 - integ))
        z = P.LB * S
        if k > 0:
            lhs = np.eye(4) + dt / 2 * eta * P.Phi[:, None] * M
            rhs = Wh + dt / 2 * (f_prev + eta * P.Phi * N + P.Phi * P.LB * psi * S)
            Wh = np.linalg.solve(lhs, rhs)
        f_prev = -P.Phi * (eta * (M @ Wh - N) - P.LB * psi * S)
        u = float(P.C @ e) - float(psi @ Wh) - c.c1 * z - c.c2 * np.sign(z)
        _ = np.linalg.eigvalsh(M)[0]  # lambda_min(M), as the compiled loop computes it
        T = P.T(t)
        tau = T + u + float(psi @ P.W) + P.delta_f
        w = P.wd(t, e[0])
        out['x'][k], out['theta'][k], out['w_hat'][k] = x[0], x[1], Wh
        x = rk4(x, tau, w)
        r = rk4(r, T, 0.0)
        e_prev, psi_prev, u_prev = e, psi, u
    return out


# --- (d) batch, one process per case -------------------------------------------------------------

def batch_experiments(n: int, seed: int = 0) -> list[Experiment]:
    rng = np.random.default_rng(seed)
    atk = PAPER.fdi_attacker.attack
    return [replace(PAPER, fdi_attacker=replace(
        PAPER.fdi_attacker, attack=replace(atk, W=tuple(float(w) for w in rng.uniform(
            -0.5, 0.5, 4))))) for _ in range(n)]


def cpu_seconds() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def batch_worker(n: int, with_lambda: bool, repeats: int, duration: float) -> dict[str, Any]:
    """One batch case (run in a child process so that ru_maxrss is this case's peak)."""
    exps = batch_experiments(n)
    simulate_batch(exps[:2], 0.01, record=RECORD, with_lambda=with_lambda)  # load the cache
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    walls, cpus = [], []
    for _ in range(repeats):
        c0, t0 = cpu_seconds(), time.perf_counter()
        res = simulate_batch(exps, duration, record=RECORD, with_lambda=with_lambda)
        walls.append(time.perf_counter() - t0)
        cpus.append(cpu_seconds() - c0)
        bad = [r.message for r in res if r.failed]
        if bad or len(res) != n:
            msg = f'batch N={n}: {len(bad)} failed runs: {bad[:1]}'
            raise MeasurementError(msg)
        del res
    sim_s = n * duration
    wall, cpu = statistics.median(walls), statistics.median(cpus)
    return {'N': n, 'with_lambda': with_lambda, 'duration_s': duration, 'wall_s': wall,
            'wall_s_all': walls, 'cpu_s': cpu, 'sim_s_per_wall_s': sim_s / wall,
            'sim_s_per_cpu_s': sim_s / cpu,
            'peak_rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            'rss_after_warmup_mb': rss_before / 1024,
            'output_mb': n * PAPER.n_steps(duration) * len(RECORD) * 8 / 2**20}


def run_python(args: list[str], env: dict[str, str] | None = None) -> dict[str, Any]:
    """Run a fresh interpreter in the repository; its last stdout line is JSON."""
    proc = subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env,
                          cwd=ROOT, check=False)
    if proc.returncode != 0:
        msg = f'child {args} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}'
        raise MeasurementError(msg)
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


# --- (a) cold start ----------------------------------------------------------------------------

COLD_CODE = """
import json, time
t0 = time.perf_counter()
from cartpend_ros.core.loop import simulate
from cartpend_ros.core.params import Experiment
t1 = time.perf_counter()
simulate(Experiment(name='paper'))
t2 = time.perf_counter()
simulate(Experiment(name='paper'))
t3 = time.perf_counter()
print(json.dumps({'import_s': t1 - t0, 'first_call_s': t2 - t1, 'warm_call_s': t3 - t2,
                  'cold_overhead_s': (t2 - t1) - (t3 - t2)}))
"""


def measure_cold(repeats: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for label, fresh in (('cache_load', False), ('compile', True)):
        runs = []
        for _ in range(repeats):
            env = dict(os.environ)
            with tempfile.TemporaryDirectory() as tmp:
                if fresh:
                    env['NUMBA_CACHE_DIR'] = tmp
                runs.append(run_python(['-c', COLD_CODE], env))
        out[label] = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        out[label]['runs'] = runs
    return out


# --- main ------------------------------------------------------------------------------------

def machine_info() -> dict[str, Any]:
    import numba
    import scipy

    cpu = cpu_model()
    return {'cpu': cpu, 'cores': os.cpu_count(), 'affinity': len(os.sched_getaffinity(0)),
            'numba_threads': numba.config.NUMBA_NUM_THREADS, 'python': platform.python_version(),
            'numpy': np.__version__, 'numba': numba.__version__, 'scipy': scipy.__version__,
            'platform': platform.platform(), 'loadavg_start': os.getloadavg()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='N up to 100, shorter baselines')
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--out', type=Path, default=ROOT / 'bench' / 'results_core.json')
    ap.add_argument('--no-profile', action='store_true', help='skip bench/profile_core.py')
    ap.add_argument('--worker', nargs='*', help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker is not None:
        n, wl, rep, dur = args.worker
        print(json.dumps(batch_worker(int(n), wl == '1', int(rep), float(dur))))
        return 0
    if args.repeats < 3:
        ap.error('--repeats must be at least 3')
    rep = args.repeats
    duration = PAPER.duration
    res: dict[str, Any] = {'machine': machine_info(), 'quick': args.quick, 'repeats': rep,
                           'errors': []}

    def attempt(name: str, fn: Callable[[], Any]) -> Any:
        print(f'[bench] {name} ...', file=sys.stderr, flush=True)
        try:
            value = fn()
        except Exception as exc:  # a failed measurement is reported, never filled in
            res['errors'].append(f'{name}: {type(exc).__name__}: {exc}')
            print(f'[bench] {name} FAILED: {exc}', file=sys.stderr)
            return None
        res[name] = value
        return value

    def warm() -> dict[str, Any]:
        simulate(PAPER, 0.01)
        out = {}
        for wl in (True, False):
            med, times, r = median_time(lambda wl=wl: simulate(PAPER, with_lambda=wl), 2 * rep)
            if r.failed:
                raise MeasurementError(r.message)
            out['with_lambda' if wl else 'without_lambda'] = {
                'wall_s': med, 'wall_s_all': times, 'rtf': duration / med}
        return out

    def ct() -> dict[str, Any]:
        t_end = 2.0 if args.quick else duration
        med, times, (y, nfev) = median_time(lambda: run_ct(PAPER, t_end), rep)
        ref = simulate(PAPER, t_end + PAPER.dt).columns  # row n holds the state at t_end
        return {'sim_s': t_end, 'wall_s': med, 'wall_s_all': times, 'rtf': t_end / med,
                'nfev': nfev, 'diff_x_at_end': abs(y[0] - ref['x'][-1]),
                'diff_theta_at_end': abs(y[1] - ref['theta'][-1]),
                'diff_w_hat_at_end': float(np.max(np.abs(
                    y[41:45] - [ref[f'w_hat_{i}'][-1] for i in range(1, 5)])))}

    def naive() -> dict[str, Any]:
        secs = 2.0 if args.quick else 5.0
        n = PAPER.n_steps(secs)
        med, times, out = median_time(lambda: run_naive(PAPER, n), rep)
        ref = simulate(PAPER, secs).columns
        w = np.stack([ref[f'w_hat_{i}'] for i in range(1, 5)], axis=1)
        diff = max(float(np.max(np.abs(out['x'] - ref['x']))),
                   float(np.max(np.abs(out['theta'] - ref['theta']))),
                   float(np.max(np.abs(out['w_hat'] - w))))
        if not diff < 1e-9:
            msg = f'the naive loop is not the same loop: max difference {diff:g}'
            raise MeasurementError(msg)
        return {'sim_s': secs, 'wall_s': med, 'wall_s_all': times,
                'wall_s_60s_scaled': med * duration / secs, 'rtf': secs / med,
                'max_diff_vs_simulate': diff}

    attempt('cold', lambda: measure_cold(rep))
    w = attempt('simulate', warm)
    c = attempt('solve_ivp', ct)
    nv = attempt('naive_numpy', naive)
    sizes = [1, 10, 100] if args.quick else [1, 10, 100, 1000]
    batch = []
    for n in sizes:
        for wl in (True, False):
            child = [str(Path(__file__).resolve()), '--worker', str(n), '1' if wl else '0',
                     str(rep), str(duration)]
            b = attempt(f'batch_N{n}_{"lambda" if wl else "nolambda"}',
                        lambda child=child: run_python(child))
            if b is not None:
                batch.append(b)
    res['batch'] = batch
    if w is not None:
        sim_rtf = w['with_lambda']['rtf']
        res['ratios'] = {}
        if c is not None:
            res['ratios']['simulate_vs_solve_ivp'] = sim_rtf / c['rtf']
        if nv is not None:
            res['ratios']['simulate_vs_naive_numpy'] = sim_rtf / nv['rtf']
        for b in batch:
            key = f'batch_N{b["N"]}_{"lambda" if b["with_lambda"] else "nolambda"}_vs_simulate'
            res['ratios'][key] = b['sim_s_per_wall_s'] / sim_rtf
    big = {b['with_lambda']: b for b in batch if b['N'] == 1000}
    res['targets'] = {
        'simulate_rtf_ge_100': None if w is None else w['with_lambda']['rtf'] >= TARGET_RTF,
        # the Monte-Carlo case: recording the state, not lambda_min (which is then skipped)
        'batch_N1000_ge_5000': (big[False]['sim_s_per_wall_s'] >= TARGET_BATCH
                                if False in big else None),
        'batch_N1000_with_lambda_ge_5000': (big[True]['sim_s_per_wall_s'] >= TARGET_BATCH
                                            if True in big else None)}
    if not args.no_profile:
        import profile_core

        attempt('profile', lambda: profile_core.profile(quick=args.quick, repeats=rep))
    res['machine']['loadavg_end'] = os.getloadavg()
    args.out.write_text(json.dumps(res, indent=2, default=float) + '\n')
    print(markdown(res))
    print(f'\nJSON: {args.out}')
    if res['errors']:
        print('\nmeasurements that failed:\n' + '\n'.join(res['errors']), file=sys.stderr)
        return 1
    return 0


def markdown(res: dict[str, Any]) -> str:
    m = res['machine']
    lines = [f'Machine: {m["cpu"]}, {m["cores"]} cores, python {m["python"]}, numpy '
             f'{m["numpy"]}, numba {m["numba"]}, scipy {m["scipy"]}; load average at start '
             f'{m["loadavg_start"][0]:.2f}, at end {m["loadavg_end"][0]:.2f}.', '',
             '| case | wall (s, median) | real-time factor / sim s per wall s | note |',
             '|---|---:|---:|---|']

    def fmt(v: Any, spec: str = '.4g') -> str:
        return '—' if v is None else format(v, spec)

    w = res.get('simulate')
    if w:
        for k in ('with_lambda', 'without_lambda'):
            lines.append(f'| simulate, paper 60 s, {k.replace("_", " ")} | '
                         f'{fmt(w[k]["wall_s"])} | {fmt(w[k]["rtf"], ".0f")}x | warm |')
    cold = res.get('cold')
    if cold:
        for k, note in (('cache_load', 'numba cache on disk'), ('compile', 'empty cache')):
            lines.append(f'| cold start: {k.replace("_", " ")} | '
                         f'{fmt(cold[k]["cold_overhead_s"])} | — | {note}; import '
                         f'{cold[k]["import_s"]:.2f} s, first call {cold[k]["first_call_s"]:.2f}'
                         ' s |')
    c = res.get('solve_ivp')
    if c:
        lines.append(f'| solve_ivp RK45 rtol 1e-6, continuous time, {c["sim_s"]:g} s | '
                     f'{fmt(c["wall_s"])} | {fmt(c["rtf"], ".3g")}x | {c["nfev"]} evaluations; '
                     f'end diff vs simulate: x {c["diff_x_at_end"]:.1e}, W_hat '
                     f'{c["diff_w_hat_at_end"]:.1e} |')
    nv = res.get('naive_numpy')
    if nv:
        lines.append(f'| naive numpy loop, {nv["sim_s"]:g} s (scaled to 60 s: '
                     f'{nv["wall_s_60s_scaled"]:.1f} s) | {fmt(nv["wall_s"])} | '
                     f'{fmt(nv["rtf"], ".3g")}x | max diff vs simulate '
                     f'{nv["max_diff_vs_simulate"]:.1e} |')
    for b in res.get('batch', []):
        lines.append(f'| simulate_batch N = {b["N"]}, {"with" if b["with_lambda"] else "without"}'
                     f' lambda | {fmt(b["wall_s"])} | {b["sim_s_per_wall_s"]:.0f} | '
                     f'{b["sim_s_per_cpu_s"]:.0f} sim s per CPU s; peak RSS '
                     f'{b["peak_rss_mb"]:.0f} MB |')
    if res.get('ratios'):
        lines += ['', 'Ratios: ' + ', '.join(f'{k} {v:.3g}' for k, v in res['ratios'].items())]
    lines += ['', f'Targets: {res["targets"]}']
    prof = res.get('profile')
    if prof:
        lines += ['', prof['markdown']]
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
