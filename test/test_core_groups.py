"""Batch groups of :func:`~cartpend_ros.core.loop.simulate_batch`: variants cannot be mixed up.

The compiled kernel holds some things for a whole group of experiments (the step count, dt, the
plant model, the controller's activation kind, and the packed slots ``P_STRUCTURAL`` and
``Q_STRUCTURAL`` it reads from the first experiment). An experiment put in a group whose first
member differs in one of them would silently run with that member's variant. The tests below
enumerate the parameters from the experiment schema, so a parameter added later is covered
without touching them, and they fence the kernel's reads of the first lane.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
import pytest

from cartpend_ros.core import attacks, ismc, sensor_attacks
from cartpend_ros.core.errors import CartpendError
from cartpend_ros.core.loop import SimResult, batch_groups, simulate, simulate_batch
from cartpend_ros.core.params import Experiment
from cartpend_ros.experiment import ParamSpec, experiment_from_dict, parameter_specs

CORE = Path(ismc.__file__).parent
DURATION = 0.3
RBF_CENTRES = (0.0, 0.0, 0.0, 0.0, 0.5, 0.7, 0.3, -0.1)  # two centres
# The paper experiment with the attack starting after step 0 (so that what an attack holds from
# before its window, dos_mode, shows).
BASE = {'duration': DURATION, 'fdi_attacker.attack.start': 0.05,
        'fdi_attacker.sensor_attack.start': 0.05}
# Choices and bools that only the ROS 2 graph reads (simulate is lockstep and never misses a
# command): they cannot change a simulation, and the test checks that they do not.
# the graph's own choices: realtime scheduling, the safe action of a plant that misses
# commands, the message type the attacker intercepts, and whether the graph runs the attack
# detector (the run table has its columns either way: it only observes)
GRAPH_ONLY = frozenset({'mode', 'plant.safe_action', 'fdi_attacker.interface',
                        'attack_detector.enabled'})


def _changed(v: float, spec: ParamSpec) -> float:
    new = 2.0 * v if v != 0.0 else 0.1
    if spec.lo is not None and new < spec.lo:
        new = spec.lo + 0.2
    return new


def alternatives(spec: ParamSpec) -> list[object]:
    """Values other than the default for ``spec``: every other choice, the other bool, a
    changed number or list of numbers (within the bounds)."""
    d = spec.default
    if spec.choices:
        return [c for c in spec.choices if c != d]
    if spec.kind == 'bool':
        return [not d]
    if spec.is_list:
        assert isinstance(d, tuple)
        return [tuple(_changed(float(v), spec) for v in d)] if spec.kind == 'double' else []
    if spec.kind == 'double':
        assert isinstance(d, float)
        return [_changed(d, spec)]
    if spec.kind == 'integer':
        assert isinstance(d, int)
        return [d + 1]
    return ['changed']


def _setting(spec: ParamSpec, value: object) -> dict[str, object]:
    """``spec`` = ``value``, with what an RBF activation needs besides (two centres and a
    per-feature list of two values where the default does not follow the feature count)."""
    out: dict[str, object] = {spec.name: value}
    if spec.local.endswith('psi') and value == 'rbf':
        prefix = spec.name.rsplit('.', 1)[0]
        out[f'{prefix}.rbf_centers'] = RBF_CENTRES
        for s in parameter_specs():
            if s.name.startswith(prefix + '.') and s.length in ('n_ctrl', 'n_att'):
                assert isinstance(s.default, tuple)
                out[s.name] = s.default[:2]
    return out


def contexts() -> Iterator[dict[str, object]]:
    """BASE, then BASE with one choice or bool changed (the contexts in which a parameter that
    only some variant reads has an effect)."""
    yield {}
    for spec in parameter_specs():
        if spec.choices or spec.kind == 'bool':
            for v in alternatives(spec):
                yield _setting(spec, v)


def build(overrides: Mapping[str, object]) -> Experiment | None:
    try:
        return experiment_from_dict({**BASE, **overrides})
    except CartpendError:
        return None


def assert_same(a: SimResult, b: SimResult, what: str) -> None:
    assert list(a.columns) == list(b.columns), what
    for name in a.columns:
        assert np.array_equal(a.columns[name], b.columns[name], equal_nan=True), (what, name)
    assert (a.failed, a.failed_step) == (b.failed, b.failed_step), what


def differ(a: SimResult, b: SimResult) -> bool:
    if list(a.columns) != list(b.columns):
        return True
    return any(not np.array_equal(a.columns[c], b.columns[c], equal_nan=True)
               for c in a.columns)


def structural(exp: Experiment) -> tuple[float, ...]:
    cp = ismc.pack_controller(exp).cp
    ap = attacks.pack_attack(exp).ap
    return (tuple(cp[list(ismc.P_STRUCTURAL)]) + tuple(ap[list(attacks.Q_STRUCTURAL)]))


@pytest.fixture(scope='module')
def context_runs() -> list[tuple[dict[str, object], Experiment, SimResult]]:
    out = []
    for ctx in contexts():
        exp = build(ctx)
        if exp is not None:
            out.append((ctx, exp, simulate(exp)))
    assert len(out) > 20
    return out


def test_every_parameter_is_batched_without_mixing_variants(
        context_runs: list[tuple[dict[str, object], Experiment, SimResult]]) -> None:
    """For every parameter of the schema and every other value of it: in the first context
    where the change changes the simulation, a batch of the two experiments (either order)
    gives each its own result, bit for bit; when their packed structural slots differ they
    are in different groups."""
    relevant: set[str] = set()
    tested = 0
    for spec in parameter_specs():
        for value in alternatives(spec):
            for ctx, base, alone in context_runs:
                other = build({**ctx, **_setting(spec, value)})
                if other is None:
                    continue
                other_alone = simulate(other)
                if not differ(alone, other_alone):
                    continue
                what = f'{spec.name} = {value!r} in {ctx}'
                for pair, want in (([base, other], [alone, other_alone]),
                                   ([other, base], [other_alone, alone])):
                    for got, w in zip(simulate_batch(pair), want, strict=True):
                        assert_same(got, w, what)
                if structural(base) != structural(other):
                    assert batch_groups([base, other]) == [[0], [1]], what
                relevant.add(spec.name)
                tested += 1
                break
    flags = {s.name for s in parameter_specs() if s.choices or s.kind == 'bool'}
    # every flag of the schema was seen to change a simulation, except the graph's own
    assert flags - relevant == GRAPH_ONLY
    assert tested > 50


def test_graph_only_flags_do_not_change_a_simulation() -> None:
    base = simulate(build({}))  # type: ignore[arg-type]
    for spec in parameter_specs():
        if spec.name in GRAPH_ONLY:
            for value in alternatives(spec):
                exp = build({spec.name: value})
                assert exp is not None
                assert_same(simulate(exp), base, spec.name)


def _first_lane_reads() -> dict[str, set[str]]:
    """Names of packed slots that core code reads from the first lane only: ``X[P_..., 0]``
    (controller parameters, lanes last), ``X[0, Q_...]`` (attack parameters, lanes first) and
    ``SP[0, SQ_...]`` (the sensor attack's)."""
    found: dict[str, set[str]] = {'P': set(), 'Q': set(), 'SQ': set()}
    for path in sorted(CORE.glob('*.py')):
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
            if not (isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Tuple)):
                continue
            elts = node.slice.elts
            if len(elts) != 2:
                continue
            for slot, lane in (elts, elts[::-1]):
                if (isinstance(slot, ast.Name) and isinstance(lane, ast.Constant)
                        and lane.value == 0 and slot.id.split('_')[0] in found):
                    found[slot.id.split('_')[0]].add(slot.id)
    return found


def test_slots_read_from_the_first_lane_are_declared_structural() -> None:
    """A flag the kernel reads from the first experiment of a group must be in the group's key:
    P_STRUCTURAL / Q_STRUCTURAL, from which simulate_batch builds it."""
    reads = _first_lane_reads()
    assert reads['P'], 'the scan found none of the reads it fences'
    declared_p = {name for name in dir(ismc) if name.startswith('P_')
                  and isinstance(getattr(ismc, name), int)
                  and getattr(ismc, name) in ismc.P_STRUCTURAL}
    declared_q = {name for name in dir(attacks) if name.startswith('Q_')
                  and isinstance(getattr(attacks, name), int)
                  and getattr(attacks, name) in attacks.Q_STRUCTURAL}
    assert reads['P'] <= declared_p
    assert reads['Q'] <= declared_q
    # and nothing is declared that no code reads that way (a stale entry splits batches)
    assert declared_p == reads['P']
    assert declared_q == reads['Q']
    # the sensor attack's (issue 14): SP[0, SQ_...]
    declared_s = {name for name in dir(sensor_attacks) if name.startswith('SQ_')
                  and isinstance(getattr(sensor_attacks, name), int)
                  and getattr(sensor_attacks, name) in sensor_attacks.S_STRUCTURAL}
    assert reads['SQ'] and reads['SQ'] == declared_s


def test_experiments_differing_in_per_lane_values_share_one_group() -> None:
    """Gains, weights, initial errors, the attack type and window, feed-forward and the
    boundary layer are read per experiment: such experiments are stepped side by side."""
    variants: list[dict[str, object]] = [
        {},
        {'ismc_controller.C': (-2.0, 15.0, -4.0, 0.1), 'ismc_controller.c1': 0.5},
        {'fdi_attacker.attack.W': (0.3, 0.1, -0.2, 0.05)},
        {'e0': (0.1, 0.2, 0.0, 0.0)},
        {'fdi_attacker.attack.type': 'bias', 'fdi_attacker.attack.start': 0.1},
        {'fdi_attacker.attack.type': 'sine', 'fdi_attacker.attack.psi': 'logistic'},
        {'ismc_controller.feedforward': False},
        {'ismc_controller.boundary_layer': 1e-4},
        {'reference.type': 'chirp'},
        {'plant.disturbance.type': 'sine', 'robot.m_c': 20.0},
    ]
    exps = [build(v) for v in variants]
    assert all(e is not None for e in exps)
    assert batch_groups(exps) == [list(range(len(exps)))]  # type: ignore[arg-type]
    # and a structural flag splits them
    split = [*exps, build({'ismc_controller.switching': 'adaptive'})]
    assert batch_groups(split) == [list(range(len(exps))), [len(exps)]]  # type: ignore[arg-type]
