"""Per-node steppers: the compiled step functions of the loop, one object per node.

The ROS 2 nodes are thin adapters over these classes; each method calls exactly the compiled
function :mod:`cartpend_ros.core.loop` calls at the same point of a step, with the same
arguments, so the graph in lockstep mode reproduces :func:`~cartpend_ros.core.loop.simulate`
bit for bit (test/test_core_runtime.py checks it without ROS).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from cartpend_ros.core.attacks import attack_noise, attack_step, pack_attack
from cartpend_ros.core.hardware import (
    H_ACT,
    actuator_force,
    pack_hardware,
    sensor_noise,
    sensor_reading,
)
from cartpend_ros.core.ismc import (
    N_OUT,
    O_DR,
    O_LMIN,
    O_S,
    O_TAU1,
    O_TAU2,
    O_TAU3,
    command_lane,
    controller_step,
    pack_controller,
    scratch_size,
    w_hat_view,
)
from cartpend_ros.core.model import LINEAR, MODEL_CODES, plant_coefficients, rk4_step
from cartpend_ros.core.params import Experiment
from cartpend_ros.core.sensor_attacks import (
    SQ_ON,
    covert_advance,
    pack_sensor_attack,
    sensor_attack_step,
)
from cartpend_ros.core.signals import (
    disturbance,
    disturbance_noise,
    pack_disturbance,
    pack_reference,
    reference_input,
)

F64 = NDArray[np.float64]

REPORTED_OUTPUTS = {'S': O_S, 'delta_r_hat': O_DR, 'lambda_min_M': O_LMIN, 'tau_1': O_TAU1,
                    'tau_2': O_TAU2, 'tau_3': O_TAU3}
"""Label of a reported controller output -> its slot in the step's output vector."""


class ReferenceModel:
    """The reference model (5) with the nominal parameters, q_d(0) = q_d_dot(0) = 0.

    Both the controller and the plant (for the paper's error-dependent disturbance) own one.
    """

    def __init__(self, exp: Experiment) -> None:
        self.nc = plant_coefficients(exp.robot)
        self.rp = pack_reference(exp.reference)
        self.dt = exp.dt_ns / 1e9
        self.dt_ns = exp.dt_ns
        self.r = np.zeros(4)
        self._k = np.empty(20)  # RK4 scratch

    def input(self, t: float) -> float:
        """T(t) in N."""
        return float(reference_input(self.rp, t))

    def advance(self, T: float) -> None:
        """Advance the reference state over one period with T(t_k) held."""
        rk4_step(LINEAR, self.nc, self.r, T, 0.0, 0.0, self.dt, 1, self._k)


class PlantSim:
    """The plant of (1) or (2), its disturbance, its actuator and its sensors
    (:mod:`~cartpend_ros.core.hardware`); x (4,) = [x, theta, x_dot, theta_dot] is the true
    state, :meth:`measure` what the sensors read of it."""

    def __init__(self, exp: Experiment, n_steps: int) -> None:
        p = exp.plant
        self.model = MODEL_CODES[p.model]
        self.substeps = p.substeps
        self.pc = plant_coefficients(exp.robot, p.delta_cm, p.delta_cM)
        self.dp = pack_disturbance(p.disturbance)
        self.dt = exp.dt_ns / 1e9
        self.x = np.array(exp.e0, dtype=np.float64)
        self.ref = ReferenceModel(exp)
        self.noise = disturbance_noise(exp, n_steps)
        self._k = np.empty(20)  # RK4 scratch
        self.hp, self.hs = pack_hardware(exp)
        self.act = bool(self.hp[H_ACT] != 0.0)
        self.sensor_noise = sensor_noise(exp, n_steps)
        self.y = np.empty(4)
        self.hout = np.zeros(2)
        self.applied = 0.0  # the force applied over the last step advanced
        self.saturated = False

    def measure(self, k: int) -> F64:
        """y_k, the sensors' reading of the state x_k (a buffer, overwritten by the next call)."""
        sensor_reading(k, self.x, self.hp, self.sensor_noise, self.y)
        return self.y

    def disturbance(self, k: int, t: float) -> float:
        """w_d of step k (the paper's uses the plant's own copy of the reference model)."""
        n_k = float(self.noise[k]) if k < self.noise.shape[0] else 0.0
        return float(disturbance(self.dp, t, float(self.x[0] - self.ref.r[0]), n_k))

    def advance(self, k: int, t: float, tau: float) -> float:
        """Integrate over [t_k, t_k + dt] with the force the actuator applies for tau_tilde_k
        (:attr:`applied`, :attr:`saturated`) and omega_k held; returns w_d."""
        wd = self.disturbance(k, t)
        if self.act:
            actuator_force(k, tau, self.hp, self.hs, self.hout)
            tau = float(self.hout[0])
        self.applied = tau
        self.saturated = bool(self.hout[1] != 0.0)
        rk4_step(self.model, self.pc, self.x, tau, wd, wd, self.dt, self.substeps,
                 self._k)
        self.ref.advance(self.ref.input(t))
        return wd


class ControllerRuntime:
    """The ISMC controller and its own reference model, advanced one step per state sample."""

    def __init__(self, exp: Experiment) -> None:
        setup = pack_controller(exp)
        self.cp = setup.cp
        self.act = setup.act
        self.cs = setup.cs0.copy()
        self.n = setup.n
        self.ref = ReferenceModel(exp)
        self.cp2 = self.cp.reshape((self.cp.shape[0], 1))  # one lane, for command_lane
        self.cs2 = self.cs.reshape((self.cs.shape[0], 1))
        self.scratch = np.empty(scratch_size(self.n))
        self.out = np.empty(N_OUT)
        self.out2 = self.out.reshape((N_OUT, 1))
        self.e = np.empty(4)

    @property
    def w_hat(self) -> F64:
        """Current W_hat (n,) (a view into the state)."""
        return w_hat_view(self.cs, self.n)

    def step(self, k: int, t: float, x: F64) -> tuple[float, float]:
        """Controller for state sample x_k: returns (tau_cmd, T); outputs in ``self.out``.

        Afterwards ``self.ref.r`` still holds r_k until :meth:`advance_reference` is called.
        """
        self.e[:] = x - self.ref.r
        T = self.ref.input(t)
        controller_step(k, self.e, self.cp, self.act.kind, self.act.centers, self.act.width,
                        self.cs, self.scratch, self.out, True)
        return float(command_lane(0, T, self.cp2, self.cs2, self.out2)), T

    def reporter(self, labels: Sequence[str]) -> Callable[[], list[float]]:
        """A function returning, after each :meth:`step`, the values named by ``labels``
        (``w_hat_1 ... w_hat_n`` or a label of :data:`REPORTED_OUTPUTS`), in that order."""
        weights = {f'w_hat_{i + 1}': i for i in range(self.n)}
        picks: list[tuple[bool, int]] = []
        for label in labels:
            if label in weights:
                picks.append((True, weights[label]))
            elif label in REPORTED_OUTPUTS:
                picks.append((False, REPORTED_OUTPUTS[label]))
            else:
                msg = f'the controller reports no value called {label!r}'
                raise KeyError(msg)
        out, w_hat = self.out, self.w_hat

        def report() -> list[float]:
            o, w = out.tolist(), w_hat.tolist()
            return [w[i] if is_w else o[i] for is_w, i in picks]

        return report

    def advance_reference(self, T: float) -> None:
        """Advance the reference model to t_(k+1)."""
        self.ref.advance(T)


class AttackerRuntime:
    """The FDI attacker: sigma_k from e_k and the intercepted tau_cmd,k; on the measurement
    path (``fdi_attacker.sensor_attack``, :attr:`senses`) y_c,k from y_k, with its own copy of
    the reference model (r_k depends on time only: the same bits as the controller's)."""

    def __init__(self, exp: Experiment, n_steps: int) -> None:
        setup = pack_attack(exp)
        self.ap = setup.ap
        self.act = setup.act
        self.ast = setup.as0.copy()
        self.noise = attack_noise(exp, n_steps)
        self.psi = np.empty(max(self.act.n, 1))
        self.out = np.empty(2)
        self.e = np.empty(4)
        self.sp, self.ss, self.sn = pack_sensor_attack(exp, n_steps)
        self.senses = bool(self.sp[SQ_ON] != 0.0)
        self.ref = ReferenceModel(exp)
        self.yc = np.empty(4)
        self._es = np.empty(4)

    def sense(self, k: int, y: F64) -> F64:
        """y_c,k, what the controller receives for the measured y_k (call once per step, in
        order; a buffer, overwritten by the next call)."""
        sensor_attack_step(k, y, self.ref.r, self.sp, self.ss, self.sn, self._es, self.yc)
        self.ref.advance(self.ref.input(k * self.ref.dt_ns / 1e9))
        return self.yc

    def step(self, k: int, x: F64, r: F64, tau_cmd: float) -> tuple[float, bool]:
        """Returns (sigma_k, active) for plant state x_k, reference state r_k and tau_cmd,k."""
        self.e[:] = x - r
        n_k = float(self.noise[k]) if k < self.noise.shape[0] else 0.0
        attack_step(k, self.e, tau_cmd, n_k, self.ap, self.act.kind, self.act.centers,
                    self.act.width, self.ast, self.psi, self.out)
        if self.senses:
            covert_advance(float(self.out[0]), self.sp, self.ss)
        return float(self.out[0]), bool(self.out[1] != 0.0)
