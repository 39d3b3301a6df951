"""Attack detection from what the defender knows: residuals and the tests on them (issue 15).

The defender knows the nominal model (2), the command it sent and the measurements it received;
it does not know the attack sigma, the disturbance omega or the plant's true state. Per step k
(model.md section 6), with y_k the measured plant state the controller receives (the run
table's ``*_meas`` columns; equal to the plant state x_k without sensor models), r_k the
reference-model state and tau_cmd,k the command:

=============  =========================================================================
residual       r_k = y_k - (Phi y_(k-1) + Gamma tau_cmd,(k-1)), (4,); r_0 = 0 (no y_(-1))
z              z_k = r_k^T Sigma^-1 r_k, the residual normalized by its covariance Sigma
chi2           sum of z_j over the last N steps j = k-N+1 ... k (fewer at the start);
               alarm when it exceeds ``chi2_threshold``
cusum          g_k = max(0, g_(k-1) + z_k - drift), g_(-1) = 0; alarm when g_k > threshold
sigma_hat      the estimator's own attack estimate sigma_hat_k = Psi(e_k) W_hat_k (N),
               e_k = y_k - r_k (the controller's error); alarm when |sigma_hat_k| exceeds
               ``sigma_threshold``
=============  =========================================================================

Phi, Gamma are the exact zero-order-hold discretization of the plant state form of (2) at dt
(A, B of :func:`~cartpend_ros.core.model.error_system`, which are also the matrices of x in
(2): the reference model only shifts the coordinates), so on the linear plant without attack
the residual is the disturbance's one-step effect Gamma_w w_d,(k-1) and the integrator's error
(RK4 against the exact exponential, about 1e-16 at 1 ms). The attack sigma_(k-1) enters as
Gamma sigma_(k-1): the residual of row k sees the attack of step k-1, so no test can alarm
before the step after the window opens (a delay of at least dt).

Covariance (:func:`residual_covariance`), unless ``DetectorConfig.covariance`` overrides it:

    Sigma = a^2 Gamma_w Gamma_w^T + R + Phi R Phi^T + diag(floor^2)

- Gamma_w: ZOH of the disturbance input [0, 0, -1/D, -1/D] (omega = [w_d, w_d] of (2));
  a = ``plant.disturbance.amplitude`` (the bound of the ``paper`` and ``sine`` models, the
  standard deviation of ``noise``; 0 for ``none``): a bounded w_d is treated as if its variance
  were its bound squared, which over-covers it (z <= 1 from the disturbance alone);
- R = diag(s_i^2 + q_i^2 / 12), s = ``plant.sensor_noise``, q = ``plant.sensor_resolution``
  (read when the experiment has them; 0 otherwise): y_k and y_(k-1) each carry the noise, so
  the residual carries v_k - Phi v_(k-1). Consecutive residuals then share v_(k-1) (an MA(1)
  sequence): the window sum is not exactly chi-square with 4 N degrees of freedom, which is why
  the thresholds are to be calibrated by Monte Carlo, not read from a table;
- floor (``DetectorConfig.floor``, standard deviations per channel): what the model above
  leaves out (integration error, rounding, the nonlinear plant's departure from (2), the
  actuator's delay and limits, which the defender's Gamma tau_cmd does not model). Its default
  is small, for the paper's linear plant at 1 ms; a nonlinear plant needs a larger one.

The per-step classes (:class:`ResidualGenerator`, :class:`Chi2Window`, :class:`Cusum`,
:class:`ThresholdTest`, and :class:`Detector` that combines them) are the one implementation: a
node calls :meth:`Detector.step` once per step, and :func:`detect` runs the same object over a
run table, so the two agree bit for bit. Pure numpy (only Psi is the compiled
:func:`~cartpend_ros.core.activations.psi_eval` the controller uses). A non-finite input makes
the statistics NaN (never an alarm) for as long as it is in the window or the CUSUM.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from cartpend_ros.core.activations import Activation, make_activation, psi_eval
from cartpend_ros.core.columns import REFERENCE_COLUMNS, STATE_COLUMNS, w_hat_name
from cartpend_ros.core.errors import InputError
from cartpend_ros.core.model import error_system, linear_matrices
from cartpend_ros.core.params import Experiment, param

F64 = NDArray[np.float64]

TESTS: tuple[str, ...] = ('chi2', 'cusum', 'sigma_hat')
"""The detector's tests, in the order of :attr:`DetectorStep.alarms`."""


@dataclass(frozen=True)
class DetectorConfig:
    """Parameters of the detector (not yet in the experiment file: defaults, or pass one).

    Declared with :func:`~cartpend_ros.core.params.param` like the experiment's sections, so
    that it can become ``Experiment.attack_detector`` without a change of names or units.
    """

    enabled: bool = param(True, doc='run the detector')
    window: int = param(50, doc='chi2: window N of the sum of z, control periods', lo=1,
                        hi=1000000)
    chi2_threshold: float = param(310.0, doc='chi2: alarm when the window sum exceeds it '
                                  '(the chi-square quantile of 4 N = 200 degrees of freedom '
                                  'at 1 - 1e-6 is 309.8, were the residual white Gaussian with '
                                  'covariance Sigma; to be calibrated)', lo=0.0, lo_open=True)
    cusum_drift: float = param(8.0, doc='cusum: drift subtracted from z each step (z has mean '
                               '4 for a white Gaussian residual of covariance Sigma)', lo=0.0)
    cusum_threshold: float = param(50.0, doc='cusum: alarm when g exceeds it', lo=0.0,
                                   lo_open=True)
    sigma_threshold: float = param(0.3, unit='N', doc='alarm when |Psi(e) W_hat| exceeds it '
                                  '(above the 0.28 N peak of the attack-free paper.yaml run)',
                                   lo=0.0, lo_open=True)
    floor: tuple[float, ...] = param((1e-9, 1e-9, 1e-6, 1e-6), unit='m, rad, m/s, rad/s',
                                     doc='standard deviation of the unmodelled part of the '
                                     'residual, per channel', lo=0.0, length=4)
    covariance: tuple[float, ...] = param((), doc='Sigma (16 numbers, row-major) replacing '
                                          'the one built from the experiment; empty: built',
                                          length='any')

    def __post_init__(self) -> None:
        checks = (
            ('window', self.window >= 1, 'must be >= 1'),
            ('chi2_threshold', self.chi2_threshold > 0.0, 'must be > 0'),
            ('cusum_drift', self.cusum_drift >= 0.0, 'must be >= 0'),
            ('cusum_threshold', self.cusum_threshold > 0.0, 'must be > 0'),
            ('sigma_threshold', self.sigma_threshold > 0.0, 'must be > 0'),
            ('floor', len(self.floor) == 4 and all(f >= 0.0 for f in self.floor),
             'must be 4 numbers >= 0'),
            ('covariance', len(self.covariance) in (0, 16), 'must be empty or 16 numbers'),
        )
        for name, ok, rule in checks:
            if not ok:
                msg = f'attack_detector.{name} = {getattr(self, name)!r} {rule}'
                raise InputError(msg)


class DiscreteModel(NamedTuple):
    """The defender's model of one control period: x_k = Phi x_(k-1) + Gamma tau + Gamma_w w_d.

    Phi (4, 4), Gamma (4,) (per N of force on the cart), Gamma_w (4,) (per unit of w_d, the
    disturbance omega = [w_d, w_d] of (2)); dt in s.
    """

    Phi: F64
    Gamma: F64
    Gamma_w: F64
    dt: float


def zoh(A: F64, B: F64, dt: float) -> tuple[F64, F64]:
    """Exact zero-order-hold discretization of x_dot = A x + B u at period ``dt`` (s).

    expm([[A, B], [0, 0]] dt) = [[Phi, Gamma], [0, I]] (Van Loan), so Phi = exp(A dt) and
    Gamma = int_0^dt exp(A s) ds B.

    Parameters
    ----------
    A : (n, n).
    B : (n,) or (n, m).

    Returns
    -------
    (Phi (n, n), Gamma) with Gamma the shape of ``B``.
    """
    A = np.asarray(A, dtype=np.float64)
    B2 = np.asarray(B, dtype=np.float64).reshape(A.shape[0], -1)
    n, m = B2.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A * dt
    M[:n, n:] = B2 * dt
    E = scipy.linalg.expm(M)
    Phi = np.ascontiguousarray(E[:n, :n])
    Gamma = np.ascontiguousarray(E[:n, n:]).reshape(np.shape(B))
    return Phi, Gamma


def discrete_model(exp: Experiment) -> DiscreteModel:
    """Phi, Gamma and Gamma_w of the nominal linear model (2) of ``exp`` at ``exp.dt``."""
    A, B = error_system(exp.robot)
    b_w = np.zeros(4)
    b_w[2:] = -1.0 / linear_matrices(exp.robot).D  # q_ddot = (E tau - V q_dot - G q - omega)/D
    Phi, G = zoh(A, np.column_stack([B, b_w]), float(exp.dt))
    return DiscreteModel(Phi, np.ascontiguousarray(G[:, 0]), np.ascontiguousarray(G[:, 1]),
                         float(exp.dt))


def sensor_variance(exp: Experiment) -> F64:
    """Per-channel variance of the measurement error (4,): s_i^2 + q_i^2 / 12 from
    ``plant.sensor_noise`` and ``plant.sensor_resolution`` where the experiment has them."""
    s = np.asarray(getattr(exp.plant, 'sensor_noise', (0.0,) * 4), dtype=np.float64)
    q = np.asarray(getattr(exp.plant, 'sensor_resolution', (0.0,) * 4), dtype=np.float64)
    out: F64 = s * s + q * q / 12.0
    return out


def disturbance_scale(exp: Experiment) -> float:
    """a of the covariance: the disturbance's bound (paper, sine) or std (noise), 0 for none."""
    d = exp.plant.disturbance
    return 0.0 if d.type == 'none' else float(d.amplitude)


def residual_covariance(exp: Experiment, model: DiscreteModel | None = None,
                        config: DetectorConfig | None = None) -> F64:
    """Sigma (4, 4) of the residual (module docstring), or ``config.covariance`` if given.

    Raises
    ------
    InputError
        Sigma is not symmetric positive definite (a zero floor without noise, say).
    """
    config = DetectorConfig() if config is None else config
    if config.covariance:
        S = np.asarray(config.covariance, dtype=np.float64).reshape(4, 4)
    else:
        m = discrete_model(exp) if model is None else model
        a = disturbance_scale(exp)
        R = np.diag(sensor_variance(exp))
        floor = np.asarray(config.floor, dtype=np.float64)
        S = (a * a * np.outer(m.Gamma_w, m.Gamma_w) + R + m.Phi @ R @ m.Phi.T
             + np.diag(floor * floor))
    if not np.all(np.isfinite(S)) or not np.allclose(S, S.T, rtol=1e-12, atol=0.0):
        msg = 'attack_detector: the residual covariance is not a finite symmetric matrix'
        raise InputError(msg)
    try:
        np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        msg = ('attack_detector: the residual covariance is not positive definite (give a '
               'floor > 0 or sensor noise)')
        raise InputError(msg) from None
    out: F64 = 0.5 * (S + S.T)
    return out


class ResidualGenerator:
    """r_k = y_k - (Phi y_(k-1) + Gamma tau_cmd,(k-1)) and z_k = r_k^T Sigma^-1 r_k, per step."""

    def __init__(self, model: DiscreteModel, Sigma: F64) -> None:
        self.model = model
        self.Sigma = np.asarray(Sigma, dtype=np.float64)
        self.Sigma_inv = np.linalg.inv(self.Sigma)
        self._y_prev: F64 | None = None
        self._tau_prev = 0.0

    def step(self, y: F64, tau_cmd: float) -> tuple[F64, float]:
        """Residual r_k (4,) and z_k of the measurement ``y`` (4,) of this step; then remember
        ``y`` and this step's command ``tau_cmd`` (N) for the next. r_0 = 0, z_0 = 0."""
        y = np.asarray(y, dtype=np.float64)
        if self._y_prev is None:
            r = np.zeros(4)
        else:
            r = y - (self.model.Phi @ self._y_prev + self.model.Gamma * self._tau_prev)
        self._y_prev = y.copy()
        self._tau_prev = float(tau_cmd)
        return r, float(r @ self.Sigma_inv @ r)


class _Test:
    """A test on a scalar statistic: alarm flag per step and the first alarm step."""

    def __init__(self) -> None:
        self.k = -1
        self.first_alarm: int | None = None
        """Step of the first alarm, None before it."""

    def _alarm(self, stat: float, threshold: float) -> bool:
        self.k += 1
        alarm = bool(stat > threshold)  # False for NaN
        if alarm and self.first_alarm is None:
            self.first_alarm = self.k
        return alarm


class Chi2Window(_Test):
    """Sliding-window chi-square test: s_k = sum of z_j over the last ``window`` steps
    (exactly rounded, :func:`math.fsum`), alarm when s_k > ``threshold``."""

    def __init__(self, window: int, threshold: float) -> None:
        super().__init__()
        self.window = int(window)
        self.threshold = float(threshold)
        self._buf = [0.0] * self.window

    def update(self, z: float) -> tuple[float, bool]:
        """Feed z_k; returns (s_k, alarm_k)."""
        self._buf[(self.k + 1) % self.window] = float(z)
        s = math.fsum(self._buf)
        return s, self._alarm(s, self.threshold)


class Cusum(_Test):
    """One-sided CUSUM: g_k = max(0, g_(k-1) + z_k - ``drift``), g_(-1) = 0; alarm when
    g_k > ``threshold``. No restart after an alarm: g stays high while the attack lasts."""

    def __init__(self, drift: float, threshold: float) -> None:
        super().__init__()
        self.drift = float(drift)
        self.threshold = float(threshold)
        self.g = 0.0

    def update(self, z: float) -> tuple[float, bool]:
        """Feed z_k; returns (g_k, alarm_k)."""
        v = self.g + float(z) - self.drift
        self.g = max(0.0, v) if v == v else math.nan
        return self.g, self._alarm(self.g, self.threshold)


class ThresholdTest(_Test):
    """Alarm when |x_k| > ``threshold``."""

    def __init__(self, threshold: float) -> None:
        super().__init__()
        self.threshold = float(threshold)

    def update(self, x: float) -> tuple[float, bool]:
        """Feed x_k; returns (|x_k|, alarm_k)."""
        a = abs(float(x))
        return a, self._alarm(a, self.threshold)


class DetectorStep(NamedTuple):
    """What the detector says at step k: the residual r_k (4,), z_k, the chi2 window sum, the
    CUSUM g_k, sigma_hat_k (N), and the alarms of :data:`TESTS` (3 bools)."""

    k: int
    residual: F64
    z: float
    chi2: float
    cusum: float
    sigma_hat: float
    alarms: tuple[bool, bool, bool]


class Detector:
    """The detector of one run, stepped once per control step (module docstring).

    Parameters
    ----------
    exp : the experiment (model, dt, noise and disturbance, the controller's Psi).
    config : the tests' parameters; default :class:`DetectorConfig`.
    """

    def __init__(self, exp: Experiment, config: DetectorConfig | None = None) -> None:
        self.config = DetectorConfig() if config is None else config
        self.model = discrete_model(exp)
        self.residual = ResidualGenerator(self.model,
                                          residual_covariance(exp, self.model, self.config))
        c = self.config
        self.chi2 = Chi2Window(c.window, c.chi2_threshold)
        self.cusum = Cusum(c.cusum_drift, c.cusum_threshold)
        self.sigma = ThresholdTest(c.sigma_threshold)
        ctrl = exp.ismc_controller
        self.act: Activation = make_activation(ctrl.psi, tuple(ctrl.rbf_centers),
                                               ctrl.rbf_width)
        self._psi = np.empty(self.act.n)
        self.k = -1

    @property
    def first_alarms(self) -> dict[str, int | None]:
        """First alarm step of each test of :data:`TESTS` (None: no alarm yet)."""
        return {'chi2': self.chi2.first_alarm, 'cusum': self.cusum.first_alarm,
                'sigma_hat': self.sigma.first_alarm}

    def step(self, y: F64, r: F64, w_hat: F64, tau_cmd: float) -> DetectorStep:
        """Advance to step k (the next one) with what the controller saw and sent.

        Parameters
        ----------
        y : the measured plant state y_k (4,): m, rad, m/s, rad/s.
        r : the reference-model state r_k (4,), same units.
        w_hat : the weight estimate W_hat_k (n,) used in u_k, N.
        tau_cmd : the command tau_cmd,k the controller sent at step k, N.
        """
        self.k += 1
        y = np.asarray(y, dtype=np.float64)
        res, z = self.residual.step(y, tau_cmd)
        e = np.ascontiguousarray(y - np.asarray(r, dtype=np.float64))
        psi_eval(self.act.kind, self.act.centers, self.act.width, e, self._psi)
        sigma_hat = float(self._psi @ np.asarray(w_hat, dtype=np.float64))
        s, a_chi2 = self.chi2.update(z)
        g, a_cusum = self.cusum.update(z)
        _, a_sigma = self.sigma.update(sigma_hat)
        return DetectorStep(self.k, res, z, s, g, sigma_hat, (a_chi2, a_cusum, a_sigma))


@dataclass(frozen=True)
class DetectionResult:
    """:func:`detect` over a run table: per-step statistics (n,) and alarms (n,) bool.

    ``residual`` is (n, 4); ``alarms`` and ``first_alarm`` are keyed by :data:`TESTS`
    (``first_alarm``: the row of the first alarm, None if none). ``dt`` in s.
    """

    residual: F64
    z: F64
    chi2: F64
    cusum: F64
    sigma_hat: F64
    alarms: dict[str, NDArray[np.bool_]]
    first_alarm: dict[str, int | None]
    config: DetectorConfig
    dt: float


def measured_columns(columns: Mapping[str, np.ndarray]) -> tuple[str, ...]:
    """The columns of y_k in a run table: ``x_meas ...`` when present, else the state x_k
    (tables written before the sensor model, where y_k = x_k)."""
    meas = tuple(f'{c}_meas' for c in STATE_COLUMNS)
    return meas if all(c in columns for c in meas) else STATE_COLUMNS


def detect(columns: Mapping[str, np.ndarray], exp: Experiment,
           config: DetectorConfig | None = None) -> DetectionResult:
    """Run :class:`Detector` over a run table (column name -> (n,) array), row by row.

    Reads y_k (:func:`measured_columns`), the reference ``*_ref``, ``w_hat_1 ...`` (as many as
    the controller's Psi has features) and ``effort_cmd``.

    Raises
    ------
    InputError
        A column is missing or the columns differ in length.
    """
    n_w = make_activation(exp.ismc_controller.psi, tuple(exp.ismc_controller.rbf_centers),
                          exp.ismc_controller.rbf_width).n
    ycols = measured_columns(columns)
    need = (*ycols, *REFERENCE_COLUMNS, 'effort_cmd', *(w_hat_name(i + 1) for i in range(n_w)))
    missing = [c for c in need if c not in columns]
    if missing:
        msg = f'run table lacks column(s) {", ".join(missing)} for the detector'
        raise InputError(msg)
    arrays = {c: np.asarray(columns[c], dtype=np.float64) for c in need}
    n = arrays['effort_cmd'].size
    bad = [c for c, v in arrays.items() if v.shape != (n,)]
    if bad:
        msg = f'run-table column(s) {", ".join(bad)} differ in shape from effort_cmd ({n},)'
        raise InputError(msg)
    Y = np.column_stack([arrays[c] for c in ycols]) if n else np.empty((0, 4))
    R = np.column_stack([arrays[c] for c in REFERENCE_COLUMNS]) if n else np.empty((0, 4))
    W = (np.column_stack([arrays[w_hat_name(i + 1)] for i in range(n_w)]) if n
         else np.empty((0, n_w)))
    tau = arrays['effort_cmd']

    det = Detector(exp, config)
    res = np.empty((n, 4))
    stats = np.empty((4, n))
    alarms = np.zeros((3, n), dtype=bool)
    for k in range(n):
        s = det.step(Y[k], R[k], W[k], float(tau[k]))
        res[k] = s.residual
        stats[:, k] = (s.z, s.chi2, s.cusum, s.sigma_hat)
        alarms[:, k] = s.alarms
    return DetectionResult(res, stats[0], stats[1], stats[2], stats[3],
                           {name: alarms[i] for i, name in enumerate(TESTS)},
                           det.first_alarms, det.config, float(exp.dt))
