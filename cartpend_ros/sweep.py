"""``cartpend sweep``: a design of experiments through the batch core, locally or on Dask.

    cartpend sweep CONFIG --vary NAME=SPEC [--vary ...] [--samples N] [--seed S]
                   [--scheduler tcp://HOST:PORT] [--keep-tables] [--graph K] [--duration S]
                   [--set NAME=VALUE ...] [--out DIR]

NAME is any experiment parameter, as for ``--set`` (``ismc_controller.c2``, ``dt``), or one
element of a list parameter, ``NAME[i]`` (``fdi_attacker.attack.W[1]``, 0-based). SPEC is one of

=====================  ================================================================
``[a, b, c]``          the listed values, typed by the experiment file's (rcl's) rules
                       (``[0.1, 0.2]``, ``[true, false]``, ``[linear, nonlinear]``); a grid axis
``lin(a, b, n)``       n >= 2 values evenly spaced from a to b, both included; a grid axis
``log(a, b, n)``       n >= 2 values evenly spaced in log from a > 0 to b > 0; a grid axis
``uniform(a, b)``      a random draw, uniform on [a, b), a < b
``normal(mu, sigma)``  a random draw, Gaussian with mean mu and standard deviation sigma > 0
=====================  ================================================================

(a, b, mu, sigma: decimal numbers such as ``-2``, ``0.5``, ``1e-3``; n: a whole number). Nothing
is evaluated: the functions are a small regular grammar, the lists go through the experiment
loader's YAML event parser.

Design. The grid is the cartesian product of the list and range axes, in ``--vary`` order with
the first axis varying slowest. With distributions, ``--samples N`` draws N random points and
crosses them with the grid (every grid cell sees the same N points, a paired comparison):
sample ``i`` is grid cell ``i // N`` and random point ``r = i % N``; without a grid ``r == i``.
Point r is drawn, one value per distribution in ``--vary`` order, from
``numpy.random.default_rng(SeedSequence(entropy=seed, spawn_key=(r,)))`` -- the r-th child of
``SeedSequence(seed).spawn`` -- so any sample can be recomputed alone (:meth:`Design.values`).
``--seed`` defaults to the experiment's ``seed``. A list parameter cannot be varied whole (its
values would be lists of lists); vary its elements.

Every sample's :class:`Experiment` is built and validated by the experiment loader before any
simulation starts: a bad one raises :class:`ConfigError` naming the sample index, its values and
the parameter (exit 2, nothing written).

Running. Samples go in chunks to :func:`simulate_batch` (each result bit-equal to
:func:`simulate`), which records only the columns :func:`compute_metrics` reads; a chunk returns
one metrics dict per sample. Chunks are sized so their run tables stay under
:data:`CHUNK_BYTES`. Locally they run in this process (``simulate_batch`` already runs a chunk
on every core with numba's ``prange``); ``--scheduler`` sends them to an existing Dask
``distributed`` cluster instead. The numbers are the same either way.

Outputs (``--out``; default ``runs/<UTC time>-sweep/``, never overwritten):
``samples.csv`` (one row per sample: ``index``, the varied values, ``failed`` (0/1), every
metric of docs/metrics.md), ``sweep.json`` (the design, seed, versions, timings, failures,
graph checks), ``summary.md``, ``figures/*.png`` (metric against the parameter for a 1-D study,
heat maps for a 2-D grid, histograms for random designs), ``tables/sample_<i>.csv`` with
``--keep-tables``, and ``graph/sample_<i>/`` with ``--graph K``: K samples (evenly spread over
the design) replayed through the real ROS 2 graph, whose bag must match the offline run to
:data:`GRAPH_TOLERANCE` in every column.

Exit codes: 0 done (samples that diverged are rows with ``failed = 1``, not an error); 1 a
graph replay failed or did not match; 2 bad input.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import difflib
import io
import itertools
import json
import math
import os
import platform
import re
import resource
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeAlias

import numpy as np

from cartpend_ros.core.errors import CartpendError, ConfigError, GraphError, InputError

if TYPE_CHECKING:
    from cartpend_ros.core.params import Experiment

__all__ = [
    'CHUNK_BYTES',
    'GRAPH_TOLERANCE',
    'Axis',
    'Design',
    'GraphCheck',
    'SampleResult',
    'build_design',
    'graph_check',
    'parse_spec',
    'parse_vary',
    'run_chunk',
    'run_samples',
    'run_sweep',
    'write_outputs',
]

Scalar: TypeAlias = bool | int | float | str
Kind: TypeAlias = Literal['list', 'lin', 'log', 'uniform', 'normal']

CHUNK_BYTES = 256 * 2**20
"""Budget for the run tables of one chunk (n_samples x n_steps x n_columns x 8 B)."""

MAX_CHUNK = 64
"""Most samples in one chunk (the progress bar and the load balance want several chunks)."""

MAX_SAMPLES = 1_000_000
"""Largest design accepted (every Experiment is built up front)."""

GRAPH_TOLERANCE = 1e-9
"""Largest |graph - offline| allowed in any column of a ``--graph`` replay."""

LOCAL_WORKERS = 2
"""Worker processes of the ``processes`` local backend."""

PLOT_METRICS: tuple[str, ...] = (
    'e_x_rms_settled', 'e_theta_rms_settled', 'e_x_max', 'effort_energy', 'chattering',
    'w_rel_err_final',
)
"""Metrics drawn in the summary figures (all of them are in samples.csv)."""

_EXTRA_FOR_METRICS = ('attack_active', 'delta_r_hat', 'lambda_min_M')


# --------------------------------------------------------------------------------------------
# The SPEC grammar

_NUMBER = r'[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?'
_CALL = re.compile(r'\s*([A-Za-z_][A-Za-z0-9_]*)\s*\((.*)\)\s*', re.S)
_NUMBER_RE = re.compile(_NUMBER)
_COUNT_RE = re.compile(r'[0-9]+')
_NAME_RE = re.compile(
    r'(?P<name>[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*)(?:\[(?P<index>[0-9]+)\])?')
_FUNCTIONS: dict[str, tuple[str, ...]] = {
    'lin': ('a', 'b', 'n'), 'log': ('a', 'b', 'n'), 'uniform': ('a', 'b'),
    'normal': ('mu', 'sigma'),
}
_FORMS = '[a, b, ...], lin(a, b, n), log(a, b, n), uniform(a, b) or normal(mu, sigma)'


@dataclass(frozen=True)
class Axis:
    """One ``--vary NAME=SPEC``: a grid axis (list, lin, log) or a distribution.

    ``values`` holds the grid values (None for a distribution); ``args`` the numbers of a
    function form (a, b[, n] or mu, sigma); ``param`` is NAME without ``[i]`` and ``unit`` its
    unit from the parameter table.
    """

    name: str
    text: str
    kind: Kind
    values: tuple[Scalar, ...] | None
    args: tuple[float, ...]
    param: str
    param_kind: str
    unit: str

    @property
    def is_random(self) -> bool:
        """Whether the axis is a distribution (drawn per random point)."""
        return self.values is None

    @property
    def size(self) -> int:
        """Number of grid values (1 for a distribution)."""
        return 1 if self.values is None else len(self.values)

    @property
    def numeric(self) -> bool:
        """Whether every value is a number (not a bool or a string)."""
        if self.values is None:
            return True
        return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in self.values)

    def draw(self, rng: np.random.Generator) -> float:
        """One value of a distribution axis from ``rng``."""
        if self.kind == 'uniform':
            return float(rng.uniform(self.args[0], self.args[1]))
        if self.kind == 'normal':
            return float(rng.normal(self.args[0], self.args[1]))
        msg = f'{self.name}: {self.kind} is a grid axis, not a distribution'
        raise ValueError(msg)

    def label(self) -> str:
        """Axis label for a figure: the name and the unit."""
        return f'{self.name} ({self.unit})' if self.unit not in ('', '-') else self.name


def _param_info(name: str, label: str) -> tuple[str, str, bool, str]:
    """(parameter, kind, is_list, unit) of NAME or NAME[i]; ConfigError if unknown."""
    from cartpend_ros.experiment import parameter_specs

    m = _NAME_RE.fullmatch(name)
    if m is None:
        msg = (f'--vary {label}: {name!r} is not a parameter name (NAME or NAME[i], e.g. '
               'fdi_attacker.attack.W[1])')
        raise ConfigError(msg)
    specs = {s.name: s for s in parameter_specs()}
    param = m.group('name')
    spec = specs.get(param)
    if spec is None:
        close = difflib.get_close_matches(param, list(specs), n=1, cutoff=0.6)
        hint = f" — did you mean '{close[0]}'?" if close else ' (docs/parameters.md lists them)'
        msg = f"--vary {label}: unknown parameter '{param}'{hint}"
        raise ConfigError(msg)
    element = m.group('index') is not None
    if spec.is_list and not element:
        msg = (f'--vary {label}: {param} is a list parameter; vary one element at a time, '
               f'e.g. --vary {param}[0]=...')
        raise ConfigError(msg)
    if element and not spec.is_list:
        msg = f'--vary {label}: {param} is not a list, write --vary {param}=SPEC'
        raise ConfigError(msg)
    return param, spec.kind, spec.is_list, spec.unit


def parse_spec(name: str, text: str) -> Axis:
    """Parse the SPEC of ``--vary NAME=SPEC`` (see the module docstring for the grammar).

    Parameters
    ----------
    name : NAME or NAME[i], an experiment parameter (checked against the parameter table).
    text : the SPEC text.

    Returns
    -------
    Axis

    Raises
    ------
    ConfigError
        One line naming NAME and what is wrong with SPEC.
    """
    from cartpend_ros.experiment import parse_override

    label = f'{name}={text}'
    param, pkind, _, unit = _param_info(name, label)
    stripped = text.strip()
    if not stripped:
        msg = f'--vary {label}: no SPEC; write {_FORMS}'
        raise ConfigError(msg)
    if stripped.startswith('['):
        try:
            _, value = parse_override(f'{name}={stripped}')
        except ConfigError as exc:
            msg = f'--vary {label}: {_strip_label(str(exc), name)}'
            raise ConfigError(msg) from None
        if not isinstance(value, list):  # pragma: no cover - the loader returns a list for [..]
            msg = f'--vary {label}: expected a list [a, b, ...]'
            raise ConfigError(msg)
        values = tuple(_scalar(v) for v in value)
        return Axis(name, stripped, 'list', values, (), param, pkind, unit)
    m = _CALL.fullmatch(stripped)
    if m is None:
        msg = f'--vary {label}: expected {_FORMS}'
        raise ConfigError(msg)
    fn, body = m.group(1), m.group(2)
    if fn not in _FUNCTIONS:
        close = difflib.get_close_matches(fn, list(_FUNCTIONS), n=1, cutoff=0.5)
        hint = f" — did you mean '{close[0]}'?" if close else ''
        msg = f"--vary {label}: unknown function '{fn}'{hint} (expected {_FORMS})"
        raise ConfigError(msg)
    names = _FUNCTIONS[fn]
    parts = [p.strip() for p in body.split(',')]
    if len(parts) != len(names):
        msg = (f'--vary {label}: {fn}({", ".join(names)}) takes {len(names)} arguments, got '
               f'{len(parts) if body.strip() else 0}')
        raise ConfigError(msg)
    nums: list[float] = []
    for arg, part in zip(names, parts, strict=True):
        if arg == 'n':
            if not _COUNT_RE.fullmatch(part) or int(part) < 2:
                msg = f'--vary {label}: n must be a whole number >= 2, got {part!r}'
                raise ConfigError(msg)
            nums.append(float(int(part)))
            continue
        if not _NUMBER_RE.fullmatch(part):
            msg = f'--vary {label}: {arg} must be a decimal number, got {part!r}'
            raise ConfigError(msg)
        x = float(part)
        if not math.isfinite(x):
            msg = f'--vary {label}: {arg} must be finite, got {part!r}'
            raise ConfigError(msg)
        nums.append(x)
    if fn in ('uniform', 'normal'):
        return _distribution(name, stripped, fn, nums, param, pkind, unit, label)
    a, b, n = nums[0], nums[1], int(nums[2])
    if fn == 'log':
        if a <= 0.0 or b <= 0.0:
            msg = f'--vary {label}: log(a, b, n) needs a > 0 and b > 0'
            raise ConfigError(msg)
        grid = np.geomspace(a, b, n)
    else:
        grid = np.linspace(a, b, n)
    return Axis(name, stripped, _kind(fn), _typed_range(grid, pkind, label), tuple(nums),
                param, pkind, unit)


def _kind(fn: str) -> Kind:
    kinds: dict[str, Kind] = {'lin': 'lin', 'log': 'log', 'uniform': 'uniform',
                              'normal': 'normal'}
    return kinds[fn]


def _scalar(v: object) -> Scalar:
    assert isinstance(v, (bool, int, float, str))
    return v


def _strip_label(message: str, name: str) -> str:
    # The loader starts its message with the name, which --vary already shows.
    return message[len(name) + 2:] if message.startswith(f'{name}: ') else message


def _distribution(name: str, text: str, fn: str, nums: list[float], param: str, pkind: str,
                  unit: str, label: str) -> Axis:
    if pkind != 'double':
        msg = (f'--vary {label}: {fn}(...) draws real numbers but {param} is a {pkind} '
               'parameter; give a list of values')
        raise ConfigError(msg)
    if fn == 'uniform' and not nums[0] < nums[1]:
        msg = f'--vary {label}: uniform(a, b) needs a < b'
        raise ConfigError(msg)
    if fn == 'normal' and not nums[1] > 0.0:
        msg = f'--vary {label}: normal(mu, sigma) needs sigma > 0'
        raise ConfigError(msg)
    return Axis(name, text, _kind(fn), None, tuple(nums), param, pkind, unit)


def _typed_range(grid: np.ndarray, pkind: str, label: str) -> tuple[Scalar, ...]:
    if pkind == 'double':
        return tuple(float(x) for x in grid)
    if pkind == 'integer':
        rounded = np.round(grid)
        if np.any(np.abs(grid - rounded) > 1e-9 * np.maximum(1.0, np.abs(grid))):
            msg = (f'--vary {label}: the range gives non-integer values for an integer '
                   'parameter; choose a, b and n so that every value is whole, or give a list')
            raise ConfigError(msg)
        return tuple(int(x) for x in rounded)
    msg = f'--vary {label}: a range gives numbers but this is a {pkind} parameter; give a list'
    raise ConfigError(msg)


def parse_vary(item: str) -> Axis:
    """Parse one ``--vary NAME=SPEC`` argument; see :func:`parse_spec`."""
    name, sep, text = item.partition('=')
    if not sep or not name.strip():
        msg = f'--vary {item!r}: expected NAME=SPEC, e.g. --vary ismc_controller.c2=lin(0.5,3,6)'
        raise ConfigError(msg)
    return parse_spec(name.strip(), text)


# --------------------------------------------------------------------------------------------
# The design


class _Builder:
    """Builds experiments from one experiment file plus overrides, as :func:`load_experiment`.

    The file is parsed once; each sample applies its overrides to a copy of the file's values
    and builds through the loader's own checks (what ``load_experiment(path, overrides)`` does,
    without re-reading the YAML: 6 ms -> 0.2 ms a sample). If the loader's internals change,
    it falls back to ``load_experiment``.
    """

    def __init__(self, config: str | Path) -> None:
        from cartpend_ros import experiment as ex

        self.path = Path(config)
        self.name = self.path.stem
        self._fast: Callable[[Mapping[str, object]], Experiment] | None = None
        needed = ('_Where', '_file_values', '_parse_yaml', '_apply', '_build')
        if not all(hasattr(ex, n) for n in needed):  # pragma: no cover
            return
        try:
            text = self.path.read_text(encoding='utf-8')
        except (OSError, UnicodeDecodeError):
            return  # load_experiment raises the proper ConfigError
        where = ex._Where(f'{config}: ')
        given = dict(ex._file_values(ex._parse_yaml(text, where), where))
        name = self.name

        def fast(overrides: Mapping[str, object]) -> Experiment:
            values: dict[str, object] = dict(given)
            if overrides:
                ex._apply(values, overrides, ex._Where(suffix=' (override)'))
            exp: Experiment = ex._build(values, name, where)
            return exp

        self._fast = fast

    def __call__(self, overrides: Mapping[str, object]) -> Experiment:
        if self._fast is not None:
            return self._fast(overrides)
        from cartpend_ros.experiment import load_experiment

        return load_experiment(self.path, overrides)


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
    builder: _Builder | None = field(default=None, compare=False, repr=False)

    @property
    def grid_axes(self) -> tuple[Axis, ...]:
        """The list and range axes, in ``--vary`` order."""
        return tuple(a for a in self.axes if not a.is_random)

    @property
    def random_axes(self) -> tuple[Axis, ...]:
        """The distributions, in ``--vary`` order."""
        return tuple(a for a in self.axes if a.is_random)

    @property
    def grid_shape(self) -> tuple[int, ...]:
        """Number of values of each grid axis."""
        return tuple(a.size for a in self.grid_axes)

    @property
    def n_grid(self) -> int:
        """Number of grid cells (1 without grid axes)."""
        return math.prod(self.grid_shape)

    @property
    def n_random(self) -> int:
        """Number of random points (1 without distributions)."""
        return self.samples if self.random_axes and self.samples else 1

    @property
    def size(self) -> int:
        """Number of samples."""
        return self.n_grid * self.n_random

    def point(self, r: int) -> tuple[float, ...]:
        """Random point ``r``: one draw per distribution, from the r-th spawned generator."""
        rng = np.random.default_rng(np.random.SeedSequence(entropy=self.seed, spawn_key=(r,)))
        return tuple(a.draw(rng) for a in self.random_axes)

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
        builder = self.builder or _Builder(self.config)
        values = self.values(i)
        try:
            exp = builder({**self.fixed, **values})
        except ConfigError as exc:
            shown = ', '.join(f'{k}={_fmt_value(v)}' for k, v in values.items())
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


def _fmt_value(v: object) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return repr(v)
    return str(v)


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
    builder = _Builder(config)
    base = builder(fixed)  # the base experiment (with --set) is checked before the samples
    design = Design(str(config), tuple(axes), samples, base.seed if seed is None else int(seed),
                    fixed, builder)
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


# --------------------------------------------------------------------------------------------
# Running the samples


@dataclass
class SampleResult:
    """The outcome of one sample: its metrics (and, with ``keep_tables``, its run table)."""

    index: int
    failed: bool
    message: str
    metrics: dict[str, float]
    columns: dict[str, np.ndarray] | None = field(default=None, repr=False)


def metric_columns(n: int, *, with_lambda: bool = True) -> list[str]:
    """The run-table columns :func:`compute_metrics` reads, for n weights."""
    from cartpend_ros.analysis.table import RUN_TABLE_COLUMNS, w_hat_name

    extra = [c for c in _EXTRA_FOR_METRICS if with_lambda or c != 'lambda_min_M']
    return [*RUN_TABLE_COLUMNS, *(w_hat_name(i) for i in range(1, n + 1)), *extra]


def _n_weights(exp: Experiment) -> int:
    from cartpend_ros.core.params import n_features

    ctrl = exp.ismc_controller
    return n_features(ctrl.psi, tuple(ctrl.rbf_centers))


def run_chunk(items: Sequence[tuple[int, Experiment]], *, keep_tables: bool = False,
              with_lambda: bool = True, numba_threads: int | None = None
              ) -> list[SampleResult]:
    """Simulate a chunk of samples with :func:`simulate_batch` and compute their metrics.

    The unit of work shipped to a worker (a process, a Dask worker): picklable arguments in,
    metrics out. Only the columns the metrics read are recorded, unless ``keep_tables``.
    """
    from cartpend_ros.analysis.metrics import compute_metrics
    from cartpend_ros.core.loop import simulate_batch

    if numba_threads is not None:
        import numba

        most = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
        numba.set_num_threads(max(1, min(numba_threads, most)))
    by_n: dict[int, list[tuple[int, Experiment]]] = {}
    for i, exp in items:
        by_n.setdefault(_n_weights(exp), []).append((i, exp))
    out: dict[int, SampleResult] = {}
    for n, group in by_n.items():
        record = None if keep_tables else metric_columns(n, with_lambda=with_lambda)
        results = simulate_batch([e for _, e in group], record=record, with_lambda=with_lambda)
        for (i, exp), res in zip(group, results, strict=True):
            # A diverged run holds huge values before its NaN rows; its metrics are NaN or
            # huge anyway, without a warning per sample.
            quiet = np.errstate(all='ignore') if res.failed else contextlib.nullcontext()
            with quiet:
                metrics = compute_metrics(res.columns, exp)
            cols = ({k: np.ascontiguousarray(v) for k, v in res.columns.items()}
                    if keep_tables else None)
            out[i] = SampleResult(i, res.failed, res.message, metrics, cols)
        del results
    return [out[i] for i, _ in items]


def chunk_size(exps: Sequence[Experiment], *, workers: int = 1, keep_tables: bool = False,
               budget: int = CHUNK_BYTES, multiple: int = 1) -> int:
    """Samples per chunk: run tables under ``budget`` bytes, at least 4 chunks per worker
    when there are enough samples, rounded up to a ``multiple`` (of the threads that share a
    chunk) when memory allows."""
    if not exps:
        return 1
    from cartpend_ros.core.columns import table_columns

    per = max(e.n_steps() * (len(table_columns(_n_weights(e))) if keep_tables
                             else len(metric_columns(_n_weights(e)))) * 8 for e in exps[:64])
    by_memory = max(1, budget // max(per, 1))
    balance = max(1, math.ceil(len(exps) / (4 * max(workers, 1))))
    size = max(1, min(by_memory, balance, MAX_CHUNK))
    rounded = -(-size // multiple) * multiple
    return int(rounded if rounded <= min(by_memory, MAX_CHUNK) else size)


class Progress:
    """A progress bar on stderr: redrawn in place on a terminal, a line every 5 s otherwise."""

    def __init__(self, total: int, *, stream: Any = None, enabled: bool = True) -> None:
        self.total = total
        self.done = 0
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.tty = enabled and bool(getattr(self.stream, 'isatty', lambda: False)())
        self.t0 = time.monotonic()
        self._last = -math.inf

    def update(self, n: int) -> None:
        """``n`` more samples are done."""
        self.done += n
        now = time.monotonic()
        if not self.enabled or (now - self._last < (0.2 if self.tty else 5.0)
                                and self.done < self.total):
            return
        self._last = now
        frac = self.done / self.total if self.total else 1.0
        elapsed = now - self.t0
        eta = elapsed * (1.0 - frac) / frac if frac > 0.0 else math.nan
        width = 30
        filled = round(width * frac)
        bar = '#' * filled + '.' * (width - filled)
        msg = (f'  sweep [{bar}] {self.done}/{self.total} samples {100.0 * frac:5.1f} %  '
               f'{elapsed:6.1f} s, ETA {eta:6.1f} s')
        if self.tty:
            end = '\n' if self.done >= self.total else ''
            print('\r' + msg, end=end, file=self.stream, flush=True)
        else:
            print(msg, file=self.stream, flush=True)


def _chunks(items: Sequence[tuple[int, Experiment]], size: int
            ) -> Iterator[list[tuple[int, Experiment]]]:
    for k in range(0, len(items), size):
        yield list(items[k:k + size])


def _init_process_worker() -> None:
    import numba

    numba.set_num_threads(1)


def run_samples(items: Sequence[tuple[int, Experiment]], *, scheduler: Any = None,
                local: Literal['inprocess', 'processes'] = 'inprocess',
                keep_tables: bool = False, with_lambda: bool = True, progress: bool = True,
                size: int | None = None, on_result: Callable[[SampleResult], None] | None = None
                ) -> tuple[list[SampleResult], dict[str, Any]]:
    """Run validated samples in chunks; returns the results in input order and run facts.

    Parameters
    ----------
    items : (index, experiment) pairs, validated (see :func:`validate`).
    scheduler : a Dask scheduler address (``tcp://HOST:PORT``) or a ``distributed.Client``;
        None runs locally.
    local : ``inprocess`` (the default: one chunk at a time, ``simulate_batch`` on every core)
        or ``processes`` (:data:`LOCAL_WORKERS` processes, one numba thread each).
    keep_tables : return each sample's full run table in :attr:`SampleResult.columns`.
    with_lambda : compute lambda_min(M) (the ``lambda_min_M_*`` and ``theorem1_fraction``
        metrics; about half of the simulation time).
    progress : draw the progress bar on stderr.
    size : samples per chunk (default :func:`chunk_size`).
    on_result : called with each result as it arrives (e.g. to write its table and drop it).

    Returns
    -------
    (results, facts) : facts holds backend, workers, chunk size, chunks, wall time.
    """
    exps = [e for _, e in items]
    workers = LOCAL_WORKERS if (scheduler is None and local == 'processes') else 1
    client = None
    if scheduler is not None:
        client = _connect(scheduler)
        workers = max(1, len(client.scheduler_info().get('workers', {})))
    threads = 1
    if client is None and local == 'inprocess':
        import numba

        threads = int(numba.get_num_threads())
    size = size or chunk_size(exps, workers=workers, keep_tables=keep_tables, multiple=threads)
    chunks = list(_chunks(items, size))
    bar = Progress(len(items), enabled=progress)
    results: dict[int, SampleResult] = {}

    def take(batch: list[SampleResult]) -> None:
        for r in batch:
            if on_result is not None:
                on_result(r)
            results[r.index] = r
        bar.update(len(batch))

    kwargs = {'keep_tables': keep_tables, 'with_lambda': with_lambda}
    t0 = time.perf_counter()
    if client is not None:
        backend = f'dask {getattr(client.scheduler, "address", scheduler)}'
        try:
            _run_dask(client, chunks, kwargs, take, in_flight=2 * workers)
        finally:
            if not _is_client(scheduler):
                client.close()
    elif local == 'processes':
        backend = f'local processes ({LOCAL_WORKERS})'
        _run_pool(chunks, kwargs, take, workers)
    else:
        backend = 'local in-process'
        for chunk in chunks:
            take(run_chunk(chunk, **kwargs))
    wall = time.perf_counter() - t0
    facts = {'backend': backend, 'workers': workers, 'chunk_size': size,
             'chunks': len(chunks), 'wall_s': wall}
    return [results[i] for i, _ in items], facts


def _run_pool(chunks: list[list[tuple[int, Experiment]]], kwargs: dict[str, Any],
              take: Callable[[list[SampleResult]], None], workers: int) -> None:
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait

    # spawn: forking a process whose numba thread pool is running is not safe.
    ctx = multiprocessing.get_context('spawn')
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_process_worker) as pool:
        pending: set[Future[list[SampleResult]]] = set()
        todo = iter(chunks)
        for chunk in itertools.islice(todo, 2 * workers):
            pending.add(pool.submit(run_chunk, chunk, **kwargs))
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                take(fut.result())
                nxt = next(todo, None)
                if nxt is not None:
                    pending.add(pool.submit(run_chunk, nxt, **kwargs))


_SCHEDULER = re.compile(r'(tcp|tls|ws|wss)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):([0-9]{1,5})')


def _is_client(obj: Any) -> bool:
    return type(obj).__name__ == 'Client' and hasattr(obj, 'submit')


def check_scheduler(address: str) -> str:
    """``address`` if it is ``tcp://HOST:PORT`` (or tls, ws, wss); InputError otherwise."""
    if not _SCHEDULER.fullmatch(address.strip()):
        msg = f'--scheduler {address!r}: expected a Dask scheduler address tcp://HOST:PORT'
        raise InputError(msg)
    return address.strip()


def _connect(scheduler: Any) -> Any:
    if _is_client(scheduler):
        return scheduler
    address = check_scheduler(str(scheduler))
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - a dependency of the package
        msg = '--scheduler needs the dask distributed package (pip install distributed)'
        raise InputError(msg) from None
    try:
        return Client(address, timeout='15s')  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError) as exc:
        msg = f'--scheduler {address}: cannot connect to the Dask scheduler ({exc})'
        raise InputError(msg) from None


def _run_dask(client: Any, chunks: list[list[tuple[int, Experiment]]], kwargs: dict[str, Any],
              take: Callable[[list[SampleResult]], None], in_flight: int) -> None:
    from distributed import as_completed

    todo = iter(enumerate(chunks))

    def submit(j: int, chunk: list[tuple[int, Experiment]]) -> Any:
        return client.submit(run_chunk, chunk, key=f'cartpend-sweep-{os.getpid()}-'
                             f'{time.monotonic_ns()}-{j}', pure=False, **kwargs)

    first = [submit(j, c) for j, c in itertools.islice(todo, max(2, in_flight))]
    queue = as_completed(first)  # type: ignore[no-untyped-call]
    for fut in queue:
        take(fut.result())
        fut.release()
        nxt = next(todo, None)
        if nxt is not None:
            queue.add(submit(*nxt))  # type: ignore[no-untyped-call]


# --------------------------------------------------------------------------------------------
# Replaying samples through the ROS 2 graph


@dataclass
class GraphCheck:
    """One ``--graph`` replay: did the graph's bag match the offline run?"""

    index: int
    ok: bool
    max_abs_diff: float
    worst_column: str
    message: str
    rundir: str

    def to_json(self) -> dict[str, Any]:
        """JSON-able (NaN as None)."""
        d = dataclasses.asdict(self)
        d['max_abs_diff'] = _json_float(self.max_abs_diff)
        return d


def compare_columns(graph: Mapping[str, np.ndarray], offline: Mapping[str, np.ndarray],
                    tolerance: float = GRAPH_TOLERANCE) -> tuple[bool, float, str, str]:
    """Compare a bag's run table with the offline one, column by column.

    Every base and weight column must be in both, of one length, with NaN in the same rows and
    |difference| <= ``tolerance`` elsewhere; other columns are compared when both have them.

    Returns
    -------
    (ok, max |diff|, worst column, message)
    """
    from cartpend_ros.analysis.table import RUN_TABLE_COLUMNS, n_weights, w_hat_name

    required = [*RUN_TABLE_COLUMNS, *(w_hat_name(i) for i in range(1, n_weights(offline) + 1))]
    missing = [c for c in required if c not in graph]
    if missing:
        return False, math.nan, missing[0], f'the bag lacks column(s) {", ".join(missing)}'
    worst, worst_col, bad = 0.0, '', []
    for c in [c for c in offline if c in graph]:
        a = np.asarray(graph[c], dtype=np.float64)
        b = np.asarray(offline[c], dtype=np.float64)
        if a.shape != b.shape:
            return False, math.nan, c, f'column {c}: {a.shape[0]} rows in the bag, ' \
                f'{b.shape[0]} offline'
        nan_a, nan_b = np.isnan(a), np.isnan(b)
        if np.any(nan_a != nan_b):
            bad.append(c)
            worst, worst_col = math.inf, c
            continue
        d = float(np.max(np.abs(a[~nan_a] - b[~nan_b]))) if np.any(~nan_a) else 0.0
        if d > worst:
            worst, worst_col = d, c
        if d > tolerance:
            bad.append(c)
    if bad:
        return False, worst, worst_col, (f'{len(bad)} column(s) differ by more than '
                                         f'{tolerance:g}: {", ".join(bad)}')
    skipped = [c for c in offline if c not in graph]
    note = f' (not in the bag: {", ".join(skipped)})' if skipped else ''
    return True, worst, worst_col, f'{len(offline) - len(skipped)} columns match{note}'


def graph_check(index: int, exp: Experiment, rundir: Path) -> GraphCheck:
    """Replay one sample through the real ROS 2 graph into ``rundir`` and compare its bag with
    :func:`simulate` of the same experiment (lockstep mode)."""
    from cartpend_ros.analysis.bag import read_bag
    from cartpend_ros.core.loop import simulate
    from cartpend_ros.graph import run_experiment_graph

    exp = dataclasses.replace(exp, mode='lockstep')  # realtime could never match bit for bit
    rundir.mkdir(parents=True, exist_ok=True)
    res = run_experiment_graph(exp, rundir, quiet=True)
    if res.exit_code != 0:
        return GraphCheck(index, False, math.nan, '', f'graph run failed: {res.message}',
                          str(rundir))
    try:
        graph_cols = read_bag(rundir / 'bag').columns
    except CartpendError as exc:
        return GraphCheck(index, False, math.nan, '', f'cannot read the bag: {exc}',
                          str(rundir))
    offline = simulate(exp).columns
    ok, diff, col, message = compare_columns(graph_cols, offline)
    return GraphCheck(index, ok, diff, col, message, str(rundir))


def graph_indices(size: int, k: int) -> list[int]:
    """K sample indices spread evenly over the design (first and last included)."""
    if k <= 0:
        return []
    if k == 1:
        return [0]
    return sorted({round(j * (size - 1) / (k - 1)) for j in range(k)})


# --------------------------------------------------------------------------------------------
# Outputs


def _json_float(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _csv_value(v: object) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return repr(v)  # shortest text that reads back to the same double
    return str(v)


def metric_names(results: Sequence[SampleResult]) -> list[str]:
    """Every metric key, in first-seen order (``w_hat_<i>_final`` vary with the features)."""
    names: dict[str, None] = {}
    for r in results:
        for k in r.metrics:
            names.setdefault(k, None)
    return list(names)


def samples_csv(design: Design, results: Sequence[SampleResult]) -> str:
    """The text of samples.csv: index, the varied values, failed, every metric."""
    metrics = metric_names(results)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator='\n')
    w.writerow(['index', *(a.name for a in design.axes), 'failed', *metrics])
    for r in results:
        values = design.values(r.index)
        w.writerow([r.index, *(_csv_value(values[a.name]) for a in design.axes),
                    int(r.failed), *(_csv_value(float(r.metrics.get(m, math.nan)))
                                     for m in metrics)])
    return buf.getvalue()


def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {'python': platform.python_version(), 'platform': platform.platform()}
    for dist in ('cartpend_ros', 'numpy', 'numba', 'scipy', 'matplotlib', 'dask',
                 'distributed'):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = 'not installed'
    return out


def _metric_unit(name: str) -> str:
    from cartpend_ros.analysis.metrics import METRICS

    if name in METRICS:
        return METRICS[name][0]
    return 'N' if re.fullmatch(r'w_hat_[0-9]+_final', name) else '-'


def _metric_label(name: str) -> str:
    unit = _metric_unit(name)
    return f'{name} ({unit})' if unit != '-' else name


def _figure(nrows: int = 1, ncols: int = 1, *, width: float = 8.0, height: float = 3.4
            ) -> tuple[Any, Any]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height * nrows), layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    return fig, axes


def _plain(text: str) -> str:
    return text.replace('$', r'\$')


def _column(results: Sequence[SampleResult], name: str) -> np.ndarray:
    return np.array([r.metrics.get(name, math.nan) for r in results], dtype=np.float64)


def _plotted(results: Sequence[SampleResult]) -> list[str]:
    out = []
    for m in PLOT_METRICS:
        vals = np.array([r.metrics.get(m, math.nan) for r in results], dtype=np.float64)
        if np.any(np.isfinite(vals)):
            out.append(m)
    return out


def _ticks(ax: Any, axis: Axis, which: str) -> None:
    assert axis.values is not None
    labels = [_fmt_value(v) if not isinstance(v, float) else f'{v:.4g}' for v in axis.values]
    step = max(1, len(labels) // 12)
    pos = list(range(0, len(labels), step))
    if which == 'x':
        ax.set_xticks(pos, [labels[p] for p in pos], rotation=45 if len(labels) > 6 else 0)
    else:
        ax.set_yticks(pos, [labels[p] for p in pos])


def write_figures(design: Design, results: Sequence[SampleResult], outdir: Path) -> list[Path]:
    """The summary figures (matplotlib, Agg); returns the files written.

    - one grid axis, no distribution: each plotted metric against the parameter;
    - two grid axes, no distribution: a heat map per metric, and the metric against the
      numeric axis with one line per value of the other one;
    - distributions: histograms of the metrics, and the first metric against each drawn
      parameter (a scatter);
    - otherwise (three or more grid axes): histograms.
    """
    if len(results) < 2:
        return []
    outdir.mkdir(parents=True, exist_ok=True)
    metrics = _plotted(results)
    if not metrics:
        return []
    grid = design.grid_axes
    files: list[Path] = []
    ordered = sorted(results, key=lambda r: r.index)
    complete = len(ordered) == design.size
    if complete and not design.random_axes and len(grid) == 1:
        files.append(_plot_1d(design, ordered, metrics, outdir))
    elif complete and not design.random_axes and len(grid) == 2:
        files += _plot_2d(design, ordered, metrics, outdir)
    else:
        files.append(_plot_hist(design, ordered, metrics, outdir))
        if design.random_axes:
            files.append(_plot_scatter(design, ordered, metrics[0], outdir))
    return files


def _plot_1d(design: Design, results: Sequence[SampleResult], metrics: list[str],
             outdir: Path) -> Path:
    axis = design.grid_axes[0]
    assert axis.values is not None
    fig, axes = _figure(len(metrics), 1, height=2.6)
    x: Any = list(axis.values) if axis.numeric else list(range(axis.size))
    for ax, m in zip(axes[:, 0], metrics, strict=True):
        ax.plot(x, _column(results, m), 'o-', ms=4)
        ax.set_ylabel(_plain(_metric_label(m)), fontsize='small')
        if axis.kind == 'log':
            ax.set_xscale('log')
        if not axis.numeric:
            _ticks(ax, axis, 'x')
    axes[-1, 0].set_xlabel(_plain(axis.label()))
    fig.suptitle(_plain(f'{Path(design.config).stem}: metrics against {axis.name}'))
    path = outdir / f'sweep_{_safe(axis.name)}.png'
    fig.savefig(path, dpi=110)
    return path


def _plot_2d(design: Design, results: Sequence[SampleResult], metrics: list[str],
             outdir: Path) -> list[Path]:
    a0, a1 = design.grid_axes
    assert a0.values is not None and a1.values is not None
    files: list[Path] = []
    for m in metrics:
        Z = _column(results, m).reshape(a0.size, a1.size)
        fig, axes = _figure(width=7.0, height=max(3.4, 0.35 * a0.size + 1.5))
        ax = axes[0, 0]
        ax.grid(False)
        im = ax.imshow(Z, origin='lower', aspect='auto', cmap='viridis',
                       interpolation='nearest')
        _ticks(ax, a1, 'x')
        _ticks(ax, a0, 'y')
        ax.set_xlabel(_plain(a1.label()))
        ax.set_ylabel(_plain(a0.label()))
        cbar = fig.colorbar(im, ax=ax)
        cbar.set_label(_plain(_metric_label(m)))
        if Z.size <= 120:
            finite = Z[np.isfinite(Z)]
            mid = float(np.median(finite)) if finite.size else 0.0
            for (r, c), v in np.ndenumerate(Z):
                ax.text(c, r, '—' if not math.isfinite(v) else f'{v:.3g}', ha='center',
                        va='center', fontsize=7, color='white' if v < mid else 'black')
        ax.set_title(_plain(f'{m}: {a0.name} × {a1.name}'), fontsize='medium')
        path = outdir / f'heatmap_{_safe(m)}.png'
        fig.savefig(path, dpi=110)
        files.append(path)
    # Lines: a numeric axis on x (the longer one), one line per value of the other.
    xa, la = (a0, a1) if a0.numeric and (a0.size >= a1.size or not a1.numeric) else (a1, a0)
    if xa.numeric and la.size <= 8:
        assert xa.values is not None and la.values is not None
        fig, axes = _figure(len(metrics), 1, height=2.6)
        for ax, m in zip(axes[:, 0], metrics, strict=True):
            Z = _column(results, m).reshape(a0.size, a1.size)
            if xa is a1:
                Z = Z.T  # rows follow the x axis, columns the lines
            for j, v in enumerate(la.values):
                ax.plot(list(xa.values), Z[:, j], 'o-', ms=3,
                        label=_plain(f'{la.name} = {_fmt_value(v)}'))
            ax.set_ylabel(_plain(_metric_label(m)), fontsize='small')
            if xa.kind == 'log':
                ax.set_xscale('log')
        axes[0, 0].legend(fontsize='small', loc='best')
        axes[-1, 0].set_xlabel(_plain(xa.label()))
        fig.suptitle(_plain(f'{Path(design.config).stem}: metrics against {xa.name}'))
        path = outdir / f'sweep_{_safe(xa.name)}.png'
        fig.savefig(path, dpi=110)
        files.append(path)
    return files


def _plot_hist(design: Design, results: Sequence[SampleResult], metrics: list[str],
               outdir: Path) -> Path:
    ncols = 2
    nrows = math.ceil(len(metrics) / ncols)
    fig, axes = _figure(nrows, ncols, width=9.0, height=2.8)
    for k, ax in enumerate(axes.flat):
        if k >= len(metrics):
            ax.set_visible(False)
            continue
        m = metrics[k]
        v = _column(results, m)
        finite = v[np.isfinite(v)]
        ax.hist(finite, bins=min(50, max(5, int(np.sqrt(finite.size)))), color='tab:blue',
                alpha=0.8)
        ax.set_xlabel(_plain(_metric_label(m)), fontsize='small')
        ax.set_ylabel('samples')
        if finite.size < v.size:
            ax.set_title(f'{v.size - finite.size} non-finite left out', fontsize='small')
    fig.suptitle(_plain(f'{Path(design.config).stem}: distribution of the metrics over '
                        f'{len(results)} samples'))
    path = outdir / 'histograms.png'
    fig.savefig(path, dpi=110)
    return path


def _plot_scatter(design: Design, results: Sequence[SampleResult], metric: str,
                  outdir: Path) -> Path:
    axes_r = design.random_axes
    fig, axes = _figure(1, len(axes_r), width=4.2 * len(axes_r), height=3.4)
    y = _column(results, metric)
    for ax, a in zip(axes[0], axes_r, strict=True):
        x = np.array([float(design.values(r.index)[a.name]) for r in results])
        ax.plot(x, y, '.', ms=3, alpha=0.6)
        ax.set_xlabel(_plain(a.label()))
        ax.set_ylabel(_plain(_metric_label(metric)))
    fig.suptitle(_plain(f'{Path(design.config).stem}: {metric} against the drawn parameters'))
    path = outdir / f'scatter_{_safe(metric)}.png'
    fig.savefig(path, dpi=110)
    return path


def _safe(name: str) -> str:
    return re.sub(r'[^A-Za-z0-9_.-]+', '_', name).strip('_')


def _fmt(x: float) -> str:
    from cartpend_ros.analysis.report import fmt

    return fmt(x)


def summary_md(design: Design, results: Sequence[SampleResult], facts: Mapping[str, Any],
               figures: Sequence[Path], checks: Sequence[GraphCheck], outdir: Path) -> str:
    """The text of summary.md."""
    failed = [r for r in results if r.failed]
    lines = [f'# Sweep of {design.config}', '']
    lines += ['## Design', '', '| parameter | SPEC | unit | values |', '|---|---|---|---|']
    for a in design.axes:
        vals = ('drawn per random point' if a.values is None
                else ', '.join(_fmt_value(v) if not isinstance(v, float) else f'{v:.6g}'
                               for v in a.values[:12]) + (' …' if a.size > 12 else ''))
        lines.append(f'| `{a.name}` | `{a.text}` | {a.unit} | {vals} |')
    shape = ' × '.join(str(s) for s in design.grid_shape) or 'no grid'
    lines += ['', f'Grid {shape}; random points {design.n_random if design.random_axes else 0}'
              f' (seed {design.seed}); {design.size} samples in the design, '
              f'{len(results)} run.']
    if design.fixed:
        lines.append('Fixed: ' + ', '.join(f'`{k}={_fmt_value(v)}`'
                                           for k, v in design.fixed.items()) + '.')
    lines += ['', f'Backend: {facts.get("backend")}, chunks of {facts.get("chunk_size")}, '
              f'{facts.get("wall_s", math.nan):.1f} s wall, '
              f'{facts.get("sim_s_per_wall_s", math.nan):.0f} simulated s per wall s.', '']
    lines += [f'Failed (non-finite) samples: {len(failed)}.']
    for r in failed[:20]:
        lines.append(f'- sample {r.index}: {r.message}')
    if len(failed) > 20:
        lines.append(f'- … and {len(failed) - 20} more (samples.csv, column failed)')
    metrics = _plotted(results) or [m for m in PLOT_METRICS if m in metric_names(results)]
    if metrics:
        lines += ['', '## Metrics over the samples', '',
                  '| metric | unit | min | median | max | best sample |',
                  '|---|---|---|---|---|---|']
        for m in metrics:
            v = _column(results, m)
            ok = np.isfinite(v)
            if not np.any(ok):
                continue
            best = results[int(np.nanargmin(np.where(ok, v, np.nan)))].index
            lines.append(f'| `{m}` | {_metric_unit(m)} | {_fmt(float(np.min(v[ok])))} | '
                         f'{_fmt(float(np.median(v[ok])))} | {_fmt(float(np.max(v[ok])))} | '
                         f'{best} |')
    if figures:
        lines += ['', '## Figures', '']
        for f in figures:
            rel = f.relative_to(outdir).as_posix()
            lines += [f'![{f.stem}]({rel})', '']
    if checks:
        lines += ['', f'## ROS 2 graph replays (tolerance {GRAPH_TOLERANCE:g})', '',
                  '| sample | match | max abs diff | worst column | note |',
                  '|---|---|---|---|---|']
        for c in checks:
            note = c.message.splitlines()[0] if c.message else ''
            lines.append(f'| {c.index} | {"yes" if c.ok else "NO"} | {c.max_abs_diff:.3g} | '
                         f'{c.worst_column or "—"} | {note} |')
    lines += ['', '## Re-running one sample', '',
              'Sample i is fixed by the design and the seed: `cartpend sweep` with the same '
              'arguments and `--only i` recomputes it alone, and `cartpend sim '
              f'{design.config}` with `--set NAME=value` for the values of its row in '
              'samples.csv (and the fixed values above) gives the same run.', '']
    return '\n'.join(lines) + '\n'


def write_outputs(outdir: Path, design: Design, results: Sequence[SampleResult],
                  facts: Mapping[str, Any], checks: Sequence[GraphCheck] = (), *,
                  argv: Sequence[str] | None = None, figures: bool = True) -> dict[str, Any]:
    """Write samples.csv, figures/, summary.md and sweep.json into ``outdir``; returns the
    sweep.json document."""
    (outdir / 'samples.csv').write_text(samples_csv(design, results), encoding='utf-8')
    figs = write_figures(design, results, outdir / 'figures') if figures else []
    (outdir / 'summary.md').write_text(summary_md(design, results, facts, figs, checks, outdir),
                                       encoding='utf-8')
    doc: dict[str, Any] = {
        'design': design.to_json(),
        'only': facts.get('only'),
        'run': {k: v for k, v in facts.items() if k != 'only'},
        'failed': [{'index': r.index, 'message': r.message} for r in results if r.failed],
        'graph_checks': [c.to_json() for c in checks],
        'figures': [f.relative_to(outdir).as_posix() for f in figs],
        'versions': _versions(),
        'argv': list(argv) if argv is not None else None,
    }
    text = json.dumps(doc, indent=2, allow_nan=False, default=_json_default)
    (outdir / 'sweep.json').write_text(text + '\n', encoding='utf-8')
    return doc


def _json_default(o: object) -> object:
    if isinstance(o, float):  # pragma: no cover - floats are handled by json itself
        return _json_float(o)
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


# --------------------------------------------------------------------------------------------
# The command


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _only(args: Any, size: int) -> list[int] | None:
    raw = getattr(args, 'only', None)
    if raw is None:
        return None
    items = raw if isinstance(raw, (list, tuple)) else [raw]
    out: list[int] = []
    for v in items:
        for part in str(v).split(','):
            part = part.strip()
            if not part.isdigit() or int(part) >= size:
                msg = f'--only {part!r}: expected a sample index from 0 to {size - 1}'
                raise InputError(msg)
            if int(part) not in out:
                out.append(int(part))
    return out


def run_sweep(args: Any) -> int:
    """``cartpend sweep``: the command (see the module docstring); returns the exit code.

    Reads ``args.config``, ``vary``, ``samples``, ``seed``, ``scheduler``, ``keep_tables``,
    ``graph``, ``duration``, ``set`` (or ``overrides``), ``out`` and, when present, ``only``
    (sample indices to run alone), ``no_lambda`` and ``quiet``.
    """
    from cartpend_ros.experiment import parse_override

    overrides = getattr(args, 'overrides', None)
    if overrides is None:
        overrides = dict(parse_override(s) for s in (getattr(args, 'set', None) or []))
    if getattr(args, 'scheduler', None):
        check_scheduler(args.scheduler)
    design = build_design(args.config, list(args.vary), samples=args.samples, seed=args.seed,
                          sets=overrides, duration=args.duration)
    only = _only(args, design.size)
    indices = list(range(design.size)) if only is None else only
    k = int(getattr(args, 'graph', 0) or 0)
    if k > len(indices):
        msg = f'--graph {k}: the sweep has only {len(indices)} sample(s)'
        raise InputError(msg)
    if k:
        _require_graph()
    quiet = bool(getattr(args, 'quiet', False))
    t0 = time.perf_counter()
    exps = validate(design, indices)  # every sample, before any work (ConfigError: exit 2)
    t_validate = time.perf_counter() - t0
    client = _connect(args.scheduler) if getattr(args, 'scheduler', None) else None
    try:
        return _sweep_into(args, design, indices, exps, only, k, client, quiet, t_validate)
    finally:
        if client is not None:
            client.close()


def _sweep_into(args: Any, design: Design, indices: list[int], exps: list[Experiment],
                only: list[int] | None, k: int, client: Any, quiet: bool, t_validate: float
                ) -> int:
    from cartpend_ros.analysis.rundir import new_run_dir

    outdir = new_run_dir(args.out, 'sweep')
    if not quiet:
        shape = ' x '.join(str(s) for s in design.grid_shape) or 'no grid'
        print(f'sweep: {len(exps)} samples (grid {shape}, random points '
              f'{design.n_random if design.random_axes else 0}, seed {design.seed}) -> '
              f'{outdir}', file=sys.stderr)
    keep = bool(getattr(args, 'keep_tables', False))
    tables = outdir / 'tables'
    if keep:
        tables.mkdir()

    def on_result(r: SampleResult) -> None:
        if keep and r.columns is not None:
            from cartpend_ros.analysis.table import write_table

            write_table(tables / f'sample_{r.index:06d}.csv', r.columns)
            r.columns = None  # written: do not hold every table in memory

    results, facts = run_samples(list(zip(indices, exps, strict=True)),
                                 scheduler=client, keep_tables=keep,
                                 with_lambda=not getattr(args, 'no_lambda', False),
                                 progress=not quiet, on_result=on_result)
    sim_s = sum(e.n_steps() * e.dt for e in exps)
    facts.update({'validate_s': t_validate, 'simulated_s': sim_s,
                  'sim_s_per_wall_s': sim_s / facts['wall_s'] if facts['wall_s'] > 0 else None,
                  'peak_rss_mb': _peak_rss_mb(), 'only': only, 'keep_tables': keep})
    checks: list[GraphCheck] = []
    for j in graph_indices(len(indices), k):
        i = indices[j]
        if not quiet:
            print(f'sweep: replaying sample {i} through the ROS 2 graph', file=sys.stderr)
        try:
            checks.append(graph_check(i, exps[j], outdir / 'graph' / f'sample_{i:06d}'))
        except BaseException as exc:
            write_outputs(outdir, design, results, facts, checks, argv=sys.argv)
            if type(exc).__name__ == 'Interrupted':  # cartpend_ros.graph's SIGINT/SIGTERM
                raise KeyboardInterrupt from None
            raise
        c = checks[-1]
        if not quiet:
            print(f'  sample {i}: {"match" if c.ok else "MISMATCH"} (max |diff| '
                  f'{c.max_abs_diff:.3g}{", " + c.worst_column if c.worst_column else ""}): '
                  f'{c.message.splitlines()[0] if c.message else ""}', file=sys.stderr)
    write_outputs(outdir, design, results, facts, checks, argv=sys.argv)
    n_failed = sum(r.failed for r in results)
    if not quiet:
        rate = facts['sim_s_per_wall_s'] or math.nan
        print(f'wrote {outdir}: {len(results)} samples ({n_failed} failed) in '
              f'{facts["wall_s"]:.1f} s, {rate:.0f} simulated s per wall s', file=sys.stderr)
    if any(not c.ok for c in checks):
        bad = ', '.join(str(c.index) for c in checks if not c.ok)
        msg = f'the ROS 2 graph replay of sample(s) {bad} did not match (see {outdir}/summary.md)'
        raise GraphError(msg)
    return 0


def _require_graph() -> None:
    """--graph needs the graph supervisor and the bag reader; fail before any work."""
    import importlib

    for module in ('cartpend_ros.graph', 'cartpend_ros.analysis.bag'):
        try:
            importlib.import_module(module)
        except ImportError as exc:
            msg = f'--graph needs {module}, which cannot be imported here ({exc})'
            raise GraphError(msg) from None
