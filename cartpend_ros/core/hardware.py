"""The actuator and the sensors as hardware has them: plant side, one compiled step each.

Both are off by default (every limit 0), and then they pass their input through unchanged, so
the paper's loop is bit for bit what it was. The offline loop calls them for its lanes
(:func:`actuator_lanes`, :func:`sensor_lanes`) and the plant node through
:class:`~cartpend_ros.core.runtime.PlantSim` (one lane), with the same arithmetic.

Actuator, on the force tau_tilde_k the plant receives at step k (after the attacker), in this
order:

1. transport delay of d = ``plant.delay_steps`` whole periods: tau_d,k = tau_tilde_(k-d), 0
   for k < d (a ring buffer of d commands);
2. saturation at F = ``plant.force_limit``: tau_s,k = clip(tau_d,k, -F, F);
3. rate limit R = ``plant.rate_limit``: tau_k = tau_(k-1) + clip(tau_s,k - tau_(k-1), -R dt,
   R dt), tau_(-1) = 0 (the actuator starts at rest).

The applied tau_k is held over [t_k, t_k + dt]; |tau_k| <= F holds at every step (tau_k lies
between tau_(k-1) and tau_s,k, both within the limit), and so does the rate limit. ``saturated``
is 1 when the force limit clipped the delayed command (|tau_d,k| > F).

Sensors, on the plant state x_k published on ``/joint_states`` (what the controller and the
attacker see): y_k,i = x_k,i + s_i n_k,i, with n_k,i the i-th of four standard-normal draws of
step k from the experiment's seed (stream :data:`STREAM_SENSOR`), then quantized to the step
q_i > 0: y = q rint(y / q) (round half to even). The plant's own dynamics and its disturbance
use the true x_k.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cartpend_ros.core.params import Experiment
from cartpend_ros.core.signals import noise_sequence

F64 = NDArray[np.float64]

STREAM_SENSOR = 3  # the sensors' noise stream (signals.STREAM_* are 1 and 2)

# Packed hardware parameters (hp): slots.
H_FMAX, H_RATE, H_DT, H_DELAY, H_ACT, H_SENSE = range(6)
H_NOISE = 6  # 4 slots: the noise's standard deviations
H_QUANT = 10  # 4 slots: the quantization steps
N_HP = 14

H_STRUCTURAL = (H_DELAY, H_ACT, H_SENSE)
"""The slots every lane of one loop call shares (the delay sets the buffer's shape)."""

# Actuator state (hs): the force applied at the previous step, then the delay's ring buffer.
HS_PREV = 0
HS_BUF = 1


def pack_hardware(exp: Experiment) -> tuple[F64, F64]:
    """(hp, hs0): the packed parameters (N_HP,) and the initial actuator state (1 + d,)."""
    p = exp.plant
    hp = np.zeros(N_HP)
    hp[H_FMAX] = p.force_limit
    hp[H_RATE] = p.rate_limit
    hp[H_DT] = exp.dt_ns / 1e9
    hp[H_DELAY] = float(p.delay_steps)
    hp[H_ACT] = 1.0 if (p.force_limit > 0.0 or p.rate_limit > 0.0 or p.delay_steps > 0) \
        else 0.0
    hp[H_NOISE:H_NOISE + 4] = p.sensor_noise
    hp[H_QUANT:H_QUANT + 4] = p.sensor_resolution
    hp[H_SENSE] = 1.0 if (any(v > 0.0 for v in p.sensor_noise)
                          or any(v > 0.0 for v in p.sensor_resolution)) else 0.0
    return hp, np.zeros(HS_BUF + p.delay_steps)


def sensor_noise(exp: Experiment, n_steps: int) -> F64:
    """The draws (n_steps, 4) the sensors need: the sensor stream when a channel is noisy,
    else none ((0, 4)); draw [k, i] is for channel i of step k."""
    if not any(v > 0.0 for v in exp.plant.sensor_noise):
        return np.zeros((0, 4))
    return noise_sequence(exp.seed, STREAM_SENSOR, 4 * n_steps).reshape(n_steps, 4)


@njit(cache=True)
def actuator_force(k: int, tau: float, hp: F64, hs: F64, out: F64) -> None:
    """The force applied at step ``k`` for the received ``tau`` (see the module docstring);
    ``hs`` the actuator state (updated in place), ``out`` (2,) receives [applied force (N),
    saturated (0/1)]."""
    d = int(hp[H_DELAY])
    if d > 0:
        j = HS_BUF + k % d
        td = hs[j]
        hs[j] = tau
    else:
        td = tau
    f = hp[H_FMAX]
    sat = 0.0
    ts = td
    if f > 0.0:
        if td > f:
            ts, sat = f, 1.0
        elif td < -f:
            ts, sat = -f, 1.0
    r = hp[H_RATE]
    if r > 0.0:
        step = r * hp[H_DT]
        prev = hs[HS_PREV]
        dv = ts - prev
        if dv > step:
            ts = prev + step
        elif dv < -step:
            ts = prev - step
    hs[HS_PREV] = ts
    out[0] = ts
    out[1] = sat


@njit(cache=True)
def sensor_reading(k: int, x: F64, hp: F64, noise: F64, y: F64) -> None:
    """The measured state y (4,) of the true state x (4,) at step ``k``; ``noise`` the draws
    (n, 4) of :func:`sensor_noise` (rows from k = n on count as 0)."""
    for i in range(4):
        v = x[i]
        s = hp[H_NOISE + i]
        if s > 0.0 and k < noise.shape[0]:
            v = v + s * noise[k, i]
        q = hp[H_QUANT + i]
        if q > 0.0:
            v = q * np.rint(v / q)
        y[i] = v
