"""The project's exceptions: one small hierarchy, subclassing the builtins they refine.

The CLI turns every :class:`CartpendError` into one ``error: ...`` line; ``InputError`` and its
subclasses exit 2 (bad input), the others exit 1 (the run failed).
"""

from __future__ import annotations


class CartpendError(Exception):
    """Base of every error cartpend_ros raises on purpose."""


class InputError(CartpendError, ValueError):
    """Bad input from the user: exit code 2."""


class ConfigError(InputError):
    """An experiment file or an override is invalid; the message names the parameter."""


class BagError(InputError):
    """A bag cannot be read (missing, corrupt, not written by the recorder)."""


class DesignError(CartpendError, RuntimeError):
    """The LMI gain design is infeasible or its solution is inaccurate."""


class SimulationError(CartpendError, RuntimeError):
    """The closed loop produced non-finite values."""


class GraphError(CartpendError, RuntimeError):
    """The ROS 2 graph failed: a node died, fell silent or never became ready."""
