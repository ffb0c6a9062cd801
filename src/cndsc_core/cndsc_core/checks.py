"""Parameter checks shared by the core: every error names the parameter and the bad value."""

import math
from collections.abc import Collection
from typing import Any

import numpy as np

__all__ = ['ParameterError', 'GraphFault', 'positive_vector', 'finite_vector',
           'positive_scalar', 'finite_scalar', 'declared_value']


class ParameterError(ValueError):
    """A parameter value that the method cannot run with.

    The message always reads ``<name>: <what is wrong> (got <value>)``.
    """

    @property
    def parameter(self) -> str:
        """The declared parameter's name: the message's ``<name>`` without an index
        ('gamma[1]: ...' is gamma's)."""
        return str(self).split(':', 1)[0].split('[', 1)[0]


class GraphFault(RuntimeError):
    """A lockstep violation or a missing message: the run must stop (a node exits with 1)."""


def _as_vector(name: str, value: object, length: int | None) -> np.ndarray:
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f'{name}: must be a list of numbers (got {value!r})') from None
    if array.ndim == 0 and length is not None:
        array = np.full(length, float(array))
    if array.ndim > 1:
        raise ParameterError(f'{name}: must be a flat list of numbers (got {value!r})')
    if length is not None and array.size != length:
        raise ParameterError(
            f'{name}: needs {length} values, one per index (got {array.size}: {value!r})')
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise ParameterError(f'{name}[{bad[0]}]: must be finite (got {array[bad[0]]})')
    return array


def finite_vector(name: str, value: object, length: int | None = None) -> np.ndarray:
    """Return ``value`` as a float array of ``length`` finite numbers (a scalar is broadcast)."""
    return _as_vector(name, value, length)


def positive_vector(name: str, value: object, length: int | None = None) -> np.ndarray:
    """Return ``value`` as a float array of ``length`` finite numbers > 0."""
    array = _as_vector(name, value, length)
    bad = np.flatnonzero(array <= 0)
    if bad.size:
        raise ParameterError(f'{name}[{bad[0]}]: must be > 0 (got {array[bad[0]]})')
    return array


def finite_scalar(name: str, value: Any) -> float:
    """Return ``value`` as a finite float."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f'{name}: must be a number (got {value!r})') from None
    if not math.isfinite(number):
        raise ParameterError(f'{name}: must be finite (got {number})')
    return number


def positive_scalar(name: str, value: Any) -> float:
    """Return ``value`` as a finite float > 0."""
    number = finite_scalar(name, value)
    if number <= 0:
        raise ParameterError(f'{name}: must be > 0 (got {number})')
    return number


#: Python type of each kind of parameter value, as the defaults are written.
_KINDS = ((bool, 'a boolean'), (int, 'an integer'), (float, 'a number'), (str, 'a string'))


def _kind(value: object) -> str:
    return next((label for kind, label in _KINDS if isinstance(value, kind)),
                type(value).__name__)


def declared_value(name: str, value: object, default: object, low: float | None = None,
                   high: float | None = None, above: float | None = None,
                   choices: Collection[object] | None = None) -> object:
    """A parameter's given ``value`` checked against its declaration
    (:class:`cndsc_core.schema.Parameter`), the one rule of the nodes
    (``cndsc_runtime.parameters.declare``) and of the in-process stand-in.

    It must have the type of ``default`` (a single value or a list, every element the type
    of the default's), except that an integer is accepted, as a float, where a float is
    meant; it must be finite, within ``low`` <= v <= ``high`` and v > ``above``, and one of
    ``choices`` (every element of a list). Returns the value (floats where meant); raises
    ParameterError naming the parameter (and index) otherwise.
    """
    listed = isinstance(default, (list, tuple))
    if listed != isinstance(value, (list, tuple)):
        want = 'a list' if listed else 'a single value'
        raise ParameterError(f'{name}: must be {want} (got {value!r})')
    # Element types are checked below, against the default's.
    items: list[Any] = list(value) if isinstance(value, (list, tuple)) else [value]
    if isinstance(default, (list, tuple)):
        model = default[0] if default else None
    else:
        model = default
    for index, item in enumerate(items):
        label = f'{name}[{index}]' if listed else name
        if model is not None:
            if isinstance(model, float) and isinstance(item, int) and not isinstance(item,
                                                                                     bool):
                item = items[index] = float(item)
            elif _kind(item) != _kind(model):
                raise ParameterError(f'{label}: must be {_kind(model)} (got {item!r})')
        number = isinstance(item, (int, float)) and not isinstance(item, bool)
        if isinstance(item, float) and not math.isfinite(item):
            raise ParameterError(f'{label}: must be finite (got {item})')
        if number and low is not None and item < low:
            raise ParameterError(f'{label}: must be >= {low} (got {item})')
        if number and above is not None and not item > above:
            raise ParameterError(f'{label}: must be > {above} (got {item})')
        if number and high is not None and item > high:
            raise ParameterError(f'{label}: must be <= {high} (got {item})')
        if choices and item not in choices:
            raise ParameterError(
                f'{label}: must be one of {", ".join(map(str, choices))} (got {item!r})')
    return items if listed else items[0]
