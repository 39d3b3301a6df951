"""Gain design by the LMI (52)-(56) (model.md section 5), L = B^+, and ``cartpend design``.

Properties, not frozen numbers: the designed A + BC is Hurwitz with the requested margin, the
Lyapunov certificate holds when recomputed here, and impossible requests raise.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cartpend_ros import cli
from cartpend_ros.core.design import DesignResult, design_gain, l_pinv, lb_warning
from cartpend_ros.core.errors import DesignError, InputError
from cartpend_ros.core.model import error_system
from cartpend_ros.core.params import RobotParams

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / 'config' / 'paper.yaml'
L_PAPER = np.array([4.635, 2.684, 0.271, 0.099])


@pytest.fixture(scope='module')
def AB() -> tuple[np.ndarray, np.ndarray]:
    return error_system(RobotParams())


def assert_certificate(A: np.ndarray, B: np.ndarray, res: DesignResult, mu: float) -> None:
    """(52) with decay rate: (A + BC)^T P + P (A + BC) + 2 mu P < 0, P > 0, recomputed here."""
    Acl = A + np.outer(B, res.C)
    assert np.all(np.linalg.eigvalsh(res.P) > 0.0)
    lyap = Acl.T @ res.P + res.P @ Acl + 2.0 * mu * res.P
    assert np.max(np.linalg.eigvalsh(0.5 * (lyap + lyap.T))) < 0.0
    np.testing.assert_allclose(res.P @ res.P_bar, np.eye(4), atol=1e-8)


@pytest.mark.parametrize('mu', [0.0, 0.5, 1.0])
def test_closed_loop_is_hurwitz_with_margin(AB: tuple[np.ndarray, np.ndarray], mu: float) -> None:
    A, B = AB
    res = design_gain(A, B, decay=mu)
    poles = np.linalg.eigvals(A + np.outer(B, res.C))
    assert np.all(poles.real < 0.0)
    assert np.all(poles.real <= -mu)
    np.testing.assert_allclose(np.sort_complex(res.poles), np.sort_complex(poles), atol=1e-9)
    assert res.margin >= mu
    assert res.decay == mu
    assert np.linalg.norm(res.C) <= 1.0e3
    assert res.solver == 'CLARABEL'
    assert res.solve_time > 0.0
    assert_certificate(A, B, res, mu)


def test_larger_decay_needs_faster_poles(AB: tuple[np.ndarray, np.ndarray]) -> None:
    A, B = AB
    slow, fast = design_gain(A, B, decay=0.5), design_gain(A, B, decay=1.0)
    assert fast.margin > slow.margin >= 0.5


def test_scs_fallback_solver_gives_a_certified_gain(AB: tuple[np.ndarray, np.ndarray]) -> None:
    A, B = AB
    res = design_gain(A, B, decay=0.5, solver='scs')
    assert res.solver == 'SCS'
    assert np.all(res.poles.real <= -0.5)
    assert_certificate(A, B, res, 0.5)


def test_gain_bound_is_respected_and_none_is_allowed(AB: tuple[np.ndarray, np.ndarray]) -> None:
    A, B = AB
    res = design_gain(A, B, decay=1.0, gain_bound=200.0)
    assert np.linalg.norm(res.C) <= 200.0
    free = design_gain(A, B, decay=1.0, gain_bound=None)
    assert free.gain_bound is None
    assert np.all(np.isfinite(free.C))
    assert np.all(free.poles.real <= -1.0)


def test_result_arrays_are_read_only(AB: tuple[np.ndarray, np.ndarray]) -> None:
    """The arrays of a result cannot be changed behind its checks (C is what was certified)."""
    res = design_gain(*AB, decay=0.5)
    for name in ('C', 'P', 'P_bar', 'poles', 'L'):
        arr = getattr(res, name)
        assert not arr.flags.writeable, name
        with pytest.raises(ValueError, match='read-only'):
            arr[0] = 0.0


def test_huge_decay_with_bounded_gain_raises(AB: tuple[np.ndarray, np.ndarray]) -> None:
    # Re(poles) <= -50 would need trace(A + BC) = trace(A) + C B <= -200, ||C|| >= 1.4e3.
    with pytest.raises(DesignError, match=r'infeasible with decay 50'):
        design_gain(*AB, decay=50.0, gain_bound=1.0e3)


def test_tight_gain_bound_raises(AB: tuple[np.ndarray, np.ndarray]) -> None:
    with pytest.raises(DesignError, match='infeasible'):
        design_gain(*AB, decay=1.0, gain_bound=10.0)


def test_uncontrollable_unstable_mode_raises() -> None:
    # x1' = x1 is unstable and B does not reach it: no C stabilises A + BC.
    A = np.diag([1.0, -1.0, -2.0, -3.0])
    B = np.array([0.0, 1.0, 1.0, 1.0])
    with pytest.raises(DesignError, match='infeasible'):
        design_gain(A, B)


def test_marginal_mode_without_input_raises(AB: tuple[np.ndarray, np.ndarray]) -> None:
    # The cart position has no restoring force (eigenvalue 0); with B = 0 nothing moves it.
    A, _ = AB
    with pytest.raises(DesignError, match='B = 0'):
        design_gain(A, np.zeros(4))


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'decay': -1.0}, 'decay must be a finite number >= 0'),
    ({'decay': float('nan')}, 'decay must be'),
    ({'gain_bound': 0.0}, 'gain_bound must be a positive'),
    ({'solver': 'NOPE'}, "solver 'NOPE' is not installed"),
    ({'L': [1.0, 2.0]}, r'L must have shape \(4,\)'),
])
def test_bad_arguments_raise_input_error(AB: tuple[np.ndarray, np.ndarray], kwargs: dict,
                                         match: str) -> None:
    with pytest.raises(InputError, match=match):
        design_gain(*AB, **kwargs)


def test_bad_shapes_raise_input_error() -> None:
    with pytest.raises(InputError, match='A must be a square'):
        design_gain(np.zeros((4, 3)), np.ones(4))
    with pytest.raises(InputError, match=r'B must have shape \(4,\)'):
        design_gain(np.eye(4), np.ones(3))


def test_l_pinv_gives_lb_one(AB: tuple[np.ndarray, np.ndarray]) -> None:
    A, B = AB
    L = l_pinv(B)
    np.testing.assert_allclose(L @ B, 1.0, rtol=0.0, atol=1e-15)
    np.testing.assert_allclose(L, np.linalg.pinv(B.reshape(4, 1)).ravel(), rtol=1e-12)
    assert lb_warning(float(L @ B)) is None
    res = design_gain(A, B, decay=0.5)  # L defaults to B^+
    np.testing.assert_allclose(res.LB, 1.0, rtol=1e-12)
    assert res.warning is None


def test_l_pinv_of_zero_raises() -> None:
    with pytest.raises(DesignError, match='B = 0'):
        l_pinv(np.zeros(4))


def test_paper_l_is_nearly_insensitive(AB: tuple[np.ndarray, np.ndarray]) -> None:
    A, B = AB
    LB = float(L_PAPER @ B)
    np.testing.assert_allclose(LB, 2.6e-4, rtol=0.02)
    warning = lb_warning(LB)
    assert warning is not None
    assert 'nearly insensitive' in warning
    res = design_gain(A, B, decay=0.5, L=L_PAPER)
    np.testing.assert_allclose(res.LB, LB, rtol=1e-12)
    assert res.warning == warning
    assert lb_warning(-LB) is not None
    assert lb_warning(0.5) is None


# --- cartpend design --------------------------------------------------------------------------


def test_cli_design_json(capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(['design', str(PAPER), '--decay', '0.5', '--json'])
    out, err = capsys.readouterr()
    assert code == 0, err
    doc = json.loads(out)
    assert len(doc['C']) == 4
    assert all(isinstance(c, float) for c in doc['C'])
    assert isinstance(doc['LB'], float)
    assert doc['LB'] == pytest.approx(2.6e-4, rel=0.02)  # the paper's L
    assert len(doc['poles']) == 4
    assert all(len(p) == 2 and p[0] <= -0.5 for p in doc['poles'])
    assert doc['decay'] == 0.5
    assert doc['L'] == pytest.approx(L_PAPER.tolist())
    assert doc['LB_pinv'] == pytest.approx(1.0)
    assert len(doc['L_pinv']) == 4
    assert doc['solver'] == 'CLARABEL'
    assert 'nearly insensitive' in doc['warning']
    assert 'warning:' in err


def test_cli_design_l_pinv_and_text(capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(['design', str(PAPER), '--decay', '1.0', '--l-pinv'])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert err == ''  # L B = 1: no warning
    assert out.startswith('C      = [')
    assert 'poles' in out
    assert 'LB     = 1 ' in out


def test_cli_design_set_is_applied(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(['design', str(PAPER), '--json']) == 0
    base = json.loads(capsys.readouterr().out)
    assert cli.main(['design', str(PAPER), '--json', '--set', 'robot.m_c=30.0']) == 0
    heavier = json.loads(capsys.readouterr().out)
    assert heavier['LB'] != pytest.approx(base['LB'])


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith('error: ')
    return lines[0]


def test_cli_missing_config_is_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / 'nothere.yaml'
    assert cli.main(['design', str(missing)]) == 2
    captured = capsys.readouterr()
    assert 'nothere.yaml' in one_error_line(captured.err)
    assert captured.out == ''


def test_cli_directory_as_config_is_exit_2(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(['design', str(tmp_path)]) == 2
    assert 'is not a file' in one_error_line(capsys.readouterr().err)


@pytest.mark.parametrize(('argv', 'match'), [
    (['design', 'x.yaml', '--bogus'], 'unrecognized arguments: --bogus'),
    (['design', 'x.yaml', '--decay', 'fast'], "argument --decay: 'fast' is not a number"),
    (['design', 'x.yaml', '--decay', '-1'], "'-1' must be >= 0"),
    (['design'], 'the following arguments are required: CONFIG'),
    ([], 'the following arguments are required: COMMAND'),
    (['launch'], "invalid choice: 'launch'"),
    (['run', 'x.yaml', '--mode', 'fast'], "argument --mode: invalid choice: 'fast'"),
    (['sweep', 'x.yaml'], 'the following arguments are required: --vary'),
    (['sim', 'x.yaml', '--set', 'novalue'], "'novalue' is not NAME=VALUE"),
])
def test_cli_bad_options_are_exit_2_one_line(argv: list[str], match: str,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(argv) == 2
    captured = capsys.readouterr()
    assert match in one_error_line(captured.err)
    assert captured.out == ''


def test_cli_bad_override_is_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(['design', str(PAPER), '--set', 'robot.no_such=1.0']) == 2
    assert 'no_such' in one_error_line(capsys.readouterr().err)
    assert cli.main(['design', str(PAPER), '--set', 'dt=0.001', '--set', 'dt=0.002']) == 2
    assert 'given twice' in one_error_line(capsys.readouterr().err)


def test_cli_infeasible_design_is_exit_1(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(['design', str(PAPER), '--decay', '50']) == 1
    err = capsys.readouterr().err
    assert 'infeasible' in err.strip().splitlines()[-1]
    assert 'Traceback' not in err


@pytest.mark.parametrize('command', ['sim', 'run', 'analyze', 'compare', 'design', 'sweep'])
def test_cli_help_documents_each_subcommand(command: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main([command, '--help']) == 0
    out = capsys.readouterr().out
    assert out.startswith(f'usage: cartpend {command}')
    expected = {'sim': ['--duration', '--set', '--out'],
                'run': ['--duration', '--mode', '--set', '--out'],
                'analyze': ['BAG', '--out'],
                'compare': ['RUN_DIR', '--out'],
                'design': ['--decay', '--json', '--set', '--l-pinv'],
                'sweep': ['--vary', '--samples', '--seed', '--scheduler', '--out',
                          '--keep-tables', '--graph']}[command]
    for option in expected:
        assert option in out


@pytest.mark.parametrize(('command', 'module'), [
    ('sweep', 'cartpend_ros.sweep'), ('sim', 'cartpend_ros.sim'), ('run', 'cartpend_ros.graph')])
def test_cli_missing_module_is_reported(command: str, module: str, monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str],
                                        tmp_path: Path) -> None:
    import sys

    # None in sys.modules makes the import raise ModuleNotFoundError(name=module).
    monkeypatch.setitem(sys.modules, module, None)
    extra = ['--vary', 'robot.m_c=[18.0, 20.0]'] if command == 'sweep' else []
    # --out: should the command run after all, it writes there, not into runs/
    assert cli.main([command, str(PAPER), *extra, '--out', str(tmp_path / 'out')]) == 1
    line = one_error_line(capsys.readouterr().err)
    assert line == f"error: 'cartpend {command}' is not available in this build"
