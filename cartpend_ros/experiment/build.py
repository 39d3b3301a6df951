"""Flat, checked values -> :class:`~cartpend_ros.core.params.Experiment`.

Parameters not given take their defaults (a per-feature list adapts to the number of features),
the rules that involve more than one parameter are checked (spec: interfaces.md, model.md
section 6), and the frozen dataclasses are constructed.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from collections.abc import Mapping
from typing import Any

from cartpend_ros.core.columns import REALTIME_COLUMNS, table_columns
from cartpend_ros.core.params import Experiment, RobotParams, n_features, sliding_gain
from cartpend_ros.core.topology import JOINT_STATES
from cartpend_ros.experiment.errors import Where
from cartpend_ros.experiment.limits import TABLE_BYTES
from cartpend_ros.experiment.rcl import format_float
from cartpend_ros.experiment.schema import (
    ParamSpec,
    is_dataclass_type,
    parameter_specs,
    type_hints,
)

__all__ = ['build_experiment', 'feature_default', 'with_defaults']

# List-length rules across fields: the activation and centres that fix the number of features.
_FEATURE_RULES = {'n_ctrl': 'ismc_controller', 'n_att': 'fdi_attacker.attack',
                  'n_sens': 'fdi_attacker.sensor_attack'}


def feature_default(spec: ParamSpec, values: Mapping[str, object], where: Where) -> object:
    """The default of a parameter not given; a per-feature list adapts to the feature count
    that ``values`` (which hold every activation and centre list) give."""
    if not isinstance(spec.length, str) or spec.length not in _FEATURE_RULES:
        return spec.default
    prefix = _FEATURE_RULES[spec.length]
    psi = values[f'{prefix}.psi']
    centres = values[f'{prefix}.rbf_centers']
    assert isinstance(psi, str) and isinstance(centres, tuple)
    n = n_features(psi, centres)
    default = spec.default
    assert isinstance(default, tuple)
    if len(default) == n:
        return default
    if spec.length == 'n_ctrl' and len(set(default)) == 1:
        return (default[0],) * n
    raise where.err(spec.name, f'{prefix}.psi is rbf with {n} centres, so {spec.name} needs '
                    f'{n} values: set it (its default has {len(default)})')


def with_defaults(given: Mapping[str, object], where: Where, *,
                  features: bool = True) -> dict[str, object]:
    """``given`` completed with the defaults; ``features=False`` leaves out the per-feature lists
    (whose defaults depend on the rest)."""
    values = dict(given)
    specs = parameter_specs()
    for spec in specs:
        if spec.name not in values and spec.length not in _FEATURE_RULES:
            values[spec.name] = spec.default
    if features:
        for spec in specs:
            if spec.name not in values:
                values[spec.name] = feature_default(spec, values, where)
    return values


def _seconds_ns(x: float) -> int | None:
    """``x`` s in integer nanoseconds, or None if it is not a whole number of them."""
    if not math.isfinite(x * 1e9):
        return None
    ns = round(x * 1e9)
    return ns if math.isclose(ns / 1e9, x, rel_tol=1e-9, abs_tol=1e-15) else None


def _cross_check(values: Mapping[str, object], where: Where) -> None:
    """The rules that involve more than one parameter (interfaces.md, model.md section 6)."""
    n_columns = len(table_columns(0)) + len(REALTIME_COLUMNS)
    for rule, prefix in _FEATURE_RULES.items():
        psi = typing.cast(str, values[f'{prefix}.psi'])
        centres = typing.cast(tuple[float, ...], values[f'{prefix}.rbf_centers'])
        n = n_features(psi, centres)
        if rule == 'n_ctrl':
            n_columns += n
        for spec in parameter_specs():
            if spec.length == rule:
                got = len(typing.cast(tuple[float, ...], values[spec.name]))
                if got != n:
                    what = f'{len(centres) // 4} rbf centres' if psi == 'rbf' else f'psi {psi}'
                    raise where.err(spec.name, f'expected {n} values, one per feature ({what}), '
                                    f'got {got}')
    amplitudes = typing.cast(tuple[float, ...], values['reference.amplitudes'])
    frequencies = typing.cast(tuple[float, ...], values['reference.frequencies'])
    if len(amplitudes) != len(frequencies):
        raise where.err('reference.frequencies', f'expected as many values as '
                        f'reference.amplitudes ({len(amplitudes)}), got {len(frequencies)}')
    dt = typing.cast(float, values['dt'])
    dt_ns = _seconds_ns(dt)
    if not dt_ns:
        raise where.err('dt', f'{dt!r} s is not a whole number of nanoseconds: write e.g. '
                        f'{format_float(max(1, round(dt * 1e9)) / 1e9)}')

    def multiple(name: str, x: float) -> None:
        ns = _seconds_ns(x)
        if ns is None or ns % dt_ns:
            k = round(x / dt)
            raise where.err(name, f'{x!r} s is not a whole multiple of dt = {dt!r} s: write '
                            f'e.g. {format_float(k * dt_ns / 1e9)}')

    duration = typing.cast(float, values['duration'])
    _table_size(duration, dt, n_columns, where)
    if round(duration * 1e9) < dt_ns:
        raise where.err('duration', f'{duration!r} s is shorter than one step (dt = {dt!r} s): '
                        f'write at least {format_float(dt)}')
    multiple('duration', duration)
    for channel in ('attack', 'sensor_attack'):
        prefix = f'fdi_attacker.{channel}'
        start = typing.cast(float, values[f'{prefix}.start'])
        stop = typing.cast(float, values[f'{prefix}.stop'])
        multiple(f'{prefix}.start', start)
        if stop != -1.0:
            if not stop > start:
                raise where.err(f'{prefix}.stop', f'expected -1 (until the end) or a time '
                                f'after {prefix}.start = {start!r} s, got {stop!r}')
            multiple(f'{prefix}.stop', stop)
        multiple(f'{prefix}.shift', typing.cast(float, values[f'{prefix}.shift']))
    _sensor_attack(values, where)
    _sliding_gain(values, where)


def _sensor_attack(values: Mapping[str, object], where: Where) -> None:
    """The sensor channel needs the graph's own interface (a stamped /joint_states hop), and
    the covert attack an actuator attack to hide."""
    kind = values['fdi_attacker.sensor_attack.type']
    if kind == 'none':
        return
    interface = values['fdi_attacker.interface']
    if interface != 'joint_state':
        raise where.err('fdi_attacker.sensor_attack.type', f'{kind} needs '
                        f'fdi_attacker.interface joint_state (the graph\'s stamped '
                        f'{JOINT_STATES.name}), got {interface}')
    if kind == 'covert' and values['fdi_attacker.attack.type'] == 'none':
        raise where.err('fdi_attacker.sensor_attack.type', 'covert hides an actuator attack, '
                        'but fdi_attacker.attack.type is none: set one (e.g. bias)')


def _sliding_gain(values: Mapping[str, object], where: Where) -> None:
    """L B = 0 leaves the sliding variable blind to the control (z = L B S, and tau_3 acts
    through z): an error for the laws that use it (ismc, smc); a small L B stays a warning of
    ``cartpend design``."""
    if values['ismc_controller.control'] not in ('ismc', 'smc'):
        return
    robot = RobotParams(**{f.name: typing.cast(float, values[f'robot.{f.name}'])
                           for f in dataclasses.fields(RobotParams)})
    L = typing.cast(tuple[float, ...], values['ismc_controller.L'])
    lb, scale = sliding_gain(robot, L)
    if not abs(lb) > 1e-12 * scale:
        raise where.err('ismc_controller.L', f'LB = {lb:.3g}: L = {list(L)} makes the sliding '
                        'variable blind to the control (B = [0, 0, E/D], so L B = (L_3 E_1 + '
                        'L_4 E_2)/D must not be 0); e.g. L = B^+ gives L B = 1 (cartpend '
                        'design prints it)')


def _table_size(duration: float, dt: float, n_columns: int, where: Where) -> None:
    """Refuse a run whose table (steps x columns x 8 bytes) exceeds CARTPEND_MAX_TABLE_BYTES:
    every table (the loop's, the bag reader's) is allocated from these two numbers."""
    steps = duration / dt
    size = steps * n_columns * 8.0
    if not size <= TABLE_BYTES.value:  # also inf
        count = f'{steps:.4g} steps' if math.isfinite(size) else 'more steps than a float counts'
        raise where.err('duration', f'{duration!r} s at dt = {dt!r} s is {count}: '
                        + TABLE_BYTES.exceeded(f'a run table of {n_columns} columns', size))


@functools.cache
def _fields_plan(cls: type, path: tuple[str, ...]
                 ) -> tuple[tuple[str, type | None, tuple[str, ...], str], ...]:
    """(field, its dataclass or None, its path, its dotted name) of each field of ``cls`` at
    ``path`` that a file sets: what :func:`_construct` walks, worked out once per class (a
    sweep builds thousands of experiments)."""
    hints = type_hints(cls)
    plan = []
    for f in dataclasses.fields(cls):
        if f.metadata.get('internal'):
            continue
        hint = hints[f.name]
        p = (*path, f.name)
        plan.append((f.name, hint if is_dataclass_type(hint) else None, p, '.'.join(p)))
    return tuple(plan)


def _construct(cls: type, path: tuple[str, ...], values: Mapping[str, object]) -> Any:
    kwargs: dict[str, object] = {}
    for name, group, p, dotted in _fields_plan(cls, path):
        kwargs[name] = _construct(group, p, values) if group is not None else values[dotted]
    return cls(**kwargs)


def build_experiment(given: Mapping[str, object], name: str, where: Where) -> Experiment:
    """The experiment of checked values (dotted name -> value; the rest take their defaults),
    after the rules across parameters; ConfigError (prefixed by ``where``) if one is broken."""
    values = with_defaults(given, where)
    _cross_check(values, where)
    exp = _construct(Experiment, (), values)
    assert isinstance(exp, Experiment)
    return dataclasses.replace(exp, name=name)
