"""Experiment parameters as frozen dataclasses.

Every field carries its meaning, unit, default and allowed range in ``metadata`` (built with
:func:`param`); :mod:`cartpend_ros.experiment` derives the experiment-file schema, validation and
the README's parameter table from these declarations, so a parameter is declared exactly once.

Parameter names in experiment files are the dotted paths of these fields: shared values live
under ``/**`` (``dt``, ``robot.m_c``, ``reference.type`` ...), node values under their node name
(``plant.model``, ``ismc_controller.C``, ``fdi_attacker.attack.type``,
``attack_detector.window``, ``recorder.chunk_size``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from cartpend_ros.core.topology import COMMAND_INTERFACES, EFFORT, EFFORT_CMD

NODE_NAMES = ('plant', 'ismc_controller', 'fdi_attacker', 'attack_detector', 'recorder')

# The names of each choice that selects a formula of the compiled core: declared here, where the
# schema reads them; the core numbers them in this order (``ATTACK_CODES``, ``REF_CODES`` ...).
REFERENCE_TYPES = ('sine', 'step', 'chirp', 'multisine', 'zero')
DISTURBANCE_TYPES = ('paper', 'none', 'sine', 'noise')
PLANT_MODELS = ('linear', 'nonlinear')
ACTIVATIONS = ('tanh', 'logistic', 'rbf')
ATTACK_TYPES = ('nn', 'bias', 'ramp', 'sine', 'scale', 'noise', 'replay', 'dos', 'none',
                'resonant', 'worst_case', 'stealthy')
SENSOR_ATTACK_TYPES = (*ATTACK_TYPES, 'covert')
"""The sensor channel's attacks: the actuator's library, applied per state component, and
covert (Smith 2011), the nominal model's response to the actuator attack subtracted."""
CONTROLS = ('ismc', 'state_feedback', 'lqr', 'smc')


def param(
    default: Any,
    *,
    unit: str = '-',
    doc: str,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[str, ...] | None = None,
    length: int | str | None = None,
) -> Any:
    """Declare a parameter field.

    Parameters
    ----------
    default : the default value (lists are stored as tuples).
    unit : SI unit, ``-`` for dimensionless or categorical.
    doc : one-line meaning.
    lo, hi : inclusive bounds (exclusive when ``lo_open`` / ``hi_open``); for lists, per element.
    choices : allowed strings.
    length : fixed list length (int), or the name of a rule checked across fields
        (``'n_ctrl'``: the controller's feature count, ``'n_att'``: the attacker's,
        ``'n_sens'``: the sensor attack's,
        ``'rbf'``: a whole multiple of 4, ``'any'``).
    """
    meta = {'unit': unit, 'doc': doc, 'lo': lo, 'hi': hi, 'lo_open': lo_open,
            'hi_open': hi_open, 'choices': choices, 'length': length}
    if isinstance(default, (list, tuple)):
        value = tuple(default)
        return field(default_factory=lambda: value, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class RobotParams:
    """Nominal cart-pendulum parameters (paper Table 1, Section 4)."""

    m_c: float = param(18.04, unit='kg', doc='cart mass', lo=0.0, lo_open=True)
    M_p: float = param(4.06, unit='kg', doc='pendulum mass', lo=0.0, lo_open=True)
    c_m: float = param(44.84, unit='N*s/m', doc='cart viscous friction', lo=0.0)
    c_M: float = param(0.0015, unit='N*m*s/rad', doc='pendulum pivot damping (Table 1 says Ns/m: '
                       'a slip)', lo=0.0)
    l: float = param(0.2, unit='m', doc='pivot to pendulum centre of mass', lo=0.0, lo_open=True)
    I: float = param(0.14, unit='kg*m^2', doc='pendulum moment of inertia', lo=0.0, lo_open=True)
    g: float = param(9.81, unit='m/s^2', doc='gravitational acceleration (not given by the paper)',
                     lo=0.0, lo_open=True)


@dataclass(frozen=True)
class ReferenceParams:
    """Reference input T(t) of the reference model (5); paper: T = 5 sin(t)."""

    type: str = param('sine', doc='reference input T(t)', choices=REFERENCE_TYPES)
    amplitude: float = param(5.0, unit='N', doc='amplitude A of sine, step and chirp')
    frequency: float = param(1.0, unit='rad/s', doc='angular frequency of sine; start frequency '
                             'of chirp', lo=0.0)
    phase: float = param(0.0, unit='rad', doc='phase of sine')
    step_time: float = param(0.0, unit='s', doc='time of the step (step: T = A for t >= '
                             'step_time)', lo=0.0)
    frequency_end: float = param(5.0, unit='rad/s', doc='chirp: end frequency', lo=0.0)
    sweep_time: float = param(60.0, unit='s', doc='chirp: sweep duration (linear in frequency, '
                              'then held)', lo=0.0, lo_open=True)
    amplitudes: tuple[float, ...] = param((2.0, 2.0, 2.0), unit='N', doc='multisine: amplitudes',
                                          length='multisine')
    frequencies: tuple[float, ...] = param((0.5, 1.3, 2.9), unit='rad/s',
                                           doc='multisine: angular frequencies', lo=0.0,
                                           length='multisine')


@dataclass(frozen=True)
class DisturbanceParams:
    """Disturbance omega of (2), applied as omega = [w_d, w_d] (paper Section 4)."""

    type: str = param('paper', doc='paper: w_d = a sin(e_1 t); sine: a sin(f t); noise: seeded '
                      'Gaussian of std a; none', choices=DISTURBANCE_TYPES)
    amplitude: float = param(0.02, unit='N*kg*m', doc='a: amplitude (sine, paper) or standard '
                             'deviation (noise) of w_d, in the scaled units of (2)', lo=0.0)
    frequency: float = param(1.0, unit='rad/s', doc='f: angular frequency of the sine model',
                             lo=0.0)


@dataclass(frozen=True)
class PlantParams:
    """The plant node: simulator of (1) or (2)."""

    model: str = param('linear', doc='linear (2), the paper\'s simulation model, or nonlinear (1)',
                       choices=PLANT_MODELS)
    substeps: int = param(1, doc='RK4 substeps per control period', lo=1, hi=1000)
    delta_cm: float = param(0.0, unit='N*s/m', doc='uncertainty added to c_m in the plant only')
    delta_cM: float = param(0.0, unit='N*m*s/rad',
                            doc='uncertainty added to c_M in the plant only')
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)
    effort_timeout: float = param(2.0, unit='s', doc='lockstep watchdog: wall time to wait for '
                                  f'{EFFORT.name} of a step', lo=0.0, lo_open=True, hi=3600.0)
    missed_limit: int = param(50, doc='realtime: late or missing commands in a row before the '
                              'safe action', lo=1)
    safe_action: str = param('zero', doc='realtime: force applied after missed_limit misses',
                             choices=('zero', 'hold'))
    force_limit: float = param(0.0, unit='N', doc='actuator saturation: the applied force is '
                               'clipped to |tau| <= force_limit; 0: none', lo=0.0)
    rate_limit: float = param(0.0, unit='N/s', doc='actuator rate limit: |tau_k - tau_(k-1)| <= '
                              'rate_limit dt (tau_(-1) = 0); 0: none', lo=0.0)
    delay_steps: int = param(0, doc='transport delay on the actuator path, in control periods: '
                             'step k applies the command of step k - delay_steps (0 before)',
                             lo=0, hi=100000)
    sensor_noise: tuple[float, ...] = param((0.0, 0.0, 0.0, 0.0), unit='m, rad, m/s, rad/s',
                                            doc='standard deviation of the seeded Gaussian '
                                            'noise added to each channel of the measured '
                                            'state (x, theta, x_dot, theta_dot)', lo=0.0,
                                            length=4)
    sensor_resolution: tuple[float, ...] = param((0.0, 0.0, 0.0, 0.0),
                                                 unit='m, rad, m/s, rad/s',
                                                 doc='quantization step of each measured '
                                                 'channel, e.g. 2 pi / counts per revolution '
                                                 '(after the noise); 0: none', lo=0.0,
                                                 length=4)


@dataclass(frozen=True)
class ControllerParams:
    """The ismc_controller node: reference model, ISMC law (25) and weight estimator (24)."""

    control: str = param('ismc', doc='ismc: u = tau_1 + tau_2 + tau_3 (25); baselines: '
                         'state_feedback: u = C e; lqr: u = -K [e; integral of e_1] (lqr_Q, '
                         'lqr_R); smc: conventional SMC, S = L e without the integral term, '
                         'tau_1 = -(L B)^-1 L A e', choices=CONTROLS)
    L: tuple[float, ...] = param((4.635, 2.684, 0.271, 0.099), doc='sliding-surface row '
                                 'vector L of (26)', length=4)
    C: tuple[float, ...] = param((-1.3575, 16.3959, -4.5989, 0.0090), unit='N per unit of e',
                                 doc='state-feedback gain C of (25), e.g. from the LMI (55)',
                                 length=4)
    lqr_Q: tuple[float, ...] = param((400.0, 400.0, 4.0, 4.0, 400.0), doc='lqr: diagonal '
                                     'state weight on e_1..e_4 and the integral of e_1 (Bryson: '
                                     '1/max^2 of 0.05 m, 0.05 rad, 0.5 m/s, 0.5 rad/s, 0.05 m s)',
                                     lo=0.0, length=5)
    lqr_R: float = param(0.01, unit='1/N^2', doc='lqr: control weight (Bryson: 1/(10 N)^2)',
                         lo=0.0, lo_open=True)
    c1: float = param(0.25, doc='reaching gain c_1 of (30)', lo=0.0)
    c2: float = param(1.7, unit='N', doc='switching gain c_2 of (30)', lo=0.0)
    xi: float = param(0.01, unit='s', doc='filter time constant xi of (12)-(14)', lo=0.0,
                      lo_open=True)
    chi: float = param(1.0, unit='1/s', doc='forgetting rate chi of (17)-(18)', lo=0.0)
    eta: float = param(1.6, doc='weight of the estimation error Delta in (24)', lo=0.0)
    Phi: tuple[float, ...] = param((25.0, 25.0, 25.0, 25.0), doc='adaptation gains, the '
                                   'diagonal of Phi in (24)', lo=0.0, length='n_ctrl')
    W_hat0: tuple[float, ...] = param((0.0, 0.0, 0.0, 0.0), unit='N', doc='initial weight '
                                      'estimate', length='n_ctrl')
    compensation: bool = param(True, doc='apply tau_2 = -Psi(e) W_hat; false keeps the '
                               'estimator running but drops tau_2')
    feedforward: bool = param(True, doc='tau_cmd = T(t) + u (model.md section 2); false: '
                              'tau_cmd = u')
    switching: str = param('fixed', doc='fixed: c_2 of (30); adaptive: delta_r_hat of (36) by '
                           '(37) (Corollary 1 with weight_law filtered); weight_law gradient '
                           'always switches with delta_r_hat', choices=('fixed', 'adaptive'))
    weight_law: str = param('filtered', doc='filtered: (24) with eta, and tau_3 as switching '
                            'says; gradient: Corollary 2 as a whole: (43) dW_hat/dt = Phi (L B '
                            'Psi)^T S, tau_3 of (36) and (44) d delta_r_hat/dt = r |z| (eta, '
                            'alpha and switching unused)', choices=('filtered', 'gradient'))
    boundary_layer: float = param(0.0, doc='beta: sat(z/beta) replaces sign(z); 0 is the '
                                  'paper\'s sign', lo=0.0)
    r: float = param(1.0, doc='adaptation rate r of (37)/(44) (not given by the paper)', lo=0.0)
    alpha: float = param(0.01, doc='leakage alpha of (37) (not given by the paper)', lo=0.0)
    w_bound: float = param(0.0, unit='N', doc='projection: W_hat is kept in the ball ||W_hat|| '
                           '<= w_bound (scaled back onto it after each step); 0: none', lo=0.0)
    w_leakage: float = param(0.0, unit='1/s', doc='sigma-modification: -w_leakage Phi W_hat '
                             'added to dW_hat/dt (a leak towards 0); 0: none', lo=0.0)
    force_limit: float = param(0.0, unit='N', doc='the actuator limit the controller knows: '
                               'tau_cmd = sat(T + u), and the integral of (26) and tau_f of '
                               '(13) are driven by the saturated command (anti-windup); 0: none',
                               lo=0.0)
    delta_r_max: float = param(0.0, unit='N', doc='upper bound of delta_r_hat (clipped after '
                               'each step); 0: none', lo=0.0)
    discretization: str = param('trapezoid', doc='trapezoid: model.md section 6 (normative); '
                                'euler: forward Euler, to study a naive implementation',
                                choices=('trapezoid', 'euler'))
    psi: str = param('tanh', doc='controller activation Psi (model.md section 3)',
                     choices=ACTIVATIONS)
    rbf_centers: tuple[float, ...] = param((0.0, 0.0, 0.0, 0.0), doc='rbf: centres c_i in R^4, '
                                           'flat, 4 numbers per centre', length='rbf')
    rbf_width: float = param(1.0, doc='rbf: width b', lo=0.0, lo_open=True)


@dataclass(frozen=True)
class AttackParams:
    """The FDI attack on the actuator channel, tau_tilde = tau_cmd + sigma (3)."""

    type: str = param('nn', doc='nn: sigma = Psi(e) W + delta_f (4); bias; ramp; sine; scale; '
                      'noise; replay; dos; none (forward unchanged); resonant: a sine at the '
                      'nominal plant\'s damped natural frequency; worst_case: magnitude '
                      'sign(L B S), against the switching term (the attacker knows L, C and '
                      'the nominal model); stealthy: a bias approached at <= rate',
                      choices=ATTACK_TYPES)
    W: tuple[float, ...] = param((-0.2, -0.5, -0.07, 0.1), unit='N', doc='nn: attack weights W',
                                 length='n_att')
    delta_f: float = param(0.0, unit='N', doc='nn: modelling error delta_f (constant)')
    magnitude: float = param(1.0, doc='bias: sigma (N); ramp: slope (N/s); sine, resonant: '
                             'amplitude (N); scale: factor k, tau_tilde = k tau_cmd (-); noise: '
                             'std (N); worst_case: the bound |sigma| (N); stealthy: the final '
                             'bias (N)')
    frequency: float = param(1.0, unit='rad/s', doc='sine: angular frequency', lo=0.0)
    phase: float = param(0.0, unit='rad', doc='resonant: phase of the sine')
    rate: float = param(0.1, unit='N/s', doc='stealthy: the largest growth of sigma', lo=0.0,
                        lo_open=True)
    start: float = param(0.0, unit='s', doc='the attack is active for start <= t_k < stop',
                         lo=0.0)
    stop: float = param(-1.0, unit='s', doc='end of the active window; -1 = until the end of the '
                        'run', lo=-1.0)
    shift: float = param(5.0, unit='s', doc='replay: replays the command of shift seconds '
                         'earlier', lo=0.0, lo_open=True)
    dos_mode: str = param('hold', doc='dos: hold the last applied force, or apply zero',
                          choices=('hold', 'zero'))
    psi: str = param('tanh', doc='attacker activation Psi (model.md section 3)',
                     choices=ACTIVATIONS)
    rbf_centers: tuple[float, ...] = param((0.0, 0.0, 0.0, 0.0), doc='rbf: centres, flat, 4 '
                                           'numbers per centre', length='rbf')
    rbf_width: float = param(1.0, doc='rbf: width b', lo=0.0, lo_open=True)


@dataclass(frozen=True)
class SensorAttackParams(AttackParams):
    """The FDI attack on the measurement path: the attacker republishes /joint_states with
    y_c,i = y_i + channels_i s_i, s_i the attack of the library on component i (in the unit of
    that component), or, for covert, y_c = y - dx with dx the nominal model's response to the
    actuator attack (core/sensor_attacks.py)."""

    type: str = param('none', doc='none: no sensor attack (the controller reads the sensors '
                      'itself); the actuator library (nn, bias, ramp, sine, scale, noise, replay, '
                      'dos, resonant, worst_case, stealthy) on each component, weighted by '
                      'channels; covert: subtract the nominal linear model\'s response to the '
                      'actuator attack (needs fdi_attacker.attack; channels unused)',
                      choices=SENSOR_ATTACK_TYPES)
    W: tuple[float, ...] = param((-0.2, -0.5, -0.07, 0.1), doc='nn: attack weights W (in the '
                                 'unit of each attacked component)', length='n_sens')
    delta_f: float = param(0.0, doc='nn: modelling error delta_f (constant, in the unit of each '
                           'component)')
    magnitude: float = param(1.0, doc='in the unit of each attacked component (m, rad, m/s, '
                             'rad/s): bias: s; ramp: slope per s; sine, resonant: amplitude; '
                             'noise: std; worst_case: the bound |s|; stealthy: the final bias; '
                             'scale: factor k, y_c = y + channels (k - 1) y (-)')
    rate: float = param(0.1, doc='stealthy: the largest growth of s, per s', lo=0.0,
                        lo_open=True)
    channels: tuple[float, ...] = param((1.0, 0.0, 0.0, 0.0), doc='weight of the attack on '
                                        'each measured component (x, theta, x_dot, theta_dot): '
                                        'y_c,i = y_i + channels_i s_i; 0 leaves it unchanged',
                                        length=4)


@dataclass(frozen=True)
class AttackerParams:
    """The fdi_attacker node."""

    attack: AttackParams = field(default_factory=AttackParams)
    sensor_attack: SensorAttackParams = field(default_factory=SensorAttackParams)
    interface: str = param('joint_state', doc='the command messages intercepted on '
                           f'{EFFORT_CMD.name} and forwarded on {EFFORT.name}: joint_state (the '
                           'graph, joined with the state by stamp); float64_multi_array '
                           '(ros2_control commands, one value per joint) or float64: a plain '
                           'man in the middle, message k is step k, no stamps needed',
                           choices=tuple(COMMAND_INTERFACES))
    joint: int = param(0, doc='float64_multi_array: index of the attacked value', lo=0,
                       hi=1023)


@dataclass(frozen=True)
class DetectorParams:
    """The attack_detector node: tests on what the controller sees and sends (issue 15,
    :mod:`cartpend_ros.core.detection`). It only observes: nothing here changes the loop."""

    enabled: bool = param(True, doc='run the attack_detector node in the graph (cartpend run '
                          '--no-detector: false, and recorded so); the offline run table has '
                          'the detector columns either way')
    window: int = param(50, doc='chi2: window N of the sum of z, control periods', lo=1,
                        hi=100000)
    chi2_threshold: float = param(310.0, doc='chi2: alarm when the window sum of z exceeds it '
                                  '(the chi-square quantile of 4 N = 200 degrees of freedom at '
                                  '1 - 1e-6 is 309.8, were the residual white Gaussian of '
                                  'covariance Sigma; to be calibrated)', lo=0.0, lo_open=True)
    cusum_drift: float = param(8.0, doc='cusum: drift subtracted from z each step (z has mean 4 '
                               'for a white Gaussian residual of covariance Sigma)', lo=0.0)
    cusum_threshold: float = param(50.0, doc='cusum: alarm when g exceeds it', lo=0.0,
                                   lo_open=True)
    sigma_threshold: float = param(0.3, unit='N', doc='alarm when |sigma_hat| = |Psi(e) W_hat| '
                                   'exceeds it (above the 0.28 N peak of the attack-free '
                                   'paper.yaml run)', lo=0.0, lo_open=True)
    floor: tuple[float, ...] = param((1e-9, 1e-9, 1e-6, 1e-6), unit='m, rad, m/s, rad/s',
                                     doc='standard deviation of the unmodelled part of the '
                                     'residual, per channel, added to its covariance Sigma '
                                     '(docs/metrics.md)', lo=0.0, length=4)


@dataclass(frozen=True)
class RecorderParams:
    """The recorder node."""

    output: str = param('', doc='bag directory to create; empty: chosen by the graph script')
    chunk_size: int = param(262144, unit='B', doc='MCAP chunk size; a crash loses at most the '
                            'last chunk', lo=4096, hi=1 << 30)


@dataclass(frozen=True)
class Experiment:
    """One experiment: the shared settings and each node's own.

    Shared values (``/**``) are the fields up to ``reference``; ``plant``, ``ismc_controller``,
    ``fdi_attacker``, ``attack_detector`` and ``recorder`` are the node sections.
    """

    dt: float = param(0.001, unit='s', doc='control period; a whole number of nanoseconds',
                      lo=0.0, lo_open=True, hi=1.0)
    duration: float = param(60.0, unit='s', doc='run length; a whole multiple of dt', lo=0.0,
                            lo_open=True)
    mode: str = param('lockstep', doc='lockstep (simulation time, bit for bit) or realtime '
                      '(1/dt wall-clock timer)', choices=('lockstep', 'realtime'))
    seed: int = param(0, doc='seed of every random generator of the run', lo=0, hi=2**63 - 1)
    rt_priority: int = param(50, doc='realtime: SCHED_FIFO priority of every thread of the plant, '
                             'controller and attacker (0: normal scheduling); the recorder and '
                             'the detector run 10 below it (at nice 10 with 0 or 1)', lo=0,
                             hi=99)
    rt_cpu_latency: int = param(0, unit='us', doc='realtime: CPU wake-up latency the plant asks '
                                'the kernel for during the run (PM QoS, /dev/cpu_dma_latency; 0: '
                                'no deep idle states; -1: no request)', lo=-1, hi=1000000)
    e0: tuple[float, ...] = param((0.5, 0.7, 0.3, -0.1), unit='m, rad, m/s, rad/s',
                                  doc='initial error e(0); the plant starts at q(0) = e0[0:2], '
                                  'q_dot(0) = e0[2:4]', length=4)
    robot: RobotParams = field(default_factory=RobotParams)
    reference: ReferenceParams = field(default_factory=ReferenceParams)
    plant: PlantParams = field(default_factory=PlantParams)
    ismc_controller: ControllerParams = field(default_factory=ControllerParams)
    fdi_attacker: AttackerParams = field(default_factory=AttackerParams)
    attack_detector: DetectorParams = field(default_factory=DetectorParams)
    recorder: RecorderParams = field(default_factory=RecorderParams)
    name: str = field(default='experiment', metadata={'internal': True})

    @property
    def dt_ns(self) -> int:
        """Control period in integer nanoseconds."""
        return round(self.dt * 1e9)

    def n_steps(self, duration: float | None = None) -> int:
        """Number of control steps k = 0 ... n-1 in ``duration`` (default: the experiment's)."""
        d = self.duration if duration is None else duration
        return round(d * 1e9) // self.dt_ns

    def replace(self, **changes: Any) -> Experiment:
        """A copy with top-level fields replaced (no validation; use the loader for that)."""
        return dataclasses.replace(self, **changes)


def sliding_gain(robot: RobotParams, L: tuple[float, ...]) -> tuple[float, float]:
    """L B of the nominal error system (B = [0, 0, E/D], :func:`~cartpend_ros.core.model.
    error_system`), in plain Python for the experiment's checks, and the scale it is zero
    against: (L B, (|L_3 E_1| + |L_4 E_2|) / D), L B rounding to 0 when it is below ~1e-15
    times the scale."""
    J = robot.I + robot.M_p * robot.l * robot.l
    D = (robot.m_c + robot.M_p) * robot.I + robot.M_p * robot.m_c * robot.l * robot.l
    a, b = L[2] * J, L[3] * (-robot.M_p * robot.l)
    return (a + b) / D, (abs(a) + abs(b)) / D


def n_features(psi: str, rbf_centers: tuple[float, ...]) -> int:
    """Number of features n of an activation: 4 for tanh and logistic, one per RBF centre."""
    return len(rbf_centers) // 4 if psi == 'rbf' else 4
