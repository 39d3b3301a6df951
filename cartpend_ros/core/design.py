"""State-feedback gain design by the LMI (52)-(56), and the choice of the sliding-surface row L.

The paper asks for C such that A + BC is Hurwitz, certified by a Lyapunov matrix P (52)-(54):

    (A + BC)^T P + P (A + BC) < 0,                      (52)

and makes it linear with P_bar = P^-1 and Q = C P_bar (the paper writes Q = C P^-1 with its P):

    P_bar A^T + Q^T B^T + A P_bar + B Q < 0,            (55)
    C = Q P_bar^-1.                                     (56)

What :func:`design_gain` solves (model.md section 5), with mu >= 0 the decay rate:

    minimize    kappa + t
    subject to  P_bar >= I,                             P_bar > 0, and the scale of (55)
                P_bar <= t I,                           a well-conditioned certificate
                [[P_bar, Q^T], [Q, kappa]] >= 0,        C P_bar C^T <= kappa (Schur complement)
                kappa <= gain_bound^2,                  so ||C||_2 <= gain_bound
                (55) + 2 mu P_bar <= -I.                the strict inequality, with a margin

Why this shape:

- (55) is homogeneous in (P_bar, Q): any solution scaled by s > 0 is one too. Its strict
  inequalities are therefore posed as P_bar >= I and (55) + 2 mu P_bar <= -I without loss of
  generality; the solver never has to decide whether a number is "strictly" negative.
- Decay rate: (55) + 2 mu P_bar < 0 says (A + BC + mu I) is Hurwitz, i.e. every pole of A + BC
  has real part < -mu. With P_bar <= t I the bound is strict by a known amount:
  Re(lambda) <= -mu - 1/(2 t).
- The gain stays finite: from the Schur block, C P_bar C^T <= kappa, and P_bar >= I gives
  ||C||^2 <= C P_bar C^T <= kappa <= gain_bound^2. The bound is sufficient, not exact (a gain
  with ||C|| <= gain_bound may exist that this cannot certify), which makes large decay rates
  infeasible a little earlier than pole placement would.
- The objective (Clarabel): only a feasible point is needed, but a well-defined one. Minimising
  kappa alone makes P_bar ill-conditioned (cond ~1e6 for the paper's plant; Clarabel reports
  "optimal_inaccurate", with a pole on the boundary -mu); adding t keeps the certificate
  well-conditioned and the poles strictly inside the margin: the "small gain, round
  certificate" solution. SCS, the fallback, is asked for a feasible point of the same
  constraints (:data:`FEASIBILITY_ONLY`), as it converges poorly on the optimisation; its gain
  differs from Clarabel's and has the same guarantees.

Every solution is re-checked in numpy with C itself (never only with the solver's Q): an
inaccurate or infeasible solution raises :class:`DesignError`, it never returns a gain.

The sliding surface (26) uses L e; the control enters it through the scalar L B (paper section 3,
tau_3 of (30)). The paper's L gives L B ~ 2.6e-4, a surface almost insensitive to the control;
L = B^+ (:func:`l_pinv`, L B = 1) is the documented well-conditioned alternative.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cartpend_ros.core.errors import DesignError, InputError

F64 = NDArray[np.float64]
C128 = NDArray[np.complex128]

#: Solvers tried in this order when none is named: Clarabel (interior point, accurate), then SCS
#: (first order, more robust on badly scaled data, less accurate).
DEFAULT_SOLVERS = ('CLARABEL', 'SCS')

#: |L B| below this makes :func:`lb_warning` warn (the paper's L gives ~2.6e-4).
LB_WARN = 1.0e-2

#: First-order solvers that crawl on the optimisation (SCS takes 10^5 iterations and returns
#: "optimal_inaccurate" points with unstable poles); they are asked for a feasible point of the
#: same constraints instead, which SCS finds in a few hundred iterations. Either is re-checked.
FEASIBILITY_ONLY = frozenset({'SCS'})

# The strictness margin of (55) in its normalised form, (55) + 2 mu P_bar <= -EPS I with
# P_bar >= I; the re-check accepts a solution whose margin is at least half of it.
_EPS = 1.0


@dataclass(frozen=True, eq=False)
class DesignResult:
    """A gain C from the LMI (55)-(56), with its certificate and the checks it passed.

    Arrays are read-only. ``n`` is the state dimension (4 for the cart-pendulum).
    """

    C: F64  # (n,) state-feedback gain of (25)/(56), u = C e; N per unit of e
    P: F64  # (n, n) Lyapunov matrix of (52)-(53), P = P_bar^-1
    P_bar: F64  # (n, n) the LMI variable of (55), P_bar >= I
    poles: C128  # (n,) eigenvalues of A + BC, by decreasing real part; 1/s
    L: F64  # (n,) sliding-surface row of (26) that LB refers to
    LB: float  # L B: how strongly the control moves the sliding variable (26), (30)
    decay: float  # mu: every pole has Re <= -mu; 1/s
    gain_bound: float | None  # ||C||_2 <= gain_bound was imposed (None: not imposed)
    solver: str  # the cvxpy solver that produced the solution
    solve_time: float  # wall time of the solve (cvxpy canonicalisation + solver), s

    @property
    def margin(self) -> float:
        """Stability margin -max Re(poles) of A + BC, 1/s (>= decay)."""
        return float(-np.max(self.poles.real))

    @property
    def warning(self) -> str | None:
        """:func:`lb_warning` of :attr:`LB`."""
        return lb_warning(self.LB)


def l_pinv(B: ArrayLike) -> F64:
    """The well-conditioned sliding-surface row L = B^+ = B^T / (B^T B), so that L B = 1.

    Parameters
    ----------
    B : (n,) input vector of the error system (9)/(11).

    Returns
    -------
    L : (n,) the Moore-Penrose pseudo-inverse of the column B, as a row.
    """
    b = _vector(B, 'B')
    bb = float(b @ b)
    if bb == 0.0:
        msg = 'B = 0: the control does not enter the error system, so no L gives L B = 1'
        raise DesignError(msg)
    return b / bb


def lb_warning(LB: float) -> str | None:
    """A warning when the sliding variable is nearly insensitive to the control, else None.

    The switching and reaching terms of (30) act through z = L B S; with |L B| small the
    surface (26) barely responds to u. Warns when |L B| < :data:`LB_WARN` (the paper's L gives
    L B ~ 2.6e-4).
    """
    if not np.isfinite(LB):
        return f'L B = {LB} is not finite'
    if abs(LB) < LB_WARN:
        return (f'L B = {LB:.3g}: the sliding variable is nearly insensitive to the control '
                f'(|L B| < {LB_WARN:g}); L = B^+ gives L B = 1')
    return None


def closed_loop_poles(A: ArrayLike, B: ArrayLike, C: ArrayLike) -> C128:
    """Eigenvalues of A + B C (n,), sorted by decreasing real part, then imaginary part."""
    a = np.asarray(A, dtype=np.float64)
    poles = np.linalg.eigvals(a + np.outer(np.asarray(B, dtype=np.float64),
                                           np.asarray(C, dtype=np.float64)))
    poles = poles.astype(np.complex128)
    order = np.lexsort((-poles.imag, -poles.real))
    return poles[order]


MAX_DECAY = 1.0e6
"""Largest decay rate mu accepted, 1/s: 2 mu P_bar must stay finite in the LMI."""


def design_gain(
    A: ArrayLike,
    B: ArrayLike,
    *,
    decay: float = 0.0,
    gain_bound: float | None = 1.0e3,
    solver: str | None = None,
    L: ArrayLike | None = None,
) -> DesignResult:
    """Solve the LMI (55) with decay rate ``decay``; return C = Q P_bar^-1 (56) and its checks.

    The formulation (normalisation, gain bound, objective) is in the module docstring.

    Parameters
    ----------
    A : (n, n) error-system matrix of (9)/(11), 1/s and 1/s^2 blocks.
    B : (n,) error-system input vector.
    decay : mu >= 0, 1/s; every pole of A + BC gets real part <= -mu.
    gain_bound : imposes ||C||_2 <= gain_bound (sufficient condition); None imposes nothing (the
        objective still keeps C finite).
    solver : a cvxpy solver name; default: Clarabel, falling back to SCS when Clarabel fails or
        reports an inaccurate solution.
    L : (n,) sliding-surface row for the reported L B; default L = B^+ (L B = 1).

    Returns
    -------
    DesignResult

    Raises
    ------
    InputError
        Malformed A, B, L, decay, gain_bound or an unknown solver.
    DesignError
        The LMI is infeasible (no such C with this decay rate and gain bound), the solvers
        failed, or the returned C fails the re-check in numpy: (A + BC) P_bar + P_bar (A + BC)^T
        + 2 mu P_bar < 0, P_bar > 0, Re(poles) <= -mu, ||C|| <= gain_bound.
    """
    if float(decay) > MAX_DECAY:  # before the heavy import: bad input is refused at once
        msg = (f'decay must be <= {MAX_DECAY:g} 1/s (poles faster than that are beyond any '
               f'sampled loop, and the LMI data would overflow), got {decay!r}')
        raise InputError(msg)
    import cvxpy as cp  # heavy: imported only by the design
    from cvxpy.atoms.affine.bmat import bmat

    a, b = _system(A, B)
    n = a.shape[0]
    mu = _nonnegative(decay, 'decay')
    if gain_bound is not None and not (np.isfinite(gain_bound) and gain_bound > 0.0):
        msg = f'gain_bound must be a positive finite number or None, got {gain_bound!r}'
        raise InputError(msg)
    if not np.any(b):
        msg = 'B = 0: the control does not enter the error system, so no gain C can act'
        raise DesignError(msg)
    row = l_pinv(b) if L is None else _vector(L, 'L', n)
    names = _solver_names(solver, cp.installed_solvers())  # type: ignore[no-untyped-call]

    I = np.eye(n)
    Bc = b.reshape(n, 1)
    P_bar = cp.Variable((n, n), symmetric=True)
    Q = cp.Variable((1, n))
    kappa = cp.Variable((1, 1))
    t = cp.Variable()
    lmi = P_bar @ a.T + Q.T @ Bc.T + a @ P_bar + Bc @ Q + 2.0 * mu * P_bar  # (55) + 2 mu P_bar
    block = bmat([[P_bar, Q.T], [Q, kappa]])  # type: ignore[no-untyped-call]
    constraints = [
        P_bar >> I,
        P_bar << t * I,
        0.5 * (block + block.T) >> 0,
        0.5 * (lmi + lmi.T) << -_EPS * I,
    ]
    if gain_bound is not None:
        constraints.append(kappa <= gain_bound**2)
    optimum = cp.Problem(cp.Minimize(kappa[0, 0] + t), constraints)
    feasible = cp.Problem(cp.Minimize(0.0), constraints)

    notes: list[str] = []
    used = ''
    elapsed = 0.0
    for name in names:
        problem = feasible if name in FEASIBILITY_ONLY else optimum
        start = time.perf_counter()
        try:
            with warnings.catch_warnings():
                # cvxpy warns about inaccurate solutions; the status is checked below.
                warnings.simplefilter('ignore')
                problem.solve(solver=name)  # type: ignore[no-untyped-call]
        except cp.error.SolverError as exc:
            notes.append(f'{name} failed ({exc})')
            continue
        elapsed = time.perf_counter() - start
        status = str(problem.status)
        if status == cp.OPTIMAL:
            used = name
            break
        if status in (cp.INFEASIBLE, cp.UNBOUNDED):
            notes.append(f'{name}: {status}')
            raise DesignError(_infeasible(mu, gain_bound, '; '.join(notes))) from None
        notes.append(f'{name} returned {status}')
    if not used:
        if notes and all('infeasible' in note for note in notes):
            raise DesignError(_infeasible(mu, gain_bound, '; '.join(notes)))
        msg = ('the LMI (55) was not solved accurately, refusing to return a gain: '
               + '; '.join(notes))
        raise DesignError(msg)

    Pb = _value(P_bar.value, (n, n), 'P_bar')
    Pb = 0.5 * (Pb + Pb.T)
    Qv = _value(Q.value, (1, n), 'Q').ravel()
    C, poles = _check(a, b, Pb, Qv, mu, gain_bound, used)
    P = np.linalg.inv(Pb)
    P = 0.5 * (P + P.T)
    for arr in (C, P, Pb, poles, row):
        arr.setflags(write=False)
    return DesignResult(C=C, P=P, P_bar=Pb, poles=poles, L=row, LB=float(row @ b), decay=mu,
                        gain_bound=gain_bound, solver=used, solve_time=elapsed)


def _check(a: F64, b: F64, Pb: F64, Qv: F64, mu: float, gain_bound: float | None,
           solver: str) -> tuple[F64, C128]:
    """C = Q P_bar^-1 (56) and the poles of A + BC, after checking the solver's answer in
    numpy; raises DesignError."""
    where = f' ({solver} solution, decay {mu:g})'
    if not (np.all(np.isfinite(Pb)) and np.all(np.isfinite(Qv))):
        raise DesignError('the LMI solution has non-finite entries' + where)
    lam_P = np.linalg.eigvalsh(Pb)
    if lam_P[0] < 0.5:
        msg = f'P_bar is not positive definite enough: min eigenvalue {lam_P[0]:.3g} < 0.5'
        raise DesignError(msg + where)
    C = np.linalg.solve(Pb, Qv)  # C^T = P_bar^-1 Q^T, P_bar symmetric (56)
    if not np.all(np.isfinite(C)):
        raise DesignError('the gain C = Q P_bar^-1 is not finite' + where)
    Acl = a + np.outer(b, C)
    lmi = Acl @ Pb + Pb @ Acl.T + 2.0 * mu * Pb
    lam = float(np.max(np.linalg.eigvalsh(0.5 * (lmi + lmi.T))))
    if not lam < 0.0:
        msg = (f'C fails the strict inequality (55): (A + BC) P_bar + P_bar (A + BC)^T + 2 mu '
               f'P_bar has eigenvalue {lam:.3g} >= 0')
        raise DesignError(msg + where)
    if lam > -0.5 * _EPS:
        msg = (f'inaccurate solution: the left side of (55) has eigenvalue {lam:.3g}, the '
               f'solver claimed <= {-_EPS:g}')
        raise DesignError(msg + where)
    poles = closed_loop_poles(a, b, C)
    re_max = float(np.max(poles.real))
    tol = 1.0e-6 * max(1.0, mu)
    if re_max > -mu + tol or not np.isfinite(re_max):
        msg = f'a pole of A + BC has real part {re_max:.6g} > -decay = {-mu if mu else 0.0:g}'
        raise DesignError(msg + where)
    norm_C = float(np.linalg.norm(C))
    if gain_bound is not None and norm_C > gain_bound * (1.0 + 1.0e-6):
        msg = f'||C|| = {norm_C:.6g} exceeds the gain bound {gain_bound:g}'
        raise DesignError(msg + where)
    return C.astype(np.float64), poles


def _infeasible(mu: float, gain_bound: float | None, detail: str) -> str:
    bound = 'no gain bound' if gain_bound is None else f'||C|| <= {gain_bound:g}'
    return (f'the LMI (55) is infeasible with decay {mu:g} 1/s and {bound}: no gain C '
            f'certifies Re(poles of A + BC) <= {-mu if mu else 0.0:g} (is (A, B) stabilisable?); '
            f'lower the decay rate or raise the gain bound ({detail})')


def _solver_names(solver: str | None, installed: list[str]) -> list[str]:
    if solver is None:
        names = [s for s in DEFAULT_SOLVERS if s in installed]
        if not names:
            msg = f'none of the solvers {", ".join(DEFAULT_SOLVERS)} is installed (cvxpy has: '
            raise DesignError(msg + ', '.join(installed) + ')')
        return names
    name = solver.upper()
    if name not in installed:
        msg = f'solver {solver!r} is not installed; cvxpy has: {", ".join(installed)}'
        raise InputError(msg)
    return [name]


def _value(value: object, shape: tuple[int, ...], name: str) -> F64:
    if value is None:
        raise DesignError(f'the solver returned no value for {name}')
    arr = np.asarray(value, dtype=np.float64).reshape(shape)
    return arr


def _nonnegative(value: float, name: str) -> float:
    x = float(value)
    if not (np.isfinite(x) and x >= 0.0):
        msg = f'{name} must be a finite number >= 0, got {value!r}'
        raise InputError(msg)
    return x


def _vector(value: ArrayLike, name: str, n: int | None = None) -> F64:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.ravel()
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        want = f'({n},)' if n is not None else '(n,)'
        msg = f'{name} must have shape {want}, got {np.shape(value)}'
        raise InputError(msg)
    if not np.all(np.isfinite(arr)):
        raise InputError(f'{name} has non-finite entries')
    return arr


def _system(A: ArrayLike, B: ArrayLike) -> tuple[F64, F64]:
    a = np.asarray(A, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] == 0:
        msg = f'A must be a square (n, n) matrix, got shape {np.shape(A)}'
        raise InputError(msg)
    if not np.all(np.isfinite(a)):
        raise InputError('A has non-finite entries')
    return a, _vector(B, 'B', a.shape[0])
