"""The ``--vary NAME=SPEC`` grammar: one :class:`Axis` per argument.

NAME is an experiment parameter, as for ``--set`` (``ismc_controller.c2``, ``dt``), or one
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
loader's YAML event parser. A list parameter cannot be varied whole (its values would be lists
of lists); vary its elements.
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, TypeAlias

import numpy as np

from cartpend_ros.core.errors import ConfigError

if TYPE_CHECKING:
    from cartpend_ros.experiment import Scalar

AxisKind: TypeAlias = Literal['list', 'lin', 'log', 'uniform', 'normal']

_NUMBER_RE = re.compile(r'[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?')
_CALL = re.compile(r'\s*([A-Za-z_][A-Za-z0-9_]*)\s*\((.*)\)\s*', re.S)
_COUNT_RE = re.compile(r'[0-9]+')
_FUNCTIONS: dict[str, tuple[str, ...]] = {
    'lin': ('a', 'b', 'n'), 'log': ('a', 'b', 'n'), 'uniform': ('a', 'b'),
    'normal': ('mu', 'sigma'),
}
_KINDS: dict[str, AxisKind] = {'lin': 'lin', 'log': 'log', 'uniform': 'uniform',
                               'normal': 'normal'}
_FORMS = '[a, b, ...], lin(a, b, n), log(a, b, n), uniform(a, b) or normal(mu, sigma)'


def format_value(v: object) -> str:
    """A parameter value as samples.csv and the messages write it.

    Bools as the experiment files write them (``true``, ``false``); floats with ``repr``, the
    shortest text that reads back to the same double; anything else with ``str``.
    """
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return repr(v)
    return str(v)


@dataclass(frozen=True)
class Axis:
    """One ``--vary NAME=SPEC``: a grid axis (list, lin, log) or a distribution.

    ``values`` holds the grid values (None for a distribution); ``args`` the numbers of a
    function form (a, b[, n] or mu, sigma); ``param`` is NAME without ``[i]`` and ``unit`` its
    unit from the parameter table.
    """

    name: str
    text: str
    kind: AxisKind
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

    @property
    def texts(self) -> tuple[str, ...]:
        """The grid values as samples.csv writes them (:func:`format_value`; empty for a
        distribution)."""
        return tuple(format_value(v) for v in self.values or ())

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


def _param_info(name: str, label: str) -> tuple[str, str, str]:
    """(parameter, kind, unit) of NAME or NAME[i]; ConfigError if unknown."""
    from cartpend_ros.experiment import OVERRIDE_NAME, parameter_specs

    m = OVERRIDE_NAME.fullmatch(name)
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
    return param, spec.kind, spec.unit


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
    param, pkind, unit = _param_info(name, label)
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
    nums = _arguments(fn, body, label)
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
    return Axis(name, stripped, _KINDS[fn], _typed_range(grid, pkind, label), tuple(nums),
                param, pkind, unit)


def parse_vary(item: str) -> Axis:
    """Parse one ``--vary NAME=SPEC`` argument; see :func:`parse_spec`."""
    name, sep, text = item.partition('=')
    if not sep or not name.strip():
        msg = f'--vary {item!r}: expected NAME=SPEC, e.g. --vary ismc_controller.c2=lin(0.5,3,6)'
        raise ConfigError(msg)
    return parse_spec(name.strip(), text)


def _arguments(fn: str, body: str, label: str) -> list[float]:
    """The numbers of ``fn(body)``: decimal and finite, n a whole number >= 2."""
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
    return nums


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
    return Axis(name, text, _KINDS[fn], None, tuple(nums), param, pkind, unit)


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
