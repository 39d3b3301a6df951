"""Error messages: where a value came from, and "did you mean" for an unknown name.

Every message is one line that names the file (or ``override``), the parameter and the line, and
is raised as :class:`~cartpend_ros.core.errors.ConfigError`.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from dataclasses import dataclass

from cartpend_ros.core.errors import ConfigError
from cartpend_ros.core.params import NODE_NAMES
from cartpend_ros.experiment.schema import spec_by_name

__all__ = ['Where', 'check_node', 'suggest', 'unknown_parameter']


@dataclass(frozen=True)
class Where:
    """Where a value came from: a prefix (the file) and a suffix (its line, or 'override')."""

    prefix: str = ''
    suffix: str = ''

    def err(self, label: str, msg: str) -> ConfigError:
        """The error about the value named ``label``."""
        return ConfigError(f'{self.prefix}{label}: {msg}{self.suffix}')

    def at(self, line: int) -> Where:
        """The same file, at ``line``."""
        return Where(self.prefix, f' (line {line})')

    def bare(self, msg: str) -> ConfigError:
        """An error about no one value (the file's shape, a name that is not a parameter)."""
        return ConfigError(f'{self.prefix}{msg}{self.suffix}')


def suggest(name: str, candidates: Sequence[str]) -> str:
    """`` — did you mean 'x'?`` for the closest candidate, or ``''``."""
    match = difflib.get_close_matches(name, candidates, n=1, cutoff=0.6)
    return f" — did you mean '{match[0]}'?" if match else ''


def unknown_parameter(name: str, where: Where) -> ConfigError:
    """The error for a dotted name that is no parameter."""
    hint = suggest(name, list(spec_by_name()))
    if not hint:
        hint = ' (docs/parameters.md lists every parameter)'
    return where.bare(f"unknown parameter '{name}'{hint}")


def check_node(node: str) -> None:
    """Raise ConfigError unless ``node`` is one of the graph's nodes."""
    if node not in NODE_NAMES:
        msg = f"unknown node '{node}'{suggest(node, NODE_NAMES)} (nodes: {', '.join(NODE_NAMES)})"
        raise ConfigError(msg)
