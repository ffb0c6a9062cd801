"""Strict-feedback plants (2), with known gains (46).

    dx_i/dt = f_i(x̄_i) + g_i(x̄_i) x_{i+1},   i = 1..n-1
    dx_n/dt = f_n(x̄_n) + g_n(x̄_n) u,         y = x_1

A plant is given by its functions f_1..f_n and g_1..g_n. Each f_i and g_i may use only
x̄_i = (x1, ..., xi). They are given either

* as expression strings in x1..xi (``'x1**2 + x1*x2'``), using + - * / **, numbers and
  the functions in :data:`EXPRESSION_FUNCTIONS` — the form ROS parameters and YAML
  presets use; or
* as Python callables ``f_i(x1, ..., xi) -> float``.

Definitions are checked when the plant is built: an expression that does not parse, a
name that is not allowed (for instance ``x3`` in f_2), a callable of the wrong arity, a
value that is not finite, or a gain g_i that is zero at a probe point is rejected with an
error naming the function.
"""

import ast
import inspect
import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from cndsc_core.checks import ParameterError

__all__ = ['EXPRESSION_FUNCTIONS', 'EXAMPLES', 'KnownGains', 'StrictFeedbackPlant']

#: One f_i or g_i: an expression string in x1..xi, a number, or a callable of x1..xi.
Definition = str | float | Callable[..., float]
#: A compiled f_i or g_i: ``function(x1, ..., xi) -> float``.
ScalarFunction = Callable[..., float]
#: A fused function of :func:`_fused` or :func:`_fused_gains`: Python floats in, a list out.
ListFunction = Callable[..., list[float]]

#: Functions an expression may call (scalar, from :mod:`math`).
EXPRESSION_FUNCTIONS: dict[str, Callable[..., Any]] = {
    name: getattr(math, name)
    for name in ('sin', 'cos', 'tan', 'exp', 'log', 'sqrt', 'tanh', 'sinh', 'cosh', 'atan')
}
EXPRESSION_FUNCTIONS['abs'] = abs
_EXPRESSION_CONSTANTS = {'pi': math.pi}

#: The paper's three examples (Section VI), as expression strings.
EXAMPLES: dict[int, dict[str, tuple[str, ...]]] = {
    1: {
        'f': ('x1**3', 'x1**2 + x2**2', '0'),
        'g': ('1', '1', '1'),
    },
    2: {
        'f': ('2*x1**2*sin(x1)', 'x1**2 + x1*x2 + x2*cos(x1)', 'x1*x3 + x2**2 + x3*sin(x2)'),
        'g': ('1', '1', '1'),
    },
    3: {
        'f': ('2*x1**2*sin(x1)', 'x1**2 + x1*x2 + x2*cos(x1)', 'x1*x3 + x2**2 + x3*sin(x2)'),
        'g': ('1 + x1**2', '2', '1 + x1**2 + x2**2'),
    },
}

_ALLOWED_NODES = (ast.Expression, ast.BinOp, ast.UnaryOp, ast.Call, ast.Name, ast.Load,
                  ast.Constant, ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow, ast.USub,
                  ast.UAdd)


def _compile_expression(label: str, text: object, order: int) -> ScalarFunction:
    """Compile expression ``text`` in x1..x<order> into ``f(x1, ..., x<order>)``."""
    if not isinstance(text, str) or not text.strip():
        raise ParameterError(f'{label}: must be a non-empty expression string (got {text!r})')
    try:
        tree = ast.parse(text.strip(), mode='eval')
    except SyntaxError as error:
        raise ParameterError(f'{label}: cannot parse {text!r}: {error.msg}') from None
    variables = [f'x{j}' for j in range(1, order + 1)]
    allowed = set(variables) | set(EXPRESSION_FUNCTIONS) | set(_EXPRESSION_CONSTANTS)
    for node in ast.walk(tree):
        if not isinstance(node, _ALLOWED_NODES):
            raise ParameterError(
                f'{label}: {type(node).__name__} is not allowed in {text!r} '
                '(use numbers, x1..xi, + - * / ** and the listed functions)')
        if isinstance(node, ast.Constant) and not isinstance(node.value, (int, float)):
            raise ParameterError(f'{label}: constant {node.value!r} is not a number in {text!r}')
        if isinstance(node, ast.Name) and node.id not in allowed:
            raise ParameterError(
                f'{label}: unknown name {node.id!r} in {text!r}; it may use '
                f'{", ".join(variables)}, pi and {", ".join(sorted(EXPRESSION_FUNCTIONS))}')
        if isinstance(node, ast.Call) and (
                not isinstance(node.func, ast.Name) or node.func.id not in EXPRESSION_FUNCTIONS
                or node.keywords):
            raise ParameterError(f'{label}: only the listed functions may be called in {text!r}')
    source = f'lambda {", ".join(variables)}: {text.strip()}'
    scope: dict[str, Any] = {'__builtins__': {}, **EXPRESSION_FUNCTIONS,
                             **_EXPRESSION_CONSTANTS}
    function: ScalarFunction = eval(compile(source, label, 'eval'), scope)
    return function


def _as_function(label: str, definition: object, order: int) -> ScalarFunction:
    if isinstance(definition, str):
        return _compile_expression(label, definition, order)
    if isinstance(definition, (int, float)) and not isinstance(definition, bool):
        return _compile_expression(label, repr(float(definition)), order)
    if not callable(definition):
        raise ParameterError(
            f'{label}: must be an expression string or a callable (got {definition!r})')
    try:
        arity = len(inspect.signature(definition).parameters)
    except (TypeError, ValueError):
        arity = order
    if arity != order:
        raise ParameterError(
            f'{label}: a callable must take exactly x1..x{order} ({order} arguments), '
            f'it takes {arity}')
    return definition


def _as_list(x: Sequence[float] | np.ndarray) -> list[float]:
    return x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]


def _probe_points(order: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [np.zeros(order), np.full(order, 0.5)] + list(rng.uniform(-1.0, 1.0, (3, order)))


def _probe(label: str, function: ScalarFunction, order: int, points: Iterable[np.ndarray],
           nonzero: bool = False) -> None:
    """Evaluate ``function`` at probe points; reject failures, non-finite values, zero gains."""
    for point in points:
        where = f'x={point.round(3).tolist()}'
        try:
            value = float(function(*point[:order]))
        except Exception as error:
            raise ParameterError(
                f'{label}: evaluation at {where} failed: {type(error).__name__}: {error}'
            ) from None
        if not math.isfinite(value):
            raise ParameterError(f'{label}: not finite at {where} (got {value})')
        if nonzero and value == 0.0:
            raise ParameterError(f'{label}: known gain is zero at {where}; g_i must be nonzero')


class KnownGains:
    """The known gains g_1..g_n of (46): all a controller knows of the plant (Remark 9).

    Parameters
    ----------
    g : sequence of str or callable, length n >= 2
        g_i uses x1..xi only and must be nonzero.
    name : str, optional
        Label used in messages.
    """

    def __init__(self, g: str | Sequence[Definition], name: str = 'plant') -> None:
        g = [g] if isinstance(g, str) else list(g)
        if len(g) < 2:
            raise ParameterError(f'{name}.g: order n = len(g) must be >= 2 (got {len(g)})')
        self.name = name
        self.order = len(g)
        self.g_definitions = tuple(g)
        self._g = tuple(_as_function(f'{name}.g[{i}] (g_{i + 1})', d, i + 1)
                        for i, d in enumerate(g))
        points = _probe_points(self.order)
        for i, function in enumerate(self._g):
            _probe(f'{name}.g[{i}] (g_{i + 1})', function, i + 1, points, nonzero=True)
        self._g_texts = _expression_texts(self.g_definitions)  # None: a g_i is a callable
        self._gains = _fused_gains(self._g_texts)

    def g(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """Return [g_1(x̄_1), ..., g_n(x̄_n)] as a float array."""
        xs = _as_list(x)
        return np.array([gi(*xs[:i + 1]) for i, gi in enumerate(self._g)], dtype=float)

    def g_list(self, x: Sequence[float] | np.ndarray) -> list[float]:
        """Return [g_1(x̄_1), ..., g_n(x̄_n)] as Python floats (fast path of the controller)."""
        xs = _as_list(x)
        if self._gains is not None:
            return self._gains(*xs)
        return [float(gi(*xs[:i + 1])) for i, gi in enumerate(self._g)]


class StrictFeedbackPlant(KnownGains):
    """A strict-feedback plant (2) of order n >= 2 with known gains g_i (46).

    Parameters
    ----------
    f : sequence of str or callable, length n
        f_1..f_n; f_i uses x1..xi only (unknown to the controller).
    g : sequence of str or callable, length n
        g_1..g_n; g_i uses x1..xi only, nonzero (known to the controller).
    name : str, optional
        Label used in messages.

    Raises
    ------
    ParameterError
        If n < 2, the lengths differ, or any definition is malformed (see module doc).
    """

    def __init__(self, f: str | Sequence[Definition], g: str | Sequence[Definition],
                 name: str = 'plant') -> None:
        f = [f] if isinstance(f, str) else list(f)
        if len(f) < 2:
            raise ParameterError(f'{name}.f: order n = len(f) must be >= 2 (got {len(f)})')
        g = [g] if isinstance(g, str) else list(g)
        if len(g) != len(f):
            raise ParameterError(
                f'{name}.g: needs one gain per state, n = {len(f)} (got {len(g)})')
        super().__init__(g, name)
        self.f_definitions = tuple(f)
        self._f = tuple(_as_function(f'{name}.f[{i}] (f_{i + 1})', d, i + 1)
                        for i, d in enumerate(f))
        points = _probe_points(self.order)
        for i, function in enumerate(self._f):
            _probe(f'{name}.f[{i}] (f_{i + 1})', function, i + 1, points)
        self._rate, self._truth = _fused(_expression_texts(self.f_definitions),
                                         self._g_texts)

    def f(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """Return [f_1(x̄_1), ..., f_n(x̄_n)] as a float array."""
        xs = _as_list(x)
        return np.array([fi(*xs[:i + 1]) for i, fi in enumerate(self._f)], dtype=float)

    def dynamics(self, t: float, x: Sequence[float] | np.ndarray, u: float) -> np.ndarray:
        """Right-hand side of (2)/(46): dx/dt at state ``x`` (n,) under input ``u`` (scalar)."""
        return np.array(self.derivative_list(_as_list(x), float(u)))

    def derivative_list(self, xs: list[float], u: float) -> list[float]:
        """(2)/(46) on Python floats: ``xs`` list of n floats, returns a list (fast path)."""
        if self._rate is not None:
            return self._rate(*xs, u)
        drives = xs[1:] + [u]
        return [fi(*xs[:i + 1]) + gi(*xs[:i + 1]) * drives[i]
                for i, (fi, gi) in enumerate(zip(self._f, self._g))]

    def truth_list(self, xs: list[float]) -> list[float]:
        """[f_1(x̄_1), ..., f_n(x̄_n), g_1(x̄_1), ..., g_n(x̄_n)] at ``xs`` (list of n floats),
        as Python numbers (fast path of the plant node's /plant/truth)."""
        if self._truth is not None:
            return self._truth(*xs)
        return [fi(*xs[:i + 1]) for i, fi in enumerate(self._f)] + \
            [gi(*xs[:i + 1]) for i, gi in enumerate(self._g)]


def _fused(f: list[str] | None,
           g: list[str] | None) -> tuple[ListFunction | None, ListFunction | None]:
    """From the expression texts of f and g (:func:`_expression_texts`; None where one is a
    callable): (2)/(46) and the truth as one compiled function each,
    ``rate(x1, ..., xn, u)`` and ``truth(x1, ..., xn)``; else (None, None).

    They evaluate every f_i + g_i · x_{i+1} exactly as the per-function path does, to the bit
    (the same operations in the same order), in one call instead of 2n: RK4 evaluates the
    rates four times a step."""
    if f is None or g is None:
        return None, None
    texts, order = f + g, len(f)
    variables = [f'x{j}' for j in range(1, order + 1)]
    drives = variables[1:] + ['u']
    rates = [f'({fi}) + ({gi}) * {drive}'
             for fi, gi, drive in zip(texts[:order], texts[order:], drives)]
    return (_compiled_list(variables + ['u'], rates),
            _compiled_list(variables, [f'({text})' for text in texts]))


def _fused_gains(g: list[str] | None) -> ListFunction | None:
    """``gains(x1, ..., xn)``: [g_1, ..., g_n] as floats in one call (as :meth:`KnownGains.g_list`
    computes them) from their expression texts, or None when a g_i is a callable (``g`` None)."""
    if g is None:
        return None
    return _compiled_list([f'x{j}' for j in range(1, len(g) + 1)],
                          [f'_float({text})' for text in g])


def _expression_texts(definitions: Iterable[object]) -> list[str] | None:
    """Each definition as expression text (a number as its repr), normalised by the parser (no
    comment can reach the fused source); None if any is a callable."""
    texts = []
    for definition in definitions:
        if isinstance(definition, (int, float)) and not isinstance(definition, bool):
            definition = repr(float(definition))
        if not isinstance(definition, str):
            return None
        texts.append(ast.unparse(ast.parse(definition.strip(), mode='eval')))
    return texts


def _compiled_list(arguments: list[str], items: list[str]) -> ListFunction:
    """``lambda arguments: [items]``, compiled in the expressions' scope."""
    scope: dict[str, Any] = {'__builtins__': {}, '_float': float, **EXPRESSION_FUNCTIONS,
                             **_EXPRESSION_CONSTANTS}
    source = f'lambda {", ".join(arguments)}: [{", ".join(items)}]'
    function: ListFunction = eval(compile(source, 'fused', 'eval'), scope)
    return function
