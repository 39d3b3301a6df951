#!/usr/bin/env python3
"""The core's vectorizable tanh, sin and cos against the C library's, side by side.

    python bench/bench_elementary.py [--json]

For each function: the largest error in units in the last place and the share of results not
correctly rounded (error above 0.5 ulp), both against the function in long double (80 bits
here), on the points of ``test/test_elementary.py``; and ns per call in a compiled loop over
4,096 values (best of 5 rounds, ours and the library's alternating, so that a change of the
machine's load hits both). The loops with the C library's functions stay scalar (a call per
value); ours run 4 values per instruction (AVX2).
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'test'))

from test_elementary import points, sin_points  # noqa: E402

from cartpend_ros.core import elementary  # noqa: E402


@njit(cache=True, error_model='numpy')
def _ours(kind: int, x: np.ndarray, out: np.ndarray) -> None:
    if kind == 0:
        for i in range(x.shape[0]):
            out[i] = elementary.tanh(x[i])
    elif kind == 1:
        for i in range(x.shape[0]):
            out[i] = elementary.sin_reduced(x[i])
    else:
        for i in range(x.shape[0]):
            out[i] = elementary.cos_reduced(x[i])


@njit(cache=True)
def _libm(kind: int, x: np.ndarray, out: np.ndarray) -> None:
    if kind == 0:
        for i in range(x.shape[0]):
            out[i] = np.tanh(x[i])
    elif kind == 1:
        for i in range(x.shape[0]):
            out[i] = np.sin(x[i])
    else:
        for i in range(x.shape[0]):
            out[i] = np.cos(x[i])


def _ulps(got: np.ndarray, x: np.ndarray, ref: Any) -> tuple[float, float]:
    exact = ref(x.astype(np.longdouble))
    err = np.abs(got.astype(np.longdouble) - exact) / np.spacing(np.abs(exact.astype(np.float64)))
    return float(err.max()), float(np.mean(err > 0.5))


def measure() -> dict[str, Any]:
    rows = {}
    for kind, (name, ref, xs) in enumerate((('tanh', np.tanh, points()),
                                            ('sin', np.sin, sin_points()),
                                            ('cos', np.cos, sin_points()))):
        if name != 'tanh':
            xs = xs[np.abs(xs) <= elementary.SIN_LIMIT]
        a, b = np.empty_like(xs), np.empty_like(xs)
        _ours(kind, xs, a)
        _libm(kind, xs, b)
        y = np.random.default_rng(0).uniform(-3.0, 3.0, 4096)
        o = np.empty_like(y)
        best = {'ours': float('inf'), 'libm': float('inf')}
        for _ in range(5):
            for who, fn in (('ours', _ours), ('libm', _libm)):
                t = time.perf_counter()
                for _ in range(500):
                    fn(kind, y, o)
                best[who] = min(best[who], (time.perf_counter() - t) / (500 * y.size) * 1e9)
        ua, ub = _ulps(a, xs, ref), _ulps(b, xs, ref)
        rows[name] = {'points': int(xs.size), 'ours_max_ulp': ua[0], 'ours_not_rounded': ua[1],
                      'libm_max_ulp': ub[0], 'libm_not_rounded': ub[1],
                      'ours_ns': best['ours'], 'libm_ns': best['libm'],
                      'speedup': best['libm'] / best['ours']}
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--json', action='store_true')
    rows = measure()
    if ap.parse_args().json:
        print(json.dumps(rows, indent=2))
        return
    print('| function | points | max ulp (ours / C library) | not correctly rounded '
          '(ours / C library) | ns per call (ours / C library) | ratio |')
    print('|---|---:|---:|---:|---:|---:|')
    for name, r in rows.items():
        print(f"| {name} | {r['points']:,} | {r['ours_max_ulp']:.2f} / {r['libm_max_ulp']:.2f} | "
              f"{100 * r['ours_not_rounded']:.1f} % / {100 * r['libm_not_rounded']:.1f} % | "
              f"{r['ours_ns']:.1f} / {r['libm_ns']:.1f} | {r['speedup']:.1f}x |")


if __name__ == '__main__':
    main()
