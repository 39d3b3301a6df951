"""False-data-injection attacks on the actuator channel: tau_tilde = tau_cmd + sigma (3).

``fdi_attacker.attack.type`` selects sigma_k; every attack is active for k_start <= k < k_stop,
k_start = start / dt and k_stop = stop / dt counted in whole steps (stop = -1: to the end):

==========  ==========================================================================
nn          sigma = Psi(e) W + delta_f, the paper's (4) (Psi: the attacker's activation)
bias        sigma = magnitude (N)
ramp        sigma = magnitude (t_k - start)  (magnitude in N/s)
sine        sigma = magnitude sin(frequency (t_k - start))
scale       tau_tilde = magnitude tau_cmd, i.e. sigma = (magnitude - 1) tau_cmd
noise       sigma = magnitude n_k, n_k the k-th seeded standard-normal draw
replay      tau_tilde_k = tau_cmd at step k - s, s = shift / dt: the commands of the window
            [start - shift, stop - shift) are replayed in [start, stop) (before step s: none)
dos         denial of service: hold the last force applied before the window, or zero
none        sigma = 0 (forward unchanged)
resonant    sigma = magnitude sin(omega_n (t_k - start) + phase), omega_n the damped natural
            frequency of the nominal plant: the imaginary part of the complex eigenvalues of A
            (model.md section 2; ~5.37 rad/s for the paper's robot). ``frequency`` is unused
worst_case  bounded worst case: sigma = magnitude sign(z_k), z = L B S (the controller's sliding
            variable (26)): a force of the given bound that works against the switching term
            -c_2 sign(z). The attacker knows the controller's design (L, C) and the nominal model
            (A, B), and computes S from e_k as the controller does (e(t0) and the trapezoid
            integral of (A + B C) e); it equals the controller's S unless the controller
            conditions its integral on a force limit (ismc_controller.force_limit)
stealthy    a bias of ``magnitude`` N approached at no more than ``rate`` N/s: sigma =
            sign(magnitude) min(|magnitude|, rate (t_k - start)), so |sigma_k - sigma_(k-1)| <=
            rate dt at every step (the slow drift a residual detector must catch)
==========  ==========================================================================

The attacker keeps a small state (the last applied force, a ring buffer of commands for the
replay, the integral and e(t0) of the worst case); :func:`attack_step` is the one
implementation for the loop and the node (the loop, passing Psi on, calls its two halves
:func:`attack_observe` and :func:`attack_from_psi`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cartpend_ros.core.activations import Activation, make_activation, psi_eval
from cartpend_ros.core.errors import InputError
from cartpend_ros.core.model import error_system
from cartpend_ros.core.params import ATTACK_TYPES, AttackParams, Experiment
from cartpend_ros.core.signals import STREAM_ATTACK, noise_sequence

F64 = NDArray[np.float64]

ATTACK_CODES = {name: code for code, name in enumerate(ATTACK_TYPES)}
A_NN = ATTACK_CODES['nn']
A_BIAS = ATTACK_CODES['bias']
A_RAMP = ATTACK_CODES['ramp']
A_SINE = ATTACK_CODES['sine']
A_SCALE = ATTACK_CODES['scale']
A_NOISE = ATTACK_CODES['noise']
A_REPLAY = ATTACK_CODES['replay']
A_DOS = ATTACK_CODES['dos']
A_NONE = ATTACK_CODES['none']
A_RESONANT = ATTACK_CODES['resonant']
A_WORST = ATTACK_CODES['worst_case']
A_STEALTHY = ATTACK_CODES['stealthy']
NEVER = 2**62  # k_stop of an attack that lasts to the end of the run

# Packed attack parameters (ap) layout.
(Q_TYPE, Q_KSTART, Q_KSTOP, Q_MAG, Q_FREQ, Q_DELTA, Q_SHIFT, Q_DOSZERO, Q_DT, Q_N, Q_PHASE,
 Q_RATE, Q_W) = range(13)
# after the n weights (from Q_W + n): the worst case's L (4), A + B C (16) and L B
QX_L, QX_ABC, QX_LB, N_QX = 0, 4, 20, 21
# the worst case's state (ast): after the last applied force, I (4), e_(k-1) (4), e(t0) (4), z
AS_I, AS_EPREV, AS_E0, AS_Z, N_AS_WORST = 1, 5, 9, 13, 14

Q_STRUCTURAL = (Q_N,)
"""The slots of ap that the batch loop reads from its first experiment for all of a group (the
size of the attacker's Psi): :func:`~cartpend_ros.core.loop.simulate_batch` groups by them."""


class AttackSetup(NamedTuple):
    """Packed parameters ``ap``, the attacker's activation, and the initial state ``as0``."""

    ap: F64
    act: Activation
    as0: F64


def pack_attack(exp: Experiment, a: AttackParams | None = None,
                what: str = 'fdi_attacker.attack') -> AttackSetup:
    """Pack the attack parameters of ``exp`` (``a``: another attack of the library, e.g. the
    sensor channel's, named ``what`` in messages)."""
    if a is None:
        a = exp.fdi_attacker.attack
    dt_ns = exp.dt_ns
    act = make_activation(a.psi, a.rbf_centers, a.rbf_width)
    n = act.n
    ap = np.zeros(Q_W + n + N_QX)
    ap[Q_TYPE] = ATTACK_CODES[a.type]
    ap[Q_KSTART] = round(a.start * 1e9) // dt_ns
    ap[Q_KSTOP] = NEVER if a.stop < 0 else round(a.stop * 1e9) // dt_ns
    ap[Q_MAG] = a.magnitude
    ap[Q_FREQ] = a.frequency
    A, B = error_system(exp.robot)
    if a.type == 'resonant':
        ap[Q_FREQ] = natural_frequency(A)
    ap[Q_PHASE] = a.phase
    ap[Q_RATE] = a.rate
    L = np.asarray(exp.ismc_controller.L, dtype=np.float64)
    x = Q_W + n
    ap[x + QX_L:x + QX_L + 4] = L
    ap[x + QX_ABC:x + QX_ABC + 16] = (A + np.outer(B, exp.ismc_controller.C)).ravel()
    ap[x + QX_LB] = float(L @ B)
    ap[Q_DELTA] = a.delta_f
    shift = round(a.shift * 1e9) // dt_ns
    if a.type == 'replay' and shift < 1:
        # the ring buffer would have no slot (k % 0 inside the compiled loop)
        msg = f'{what}.shift = {a.shift:g} s is shorter than dt = {dt_ns / 1e9:g} s'
        raise InputError(msg)
    ap[Q_SHIFT] = shift
    ap[Q_DOSZERO] = 1.0 if a.dos_mode == 'zero' else 0.0
    ap[Q_DT] = dt_ns / 1e9
    ap[Q_N] = n
    if len(a.W) == n:
        ap[Q_W:Q_W + n] = a.W
    # state: [last applied force, ring buffer of `shift` commands | the worst case's]
    size = 1 + shift if a.type == 'replay' else (N_AS_WORST if a.type == 'worst_case' else 1)
    return AttackSetup(ap, act, np.zeros(size))


def natural_frequency(A: F64) -> float:
    """The damped natural frequency of the pendulum (rad/s): the largest imaginary part of the
    eigenvalues of the error system's A (the nominal model (2)); 0 if none is complex."""
    return float(np.max(np.abs(np.linalg.eigvals(A).imag)))


def attack_noise(exp: Experiment, n_steps: int) -> F64:
    """The draws n_k (k < ``n_steps``) :func:`attack_step` needs for ``exp``: the attack's
    noise stream for the ``noise`` attack, else none (an empty array)."""
    if ATTACK_CODES[exp.fdi_attacker.attack.type] != A_NOISE:
        return np.zeros(0)
    return noise_sequence(exp.seed, STREAM_ATTACK, n_steps)


@njit(cache=True)
def attack_step(k: int, e: F64, tau_cmd: float, noise_k: float, ap: F64, kind: int,
                centers: F64, width: float, ast: F64, psi: F64, out: F64) -> None:
    """Compute sigma_k for step ``k``; ``out`` (2,) receives [sigma (N), active (0/1)].

    ``e`` is e_k (4,), ``tau_cmd`` the intercepted command, ``noise_k`` the k-th draw of the
    attack's noise stream, ``ast`` the attacker state (updated in place), ``psi`` scratch (n,)
    that receives Psi(e_k) when the nn attack is active.
    """
    typ = int(ap[Q_TYPE])
    if typ == A_NN and int(ap[Q_KSTART]) <= k < int(ap[Q_KSTOP]):
        psi_eval(kind, centers, width, e, psi)
    attack_observe(k, e, ap, ast)
    attack_from_psi(k, tau_cmd, noise_k, ap, ast, psi, out)


@njit(cache=True, inline='always')
def attack_observe(k: int, e: F64, ap: F64, ast: F64) -> None:
    """The worst case's model of the controller: advance I and S from e_k (4,) as
    :func:`~cartpend_ros.core.ismc.controller_lanes` does (the same order of operations),
    z_k = L B S_k into the state; nothing for the other attacks."""
    if int(ap[Q_TYPE]) != A_WORST:
        return
    x = Q_W + int(ap[Q_N])
    if k == 0:
        for i in range(4):
            ast[AS_E0 + i] = e[i]
            ast[AS_I + i] = 0.0
    else:
        for i in range(4):
            v = 0.0
            for j in range(4):
                v += ap[x + QX_ABC + 4 * i + j] * (ast[AS_EPREV + j] + e[j])
            ast[AS_I + i] += 0.5 * ap[Q_DT] * v
    S = 0.0
    for i in range(4):
        S += ap[x + QX_L + i] * (e[i] - ast[AS_E0 + i] - ast[AS_I + i])
        ast[AS_EPREV + i] = e[i]
    ast[AS_Z] = ap[x + QX_LB] * S


@njit(cache=True, inline='always')
def attack_from_psi(k: int, tau_cmd: float, noise_k: float, ap: F64, ast: F64, psi: F64,
                    out: F64) -> None:
    """:func:`attack_step` given ``psi`` = Psi(e_k) of the attacker's activation (read only by
    the nn attack). The batch loop passes the controller's Psi(e_k) when both activations are
    the same: the same compiled function of the same e_k, so the same bits."""
    typ = int(ap[Q_TYPE])
    active = int(ap[Q_KSTART]) <= k < int(ap[Q_KSTOP]) and typ != A_NONE
    sigma = 0.0
    shift = int(ap[Q_SHIFT])
    if active:
        t_rel = (k - int(ap[Q_KSTART])) * ap[Q_DT]
        if typ == A_NN:
            n = int(ap[Q_N])
            s = 0.0
            for i in range(n):
                s += psi[i] * ap[Q_W + i]
            sigma = s + ap[Q_DELTA]
        elif typ == A_BIAS:
            sigma = ap[Q_MAG]
        elif typ == A_RAMP:
            sigma = ap[Q_MAG] * t_rel
        elif typ == A_SINE:
            sigma = ap[Q_MAG] * np.sin(ap[Q_FREQ] * t_rel)
        elif typ == A_SCALE:
            sigma = (ap[Q_MAG] - 1.0) * tau_cmd
        elif typ == A_NOISE:
            sigma = ap[Q_MAG] * noise_k
        elif typ == A_REPLAY:
            if k >= shift:
                sigma = ast[1 + (k % shift)] - tau_cmd
        elif typ == A_DOS:
            sigma = (0.0 if ap[Q_DOSZERO] != 0.0 else ast[0]) - tau_cmd
        elif typ == A_RESONANT:
            sigma = ap[Q_MAG] * np.sin(ap[Q_FREQ] * t_rel + ap[Q_PHASE])
        elif typ == A_WORST:
            z = ast[AS_Z]
            sigma = ap[Q_MAG] if z > 0.0 else (-ap[Q_MAG] if z < 0.0 else 0.0)
        elif typ == A_STEALTHY:
            m = abs(ap[Q_MAG])
            g = min(m, ap[Q_RATE] * t_rel)
            sigma = g if ap[Q_MAG] >= 0.0 else -g
    if typ == A_REPLAY:
        ast[1 + (k % shift)] = tau_cmd
    if not active:
        ast[0] = tau_cmd + sigma
    out[0] = sigma
    out[1] = 1.0 if active else 0.0


@njit(cache=True, error_model='numpy')
def nn_attack_lanes(k: int, PSI: F64, o_psi: int, AP: F64, SIG: F64, ACT: F64) -> None:
    """The paper's nn attack of every lane b at step k: sigma_k into SIG[b], 1.0 into ACT[b]
    while its window is open (else 0.0 and 0.0); AP[b] the lane's packed attack (its type
    must be nn), Psi(e_k) in rows ``o_psi`` ... of PSI (lanes last). The bits of
    :func:`attack_from_psi` of each lane, the lanes in vector instructions."""
    nb = SIG.shape[0]
    for b in range(nb):
        SIG[b] = 0.0
    for i in range(int(AP[0, Q_N])):
        for b in range(nb):
            SIG[b] += PSI[o_psi + i, b] * AP[b, Q_W + i]
    for b in range(nb):
        active = AP[b, Q_KSTART] <= k and k < AP[b, Q_KSTOP]  # whole steps, exact as floats
        SIG[b] = SIG[b] + AP[b, Q_DELTA] if active else 0.0
        ACT[b] = 1.0 if active else 0.0
