"""Build plant, reference and controller from flat parameters, as nodes and scripts give them.

One place turns the parameter names of the ROS nodes (and of the in-process tools) into
core objects, with the checks across parameters, so that the node graph and the in-process
loop build identical objects and refuse the same values with the same words. The parameters
themselves are declared in :mod:`cndsc_core.schema`.
"""

import math
from collections.abc import Collection, Iterable, Mapping, Sequence
from typing import Any, TypedDict

import numpy as np

from cndsc_core.checks import ParameterError, finite_vector
from cndsc_core.dsc import CONTROLLER_KINDS, DscController, DscGains
from cndsc_core.plants import EXAMPLES, Definition, KnownGains, StrictFeedbackPlant
from cndsc_core.rbf import PAPER_GRID, grid_bank
from cndsc_core.reference import FilteredStep, Sine, Step, SumOfSines, make_reference
from cndsc_core.schema import KIND_PARAMETERS, REFERENCE_PARAMETERS, Parameter

__all__ = ['DEFAULT_CONTROLLER_PARAMETERS', 'BUILTIN_CONTROLLERS', 'flatten_counts',
           'split_counts', 'build_plant', 'plant_from_parameters', 'build_controller',
           'build_reference', 'reference_from_parameters', 'unused_reference_parameters']


def flatten_counts(counts: Iterable[Iterable[int]]) -> list[int]:
    """((21,), (7, 7), (7, 7, 3)) -> [21, 7, 7, 7, 7, 3] (network 1 first)."""
    return [int(c) for network in counts for c in network]


#: The paper's controller parameters (Section VI), by node parameter name; a one-value list
#: stands for every index.
DEFAULT_CONTROLLER_PARAMETERS: dict[str, Any] = {
    'k': [20.0], 'gamma': [10.0], 'delta': [0.001], 'alpha': [0.005], 'beta': [5.0],
    'gamma_z': [1.0],
    'grid_lower': list(PAPER_GRID['lower']), 'grid_upper': list(PAPER_GRID['upper']),
    'grid_counts': flatten_counts(PAPER_GRID['counts']),
    'sigma_scale': 1.0,
}


def split_counts(flat: Iterable[int], order: int) -> list[list[int]]:
    """Inverse of :func:`flatten_counts`: network i takes the next i counts."""
    flat = list(flat)
    needed = order * (order + 1) // 2
    if len(flat) != needed:
        raise ParameterError(
            f'grid_counts: needs {needed} integers for n = {order} (network i gives i counts '
            f'per axis, network 1 first) (got {len(flat)}: {flat})')
    counts: list[list[int]] = []
    start = 0
    for i in range(1, order + 1):
        counts.append(flat[start:start + i])
        start += i
    return counts


def build_plant(example: int = 0, f: Sequence[Definition] = (), g: Sequence[Definition] = (),
                g_factor: Sequence[float] = (1.0,)) -> StrictFeedbackPlant:
    """The paper's example 1-3, or (example = 0) the plant of expression lists f and g.

    ``g_factor`` (one value, or one per state) scales the plant's true g_i: a model
    mismatch, since the controller keeps the nominal g_i it is given. Factors of 1 leave the
    plant as defined.
    """
    if example:
        if example not in EXAMPLES:
            raise ParameterError(f'example: must be 1, 2, 3, or 0 for f/g given (got {example})')
        f, g = EXAMPLES[example]['f'], EXAMPLES[example]['g']
    name = f'example{example}' if example else 'plant'
    factors = list(g_factor)
    if len(factors) not in (1, len(g)):
        raise ParameterError(f'g_factor: needs one value or one per state, n = {len(g)} '
                             f'(got {len(factors)})')
    factors = factors * len(g) if len(factors) == 1 else factors
    for i, c in enumerate(factors):
        if not (math.isfinite(c) and c != 0):
            raise ParameterError(f'g_factor[{i}]: must be finite and nonzero (got {c})')
    if any(c != 1.0 for c in factors):
        if not all(isinstance(gi, str) for gi in g):
            raise ParameterError('g_factor: applies to g given as expressions only')
        g = [gi if c == 1.0 else f'{c!r} * ({gi})' for c, gi in zip(factors, g)]
    return StrictFeedbackPlant(f, g, name=name)


def plant_from_parameters(values: Mapping[str, Any]) -> tuple[StrictFeedbackPlant, np.ndarray]:
    """The plant and x(0) of the plant node's ``values`` (name -> value of
    :data:`cndsc_core.schema.PLANT_PARAMETERS`, checked): the example or f and g (not both),
    and x0 of one value or one per state. Raises ParameterError naming the parameter."""
    example, f, g, x0 = (values[name] for name in ('example', 'f', 'g', 'x0'))
    if example == 0 and (f == [''] or g == ['']):
        raise ParameterError('f: example 0 needs the expressions f and g of the plant')
    if example != 0 and (f != [''] or g != ['']):
        raise ParameterError(f'f: f and g are given by example {example}; set example: 0 '
                             'to define your own plant')
    plant = build_plant(example, f, g, values['g_factor'])
    return plant, finite_vector('x0', x0[0] if len(x0) == 1 else x0, plant.order)


#: Parameters DSC-CLASSIC does not have.
COMPOSITE_ONLY = ('beta', 'gamma_z')


class _Bounds(TypedDict, total=False):
    """The range of a law's parameter, as :class:`Parameter` takes it."""

    low: float
    high: float
    above: float


def _parameters(kind: str) -> tuple[Parameter, ...]:
    """The declared parameters of a DSC kind: the known gains, then the law's."""
    positive: _Bounds = {'above': 0.0, 'high': 1e12}
    law: dict[str, tuple[str, _Bounds]] = {
        'k': ('tracking gains k_i > 0, one per state (one value: every state)', positive),
        'gamma': ('adaptation rates γ_i > 0, one per state', positive),
        'delta': ('δ-modification constants δ_i > 0, one per state', positive),
        'alpha': ('command-filter time constants α_2..α_n [s] > 0', positive),
        'beta': ('estimator gains β_i > 0', positive),
        'gamma_z': ('prediction-error weights γ_zi > 0', positive),
        'grid_lower': ('lower corner of the RBF center box, per state', {}),
        'grid_upper': ('upper corner of the RBF center box, per state', {}),
        'grid_counts': ('centers per axis, network 1 first (network i gives i counts)',
                        {'low': 1, 'high': 100000}),
        'sigma_scale': ('σ_i = sigma_scale × smallest center spacing of network i', positive),
    }
    known = [Parameter('example', 1, 'paper example 1-3 whose known g_i to use; 0 = use g',
                       low=0, high=3),
             Parameter('g', [''], 'known gains g_1..g_n as expressions (example 0 only)')]
    return tuple(known + [Parameter(name, DEFAULT_CONTROLLER_PARAMETERS[name], text, **bounds)
                          for name, (text, bounds) in law.items()
                          if kind == 'dsc_pe' or name not in COMPOSITE_ONLY])


def _broadcast(value: Any) -> Any:
    """A one-value list stands for every index (as a scalar does for DscGains)."""
    return value[0] if isinstance(value, (list, tuple)) and len(value) == 1 else value


def _dsc(kind: str, gains_source: KnownGains, parameters: Mapping[str, Any]) -> DscController:
    unknown = set(parameters) - set(DEFAULT_CONTROLLER_PARAMETERS)
    if kind != 'dsc_pe':
        unknown |= set(parameters) & set(COMPOSITE_ONLY)
    if unknown:
        known = [p.name for p in _parameters(kind) if p.name not in ('example', 'g')]
        raise ParameterError(f'{sorted(unknown)[0]}: unknown parameter of {kind}; known: '
                             f'{", ".join(known)}')
    p = {**DEFAULT_CONTROLLER_PARAMETERS, **parameters}
    n = gains_source.order
    composite = {name: _broadcast(p[name]) for name in COMPOSITE_ONLY if kind == 'dsc_pe'}
    gains = DscGains(order=n, k=_broadcast(p['k']), gamma=_broadcast(p['gamma']),
                     delta=_broadcast(p['delta']), alpha=_broadcast(p['alpha']), **composite)
    for name in ('grid_lower', 'grid_upper'):
        if len(p[name]) != n:
            raise ParameterError(f'{name}: needs {n} values, one per state (got {p[name]})')
    for i, (low, high) in enumerate(zip(p['grid_lower'], p['grid_upper'])):
        if not high > low:
            raise ParameterError(f'grid_upper[{i}]: must be > grid_lower[{i}] = {low} '
                                 f'(got {high})')
    bank = grid_bank(np.asarray(p['grid_lower'], float).tolist(),
                     np.asarray(p['grid_upper'], float).tolist(),
                     split_counts(p['grid_counts'], n), p['sigma_scale'])
    return CONTROLLER_KINDS[kind](gains_source.g_list, bank, gains)


def build_controller(kind: str, plant: KnownGains, **parameters: Any) -> DscController:
    """A fresh controller of ``kind`` knowing the gains g_i of ``plant``, from node parameters.

    Parameters
    ----------
    kind : str
        'dsc_pe' or 'dsc_classic'.
    plant : KnownGains or StrictFeedbackPlant
        Supplies the order n and the known gains g_i (Remark 9); f_i is never used.
    **parameters
        The law's parameters of that kind (the rest take the paper's values); DSC-CLASSIC
        has no ``beta`` or ``gamma_z``.
    """
    if kind not in CONTROLLER_KINDS:
        raise ParameterError(
            f'controller: must be one of {", ".join(CONTROLLER_KINDS)} (got {kind!r})')
    return _dsc(kind, plant, parameters)


def known_gains(order: int | None, example: int, g: Sequence[Definition]) -> KnownGains:
    """The known gains of the paper's ``example`` (1-3), or (example 0) of the expressions g;
    ``order`` n, if given, must be theirs."""
    if example == 0 and list(g) in ([], ['']):
        raise ParameterError('g: example 0 needs the known gains g of the plant')
    if example != 0 and list(g) not in ([], ['']):
        raise ParameterError(f'g: the gains are given by example {example}; set example: 0')
    if example and example not in EXAMPLES:
        raise ParameterError(f'example: must be 1, 2, 3, or 0 for g given (got {example})')
    gains = KnownGains(EXAMPLES[example]['g'] if example else g,
                       name=f'example{example}' if example else 'plant')
    if order is not None and gains.order != order:
        raise ParameterError(f'example: its known gains are for n = {gains.order}, the plant '
                             f'has n = {order}')
    return gains


class _Factory:
    """The registry's factory of a built-in DSC ``kind``: ``name``, ``PARAMETERS`` and
    ``factory(order=n, example=1, g=('',), **parameters)``."""

    def __init__(self, kind: str) -> None:
        self.name = kind
        self.PARAMETERS = _parameters(kind)
        self.__doc__ = f'{kind} for a plant of order n, from its declared parameters.'

    def __call__(self, order: int | None, example: int = 1, g: Sequence[Definition] = ('',),
                 **parameters: Any) -> DscController:
        return _dsc(self.name, known_gains(order, example, g), parameters)


#: The built-in controller factories by kind: ``factory(order=n, **parameters)``.
BUILTIN_CONTROLLERS = {kind: _Factory(kind) for kind in CONTROLLER_KINDS}


def build_reference(kind: str = 'sine', **parameters: Any
                    ) -> Sine | SumOfSines | FilteredStep | Step:
    """A reference signal (see :func:`cndsc_core.reference.make_reference`)."""
    return make_reference(kind, **parameters)


def unused_reference_parameters(kind: str) -> list[str]:
    """The reference parameters that a reference of ``kind`` does not use."""
    return [name for name in REFERENCE_PARAMETERS
            if name != 'kind' and name not in KIND_PARAMETERS[kind]]


def reference_from_parameters(values: Mapping[str, Any], given: Collection[str] = ()
                              ) -> Sine | SumOfSines | FilteredStep | Step:
    """The reference signal of the reference node's ``values`` (name -> value of
    :data:`cndsc_core.schema.REFERENCE_PARAMETERS`, checked); a parameter of another kind
    among the names ``given`` explicitly is refused (ParameterError)."""
    kind = values['kind']
    own = KIND_PARAMETERS[kind]
    for name in unused_reference_parameters(kind):
        if name in given:
            raise ParameterError(f'{name}: not a parameter of reference kind {kind!r} (it '
                                 f'takes {", ".join(own)})')
    return build_reference(kind, **{name: values[name] for name in own})
