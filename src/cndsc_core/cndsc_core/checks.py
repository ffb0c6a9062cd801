"""Parameter checks shared by the core: every error names the parameter and the bad value."""

import math

import numpy as np

__all__ = ['ParameterError', 'GraphFault', 'positive_vector',
           'finite_vector',
           'positive_scalar', 'finite_scalar']


class ParameterError(ValueError):
    """A parameter value that the method cannot run with.

    The message always reads ``<name>: <what is wrong> (got <value>)``.
    """


class GraphFault(RuntimeError):
    """A lockstep violation or a missing message: the run must stop (a node exits with 1)."""


def _as_vector(name, value, length):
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


def finite_vector(name, value, length=None):
    """Return ``value`` as a float array of ``length`` finite numbers (a scalar is broadcast)."""
    return _as_vector(name, value, length)


def positive_vector(name, value, length=None):
    """Return ``value`` as a float array of ``length`` finite numbers > 0."""
    array = _as_vector(name, value, length)
    bad = np.flatnonzero(array <= 0)
    if bad.size:
        raise ParameterError(f'{name}[{bad[0]}]: must be > 0 (got {array[bad[0]]})')
    return array


def finite_scalar(name, value):
    """Return ``value`` as a finite float."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f'{name}: must be a number (got {value!r})') from None
    if not math.isfinite(number):
        raise ParameterError(f'{name}: must be finite (got {number})')
    return number


def positive_scalar(name, value):
    """Return ``value`` as a finite float > 0."""
    number = finite_scalar(name, value)
    if number <= 0:
        raise ParameterError(f'{name}: must be > 0 (got {number})')
    return number
