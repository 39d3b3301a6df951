"""Issue 14, the threat model: L B = 0 refused, Corollary 2 as one choice, the actuator and the
sensors as hardware has them, and the controller options that survive saturation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cartpend_ros import cli
from cartpend_ros.core.design import lb_warning
from cartpend_ros.core.model import error_system
from cartpend_ros.core.params import RobotParams, sliding_gain

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / 'config' / 'paper.yaml'


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith('error: ')
    return lines[0]


@pytest.mark.parametrize('L', [[1.0, 0.0, 0.0, 0.0], [1, 0, 0, 0], [0.5, -2.0, 0.0, 0.0]])
def test_cli_sim_refuses_l_with_lb_zero(L: list[float], tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'run'
    code = cli.main(['sim', str(PAPER), '--set', f'ismc_controller.L={L}', '--duration',
                     '0.01', '--out', str(out)])
    assert code == 2
    line = one_error_line(capsys.readouterr().err)
    assert 'ismc_controller.L' in line and 'LB = 0' in line
    assert not out.exists()


def test_lb_zero_is_an_error_for_smc_but_not_for_state_feedback(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ['sim', str(PAPER), '--set', 'ismc_controller.L=[1.0, 0.0, 0.0, 0.0]',
            '--duration', '0.01']
    assert cli.main([*base, '--set', 'ismc_controller.control=smc']) == 2
    assert 'LB = 0' in one_error_line(capsys.readouterr().err)
    assert cli.main([*base, '--set', 'ismc_controller.control=state_feedback', '--out',
                     str(tmp_path / 'sf')]) == 0


def test_near_zero_lb_stays_a_warning(tmp_path: Path) -> None:
    # the paper's L: L B ~ 2.6e-4 runs (and cartpend design warns about it)
    lb, _ = sliding_gain(RobotParams(), (4.635, 2.684, 0.271, 0.099))
    assert 0.0 < abs(lb) < 1e-3
    assert lb_warning(lb) is not None
    assert cli.main(['sim', str(PAPER), '--duration', '0.01', '--out',
                     str(tmp_path / 'paper')]) == 0


def test_sliding_gain_is_l_times_b() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        robot = RobotParams(m_c=float(rng.uniform(1, 30)), M_p=float(rng.uniform(0.5, 9)),
                            l=float(rng.uniform(0.05, 1.0)), I=float(rng.uniform(0.01, 1.0)))
        L = tuple(float(v) for v in rng.normal(size=4))
        _, B = error_system(robot)
        lb, scale = sliding_gain(robot, L)
        assert lb == pytest.approx(float(np.asarray(L) @ B), rel=1e-12)
        assert scale >= abs(lb)
