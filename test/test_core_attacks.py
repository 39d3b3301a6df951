"""FDI attacks (3)-(4) and the activations Psi (model.md section 3), through the closed loop.

Each attack formula is checked on the run-table columns of a short simulation: the columns
``x`` ... ``theta_dot_ref`` give e_k exactly, ``effort_cmd`` is tau_cmd, ``attack`` is sigma and
``effort`` the force the plant received.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from cartpend_ros.core import attacks
from cartpend_ros.core.activations import make_activation, psi_rows
from cartpend_ros.core.attacks import NEVER, Q_KSTART, Q_KSTOP, attack_step, pack_attack
from cartpend_ros.core.errors import InputError
from cartpend_ros.core.loop import SimResult, simulate
from cartpend_ros.core.params import ATTACK_TYPES, Experiment
from cartpend_ros.core.signals import STREAM_ATTACK, STREAM_DISTURBANCE, noise_sequence

PAPER = Experiment(name='paper', duration=3.0)


def with_attack(exp: Experiment = PAPER, **kw: Any) -> Experiment:
    atk = replace(exp.fdi_attacker.attack, **kw)
    return replace(exp, fdi_attacker=replace(exp.fdi_attacker, attack=atk))


def errors(res: SimResult) -> np.ndarray:
    c = res.columns
    return np.stack([c['x'] - c['x_ref'], c['theta'] - c['theta_ref'],
                     c['x_dot'] - c['x_dot_ref'], c['theta_dot'] - c['theta_dot_ref']], axis=1)


def window(res: SimResult) -> np.ndarray:
    return res.columns['attack_active'] == 1.0


# --- windows ------------------------------------------------------------------------------


@pytest.mark.parametrize(('start', 'stop', 'k0', 'k1'), [
    (0.0, -1.0, 0, 3000),
    (1.0, 2.0, 1000, 2000),
    (0.5, -1.0, 500, 3000),
    (1.2345, 2.0004, 1234, 2000),  # whole steps: k = floor(t / dt)
    (2.0, 1.0, 2000, 2000),  # empty
])
def test_window_in_whole_steps(start: float, stop: float, k0: int, k1: int) -> None:
    res = simulate(with_attack(type='bias', magnitude=0.7, start=start, stop=stop))
    k = np.arange(res.n_steps)
    inside = (k >= k0) & (k < k1)
    np.testing.assert_array_equal(res.columns['attack_active'], inside.astype(float))
    np.testing.assert_array_equal(res.columns['attack'], np.where(inside, 0.7, 0.0))


def test_the_attack_table_lists_every_attack_type() -> None:
    """The module docstring's table (the spec a reader checks the code against) has a row for
    each type, in the schema's order."""
    doc = attacks.__doc__
    assert doc is not None
    lines = doc.splitlines()
    first, last = (i for i, line in enumerate(lines) if line.startswith('=' * 7))
    names = [line.split()[0] for line in lines[first + 1:last] if not line.startswith(' ')]
    assert tuple(names) == ATTACK_TYPES == tuple(attacks.ATTACK_CODES)


def test_pack_attack_window() -> None:
    ap = pack_attack(with_attack(start=1.0, stop=-1.0)).ap
    assert ap[Q_KSTART] == 1000
    assert ap[Q_KSTOP] == NEVER
    ap = pack_attack(with_attack(start=0.0, stop=2.5)).ap
    assert (ap[Q_KSTART], ap[Q_KSTOP]) == (0, 2500)


# --- each type's formula --------------------------------------------------------------------


def test_nn_attack_is_psi_W_plus_delta_f() -> None:
    W = (-0.2, -0.5, -0.07, 0.1)
    res = simulate(with_attack(type='nn', W=W, delta_f=0.05))
    want = np.tanh(errors(res)) @ np.array(W) + 0.05
    np.testing.assert_allclose(res.columns['attack'], want, rtol=1e-13, atol=1e-15)
    assert np.all(window(res))


@pytest.mark.parametrize('psi', ['logistic', 'rbf'])
def test_nn_attack_with_other_activations(psi: str) -> None:
    centers = (0.0, 0.0, 0.0, 0.0, 0.5, 0.7, 0.3, -0.1, 1.0, -1.0, 0.5, 0.0)
    n = 3 if psi == 'rbf' else 4
    W = (0.3, -0.4, 0.25, 0.1)[:n]
    res = simulate(with_attack(type='nn', psi=psi, W=W, rbf_centers=centers, rbf_width=0.8))
    e = errors(res)
    if psi == 'logistic':
        feats = 1.0 / (1.0 + np.exp(-e))
    else:
        c = np.array(centers).reshape(-1, 4)
        feats = np.exp(-((e[:, None, :] - c[None]) ** 2).sum(-1) / (2 * 0.8**2))
    np.testing.assert_allclose(res.columns['attack'], feats @ np.array(W), rtol=1e-12,
                               atol=1e-15)


def test_ramp_and_sine_use_time_since_start() -> None:
    res = simulate(with_attack(type='ramp', magnitude=2.0, start=1.0, stop=2.5))
    k = np.arange(res.n_steps)
    w = window(res)
    np.testing.assert_allclose(res.columns['attack'][w], 2.0 * (k[w] - 1000) * 1e-3, rtol=1e-14)
    assert np.all(res.columns['attack'][~w] == 0.0)
    res = simulate(with_attack(type='sine', magnitude=0.8, frequency=3.0, start=0.5))
    w = window(res)
    np.testing.assert_allclose(res.columns['attack'][w],
                               0.8 * np.sin(3.0 * (k[w] - 500) * 1e-3), rtol=1e-13, atol=1e-16)


def test_scale_attack_multiplies_the_command() -> None:
    res = simulate(with_attack(type='scale', magnitude=0.4, start=1.0))
    c = res.columns
    w = window(res)
    np.testing.assert_allclose(c['effort'][w], 0.4 * c['effort_cmd'][w], rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(c['effort'][~w], c['effort_cmd'][~w])


def test_noise_attack_is_seeded_and_independent_of_the_window() -> None:
    exp = with_attack(type='noise', magnitude=0.3)
    a = simulate(exp)
    b = simulate(exp)
    draws = noise_sequence(exp.seed, STREAM_ATTACK, a.n_steps)
    np.testing.assert_array_equal(a.columns['attack'], b.columns['attack'])
    np.testing.assert_allclose(a.columns['attack'], 0.3 * draws, rtol=1e-15)
    other = simulate(replace(exp, seed=7))
    assert not np.allclose(other.columns['attack'], a.columns['attack'])
    np.testing.assert_allclose(other.columns['attack'],
                               0.3 * noise_sequence(7, STREAM_ATTACK, a.n_steps), rtol=1e-15)
    # draw k belongs to step k whether or not the attack is active
    late = simulate(with_attack(type='noise', magnitude=0.3, start=1.5, stop=2.5))
    w = window(late)
    np.testing.assert_array_equal(late.columns['attack'][w], a.columns['attack'][w])
    assert np.all(late.columns['attack'][~w] == 0.0)


def test_noise_streams_are_distinct() -> None:
    a = noise_sequence(0, STREAM_ATTACK, 100)
    d = noise_sequence(0, STREAM_DISTURBANCE, 100)
    assert not np.allclose(a, d)
    np.testing.assert_array_equal(a[:50], noise_sequence(0, STREAM_ATTACK, 50))


def test_replay_replays_the_command_of_shift_seconds_earlier() -> None:
    res = simulate(with_attack(type='replay', shift=0.7, start=1.0, stop=2.5))
    c = res.columns
    w = window(res)
    k = np.flatnonzero(w)
    assert (k[0], k[-1]) == (1000, 2499)
    np.testing.assert_allclose(c['effort'][k], c['effort_cmd'][k - 700], rtol=1e-13, atol=1e-14)
    np.testing.assert_array_equal(c['effort'][~w], c['effort_cmd'][~w])
    # before step `shift` there is nothing to replay: the command passes
    early = simulate(with_attack(type='replay', shift=2.0, start=0.0))
    ce = early.columns
    np.testing.assert_array_equal(ce['attack'][:2000], 0.0)
    np.testing.assert_allclose(ce['effort'][2000:], ce['effort_cmd'][:1000], rtol=1e-13,
                               atol=1e-14)


def test_replay_shift_shorter_than_dt_is_refused() -> None:
    with pytest.raises(InputError, match=r'attack.shift = 0.0004 s is shorter than dt'):
        simulate(with_attack(type='replay', shift=0.0004))


@pytest.mark.parametrize('mode', ['hold', 'zero'])
def test_dos(mode: str) -> None:
    res = simulate(with_attack(type='dos', dos_mode=mode, start=1.0, stop=2.0))
    c = res.columns
    w = window(res)
    held = c['effort'][999] if mode == 'hold' else 0.0
    np.testing.assert_allclose(c['effort'][w], held, rtol=1e-14, atol=1e-15)
    assert np.std(c['effort_cmd'][w]) > 0.0  # the controller still commands something else
    np.testing.assert_array_equal(c['effort'][~w], c['effort_cmd'][~w])


def test_none_forwards_unchanged() -> None:
    res = simulate(with_attack(type='none'))
    c = res.columns
    np.testing.assert_array_equal(c['attack'], 0.0)
    np.testing.assert_array_equal(c['attack_active'], 0.0)
    np.testing.assert_array_equal(c['effort'], c['effort_cmd'])


def test_attack_step_directly() -> None:
    """The step function the node calls: bias inside the window, state kept for dos."""
    exp = with_attack(type='dos', dos_mode='hold', start=0.002, stop=0.004)
    st = pack_attack(exp)
    ast = st.as0.copy()
    psi, out = np.empty(4), np.empty(2)
    a = st.act
    applied = []
    for k, tau in enumerate([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]):
        attack_step(k, np.zeros(4), tau, 0.0, st.ap, a.kind, a.centers, a.width, ast, psi, out)
        applied.append(tau + out[0])
    assert applied == [1.0, 2.0, 2.0, 2.0, 5.0, 6.0]


# --- activations ----------------------------------------------------------------------------


def test_activation_formulas() -> None:
    rng = np.random.default_rng(0)
    E = rng.normal(scale=2.0, size=(50, 4))
    np.testing.assert_allclose(psi_rows(make_activation('tanh'), E), np.tanh(E), rtol=1e-15)
    np.testing.assert_allclose(psi_rows(make_activation('logistic'), E),
                               1.0 / (1.0 + np.exp(-E)), rtol=1e-15)
    centers = rng.normal(size=(9, 4))
    act = make_activation('rbf', tuple(centers.ravel()), 1.3)
    assert act.n == 9
    want = np.exp(-((E[:, None, :] - centers[None]) ** 2).sum(-1) / (2 * 1.3**2))
    np.testing.assert_allclose(psi_rows(act, E), want, rtol=1e-14)
    # at a centre the feature is 1; bounds
    assert psi_rows(act, centers[:1])[0, 0] == 1.0
    assert np.all(np.abs(psi_rows(make_activation('tanh'), E)) <= 1.0)
    assert make_activation('tanh').n == 4
