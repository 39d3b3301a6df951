"""The design of experiments: the axes crossed, every sample's values and experiment.

The grid is the cartesian product of the list and range axes, in ``--vary`` order with the
first axis varying slowest. With distributions, ``--samples N`` draws N random points and
crosses them with the grid (every grid cell sees the same N points, a paired comparison):
sample ``i`` is grid cell ``i // N`` and random point ``r = i % N``; without a grid ``r == i``.
Point r is drawn, one value per distribution in ``--vary`` order, from
``numpy.random.default_rng(SeedSequence(entropy=seed, spawn_key=(r,)))`` -- the r-th child of
``SeedSequence(seed).spawn`` -- so any sample can be recomputed alone (:meth:`Design.values`).
``--seed`` defaults to the experiment's ``seed``.

Every sample's :class:`Experiment` is built and validated by the experiment loader before any
simulation starts: a bad one raises :class:`ConfigError` naming the sample index, its values and
the parameter.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cartpend_ros.core.errors import ConfigError, InputError
from cartpend_ros.sweep.spec import Axis, format_value, parse_vary

if TYPE_CHECKING:
    from cartpend_ros.core.params import Experiment
    from cartpend_ros.experiment import ExperimentTemplate, Scalar

MAX_SAMPLES = 1_000_000
"""Largest design accepted (every Experiment is built up front)."""

POINTS_KEPT = 200_000
"""Random points a design keeps once drawn (a sweep reads each sample's values several times:
its experiment, samples.csv, the statistics' groups); beyond that they are drawn again."""


@dataclass(frozen=True)
class Design:
    """A design of experiments: the base experiment file, the axes, the seed, the fixed values.

    Sample ``i`` (0 <= i < :attr:`size`) is grid cell ``i // n_random`` (C order over the grid
    axes, the first slowest) crossed with random point ``i % n_random``.
    """

    config: str
    axes: tuple[Axis, ...]
    samples: int | None
    seed: int
    fixed: dict[str, object] = field(default_factory=dict)
    template: ExperimentTemplate | None = field(default=None, compare=False, repr=False)
    _drawn: dict[int, tuple[float, ...]] = field(default_factory=dict, compare=False,
                                                 repr=False)

    @functools.cached_property
    def grid_axes(self) -> tuple[Axis, ...]:
        """The list and range axes, in ``--vary`` order."""
        return tuple(a for a in self.axes if not a.is_random)

    @functools.cached_property
    def random_axes(self) -> tuple[Axis, ...]:
        """The distributions, in ``--vary`` order."""
        return tuple(a for a in self.axes if a.is_random)

    @functools.cached_property
    def grid_shape(self) -> tuple[int, ...]:
        """Number of values of each grid axis."""
        return tuple(a.size for a in self.grid_axes)

    @functools.cached_property
    def n_grid(self) -> int:
        """Number of grid cells (1 without grid axes)."""
        return math.prod(self.grid_shape)

    @functools.cached_property
    def n_random(self) -> int:
        """Number of random points (1 without distributions)."""
        return self.samples if self.random_axes and self.samples else 1

    @functools.cached_property
    def size(self) -> int:
        """Number of samples."""
        return self.n_grid * self.n_random

    def point(self, r: int) -> tuple[float, ...]:
        """Random point ``r``: one draw per distribution, from the r-th spawned generator."""
        p = self._drawn.get(r)
        if p is None:
            rng = np.random.default_rng(np.random.SeedSequence(entropy=self.seed,
                                                               spawn_key=(r,)))
            p = tuple(a.draw(rng) for a in self.random_axes)
            if len(self._drawn) < POINTS_KEPT:
                self._drawn[r] = p
        return p

    def values(self, i: int) -> dict[str, Scalar]:
        """NAME -> value of sample ``i``, in ``--vary`` order."""
        if not 0 <= i < self.size:
            msg = f'sample {i} is outside the design (0 to {self.size - 1})'
            raise InputError(msg)
        g, r = divmod(i, self.n_random)
        cell = np.unravel_index(g, self.grid_shape) if self.grid_shape else ()
        grid = iter(ax.values[int(j)] for ax, j in zip(self.grid_axes, cell, strict=True)
                    if ax.values is not None)
        drawn = iter(self.point(r)) if self.random_axes else iter(())
        return {a.name: (next(drawn) if a.is_random else next(grid)) for a in self.axes}

    def overrides(self, i: int) -> dict[str, object]:
        """The overrides of sample ``i``: the fixed ones (``--set``, ``--duration``), then its
        values."""
        return {**self.fixed, **self.values(i)}

    def experiment(self, i: int) -> Experiment:
        """The validated experiment of sample ``i``.

        Raises
        ------
        ConfigError
            ``sample i (NAME=value, ...): <the loader's message naming the parameter>``.
        """
        from cartpend_ros.experiment import ExperimentTemplate

        template = self.template or ExperimentTemplate(self.config)
        values = self.values(i)
        try:
            exp = template.build({**self.fixed, **values})
        except ConfigError as exc:
            shown = ', '.join(f'{k}={format_value(v)}' for k, v in values.items())
            msg = f'sample {i} ({shown}): {exc}'
            raise ConfigError(msg) from None
        return dataclasses.replace(exp, name=f'{exp.name}-{i}')

    def to_json(self) -> dict[str, Any]:
        """The design as JSON-able data (sweep.json)."""
        return {
            'config': self.config,
            'vary': [{'name': a.name, 'spec': a.text, 'kind': a.kind, 'unit': a.unit,
                      'values': list(a.values) if a.values is not None else None,
                      'args': list(a.args)} for a in self.axes],
            'grid_shape': list(self.grid_shape),
            'random_points': self.n_random if self.random_axes else 0,
            'samples': self.size,
            'seed': self.seed,
            'seed_rule': 'point r: default_rng(SeedSequence(entropy=seed, spawn_key=(r,))); '
                         'sample i = grid cell i // random_points, point i % random_points',
            'fixed': {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.fixed.items()},
        }


def build_design(config: str | Path, vary: Sequence[str | Axis], *, samples: int | None = None,
                 seed: int | None = None, sets: Mapping[str, object] | None = None,
                 duration: float | None = None) -> Design:
    """The design of ``cartpend sweep`` (no sample is built yet: see :func:`validate`).

    Parameters
    ----------
    config : the experiment file.
    vary : ``NAME=SPEC`` strings (or parsed :class:`Axis`), in order.
    samples : random points; required with a distribution, refused without one.
    seed : seed of the random points (default: the experiment's ``seed`` after ``sets``).
    sets : fixed overrides (``--set``), applied to every sample before its values.
    duration : run length of every sample, s (``--duration``).

    Raises
    ------
    ConfigError
        A bad NAME or SPEC, a name varied twice or also fixed, ``--samples`` missing or
        superfluous, a design over :data:`MAX_SAMPLES`, or a bad base experiment.
    """
    axes = [a if isinstance(a, Axis) else parse_vary(a) for a in vary]
    if not axes:
        msg = 'sweep needs at least one --vary NAME=SPEC'
        raise ConfigError(msg)
    fixed: dict[str, object] = dict(sets or {})
    if duration is not None:
        if 'duration' in fixed:
            msg = 'duration is given both by --duration and --set duration=...'
            raise ConfigError(msg)
        fixed['duration'] = float(duration)
    names = [a.name for a in axes]
    for a in axes:
        if names.count(a.name) > 1:
            msg = f'--vary {a.name}: the same parameter is varied twice'
            raise ConfigError(msg)
        if a.name in fixed:
            what = '--duration' if a.name == 'duration' and duration is not None else '--set'
            msg = f'--vary {a.name}: {what} fixes the same parameter; drop one of them'
            raise ConfigError(msg)
    has_random = any(a.is_random for a in axes)
    if has_random and samples is None:
        drawn = ', '.join(a.name for a in axes if a.is_random)
        msg = f'--vary {drawn}: a distribution needs --samples N (the number of random points)'
        raise ConfigError(msg)
    if not has_random and samples is not None:
        msg = ('--samples N draws random points, but no --vary gives a distribution '
               '(uniform(a, b) or normal(mu, sigma)); drop --samples to run the grid')
        raise ConfigError(msg)
    from cartpend_ros.experiment import ExperimentTemplate

    template = ExperimentTemplate(config)  # the file is read, parsed and checked once
    base = template.build(fixed)  # the base experiment (with --set), before the samples
    design = Design(str(config), tuple(axes), samples, base.seed if seed is None else int(seed),
                    fixed, template)
    if design.size > MAX_SAMPLES:
        msg = f'the design has {design.size} samples, more than {MAX_SAMPLES}: split the sweep'
        raise ConfigError(msg)
    return design


def validate(design: Design, indices: Iterable[int] | None = None) -> list[Experiment]:
    """Build (and so validate) the experiment of every sample, before any simulation.

    Raises
    ------
    ConfigError
        For the first bad sample, naming its index, its values and the parameter.
    """
    idx = range(design.size) if indices is None else indices
    return [design.experiment(i) for i in idx]
