"""Reference inputs T(t), disturbances omega and seeded noise, all as data (never code).

Reference input of the reference model (5), packed by :func:`pack_reference`:

- ``sine`` (paper: A = 5 N, f = 1 rad/s): T = A sin(f t + phase);
- ``step``: T = A for t >= step_time, else 0;
- ``chirp``: T = A sin(phi(t)), phi = f0 t + (f1 - f0) t^2 / (2 Ts) for t <= Ts, then
  continued at f1 (linear sweep in frequency);
- ``multisine``: T = sum_i A_i sin(f_i t) (rich excitation, for persistent excitation);
- ``zero``: T = 0.

Disturbance w_d of the plant, applied as omega = [w_d, w_d] (paper Section 4):

- ``paper``: w_d = a sin(e_1 t), e_1 = x - x_d (the plant evaluates it against its own copy of
  the deterministic reference model, since a real plant does not know the tracking error);
- ``sine``: w_d = a sin(f t); ``noise``: w_d = a n_k, n_k seeded standard normal; ``none``.

Random draws come from numpy Generators seeded by the experiment's seed and a fixed stream
number (:data:`STREAM_ATTACK`, :data:`STREAM_DISTURBANCE`); draw k is made for step k whether or
not it is used, so the same experiment gives the same numbers in the loop and in the nodes.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cartpend_ros.core.elementary import SIN_LIMIT, sin, sin_reduced
from cartpend_ros.core.params import (
    DISTURBANCE_TYPES,
    REFERENCE_TYPES,
    DisturbanceParams,
    Experiment,
    ReferenceParams,
)

F64 = NDArray[np.float64]

REF_CODES = {name: code for code, name in enumerate(REFERENCE_TYPES)}
REF_SINE = REF_CODES['sine']
REF_STEP = REF_CODES['step']
REF_CHIRP = REF_CODES['chirp']
REF_MULTISINE = REF_CODES['multisine']
REF_ZERO = REF_CODES['zero']

DIST_CODES = {name: code for code, name in enumerate(DISTURBANCE_TYPES)}
DIST_PAPER = DIST_CODES['paper']
DIST_NONE = DIST_CODES['none']
DIST_SINE = DIST_CODES['sine']
DIST_NOISE = DIST_CODES['noise']

STREAM_ATTACK = 1
STREAM_DISTURBANCE = 2


def pack_reference(p: ReferenceParams) -> F64:
    """Flat vector for :func:`reference_input`.

    Layout: [kind, A, f, phase, step_time, f_end, sweep_time, m, A_1..A_m, f_1..f_m].
    """
    m = len(p.amplitudes)
    head = [float(REF_CODES[p.type]), p.amplitude, p.frequency, p.phase, p.step_time,
            p.frequency_end, p.sweep_time, float(m)]
    return np.array(head + list(p.amplitudes) + list(p.frequencies), dtype=np.float64)


@njit(cache=True)
def reference_input(rp: F64, t: float) -> float:
    """T(t) in N for the packed reference ``rp`` (see :func:`pack_reference`)."""
    kind = int(rp[0])
    A = rp[1]
    if kind == REF_SINE:
        return float(A * np.sin(rp[2] * t + rp[3]))
    if kind == REF_STEP:
        return A if t >= rp[4] else 0.0
    if kind == REF_CHIRP:
        f0 = rp[2]
        f1 = rp[5]
        Ts = rp[6]
        if t <= Ts:
            phi = f0 * t + (f1 - f0) * t * t / (2.0 * Ts)
        else:
            phi = f0 * Ts + (f1 - f0) * Ts / 2.0 + f1 * (t - Ts)
        return float(A * np.sin(phi))
    if kind == REF_MULTISINE:
        m = int(rp[7])
        s = 0.0
        for i in range(m):
            s += rp[8 + i] * np.sin(rp[8 + m + i] * t)
        return s
    return 0.0


def pack_disturbance(p: DisturbanceParams) -> F64:
    """Flat vector for :func:`disturbance`: [kind, a, f]."""
    return np.array([float(DIST_CODES[p.type]), p.amplitude, p.frequency])


@njit(cache=True, inline='always', error_model='numpy')
def disturbance(dp: F64, t: float, e1: float, n_k: float) -> float:
    """w_d at t (s), given the cart tracking error ``e1`` (m) and the k-th noise draw ``n_k``;
    the sine is :func:`~cartpend_ros.core.elementary.sin`."""
    kind = int(dp[0])
    if kind == DIST_PAPER:
        return float(dp[1] * sin(e1 * t))
    if kind == DIST_SINE:
        return float(dp[1] * sin(dp[2] * t))
    if kind == DIST_NOISE:
        return float(dp[1] * n_k)
    return 0.0


@njit(cache=True, error_model='numpy')
def disturbance_lanes(k: int, t: float, DP: F64, E1: F64, ND: F64, WD: F64) -> None:
    """w_d of every lane b at step k into WD[b]: :func:`disturbance` of DP[b], E1[b] (the
    cart's error) and the draw ND[b, k] (none when ND has no column k), the same bits, with
    the sines of the lanes in vector instructions (the C library's beyond SIN_LIMIT after)."""
    nb = WD.shape[0]
    noise = k < ND.shape[1]
    for b in range(nb):
        kind = DP[b, 0]
        paper = kind == DIST_PAPER
        x = E1[b] * t if paper else DP[b, 2] * t
        s = sin_reduced(x)
        n_k = ND[b, k] if noise else 0.0
        WD[b] = (DP[b, 1] * s if paper or kind == DIST_SINE
                 else (DP[b, 1] * n_k if kind == DIST_NOISE else 0.0))
    for b in range(nb):
        kind = DP[b, 0]
        paper = kind == DIST_PAPER
        x = E1[b] * t if paper else DP[b, 2] * t
        if (paper or kind == DIST_SINE) and not abs(x) <= SIN_LIMIT:
            WD[b] = DP[b, 1] * np.sin(x)


def noise_sequence(seed: int, stream: int, n: int) -> F64:
    """``n`` standard-normal draws, draw k for step k, from the experiment's seed and a stream.

    A numpy ``Generator`` (PCG64) seeded by ``SeedSequence(seed, spawn_key=(stream,))``; no
    global random state.
    """
    ss = np.random.SeedSequence(entropy=seed, spawn_key=(stream,))
    return np.random.default_rng(ss).standard_normal(n)


def disturbance_noise(exp: Experiment, n_steps: int) -> F64:
    """The draws n_k (k < ``n_steps``) :func:`disturbance` needs for ``exp``: the disturbance's
    noise stream for the ``noise`` disturbance, else none (an empty array)."""
    if DIST_CODES[exp.plant.disturbance.type] != DIST_NOISE:
        return np.zeros(0)
    return noise_sequence(exp.seed, STREAM_DISTURBANCE, n_steps)
