"""Attack detection from what the defender knows: residuals and the tests on them (issue 15).

The defender knows the nominal model (2), the command it sent and the measurements it received;
it does not know the attack sigma, the disturbance omega or the plant's true state. Per step k
(model.md section 6), with y_k the measured plant state the controller receives (the run
table's ``*_ctrl`` columns: ``*_meas`` unless a sensor attack changed them; equal to the plant
state x_k without sensor models), r_k the reference-model state and tau_cmd,k the command:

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
- floor (``attack_detector.floor``, standard deviations per channel): what the model above
  leaves out (integration error, rounding, the nonlinear plant's departure from (2), the
  actuator's delay and limits, which the defender's Gamma tau_cmd does not model). Its default
  is small, for the paper's linear plant at 1 ms; a nonlinear plant needs a larger one.

One compiled update, :func:`detector_update`, is the implementation: the ``attack_detector``
node calls it once per step (through :class:`Detector` and :func:`detector_step`, which first
computes sigma_hat_k from e_k and W_hat_k), :func:`detector_run` calls it over the rows of a
run table (:func:`detect`, :func:`detector_columns`: a bag's table recomputed), and the loop's
kernel (:func:`~cartpend_ros.core.loop.simulate_batch`) calls it for each lane at each step
with the controller's own Psi(e_k) W_hat_k, so the three agree bit for bit by construction.
The chi2 window sum is kept as a running sum (add the new z, subtract the one leaving the
window), summed afresh over the window every N steps so that its rounding error stays that of
N additions. A non-finite z makes the window sum NaN (never an alarm; +inf: an alarm) for as
long as it is in the window, and the CUSUM NaN from then on.

Run-table columns (:data:`~cartpend_ros.core.columns.DETECTOR_COLUMNS`, in the order of the
step's output vector): ``residual_x ... residual_theta_dot`` (r_k), ``detector_z``,
``detector_chi2``, ``detector_cusum``, ``sigma_hat`` (signed; the test is on its absolute
value) and ``alarm_chi2``, ``alarm_cusum``, ``alarm_sigma_hat`` (1 when the test alarms at k).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.linalg
from numba import njit
from numpy.typing import NDArray

from cartpend_ros.core.activations import Activation, make_activation, psi_lanes
from cartpend_ros.core.columns import (
    DETECTOR_COLUMNS,
    REFERENCE_COLUMNS,
    STATE_COLUMNS,
    w_hat_name,
)
from cartpend_ros.core.errors import InputError
from cartpend_ros.core.model import error_system, linear_matrices
from cartpend_ros.core.params import DetectorParams, Experiment, param

F64 = NDArray[np.float64]

TESTS: tuple[str, ...] = ('chi2', 'cusum', 'sigma_hat')
"""The detector's tests, in the order of :attr:`DetectorStep.alarms`."""


@dataclass(frozen=True)
class DetectorConfig(DetectorParams):
    """The detector's parameters: the experiment's ``attack_detector`` section
    (:meth:`of`), and ``covariance``, which only a program sets (not in the experiment file).
    """

    covariance: tuple[float, ...] = param((), doc='Sigma (16 numbers, row-major) replacing '
                                          'the one built from the experiment; empty: built',
                                          length='any')

    @classmethod
    def of(cls, exp: Experiment) -> DetectorConfig:
        """The configuration of ``exp.attack_detector``."""
        section = exp.attack_detector
        return cls(**{f.name: getattr(section, f.name) for f in dataclasses.fields(section)})

    def __post_init__(self) -> None:
        checks = (
            ('window', 1 <= self.window <= 100000, 'must be in [1, 100000]'),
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


def config_of(exp: Experiment, config: DetectorConfig | None = None) -> DetectorConfig:
    """``config``, or the experiment's own (:meth:`DetectorConfig.of`)."""
    return DetectorConfig.of(exp) if config is None else config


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
    config = config_of(exp, config)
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


# -- the compiled step -----------------------------------------------------------------------
# Parameters dp: Phi (row-major), Gamma, Sigma^-1 (row-major), then the tests' numbers.
D_PHI, D_GAMMA, D_SINV = 0, 16, 20
D_WINDOW, D_CHI2, D_DRIFT, D_CUSUM, D_SIGMA = 36, 37, 38, 39, 40
N_DP = 41
# State ds: y_(k-1), tau_cmd,(k-1), k, the window's running sum and its NaN and +inf counts,
# the CUSUM g, the first alarm step of each test (-1: none), then the window of z (N).
S_Y, S_TAU, S_K, S_SUM, S_NAN, S_INF, S_G, S_FIRST, S_BUF = 0, 4, 5, 6, 7, 8, 9, 10, 13
# Output of a step (the order of DETECTOR_COLUMNS): r_k (4), z, chi2, cusum, sigma_hat, and
# the three alarms (1.0 or 0.0) in the order of TESTS.
O_R, O_Z, O_CHI2, O_CUSUM, O_SIGMA, O_ALARM = 0, 4, 5, 6, 7, 8
N_DOUT = 11
assert len(DETECTOR_COLUMNS) == N_DOUT


@njit(cache=True)
def chi2_update(ds: F64, window: int, z: float) -> float:
    """Put z_k into the window of ``ds`` (step k = ``ds[S_K]``); returns the window sum."""
    k = int(ds[S_K])
    j = S_BUF + k % window
    old = ds[j]
    ds[j] = z
    if np.isfinite(old):
        ds[S_SUM] -= old
    elif np.isnan(old):
        ds[S_NAN] -= 1.0
    else:
        ds[S_INF] -= 1.0
    if np.isfinite(z):
        ds[S_SUM] += z
    elif np.isnan(z):
        ds[S_NAN] += 1.0
    else:
        ds[S_INF] += 1.0
    if k % window == window - 1:  # the window wrapped: sum it afresh
        s = 0.0
        for i in range(window):
            v = ds[S_BUF + i]
            if np.isfinite(v):
                s += v
        ds[S_SUM] = s
    out: float = max(ds[S_SUM], 0.0)
    if ds[S_NAN] > 0.0:
        out = np.nan
    elif ds[S_INF] > 0.0:
        out = np.inf
    return out


@njit(cache=True)
def cusum_update(ds: F64, drift: float, z: float) -> float:
    """g_k = max(0, g_(k-1) + z_k - drift) into ``ds``; NaN stays NaN."""
    v = ds[S_G] + z - drift
    g = max(0.0, v) if v == v else np.nan
    ds[S_G] = g
    return g


@njit(cache=True)
def _alarm(ds: F64, out: F64, i: int, stat: float, threshold: float, k: int) -> None:
    a = stat > threshold  # False for NaN
    out[O_ALARM + i] = 1.0 if a else 0.0
    if a and ds[S_FIRST + i] < 0.0:
        ds[S_FIRST + i] = k


@njit(cache=True, inline='always')
def detector_update(y: F64, tau_cmd: float, sigma_hat: float, dp: F64, ds: F64,
                    out: F64) -> None:
    """Step k of the detector given sigma_hat_k (the estimator's Psi(e_k) W_hat_k): the
    residual, z, the window sum, the CUSUM and the alarms into ``out`` (N_DOUT,), the state
    ``ds`` advanced. :func:`detector_step` computes sigma_hat first (the node, a run table);
    the loop's kernel passes the controller's own Psi(e_k) W_hat_k (the same function of the
    same e_k, so the same bits)."""
    k = int(ds[S_K]) + 1
    ds[S_K] = k
    for i in range(4):
        if k == 0:
            out[O_R + i] = 0.0
        else:
            p = dp[D_GAMMA + i] * ds[S_TAU]
            for j in range(4):
                p += dp[D_PHI + 4 * i + j] * ds[S_Y + j]
            out[O_R + i] = y[i] - p
    z = 0.0
    for i in range(4):
        v = 0.0
        for j in range(4):
            v += dp[D_SINV + 4 * i + j] * out[O_R + j]
        z += out[O_R + i] * v
    for i in range(4):
        ds[S_Y + i] = y[i]
    ds[S_TAU] = tau_cmd
    chi2 = chi2_update(ds, int(dp[D_WINDOW]), z)
    g = cusum_update(ds, dp[D_DRIFT], z)
    out[O_Z] = z
    out[O_CHI2] = chi2
    out[O_CUSUM] = g
    out[O_SIGMA] = sigma_hat
    _alarm(ds, out, 0, chi2, dp[D_CHI2], k)
    _alarm(ds, out, 1, g, dp[D_CUSUM], k)
    _alarm(ds, out, 2, abs(sigma_hat), dp[D_SIGMA], k)


@njit(cache=True)
def detector_step(y: F64, r: F64, w_hat: F64, tau_cmd: float, dp: F64, kind: int,
                  cent: F64, width: F64, ds: F64, e: F64, psi: F64, out: F64) -> None:
    """One step k of the detector (module docstring) into ``out`` (N_DOUT,).

    y: y_k (4,), r: r_k (4,), w_hat: W_hat_k (n,), tau_cmd: the command of step k (N); dp the
    packed parameters, (kind, cent (1, n, 4), width (1,)) the controller's Psi as one lane of
    :func:`~cartpend_ros.core.activations.psi_lanes` (what ``psi_eval`` calls, without its
    per-call array), ds the state (advanced), e (4, 1) and psi (n, 1) scratch.
    sigma_hat_k = Psi(e_k) W_hat_k with e_k = y_k - r_k, then :func:`detector_update`.
    """
    for i in range(4):
        e[i, 0] = y[i] - r[i]
    psi_lanes(kind, cent, width, e, psi, 0)
    sh = 0.0
    for i in range(psi.shape[0]):
        sh += psi[i, 0] * w_hat[i]
    detector_update(y, tau_cmd, sh, dp, ds, out)


@njit(cache=True)
def detector_run(Y: F64, R: F64, W: F64, tau: F64, dp: F64, kind: int, centers: F64,
                 width: float, ds: F64, out: F64) -> None:
    """:func:`detector_step` over the rows of Y (m, 4), R (m, 4), W (m, n), tau (m,) into
    ``out`` (m, N_DOUT)."""
    cent = centers.reshape((1, centers.shape[0], centers.shape[1]))
    w1 = np.full(1, width)
    e = np.empty((4, 1))
    psi = np.empty((W.shape[1], 1))
    for k in range(Y.shape[0]):
        detector_step(Y[k], R[k], W[k], tau[k], dp, kind, cent, w1, ds, e, psi, out[k])


@njit(cache=True)
def window_statistics(z: F64, window: int, drift: float, out: F64) -> None:
    """The chi2 window sum and the CUSUM of a sequence z (m,) into ``out`` (m, 2), by the same
    updates :func:`detector_step` makes (for tests on hand-computed values)."""
    ds = np.zeros(S_BUF + window)
    for k in range(z.shape[0]):
        ds[S_K] = k
        out[k, 0] = chi2_update(ds, window, z[k])
        out[k, 1] = cusum_update(ds, drift, z[k])


# dp of the experiments seen, by what it is computed from: a sweep's samples mostly share it,
# and computing it (expm, Cholesky, inverse) costs about 1 ms of wall time per experiment.
_PACKED: dict[tuple[object, ...], F64] = {}
_PACKED_MAX = 256


def _packed_parameters(exp: Experiment, c: DetectorConfig) -> F64:
    """dp of ``exp`` with ``c`` (not to be modified: shared between calls)."""
    key = (exp.robot, float(exp.dt), disturbance_scale(exp),
           tuple(float(v) for v in sensor_variance(exp)), c)
    dp = _PACKED.get(key)
    if dp is None:
        m = discrete_model(exp)
        S = residual_covariance(exp, m, c)
        dp = np.zeros(N_DP)
        dp[D_PHI:D_PHI + 16] = m.Phi.ravel()
        dp[D_GAMMA:D_GAMMA + 4] = m.Gamma
        dp[D_SINV:D_SINV + 16] = np.linalg.inv(S).ravel()
        dp[D_WINDOW], dp[D_CHI2], dp[D_DRIFT] = c.window, c.chi2_threshold, c.cusum_drift
        dp[D_CUSUM], dp[D_SIGMA] = c.cusum_threshold, c.sigma_threshold
        if len(_PACKED) >= _PACKED_MAX:
            _PACKED.clear()
        _PACKED[key] = dp
    return dp


def pack_detector(exp: Experiment, config: DetectorConfig | None = None
                  ) -> tuple[F64, F64, Activation]:
    """(dp, ds0, the controller's Psi) of the detector of ``exp`` with ``config`` (default:
    the experiment's section)."""
    c = config_of(exp, config)
    dp = _packed_parameters(exp, c).copy()
    ds = np.zeros(S_BUF + c.window)
    ds[S_K] = -1.0
    ds[S_FIRST:S_FIRST + 3] = -1.0
    ctrl = exp.ismc_controller
    act = make_activation(ctrl.psi, tuple(ctrl.rbf_centers), ctrl.rbf_width)
    return dp, ds, act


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
    """The detector of one run, stepped once per control step with :func:`detector_step`.

    Parameters
    ----------
    exp : the experiment (model, dt, noise and disturbance, the controller's Psi).
    config : the tests' parameters; default: the experiment's ``attack_detector`` section.
    """

    def __init__(self, exp: Experiment, config: DetectorConfig | None = None) -> None:
        self.config = config_of(exp, config)
        self.model = discrete_model(exp)
        self.dp, self.ds, self.act = pack_detector(exp, self.config)
        self.n = self.act.n
        self.out = np.zeros(N_DOUT)
        """The last step's output, in the order of :data:`DETECTOR_COLUMNS`."""
        c = self.act.centers
        self._cent = np.ascontiguousarray(c.reshape((1, c.shape[0], c.shape[1])))
        self._width = np.full(1, float(self.act.width))
        self._e = np.empty((4, 1))
        self._psi = np.empty((self.n, 1))

    @property
    def k(self) -> int:
        """The last step taken (-1 before the first)."""
        return int(self.ds[S_K])

    @property
    def first_alarms(self) -> dict[str, int | None]:
        """First alarm step of each test of :data:`TESTS` (None: no alarm yet)."""
        return {t: (int(v) if v >= 0.0 else None)
                for t, v in zip(TESTS, self.ds[S_FIRST:S_FIRST + 3], strict=True)}

    def advance(self, y: F64, r: F64, w_hat: F64, tau_cmd: float) -> F64:
        """Step k (the next one) with what the controller saw and sent; returns :attr:`out`.

        y: the measured plant state y_k (4,); r: the reference-model state r_k (4,); w_hat:
        the weight estimate W_hat_k (n,) used in u_k; tau_cmd: the command of step k, N. All
        float64 arrays.
        """
        detector_step(y, r, w_hat, tau_cmd, self.dp, self.act.kind, self._cent,
                      self._width, self.ds, self._e, self._psi, self.out)
        return self.out

    def step(self, y: F64, r: F64, w_hat: F64, tau_cmd: float) -> DetectorStep:
        """:meth:`advance`, as a :class:`DetectorStep`."""
        o = self.advance(np.ascontiguousarray(y, dtype=np.float64),
                         np.ascontiguousarray(r, dtype=np.float64),
                         np.ascontiguousarray(w_hat, dtype=np.float64), float(tau_cmd))
        return DetectorStep(self.k, o[O_R:O_R + 4].copy(), float(o[O_Z]), float(o[O_CHI2]),
                            float(o[O_CUSUM]), float(o[O_SIGMA]),
                            (bool(o[O_ALARM]), bool(o[O_ALARM + 1]), bool(o[O_ALARM + 2])))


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
    """The columns of y_k, what the controller received, in a run table: ``x_ctrl ...`` (after
    a sensor attack, fdi_attacker.sensor_attack) when present, else ``x_meas ...``, else the
    state x_k (tables written before the sensor model, where y_k = x_k)."""
    for suffix in ('_ctrl', '_meas'):
        cols = tuple(f'{c}{suffix}' for c in STATE_COLUMNS)
        if all(c in columns for c in cols):
            return cols
    return STATE_COLUMNS


def _inputs(columns: Mapping[str, np.ndarray], exp: Experiment
            ) -> tuple[F64, F64, F64, F64]:
    """(Y, R, W, tau) of a run table: y_k (:func:`measured_columns`), the reference
    ``*_ref``, ``w_hat_1 ...`` (as many as the controller's Psi has features), ``effort_cmd``."""
    c = exp.ismc_controller
    n_w = make_activation(c.psi, tuple(c.rbf_centers), c.rbf_width).n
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

    def stack(names: tuple[str, ...] | list[str]) -> F64:
        out = np.empty((n, len(names)))
        for j, name in enumerate(names):
            out[:, j] = arrays[name]
        return out

    return (stack(ycols), stack(REFERENCE_COLUMNS),
            stack([w_hat_name(i + 1) for i in range(n_w)]),
            np.ascontiguousarray(arrays['effort_cmd']))


def detector_columns(columns: Mapping[str, np.ndarray], exp: Experiment,
                     config: DetectorConfig | None = None) -> dict[str, F64]:
    """The detector's run-table columns (:data:`DETECTOR_COLUMNS` -> (n,)) of a run table,
    by :func:`detector_run`: what the ``attack_detector`` node publishes, step by step.

    Raises
    ------
    InputError
        A column is missing or the columns differ in length.
    """
    Y, R, W, tau = _inputs(columns, exp)
    dp, ds, act = pack_detector(exp, config)
    out = np.empty((Y.shape[0], N_DOUT))
    detector_run(Y, R, W, tau, dp, act.kind, act.centers, act.width, ds, out)
    return {name: np.ascontiguousarray(out[:, j]) for j, name in enumerate(DETECTOR_COLUMNS)}


def _result(cols: Mapping[str, np.ndarray], config: DetectorConfig, dt: float
            ) -> DetectionResult:
    alarms = {t: np.asarray(cols[f'alarm_{t}'], dtype=np.float64) > 0.5 for t in TESTS}  # NaN: no
    first = {t: (int(np.argmax(a)) if a.any() else None) for t, a in alarms.items()}
    res = np.column_stack([np.asarray(cols[c], dtype=np.float64) for c in DETECTOR_COLUMNS[:4]])
    z, chi2, cusum, sigma_hat = (np.asarray(cols[c], dtype=np.float64)
                                 for c in DETECTOR_COLUMNS[4:8])
    return DetectionResult(res, z, chi2, cusum, sigma_hat, alarms, first, config, dt)


def detect(columns: Mapping[str, np.ndarray], exp: Experiment,
           config: DetectorConfig | None = None) -> DetectionResult:
    """The detector over a run table (column name -> (n,) array), recomputed from its inputs
    (:func:`detector_columns`): y_k, ``*_ref``, ``w_hat_*`` and ``effort_cmd``.

    Raises
    ------
    InputError
        A column is missing or the columns differ in length.
    """
    config = config_of(exp, config)
    return _result(detector_columns(columns, exp, config), config, float(exp.dt))


def recorded_detection(columns: Mapping[str, np.ndarray], exp: Experiment) -> DetectionResult:
    """The detection a run table holds in its detector columns (what the node published, for
    a table read from a bag), with the experiment's configuration; NaN columns (a run without
    the detector) give NaN statistics and no alarm.

    Raises
    ------
    InputError
        The table has no detector columns.
    """
    missing = [c for c in DETECTOR_COLUMNS if c not in columns]
    if missing:
        msg = f'run table lacks the detector column(s) {", ".join(missing)}'
        raise InputError(msg)
    return _result(columns, DetectorConfig.of(exp), float(exp.dt))
