"""False-data injection on the measurement path: what the controller receives instead of y_k.

``fdi_attacker.sensor_attack`` puts the attacker between the sensors and the controller
(plant -> /joint_states -> attacker -> /joint_states_attacked -> controller); with ``type:
none`` (the default) there is no such hop and the controller reads y_k itself.

The library of :mod:`~cartpend_ros.core.attacks`, per component: for each component i of the
measured state y_k = [x, theta, x_dot, theta_dot] the attack computes s_k,i as it computes
sigma_k on the actuator, with the measured value y_k,i in the place of the intercepted command
(so ``scale`` scales y_k,i, ``replay`` replays it, ``dos`` holds or zeroes it), its own window,
its own state per component and its own noise draws (stream :data:`STREAM_SENSOR_ATTACK`, four
per step); nn and worst_case read e_k = y_k - r_k (the measured error, before the attack). The
controller receives

    y_c,k,i = y_k,i + channels_i s_k,i      (y_k,i itself where channels_i = 0).

Covert (Smith, 2011): the actuator attack sigma_k of ``fdi_attacker.attack`` is hidden by
subtracting the nominal model's response to it,

    y_c,k = y_k - dx_k,   dx_0 = 0,   dx_(k+1) = RK4(dx_k, sigma_k),

where RK4 is the plant's own discretization of the nominal linear model (2) (model.md section
2: the robot's nominal A and B, w = 0, the plant's dt and ``plant.substeps``). The attacker
knows the nominal model and the plant's integrator, sees y_k and sigma_k, and nothing else.
Against ``plant.model: linear`` without uncertainty, with a disturbance that does not depend on
the state (none, sine, noise) and no actuator limits, the plant's state is the attack-free
closed loop's plus dx_k (RK4 of a linear system is linear), so the controller's measurements
equal the attack-free loop's to rounding while the true state drifts by dx_k; against the
nonlinear plant (1), plant uncertainty, the paper's error-dependent disturbance, quantization
or the actuator's limits the correction is approximate.

:func:`sensor_attack_step` and :func:`covert_advance` are the one implementation for the loop
(:mod:`~cartpend_ros.core.loop`) and the attacker node
(:class:`~cartpend_ros.core.runtime.AttackerRuntime`).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cartpend_ros.core.activations import RBF, psi_eval
from cartpend_ros.core.attacks import (
    A_NN,
    Q_KSTART,
    Q_KSTOP,
    Q_TYPE,
    attack_from_psi,
    attack_observe,
    pack_attack,
)
from cartpend_ros.core.hardware import sensor_reading
from cartpend_ros.core.model import LINEAR, plant_coefficients, rk4_step
from cartpend_ros.core.params import Experiment
from cartpend_ros.core.signals import noise_sequence

F64 = NDArray[np.float64]

STREAM_SENSOR_ATTACK = 4  # the sensor attack's noise stream (hardware.STREAM_SENSOR is 3)
N_NC = 32  # packed plant coefficients (model.plant_coefficients)

# Packed sensor-attack parameters (sp): slots, then the nominal model's coefficients, the
# activation's centres (flat) and the library's packed parameters (attacks.pack_attack).
(SQ_ON, SQ_COVERT, SQ_CH, SQ_SUB, SQ_DT, SQ_KIND, SQ_WIDTH, SQ_NCEN, SQ_NPSI, SQ_ASIZE,
 SQ_OCEN, SQ_OAP) = (0, 1, 2, 6, 7, 8, 9, 10, 11, 12, 13, 14)
SQ_NC = 15
# State (ss): dx (4), RK4 scratch (20), out (2), psi (n), then the library's state per component
SS_DX, SS_K, SS_OUT, SS_PSI = 0, 4, 24, 26

S_STRUCTURAL = (SQ_ON,)
"""The slots of sp that the loop reads from its first experiment for all of a group."""


class SensorAttackSetup(NamedTuple):
    """Packed parameters ``sp``, initial state ``ss0`` and the noise draws (n_steps, 4)."""

    sp: F64
    ss0: F64
    noise: F64


def pack_sensor_attack(exp: Experiment, n_steps: int) -> SensorAttackSetup:
    """Pack ``fdi_attacker.sensor_attack`` of ``exp`` (see the module docstring)."""
    s = exp.fdi_attacker.sensor_attack
    covert = s.type == 'covert'
    lib = pack_attack(exp, dataclasses.replace(s, type='none') if covert else s,
                      'fdi_attacker.sensor_attack')
    cen = lib.act.centers.ravel()
    n = lib.act.n
    o_cen = SQ_NC + N_NC
    o_ap = o_cen + cen.shape[0]
    sp = np.zeros(o_ap + lib.ap.shape[0])
    sp[SQ_ON] = 0.0 if s.type == 'none' else 1.0
    sp[SQ_COVERT] = 1.0 if covert else 0.0
    sp[SQ_CH:SQ_CH + 4] = s.channels
    sp[SQ_SUB] = exp.plant.substeps
    sp[SQ_DT] = exp.dt_ns / 1e9
    sp[SQ_KIND] = lib.act.kind
    sp[SQ_WIDTH] = lib.act.width
    sp[SQ_NCEN] = cen.shape[0]
    sp[SQ_NPSI] = n
    sp[SQ_ASIZE] = lib.as0.shape[0]
    sp[SQ_OCEN] = o_cen
    sp[SQ_OAP] = o_ap
    sp[SQ_NC:SQ_NC + N_NC] = plant_coefficients(exp.robot)  # the nominal model, no delta
    sp[o_cen:o_ap] = cen
    sp[o_ap:] = lib.ap
    ss0 = np.zeros(SS_PSI + n + 4 * lib.as0.shape[0])
    noise = (noise_sequence(exp.seed, STREAM_SENSOR_ATTACK, 4 * n_steps).reshape(n_steps, 4)
             if s.type == 'noise' else np.zeros((0, 4)))
    return SensorAttackSetup(sp, ss0, noise)


@njit(cache=True)
def sensor_attack_step(k: int, y: F64, r: F64, sp: F64, ss: F64, noise: F64, e: F64,
                       yc: F64) -> None:
    """What the controller receives at step ``k``: ``yc`` (4,) for the measured y_k (4,) and
    the reference state r_k (4,); ``ss`` the attacker's state (updated in place), ``noise``
    the draws (n, 4) of the noise attack, ``e`` (4,) scratch."""
    if sp[SQ_ON] == 0.0:
        for i in range(4):
            yc[i] = y[i]
        return
    if sp[SQ_COVERT] != 0.0:
        for i in range(4):
            yc[i] = y[i] - ss[SS_DX + i]
        return
    o_ap = int(sp[SQ_OAP])
    ap = sp[o_ap:]
    n = int(sp[SQ_NPSI])
    psi = ss[SS_PSI:SS_PSI + n]
    out = ss[SS_OUT:SS_OUT + 2]
    for i in range(4):
        e[i] = y[i] - r[i]
    if int(ap[Q_TYPE]) == A_NN and int(ap[Q_KSTART]) <= k < int(ap[Q_KSTOP]):
        o_cen = int(sp[SQ_OCEN])
        m = int(sp[SQ_NCEN]) // 4
        kind = int(sp[SQ_KIND])
        centers = sp[o_cen:o_cen + 4 * m].reshape((m, 4)) if kind == RBF \
            else sp[o_cen:o_cen].reshape((0, 4))
        psi_eval(kind, centers, sp[SQ_WIDTH], e, psi)
    size = int(sp[SQ_ASIZE])
    o_ast = SS_PSI + n
    for i in range(4):
        ast = ss[o_ast + i * size:o_ast + (i + 1) * size]
        attack_observe(k, e, ap, ast)
        n_k = noise[k, i] if k < noise.shape[0] else 0.0
        attack_from_psi(k, y[i], n_k, ap, ast, psi, out)
        c = sp[SQ_CH + i]
        yc[i] = y[i] + c * out[0] if c != 0.0 else y[i]


@njit(cache=True)
def covert_advance(sigma: float, sp: F64, ss: F64) -> None:
    """The covert attack's nominal model over [t_k, t_k + dt] with the actuator attack
    ``sigma`` = sigma_k held: dx_(k+1) = RK4(dx_k, sigma_k) (nothing for the other attacks)."""
    if sp[SQ_COVERT] == 0.0:
        return
    rk4_step(LINEAR, sp[SQ_NC:SQ_NC + N_NC], ss[SS_DX:SS_DX + 4], sigma, 0.0, 0.0,
             sp[SQ_DT], int(sp[SQ_SUB]), ss[SS_K:SS_K + 20])


@njit(cache=True)
def measure_lanes(k: int, X: F64, R: F64, HP: F64, NS: F64, SP: F64, SS: F64, SN: F64,
                  sense: bool, satt: bool, Y: F64, YC: F64, E: F64, ET: F64, S5: F64) -> None:
    """Step 1 of the loop (:mod:`~cartpend_ros.core.loop`) for its lanes (states X, reference
    R, (4, nb)): the sensors' y_k into Y (if ``sense``), the controller's y_c,k into YC (if
    ``satt``), the received error E = y_c,k - r_k and the true error ET = x_k - r_k (ET is E
    without sensor models or sensor attack); HP, NS the sensors' parameters and draws
    (:mod:`~cartpend_ros.core.hardware`), SP, SS, SN the sensor attack's; S5 (5, 4) scratch."""
    nb = X.shape[1]
    if not (sense or satt):
        for i in range(4):
            for b in range(nb):
                E[i, b] = X[i, b] - R[i, b]
        return
    x, y, r, es, yc = S5[0], S5[1], S5[2], S5[3], S5[4]
    for b in range(nb):
        for i in range(4):
            x[i] = X[i, b]
        if sense:
            sensor_reading(k, x, HP[b], NS[b], y)
        else:
            y[:] = x
        for i in range(4):
            Y[i, b] = y[i]
        if satt:
            for i in range(4):
                r[i] = R[i, b]
            sensor_attack_step(k, y, r, SP[b], SS[b], SN[b], es, yc)
            for i in range(4):
                YC[i, b] = yc[i]
    Q = YC if satt else Y
    for i in range(4):
        for b in range(nb):
            E[i, b] = Q[i, b] - R[i, b]
            ET[i, b] = X[i, b] - R[i, b]
