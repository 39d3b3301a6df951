"""The sampled-data closed loop of model.md section 6, offline and in batches.

One compiled kernel, :func:`_run_lanes`, runs experiments step by step with the same step
functions the ROS 2 nodes call (:func:`~cartpend_ros.core.ismc.controller_lanes` behind the
nodes' ``controller_step``, :func:`~cartpend_ros.core.attacks.attack_step`,
:func:`~cartpend_ros.core.model.rk4_lanes` behind ``rk4_step``,
:func:`~cartpend_ros.core.signals.reference_input`). :func:`simulate_batch` groups experiments
of the same shape and variant, and each thread (``prange``) steps a tile of them side by
side: the controller and the integrator are written with the experiments on the last axis, so
one pass over an equation serves them all in vector instructions. A lane's arithmetic does not
depend on its neighbours, so each result is bit for bit the result of :func:`simulate`, which
is :func:`simulate_batch` of one (one lane).

Per step k (t_k = k dt_ns / 1e9, from the integer step):

1. the sensors measure y_k of the plant state x_k (:mod:`~cartpend_ros.core.hardware`; y_k =
   x_k by default), a sensor attack turns it into y_c,k (:mod:`~cartpend_ros.core.
   sensor_attacks`; y_k by default); e_k = y_c,k - r_k (received state minus reference);
2. the controller advances to t_k and computes u_k; tau_cmd = T(t_k) + u_k (feed-forward);
3. the attacker computes sigma_k from e_k (and the covert attack's model takes sigma_k);
   the plant receives tau_tilde = tau_cmd + sigma_k,
   and its actuator applies tau_k (delay, saturation, rate limit; tau_tilde by default);
   the attack detector (:mod:`~cartpend_ros.core.detection`, when its columns are recorded)
   takes y_c,k, r_k, tau_cmd and the controller's Psi(e_k) W_hat_k;
4. the plant integrates over [t_k, t_k + dt] with RK4, tau_k and omega_k held (omega from the
   true state); the reference model advances the same way with T(t_k) held.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import get_num_threads, njit, prange
from numpy.typing import NDArray

from cartpend_ros.core.attacks import (
    A_NN,
    Q_N,
    Q_STRUCTURAL,
    Q_TYPE,
    attack_from_psi,
    attack_noise,
    attack_observe,
    attack_step,
    nn_attack_lanes,
    pack_attack,
)
from cartpend_ros.core.columns import (
    DETECTOR_COLUMNS,
    table_columns,
)
from cartpend_ros.core.detection import N_DOUT, detector_update, pack_detector
from cartpend_ros.core.eigen import jacobi_scratch_size
from cartpend_ros.core.hardware import (
    H_ACT,
    H_SENSE,
    H_STRUCTURAL,
    actuator_force,
    pack_hardware,
    sensor_noise,
)
from cartpend_ros.core.ismc import (
    BLK_W,
    N_OUT,
    O_DR,
    O_LMIN,
    O_S,
    P_N,
    P_STRUCTURAL,
    SC_PSI,
    command_lane,
    controller_lanes,
    lane_scratch_rows,
    pack_controller,
    state_block,
)
from cartpend_ros.core.metric_rules import (
    SETTLE_FLOOR,
    SETTLE_FRACTION,
    THEOREM1_BOUND,
    first_settled_row,
)
from cartpend_ros.core.model import LINEAR, MODEL_CODES, plant_coefficients, rk4_lanes
from cartpend_ros.core.params import Experiment
from cartpend_ros.core.recording import column_sources, write_row
from cartpend_ros.core.sensor_attacks import (
    S_STRUCTURAL,
    SQ_ON,
    covert_advance,
    measure_lanes,
    pack_sensor_attack,
)
from cartpend_ros.core.signals import (
    disturbance_lanes,
    disturbance_noise,
    pack_disturbance,
    pack_reference,
    reference_input,
)
from cartpend_ros.core.streaming import acc_rows, accumulate_lanes, init_acc
from cartpend_ros.core.streaming import scratch_rows as acc_scratch_rows

F64 = NDArray[np.float64]


@dataclass
class SimResult:
    """Result of one simulated experiment.

    ``columns`` maps each run-table column name to an array (n_steps,); ``failed`` is set when
    the loop produced a non-finite value at step ``failed_step`` (later rows are NaN).
    ``sums`` is the metrics' accumulator (:mod:`~cartpend_ros.core.streaming`, rows
    ``A_*``) when :func:`simulate_batch` was given ``settle_times``, else None; it is
    meaningless for a failed run.
    """

    experiment: Experiment
    columns: dict[str, F64] = field(repr=False)
    failed: bool = False
    failed_step: int | None = None
    message: str = ''
    sums: F64 | None = field(default=None, repr=False)

    @property
    def n_steps(self) -> int:
        """Number of rows."""
        return len(next(iter(self.columns.values()))) if self.columns else 0


LANES = 256  # most experiments a thread steps together (a tile; profile_core.py --lanes)


def tile_lanes(n_exp: int, threads: int, most: int | None = None) -> int:
    """Lanes per tile for ``n_exp`` experiments of a group on ``threads`` threads: an even share
    per thread, in as few tiles of at most ``most`` (default ``LANES``) as it takes."""
    per = -(-max(n_exp, 1) // max(threads, 1))
    tiles = -(-per // (LANES if most is None else most))  # tiles per thread
    return max(1, -(-per // tiles))


@njit(cache=True)
def _run_lanes(n_steps: int, dt_ns: int, model: int, substeps: int, ckind: int, PC: F64,
               DP: F64, NC: F64, RP: F64, X0: F64, CP: F64, CCENT: F64, CWIDTH: F64, CS: F64,
               AP: F64, akind: NDArray[np.int64], ACENT: F64, AWIDTH: F64, AST: F64, NA: F64,
               ND: F64, SAMEPSI: NDArray[np.bool_], with_lambda: bool, sel: NDArray[np.int64],
               OUT: F64, FAILED: NDArray[np.int64], stream: bool, k_settle: int, WREF: F64,
               ETA: F64, OUTACC: F64, HP: F64, HS: F64, NS: F64, SP: F64, SS: F64,
               SN: F64, DDP: F64, DDS: F64) -> None:
    """Run the experiments (lanes) b = 0 ... nb-1 side by side, step by step; write the
    selected columns ``sel`` (positions in a row of ``table_columns(n)``) of each row into
    OUT[b] (n_steps, len(sel)) and, if ``stream``,
    the metrics' accumulator (:mod:`~cartpend_ros.core.streaming`; settled rows from
    ``k_settle``, the attacker's W in WREF[b], eta in ETA[b]) into OUTACC[b]. HP, HS and NS
    are the sensors' and the actuator's parameters, states and noise draws
    (:mod:`~cartpend_ros.core.hardware`), SP, SS and SN the sensor attack's
    (:mod:`~cartpend_ros.core.sensor_attacks`). DDP and DDS are the attack detector's
    parameters and states (:func:`~cartpend_ros.core.detection.pack_detector`; no columns:
    the detector does not run): each lane's detector steps after its controller, on what the
    controller received and sent and the controller's own Psi(e_k) W_hat_k.

    The arguments before ``PC`` hold for every lane; so do the slots ``P_STRUCTURAL`` of CP
    and ``Q_STRUCTURAL`` of AP, read from the first lane. Per-experiment arrays have the
    experiment on their first axis, except ``CP`` and ``CS`` (lanes last, as
    :func:`~cartpend_ros.core.ismc.controller_lanes` wants them), and so do ``H_STRUCTURAL``
    of HP. FAILED[b] receives -1, or
    the first step whose state or force is not finite (rows from there on NaN; the lane
    stops, the others go on).
    """
    nb = X0.shape[0]
    n = int(CP[P_N, 0])
    X = np.ascontiguousarray(X0.T)  # (4, nb): lanes last, as rk4_lanes wants them
    R = np.zeros((4, nb))
    PCT = np.ascontiguousarray(PC.T)
    NCT = np.ascontiguousarray(NC.T)
    E = np.empty((4, nb))
    sense = HP[0, H_SENSE] != 0.0
    act = HP[0, H_ACT] != 0.0
    satt = SP[0, SQ_ON] != 0.0
    ET = np.empty((4, nb)) if sense or satt else E  # the true error (E: the received one)
    Y = np.empty((4, nb))
    YC = np.empty((4, nb))
    Q = YC if satt else (Y if sense else X)  # what the controller received
    det = DDP.shape[1] > 0
    DOUT = np.zeros((nb, N_DOUT))
    ydet = np.empty(4)
    S5 = np.empty((5, 4))
    e = np.empty(4)
    hout = np.zeros(2)
    APP = np.zeros(nb)
    SAT = np.zeros(nb)
    K = np.empty((20, nb))
    TAU = np.zeros(nb)
    CMD = np.zeros(nb)
    SIG = np.zeros(nb)
    ACT = np.zeros(nb)
    WD = np.zeros(nb)
    WDN = np.zeros(nb)  # w_d of the step, for the lanes still running
    TT = np.zeros(nb)
    ZERO = np.zeros(nb)
    SC = np.empty((lane_scratch_rows(n), nb))
    LW = np.empty(jacobi_scratch_size(n))
    COUT = np.empty((N_OUT, nb))
    aout = np.empty(2)
    SIGN = np.zeros(nb)  # the nn attack of every lane, when all of them have it on e_k's Psi
    ACTN = np.zeros(nb)
    nn = True
    for b in range(nb):
        nn = nn and AP[b, Q_TYPE] == A_NN and SAMEPSI[b]
    apsi = np.empty(max(int(AP[0, Q_N]), 1))
    dt = dt_ns / 1e9
    na = NA.shape[1]
    o_w = state_block(n, BLK_W)
    nsel = sel.shape[0]
    SRC, IDX = column_sources(n, o_w, sel, sense, satt, act)
    ACC = np.empty((acc_rows(n) if stream else 0, nb))
    WR = np.ascontiguousarray(WREF.T)  # (n, nb)
    ACCTMP = np.empty((acc_scratch_rows(n), nb))
    if stream:
        init_acc(ACC, SETTLE_FLOOR)
    for b in range(nb):
        FAILED[b] = -1
    # Every lane with the same reference (a sweep that does not vary it): T(t_k) and the
    # reference model are computed once per step for all of them, the same bits as each
    # lane's own (the lanes' arithmetic does not depend on their neighbours).
    same_ref = True
    for b in range(1, nb):
        for i in range(RP.shape[1]):
            same_ref = same_ref and RP[b, i] == RP[0, i]
        for i in range(NC.shape[1]):
            same_ref = same_ref and NC[b, i] == NC[0, i]
    R1 = np.zeros((4, 1))
    NCT1 = np.ascontiguousarray(NCT[:, :1])
    T1 = np.zeros(1)
    Z1 = np.zeros(1)
    K1 = np.empty((20, 1))
    T0 = 0.0
    for k in range(n_steps):
        t = (k * dt_ns) / 1e9
        if same_ref:
            T0 = reference_input(RP[0], t)
        measure_lanes(k, X, R, HP, NS, SP, SS, SN, sense, satt, Y, YC, E, ET, S5)
        controller_lanes(k, E, CP, ckind, CCENT, CWIDTH, CS, SC, COUT, LW, with_lambda)
        disturbance_lanes(k, t, DP, ET[0], ND, WDN)
        if nn:
            nn_attack_lanes(k, SC, SC_PSI, AP, SIGN, ACTN)
        for b in range(nb):
            if FAILED[b] >= 0:
                continue
            T = T0 if same_ref else reference_input(RP[b], t)
            tau_cmd = command_lane(b, T, CP, CS, COUT)
            if nn:  # the bits of attack_from_psi, computed for all lanes above
                aout[0] = SIGN[b]
                aout[1] = ACTN[b]
                if ACTN[b] == 0.0:
                    AST[b, 0] = tau_cmd + 0.0
            else:
                for i in range(4):
                    e[i] = E[i, b]
                noise = NA[b, k] if k < na else 0.0
                if SAMEPSI[b]:
                    for i in range(apsi.shape[0]):
                        apsi[i] = SC[SC_PSI + i, b]
                    attack_observe(k, e, AP[b], AST[b])
                    attack_from_psi(k, tau_cmd, noise, AP[b], AST[b], apsi, aout)
                else:
                    attack_step(k, e, tau_cmd, noise, AP[b], akind[b], ACENT[b], AWIDTH[b],
                                AST[b], apsi, aout)
            if satt:
                covert_advance(aout[0], SP[b], SS[b])
            tau = tau_cmd + aout[0]
            if not np.isfinite(tau) or not np.isfinite(COUT[O_S, b]):
                FAILED[b] = k
                continue
            if act:
                actuator_force(k, tau, HP[b], HS[b], hout)
                APP[b] = hout[0]
                SAT[b] = hout[1]
            TAU[b] = tau
            CMD[b] = tau_cmd
            SIG[b] = aout[0]
            ACT[b] = aout[1]
            WD[b] = WDN[b]
            TT[b] = T
            if det:  # sigma_hat_k = Psi(e_k) W_hat_k, as detector_step computes it
                sh = 0.0
                for i in range(n):
                    sh += SC[SC_PSI + i, b] * CS[o_w + i, b]
                for i in range(4):
                    ydet[i] = Q[i, b]
                detector_update(ydet, tau_cmd, sh, DDP[b], DDS[b], DOUT[b])
        # the selected columns of row k (a lane that failed gets NaN in these rows at the end)
        write_row(OUT, k, SRC, IDX, t, X, R, COUT, CS, Y, YC, DOUT, CMD, TAU, SIG, TT, APP,
                  SAT, ACT)
        if stream:
            accumulate_lanes(k, n_steps, k_settle, ET, TAU, CMD, SIG, ACT, SAT, COUT[O_S],
                             COUT[O_DR], COUT[O_LMIN], CS, o_w, SC, SC_PSI, n, WR, ETA,
                             SETTLE_FRACTION, THEOREM1_BOUND, with_lambda, ACC, ACCTMP)
        # plant and reference model over [t_k, t_k + dt], every lane at once (a failed lane
        # goes on with its last values; nothing of it is recorded any more)
        rk4_lanes(model, PCT, X, APP if act else TAU, WD, WD, dt, substeps, K)
        if same_ref:
            T1[0] = T0
            rk4_lanes(LINEAR, NCT1, R1, T1, Z1, Z1, dt, 1, K1)
            for i in range(4):
                for b in range(nb):
                    R[i, b] = R1[i, 0]
        else:
            rk4_lanes(LINEAR, NCT, R, TT, ZERO, ZERO, dt, 1, K)
        for b in range(nb):
            if FAILED[b] < 0:
                for i in range(4):
                    if not np.isfinite(X[i, b]):
                        FAILED[b] = k + 1
    for b in range(nb):
        if FAILED[b] >= 0:
            for k in range(FAILED[b], n_steps):
                for j in range(nsel):
                    OUT[b, k, j] = np.nan
        for r in range(ACC.shape[0]):
            OUTACC[b, r] = ACC[r, b]


@njit(cache=True, parallel=True)
def _run_many(n_steps: int, dt_ns: int, model: int, substeps: int, ckind: int, PC: F64,
              DP: F64, NC: F64, RP: F64, X0: F64, CP: F64, CCENT: F64, CWIDTH: F64, CS: F64,
              AP: F64, akind: NDArray[np.int64], ACENT: F64, AWIDTH: F64, AST: F64, NA: F64,
              ND: F64, SAMEPSI: NDArray[np.bool_], with_lambda: bool, sel: NDArray[np.int64],
              OUT: F64, FAILED: NDArray[np.int64], stream: bool, k_settle: int, WREF: F64,
              ETA: F64, OUTACC: F64, HP: F64, HS: F64, NS: F64, SP: F64, SS: F64, SN: F64,
              DDP: F64, DDS: F64, lanes: int) -> None:
    n_exp = PC.shape[0]
    n_tiles = (n_exp + lanes - 1) // lanes
    for tile in prange(n_tiles):
        b0 = tile * lanes
        b1 = min(b0 + lanes, n_exp)
        _run_lanes(n_steps, dt_ns, model, substeps, ckind, PC[b0:b1], DP[b0:b1], NC[b0:b1],
                   RP[b0:b1], X0[b0:b1], np.ascontiguousarray(CP[b0:b1].T), CCENT[b0:b1],
                   CWIDTH[b0:b1], np.ascontiguousarray(CS[b0:b1].T), AP[b0:b1], akind[b0:b1],
                   ACENT[b0:b1], AWIDTH[b0:b1], AST[b0:b1], NA[b0:b1], ND[b0:b1],
                   SAMEPSI[b0:b1], with_lambda, sel, OUT[b0:b1], FAILED[b0:b1], stream,
                   k_settle, WREF[b0:b1], ETA[b0:b1], OUTACC[b0:b1], HP[b0:b1], HS[b0:b1],
                   NS[b0:b1], SP[b0:b1], SS[b0:b1], SN[b0:b1], DDP[b0:b1], DDS[b0:b1])


# The per-experiment arrays and scalars of _Prepared that _run_many takes, each stacked along a
# leading batch axis for a group (so their shapes are part of the group's key).
_ARRAYS = ('pc', 'dp', 'nc', 'rp', 'x0', 'cp', 'ccent', 'cwidth', 'cs', 'ap', 'akind', 'acent',
           'awidth', 'ast', 'na', 'nd', 'same_psi', 'wref', 'eta', 'hp', 'hs', 'ns', 'sp', 'ss',
           'sn', 'ddp', 'dds')


class _Prepared:
    """Packed arrays of one experiment, and the key of the batch group it can join.

    ``group`` holds the arguments of :func:`_run_many` that apply to a whole group; the key is
    those, the slots of the packed parameters the kernel reads from the first experiment only
    (``P_STRUCTURAL``, ``Q_STRUCTURAL``) and the shapes of the arrays stacked for the group.
    """

    def __init__(self, exp: Experiment, n_steps: int, detect: bool) -> None:
        self.exp = exp
        ctrl = pack_controller(exp)
        att = pack_attack(exp)
        plant = exp.plant
        self.pc = plant_coefficients(exp.robot, plant.delta_cm, plant.delta_cM)
        self.nc = plant_coefficients(exp.robot)
        self.dp = pack_disturbance(plant.disturbance)
        self.rp = pack_reference(exp.reference)
        self.x0 = np.array(exp.e0, dtype=np.float64)  # q_d(0) = q_d_dot(0) = 0
        self.cp, self.cs = ctrl.cp, ctrl.cs0.copy()
        self.ccent, self.cwidth = ctrl.act.centers, ctrl.act.width
        self.ap, self.ast = att.ap, att.as0.copy()
        self.akind, self.acent, self.awidth = att.act.kind, att.act.centers, att.act.width
        self.n = ctrl.n
        # the attacker's Psi is the controller's: the loop passes it on instead of evaluating
        # the same function of the same e_k twice
        self.same_psi = (att.act.kind == ctrl.act.kind and att.act.width == ctrl.act.width
                         and np.array_equal(att.act.centers, ctrl.act.centers))
        W = np.asarray(exp.fdi_attacker.attack.W, dtype=np.float64)
        # the attacker's W where it has one weight per feature (else ||W_hat - W|| is moot)
        self.wref = W.copy() if W.shape == (self.n,) else np.zeros(self.n)
        self.eta = float(exp.ismc_controller.eta)
        self.na = attack_noise(exp, n_steps)
        self.nd = disturbance_noise(exp, n_steps)
        self.hp, self.hs = pack_hardware(exp)
        self.ns = sensor_noise(exp, n_steps)
        self.sp, self.ss, self.sn = pack_sensor_attack(exp, n_steps)
        # the detector, when its columns are recorded (its window length is part of the key)
        self.ddp, self.dds = pack_detector(exp)[:2] if detect else (np.zeros(0), np.zeros(0))
        self.group = (n_steps, exp.dt_ns, MODEL_CODES[plant.model], plant.substeps,
                      ctrl.act.kind)
        self.key = (self.group, tuple(float(self.cp[i]) for i in P_STRUCTURAL),
                    tuple(float(self.ap[i]) for i in Q_STRUCTURAL),
                    tuple(float(self.hp[i]) for i in H_STRUCTURAL),
                    tuple(float(self.sp[i]) for i in S_STRUCTURAL),
                    tuple(np.shape(getattr(self, a)) for a in _ARRAYS))


def _groups(exps: Sequence[Experiment], duration: float | None, detect: bool = False
            ) -> list[list[tuple[int, _Prepared]]]:
    groups: dict[tuple[object, ...], list[tuple[int, _Prepared]]] = {}
    for i, exp in enumerate(exps):
        prep = _Prepared(exp, exp.n_steps(duration), detect)
        groups.setdefault(prep.key, []).append((i, prep))
    return list(groups.values())


def batch_groups(exps: Sequence[Experiment], duration: float | None = None) -> list[list[int]]:
    """How :func:`simulate_batch` groups ``exps``: lists of indices into ``exps``, each run by
    one compiled kernel (its experiments stepped side by side), in order of first appearance.

    Experiments share a group when they agree on what the kernel holds for a whole group: the
    number of steps, dt, the plant model and substeps, the controller's activation kind, the
    variant flags and feature counts (``P_STRUCTURAL``, ``Q_STRUCTURAL``) and the shapes of
    the packed arrays (e.g. the replay buffer, the noise draws).
    """
    return [[i for i, _ in members] for members in _groups(exps, duration)]


def _columns_selection(n: int, record: Sequence[str] | None
                       ) -> tuple[list[str], NDArray[np.int64]]:
    """(the table's columns in order, their positions in a row of ``table_columns(n)``)."""
    row = list(table_columns(n))
    names = row if record is None else list(record)
    for c in names:
        if c not in row:
            from cartpend_ros.core.errors import InputError
            raise InputError(f'unknown run-table column {c!r}')
    return names, np.array([row.index(c) for c in names], dtype=np.int64)


def simulate_batch(exps: Sequence[Experiment], duration: float | None = None, *,
                   record: Sequence[str] | None = None, with_lambda: bool | None = None,
                   settle_times: Sequence[float] | None = None) -> list[SimResult]:
    """Simulate many experiments, grouped along a leading batch axis and run in parallel.

    Parameters
    ----------
    exps : experiments; those that share a shape and a variant (:func:`batch_groups`) go in
        one group.
    duration : seconds (default: each experiment's own ``duration``); a whole multiple of dt.
    record : run-table columns to keep (default: all); fewer columns, less memory.
    with_lambda : compute lambda_min(M) at every step (a small eigenvalue problem, half the
        cost of a step); default: when ``lambda_min_M`` is among the recorded columns.
    settle_times : one per experiment, s: accumulate the metrics while stepping
        (:mod:`~cartpend_ros.core.streaming`, into :attr:`SimResult.sums`), the settled rows
        from this time on; ``record=()`` then keeps no table at all.

    Returns
    -------
    One :class:`SimResult` per experiment, in order; each equals :func:`simulate` of the same
    experiment bit for bit. A failing experiment (non-finite values) is marked, not fatal.
    """
    if settle_times is not None and len(settle_times) != len(exps):
        from cartpend_ros.core.errors import InputError
        raise InputError(f'settle_times: {len(settle_times)} values for {len(exps)} experiments')
    results: list[SimResult | None] = [None] * len(exps)
    detect = record is None or any(c in DETECTOR_COLUMNS for c in record)
    for members in _groups(exps, duration, detect):
        first = members[0][1]
        n_steps = first.group[0]
        names, sel = _columns_selection(first.n, record)
        lam = ('lambda_min_M' in names) if with_lambda is None else with_lambda
        out = np.empty((len(members), n_steps, len(sel)))
        failed = np.full(len(members), -1, dtype=np.int64)
        st = {a: np.ascontiguousarray(np.stack([getattr(p, a) for _, p in members]))
              for a in _ARRAYS}
        stream = settle_times is not None
        k_settle = 0
        if settle_times is not None:
            starts = {first_settled_row(n_steps, p.exp.dt_ns, float(p.exp.dt), settle_times[i])
                      for i, p in members}
            if len(starts) > 1:  # one settled window per kernel call: split the group
                return _by_settled_window(exps, duration, record, with_lambda, settle_times)
            k_settle = starts.pop()
        acc = np.zeros((len(members), acc_rows(first.n) if stream else 0))
        _run_many(*first.group, st['pc'], st['dp'], st['nc'], st['rp'], st['x0'], st['cp'],
                  st['ccent'], st['cwidth'], st['cs'], st['ap'], st['akind'], st['acent'],
                  st['awidth'], st['ast'], st['na'], st['nd'], st['same_psi'], lam, sel, out,
                  failed, stream, k_settle, st['wref'], st['eta'], acc, st['hp'], st['hs'],
                  st['ns'], st['sp'], st['ss'], st['sn'], st['ddp'], st['dds'],
                  tile_lanes(len(members), get_num_threads()))
        for b, (i, prep) in enumerate(members):
            f = int(failed[b])
            cols = {name: out[b, :, j] for j, name in enumerate(names)}
            msg = (f'non-finite values at step {f} (t = {f * prep.exp.dt_ns / 1e9:g} s)'
                   if f >= 0 else '')
            results[i] = SimResult(prep.exp, cols, f >= 0, f if f >= 0 else None, msg,
                                   acc[b] if stream else None)
    return [r for r in results if r is not None]


def _by_settled_window(exps: Sequence[Experiment], duration: float | None,
                       record: Sequence[str] | None, with_lambda: bool | None,
                       settle_times: Sequence[float]) -> list[SimResult]:
    # experiments of one group whose settled windows start at different rows: one call each
    by: dict[int, list[int]] = {}
    for i, exp in enumerate(exps):
        k = first_settled_row(exp.n_steps(duration), exp.dt_ns, float(exp.dt), settle_times[i])
        by.setdefault(k, []).append(i)
    results: list[SimResult | None] = [None] * len(exps)
    for idx in by.values():
        part = simulate_batch([exps[i] for i in idx], duration, record=record,
                              with_lambda=with_lambda,
                              settle_times=[settle_times[i] for i in idx])
        for i, r in zip(idx, part, strict=True):
            results[i] = r
    return [r for r in results if r is not None]


def simulate(exp: Experiment, duration: float | None = None, *,
             record: Sequence[str] | None = None, with_lambda: bool | None = None
             ) -> SimResult:
    """Simulate one experiment (model.md section 6); ``simulate_batch`` of one."""
    return simulate_batch([exp], duration, record=record, with_lambda=with_lambda)[0]
